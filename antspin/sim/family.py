"""Randomised physics: a family of worlds, one drawn per seed, instead of one nominal model.

Our nominal simulator is one world among many a lab may be. To judge the estimators on
physics they were not tuned to, `draw_world` draws every effect below from a range that a
published measurement (or the public recordings of ``shared/facts/real-reader-data.md``)
supports; ``docs/simulator.md`` gives the source of each range. The scene's geometry is
kept; only the physics changes.

    from antspin.sim import load_scene, simulate
    from antspin.sim.family import draw_world
    scene, nominal = load_scene("assets/scenes/paper-2d.json")
    world = draw_world(nominal, seed=3, scene=scene)
    capture = simulate(scene, world.params, seed=3)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..pattern import cos_exponent
from ..scene import Scene
from .antenna import one_way_hpbw_rad
from .params import SimParams

#: Gen2 reader modes a lab may run (Tari s, BLF Hz, Miller M): dense-reader Miller 4 (the
#: nominal), Miller 2 and the fast FM0 mode; with `read_rate_scale` they span sparse to dense.
GEN2_MODES = ((25e-6, 250e3, 4), (12.5e-6, 320e3, 2), (6.25e-6, 640e3, 1))

#: The nominal panel's one-way beamwidth, whose two-way width the measured range refers to.
NOMINAL_PANEL_HPBW_DEG = 70.0


@dataclass(frozen=True)
class Ranges:
    """The family's ranges (uniform unless noted). Sources: docs/simulator.md, 'Randomised
    physics'."""

    two_way_hpbw_deg: tuple[float, float] = (55.0, 75.0)
    skirt_db: tuple[float, float] = (-20.0, -8.0)
    sidelobe_deg: tuple[float, float] = (80.0, 110.0)
    sidelobe_period_deg: tuple[float, float] = (40.0, 60.0)
    front_to_back_db: tuple[float, float] = (15.0, 25.0)
    backlobe_hpbw_deg: tuple[float, float] = (80.0, 140.0)
    squint_deg: tuple[float, float] = (0.0, 6.0)          # magnitude; the sign is random
    asymmetry_frac: tuple[float, float] = (0.0, 0.15)
    diffuse_k_factor_db: tuple[float, float] = (12.0, 24.0)
    diffuse_delay_spread_s: tuple[float, float] = (10e-9, 40e-9)
    fading_sigma_db: tuple[float, float] = (0.2, 1.0)
    fading_correlation_s: tuple[float, float] = (0.5, 5.0)  # log-uniform
    floor_gamma: tuple[float, float] = (0.1, 0.6)
    wall_gamma: tuple[float, float] = (0.1, 0.6)
    shelf_gamma: tuple[float, float] = (0.1, 0.4)
    tag_gain_sigma_db: tuple[float, float] = (0.3, 2.0)
    tag_sensitivity_sigma_db: tuple[float, float] = (0.5, 1.5)
    rssi_step_db: tuple[float, ...] = (0.5, 1.0)            # one of
    rssi_read_sigma_db: tuple[float, float] = (0.3, 0.9)
    phase_read_sigma_rad: tuple[float, float] = (0.05, 0.3)
    phase_pi_jump_frac: tuple[float, float] = (0.0, 0.10)
    turntable_latency_s: tuple[float, float] = (0.0, 1.0)
    turntable_speed_error_frac: tuple[float, float] = (-0.01, 0.01)
    read_rate_scale: tuple[float, float] = (0.15, 1.0)      # log-uniform
    coupling_at_2cm_db: tuple[float, float] = (1.5, 3.0)    # one neighbour 2 cm away
    coupling_length_m: tuple[float, float] = (0.02, 0.04)
    coupling_channel_frac: tuple[float, float] = (0.1, 0.2)


@dataclass(frozen=True)
class World:
    """One drawn world: the simulator parameters and what was drawn, for the report."""

    seed: int
    params: SimParams
    drawn: dict[str, Any] = field(default_factory=dict)


def _uniform(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _log_uniform(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(math.exp(rng.uniform(math.log(r[0]), math.log(r[1]))))


def _two_way_deg(one_way_deg: float) -> float:
    """Two-way half-power width of a cos^q lobe of one-way width ``one_way_deg``."""
    q = cos_exponent(math.radians(one_way_deg))
    return 2 * math.degrees(math.acos(0.5 ** (0.5 / q)))


def draw_world(nominal: SimParams, seed: int, scene: Scene | None = None,
               ranges: Ranges = Ranges()) -> World:
    """A world drawn from the family around ``nominal`` (the scene's own parameters).

    The antenna keeps the scene's gain; its two-way beamwidth is drawn from the measured
    55-75 deg of a 9 dBic panel, scaled by the scene antenna's own width relative to
    that panel (a 12 dBi, 45 deg antenna stays narrower). Reflectors keep their place;
    their |Gamma| is redrawn: floor and plane reflectors (walls, ceilings) in the wall
    range, shelf faces in the shelf range. A scene whose reader has one phase offset for
    all carriers (``channel_phase_offsets='common'``, Wang's measured reader) keeps it;
    every other reader gets a random offset per channel.
    """
    r = ranges
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7, 7)))
    drawn: dict[str, Any] = {}

    antenna = scene.antennas[0] if scene is not None and scene.antennas else None
    hint_deg = (math.degrees(antenna.beamwidth_rad) if antenna is not None and antenna.beamwidth_rad
                is not None and nominal.use_scene_antenna_hints else nominal.antenna_hpbw_az_deg)
    gain = (antenna.gain_dbi if antenna is not None and antenna.gain_dbi is not None
            and nominal.use_scene_antenna_hints else nominal.antenna_gain_dbi)
    scale = _two_way_deg(hint_deg) / _two_way_deg(NOMINAL_PANEL_HPBW_DEG)
    two_way = _uniform(rng, r.two_way_hpbw_deg) * scale
    one_way = math.degrees(one_way_hpbw_rad(math.radians(two_way)))
    drawn["two_way_hpbw_deg"] = two_way
    squint = _uniform(rng, r.squint_deg) * (1 if rng.random() < 0.5 else -1)
    mode = GEN2_MODES[int(rng.integers(len(GEN2_MODES)))]

    def reflector(d: dict) -> dict:
        kind = d.get("type", "plane")
        band = r.shelf_gamma if kind in ("shelf", "rect") else r.wall_gamma
        return {**d, "gamma": _uniform(rng, band)}

    changes: dict[str, Any] = dict(
        use_scene_antenna_hints=False, antenna_gain_dbi=gain,
        antenna_hpbw_az_deg=one_way, antenna_hpbw_el_deg=one_way,
        antenna_skirt_db=_uniform(rng, r.skirt_db),
        antenna_sidelobe_deg=_uniform(rng, r.sidelobe_deg),
        antenna_sidelobe_period_deg=_uniform(rng, r.sidelobe_period_deg),
        antenna_front_to_back_db=_uniform(rng, r.front_to_back_db),
        antenna_backlobe_hpbw_deg=_uniform(rng, r.backlobe_hpbw_deg),
        antenna_squint_az_deg=squint,
        antenna_asymmetry_frac=_uniform(rng, r.asymmetry_frac) * (1 if rng.random() < 0.5 else -1),
        diffuse_k_factor_db=_uniform(rng, r.diffuse_k_factor_db),
        diffuse_delay_spread_s=_uniform(rng, r.diffuse_delay_spread_s),
        fading_sigma_db=_uniform(rng, r.fading_sigma_db),
        fading_correlation_s=_log_uniform(rng, r.fading_correlation_s),
        floor_gamma=_uniform(rng, r.floor_gamma),
        reflectors=tuple(reflector(d) for d in nominal.reflectors),
        tag_gain_sigma_db=_uniform(rng, r.tag_gain_sigma_db),
        tag_sensitivity_sigma_db=_uniform(rng, r.tag_sensitivity_sigma_db),
        rssi_step_db=float(r.rssi_step_db[int(rng.integers(len(r.rssi_step_db)))]),
        rssi_read_sigma_db=_uniform(rng, r.rssi_read_sigma_db),
        phase_read_sigma_rad=_uniform(rng, r.phase_read_sigma_rad),
        phase_pi_jump_frac=_uniform(rng, r.phase_pi_jump_frac),
        turntable_latency_s=_uniform(rng, r.turntable_latency_s),
        turntable_latency_sigma_s=0.05,
        turntable_speed_error_frac=_uniform(rng, r.turntable_speed_error_frac),
        turntable_speed_error_sigma_frac=0.001,
        gen2_tari_s=mode[0], gen2_blf_hz=mode[1], gen2_miller=mode[2],
        read_rate_scale=_log_uniform(rng, r.read_rate_scale),
    )
    length = _uniform(rng, r.coupling_length_m)
    changes.update(tag_coupling_length_m=length,
                   tag_coupling_db=_uniform(rng, r.coupling_at_2cm_db) * math.exp(0.02 / length),
                   tag_coupling_channel_frac=_uniform(rng, r.coupling_channel_frac))
    if nominal.channel_phase_offsets != "common":
        changes["channel_phase_offsets"] = "random"
    drawn.update({k: v for k, v in changes.items() if k != "reflectors"})
    return World(seed, nominal.replace(**changes), drawn)


__all__ = ["GEN2_MODES", "Ranges", "World", "draw_world"]
