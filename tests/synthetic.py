"""Noise-free spins that meet the paper's own assumptions, built here (not by the simulator):
an ideal cos^q two-way pattern in azimuth, peak RSSI a log-distance function of distance
only, dense reads, phase exactly 4 pi f d / c."""

from __future__ import annotations

import math

import numpy as np

from antspin.capture import Capture
from antspin.pattern import cos_exponent
from antspin.reads import Reads
from antspin.scene import Antenna, Plane, Scene, Spin, Tag

C = 299_792_458.0
HPBW_DEG = 70.0
Q = cos_exponent(math.radians(HPBW_DEG))  # one-way cos^q


def ideal_reads(scene: Scene, rate_hz: float = 20.0, p0_dbm: float = -30.0, n: float = 4.0,
                zone_deg: float = 60.0, channels_mhz=(902.75, 915.25, 927.25),
                true_start_offset_s: float = 0.0, back_lobe_db: float = 25.0, seed: int = 0) -> Reads:
    """Every tag read ``rate_hz`` times a second while within ``zone_deg`` of boresight.

    ``true_start_offset_s``: the turntable really starts this much later than recorded.
    The pattern never falls below ``-back_lobe_db`` (reads all round with ``zone_deg=180``).
    """
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("t", "ant", "epc", "rssi", "phase", "chan")}
    epcs = [t.epc for t in scene.tags]
    ant_ids = [a.id for a in scene.antennas]
    for spin in scene.spins:
        ant = scene.antenna(spin.antenna)
        t = np.arange(spin.t_start_s, spin.t_end_s, 1.0 / rate_hz)
        t = t + rng.uniform(0, 1.0 / rate_hz, t.size) * 0  # deterministic grid
        az = spin.start_azimuth_rad + spin.direction * spin.rate_rad_s * (
            t - spin.t_start_s - true_start_offset_s)
        chan = np.asarray(channels_mhz)[(np.arange(t.size) // 4) % len(channels_mhz)]
        for k, tag in enumerate(scene.tags):
            d_vec = tag.position_m - ant.position_m
            az_tag = math.atan2(d_vec[1], d_vec[0])
            off = (az - az_tag + np.pi) % (2 * np.pi) - np.pi
            inside = np.abs(off) < math.radians(zone_deg)
            d = float(np.linalg.norm(d_vec))
            pattern = 20 * Q * np.log10(np.maximum(np.cos(off[inside]), 1e-6))
            rssi = p0_dbm - 10 * n * math.log10(d) + np.maximum(pattern, -back_lobe_db)
            cols["t"].append(t[inside])
            cols["ant"].append(np.full(inside.sum(), ant_ids.index(ant.id)))
            cols["epc"].append(np.full(inside.sum(), k))
            cols["rssi"].append(rssi)
            cols["phase"].append((4 * np.pi * chan[inside] * 1e6 * d / C) % (2 * np.pi))
            cols["chan"].append(chan[inside])
    c = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.argsort(c["t"], kind="stable")
    return Reads(c["t"][order], c["ant"][order].astype(np.int32), c["epc"][order].astype(np.int32),
                 c["rssi"][order], c["phase"][order], np.full(order.size, np.nan),
                 c["chan"][order], tuple(ant_ids), tuple(epcs))


def epc(n: int) -> str:
    return f"E2801160600002{n:010X}"


def scene_2d(side_tags: bool = False) -> Scene:
    """The paper's §6.1 layout: antenna at 1.30 m, tag arrays on both sides 0.75 m away."""
    planes = [Plane("front", np.array([0.0, 0.75, 0.0]), np.array([0.0, -1.0, 0.0])),
              Plane("back", np.array([0.0, -0.75, 0.0]), np.array([0.0, 1.0, 0.0]))]
    tags, n = [], 0
    for plane, y in (("front", 0.75), ("back", -0.75)):
        tags.append(Tag(epc(n), "reference", np.array([-0.6, y, 0.95]), plane))
        tags.append(Tag(epc(n + 1), "reference", np.array([0.6, y, 0.15]), plane))
        n += 2
        for x in (-0.45, -0.15, 0.15, 0.45):
            for z in (0.25, 0.55, 0.85):
                tags.append(Tag(epc(n), "target", np.array([x, y, z]), plane))
                n += 1
    if side_tags:  # a third array at azimuth ~0: lobes straddle the spin's start
        planes.append(Plane("side", np.array([0.75, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])))
        tags.append(Tag(epc(n), "reference", np.array([0.75, -0.5, 0.95]), "side"))
        tags.append(Tag(epc(n + 1), "reference", np.array([0.75, 0.5, 0.15]), "side"))
        n += 2
        for y in (-0.05, 0.0, 0.04):
            tags.append(Tag(epc(n), "target", np.array([0.75, y, 0.5]), "side"))
            n += 1
    return Scene(antennas=[Antenna("A", np.array([0.0, 0.0, 1.30]))],
                 spins=[Spin("A1", "A", 2.0, 122.0, 0.0, 2 * np.pi, 1)], tags=tags, planes=planes)


def scene_3d() -> Scene:
    """§5.6: antennas A and B 1.5 m apart at 1.30 m, 180-degree spins facing each other."""
    refs = [(-0.5, 0.4, 1.0), (0.5, 1.1, 0.3), (0.5, 0.4, 0.3), (-0.5, 1.1, 1.0)]
    tags = [Tag(epc(i), "reference", np.array(p)) for i, p in enumerate(refs)]
    n = len(tags)
    for x in (-0.3, 0.0, 0.3):
        for y in (0.55, 0.95):
            for z in (0.4, 0.9):
                tags.append(Tag(epc(n), "target", np.array([x, y, z])))
                n += 1
    antennas = [Antenna("A", np.array([0.0, 0.0, 1.30])), Antenna("B", np.array([0.0, 1.5, 1.30]))]
    spins = [Spin("A1", "A", 0.0, 60.0, 0.0, np.pi, 1),
             Spin("B1", "B", 70.0, 130.0, np.pi, np.pi, 1)]
    return Scene(antennas=antennas, spins=spins, tags=tags)


def capture(scene: Scene, **kw) -> Capture:
    return Capture(scene=scene, reads=ideal_reads(scene, **kw))
