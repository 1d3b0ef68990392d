"""Wang, Wang, Guan, "An Indoor Localization System Based On Backscatter RFID Tag"
(rotating reader, AoA + PoA).

Bearing (§II): the interrogation zone's entry and exit angles give theta_e =
(theta_in + theta_out)/2 (`zone_bearing`); the direction of maximum RSS within
theta_e ± 15 deg refines it to theta_max (`max_rss_bearing`). Range (§III-C/D): the phase
difference of two carrier frequencies, Eq. 10–13 (`dual_frequency_range`), read while
the antenna faces the tag. Both in `WangMethod.observe`. Position (§IV): bearing + range
in the antenna's horizontal plane (`WangMethod.locate_3d`: the paper's reader and tags
share one height), or on the tag's plane when it has one (`Method.locate_2d`, Eq. 15 of
Shen). The method uses no reference tags, so it applies no Eq. 9 time correction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import geometry as geo
from ..capture import Capture
from ..estimate import SpinEstimate, TagEstimate
from ..peaks import block_gap_s, main_block, unwrap_full_turn
from ..phase_ranging import SPEED_OF_LIGHT_M_S
from ..reads import Reads
from ..scene import Tag
from . import built_in_summary
from .base import Method, MethodOptions, SpinView


def zone_bearing(theta_in_rad: float, theta_out_rad: float) -> float:
    """§II: theta_e = (theta_in + theta_out) / 2, the middle of the interrogation zone."""
    return 0.5 * (theta_in_rad + theta_out_rad)


def max_rss_bearing(theta_rad: np.ndarray, rssi_dbm: np.ndarray, theta_e_rad: float,
                    half_width_rad: float = math.radians(15.0)) -> float | None:
    """§II: theta_max, the direction of the maximum RSS among reads within theta_e ± 15 deg.

    RSS comes in 0.5 dB steps; reads tied at the maximum are averaged."""
    near = np.abs(theta_rad - theta_e_rad) <= half_width_rad
    if not near.any():
        return None
    top = near & (rssi_dbm == rssi_dbm[near].max())
    return float(np.mean(theta_rad[top]))


def phase_range(delta_phase_rad: float, frequency_hz: float) -> float:
    """Eq. 10: R = delta_phi c / (4 pi f0), unambiguous only below lambda / 2."""
    return delta_phase_rad * SPEED_OF_LIGHT_M_S / (4.0 * math.pi * frequency_hz)


def dual_frequency_range(phase0_rad: float, phase1_rad: float, f0_hz: float, f1_hz: float
                         ) -> float:
    """Eq. 11–13: with Delta phi_00 = 2 pi f0 2R/c and Delta phi_10 = 2 pi f1 2R/c, the
    difference 2 pi (f1 - f0) 2R/c gives R = Delta phi c / (4 pi Delta f), unambiguous up
    to c / (2 Delta f). Phases as the reader reports them (Shen Eq. 2 convention: the
    phase grows with distance and frequency); the difference is wrapped into [0, 2 pi)."""
    delta = (phase1_rad - phase0_rad) % (2 * math.pi)
    return delta * SPEED_OF_LIGHT_M_S / (4.0 * math.pi * (f1_hz - f0_hz))


def circular_mean(phase_rad: np.ndarray) -> float:
    return float(np.angle(np.mean(np.exp(1j * phase_rad))) % (2 * math.pi))


def choose_frequency_pair(channels_mhz: np.ndarray, max_range_m: float
                          ) -> tuple[float, float] | None:
    """The two carriers with the widest spacing whose unambiguous range c / (2 Delta f)
    still covers ``max_range_m`` (§III-D: "Delta f can be adapted according to our
    demand"; a wider spacing turns a phase error into a smaller range error)."""
    f = np.unique(channels_mhz)
    if f.size < 2:
        return None
    max_df_mhz = SPEED_OF_LIGHT_M_S / (2.0 * max_range_m) / 1e6
    df = f[None, :] - f[:, None]
    df[(df <= 0) | (df > max_df_mhz + 1e-9)] = -1
    i, j = np.unravel_index(int(np.argmax(df)), df.shape)
    return (float(f[i]), float(f[j])) if df[i, j] > 0 else None


@dataclass(frozen=True)
class WangOptions(MethodOptions):
    """``peaks``, ``branch``: as `MethodOptions` (``peaks`` decides how the zone's reads are
    kept together). ``zone_half_width_deg``: the ±15 deg search around theta_e (§II).
    ``facing_deg``: reads within this of theta_max count as 'facing the tag' for the phase.
    ``max_range_m``: the unambiguous range the frequency pair must cover (6 m, the stable
    read range of a passive tag, Shen §6.5)."""

    zone_half_width_deg: float = 15.0
    facing_deg: float = 10.0
    max_range_m: float = 6.0


class WangMethod(Method[Reads]):
    name = "wang"
    summary = built_in_summary("wang")
    reference = "Wang, Wang, Guan, An Indoor Localization System Based On Backscatter RFID Tag"
    Options = WangOptions
    options: WangOptions

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> Reads:
        return capture.reads  # the steps work on each tag's own reads; nothing to share

    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: Reads) -> SpinEstimate:
        """§II bearing, then §III-C/D range, of one target in one spin."""
        est = SpinEstimate(spin=view.spin.id)
        zone = self.bearing(tag, est, view, state, view.reads[target.epc])
        if zone is not None:
            est.distance_m = self.range(tag, est, state, zone[0], zone[2])
        return est

    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        """§IV, Wang's own case: the tag at the antenna's height, along the bearing at the
        range; the mean over the spins that gave both."""
        fixes = [views[sid].antenna.phase_centre_m(e.bearing_rad)
                 + e.distance_m * geo.horizontal(e.bearing_rad)
                 for sid, e in tag.spins.items() if e.bearing_rad is not None and e.distance_m is not None]
        if fixes:
            tag.position_m = np.mean(fixes, axis=0)

    def bearing(self, tag: TagEstimate, est: SpinEstimate, view: SpinView, reads: Reads,
                idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """§II in one spin: theta_e from the zone, theta_max within theta_e ± 15 deg.

        Returns the reads (time-ordered, unwrapped across a 360-degree spin's start), their
        progress angles and the zone's mask, for the range step; None when it fails."""
        o, spin = self.options, view.spin
        if idx.size < o.peaks.min_reads:
            tag.flag("too_few_reads", f"spin {spin.id}: {idx.size} reads")
            return None
        gap_s = block_gap_s(spin, o.peaks, reads.t_s[idx])
        t_u, _ = unwrap_full_turn(reads.t_s[idx], spin, reads.rssi_dbm[idx], gap_s)
        order = np.argsort(t_u, kind="stable")
        idx, t_u = idx[order], t_u[order]
        zone = main_block(t_u, gap_s)
        # Progress at the unwrapped times: reads moved one turn continue past the sweep.
        moved = t_u > spin.t_end_s
        theta = np.asarray(view.rotation.progress_rad(np.where(moved, t_u - spin.duration_s, t_u)),
                           dtype=float)
        theta = np.where(moved, theta + spin.sweep_rad, theta)
        tz, rz = theta[zone], reads.rssi_dbm[idx][zone]
        theta_e = zone_bearing(float(tz[0]), float(tz[-1]))
        theta_max = max_rss_bearing(tz, rz, theta_e, math.radians(o.zone_half_width_deg))
        if theta_max is None:
            tag.flag("no_peak", f"spin {spin.id}: no reads within ±{o.zone_half_width_deg} deg "
                     "of the zone's middle")
            return None
        start, sign = view.rotation.start_azimuth_rad, spin.direction
        est.bearing_rad = start + sign * theta_max
        est.peak_rssi_dbm = float(rz.max())
        est.peak_t_s = float(view.rotation.time_at_progress(theta_max % (2 * math.pi)))
        est.details.update(theta_in_deg=math.degrees(start + sign * tz[0]),
                           theta_out_deg=math.degrees(start + sign * tz[-1]),
                           theta_e_deg=math.degrees(start + sign * theta_e),
                           theta_max_deg=math.degrees(est.bearing_rad))
        return idx, theta, zone & (np.abs(theta - theta_max) <= math.radians(o.facing_deg))

    def range(self, tag: TagEstimate, est: SpinEstimate, reads: Reads, idx: np.ndarray,
              facing: np.ndarray) -> float | None:
        """§III-C/D: Eq. 11–13 on the reads facing the tag, the widest usable carrier pair."""
        phase, chan = reads.phase_rad[idx][facing], reads.channel_mhz[idx][facing]
        if np.all(np.isnan(phase)):
            tag.flag("no_phase", f"spin {est.spin}: the reads carry no phase")
            return None
        if np.all(np.isnan(chan)):
            tag.flag("no_channel", f"spin {est.spin}: the reads carry no channel_mhz")
            return None
        ok = ~np.isnan(phase) & ~np.isnan(chan)
        phase, chan = phase[ok], chan[ok]
        pair = choose_frequency_pair(chan, self.options.max_range_m)
        if pair is None:
            tag.flag("single_channel", f"spin {est.spin}: carriers {sorted(set(np.round(chan, 3)))}"
                     f" MHz within ±{self.options.facing_deg} deg")
            return None
        f0, f1 = pair
        ph0, ph1 = circular_mean(phase[chan == f0]), circular_mean(phase[chan == f1])
        est.details.update(f0_mhz=f0, f1_mhz=f1, phase0_rad=ph0, phase1_rad=ph1)
        return dual_frequency_range(ph0, ph1, f0 * 1e6, f1 * 1e6)
