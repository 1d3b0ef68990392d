"""The synthetic captures and scenes the speed benches time (`speed`, `viewers`; the tests
use them too). Their accuracy means nothing; the physics lives in ``antspin.sim``."""

from __future__ import annotations

import math

import numpy as np

from antspin.capture import Capture
from antspin.pattern import cos_exponent
from antspin.reads import Reads
from antspin.scene import Antenna, Plane, Scene, Spin, Tag


def throughput_capture(n_tags: int = 1000, reads_per_tag: int = 500, seed: int = 0) -> Capture:
    """A large capture for timing only: tags on two shelf faces, each read ``reads_per_tag``
    times across its lobe (cos^q pattern of 70° half-power width, 1 dB noise, 0.5 dB steps,
    50 hopping channels)."""
    rng = np.random.default_rng(seed)
    planes = [Plane("front", np.array([0, 0.75, 0]), np.array([0, -1.0, 0])),
              Plane("back", np.array([0, -0.75, 0]), np.array([0, 1.0, 0]))]
    tags = []
    for k, (plane, y) in enumerate((("front", 0.75), ("back", -0.75))):
        tags += [Tag(f"AA{2 * k:022X}", "reference", np.array([-0.7, y, 1.0]), plane),
                 Tag(f"AA{2 * k + 1:022X}", "reference", np.array([0.7, y, 0.1]), plane)]
    for i in range(n_tags):
        plane, y = planes[i % 2].id, (0.75 if i % 2 == 0 else -0.75)
        tags.append(Tag(f"E2{i:022X}", "target",
                        np.array([rng.uniform(-0.7, 0.7), y, rng.uniform(0.1, 0.9)]), plane))
    antenna = Antenna("A", np.array([0.0, 0.0, 1.3]))
    spin = Spin("A1", "A", 0.0, 120.0, 0.0, 2 * math.pi)
    scene = Scene([antenna], [spin], tags, planes)

    q = cos_exponent(math.radians(70))
    pos = np.array([t.position_m for t in tags]) - antenna.position_m
    az = np.arctan2(pos[:, 1], pos[:, 0])
    d = np.linalg.norm(pos, axis=1)
    off = rng.uniform(-math.radians(60), math.radians(60), (len(tags), reads_per_tag))
    t = ((az[:, None] + off) % (2 * math.pi)) / spin.rate_rad_s
    rssi = (-25 - 40 * np.log10(d)[:, None] + 20 * q * np.log10(np.cos(off))
            + rng.normal(0, 1.0, off.shape))
    chan = 902.75 + 0.5 * rng.integers(0, 50, off.shape)
    phase = (4 * math.pi * chan * 1e6 * d[:, None] / 299_792_458.0) % (2 * math.pi)
    order = np.argsort(t.ravel(), kind="stable")
    epc = np.repeat(np.arange(len(tags), dtype=np.int32), reads_per_tag)
    reads = Reads(t.ravel()[order], np.zeros(order.size, dtype=np.int32), epc[order],
                  (np.round(rssi * 2) / 2).ravel()[order], phase.ravel()[order],
                  np.full(order.size, np.nan), chan.ravel()[order], ("A",),
                  tuple(tg.epc for tg in tags))
    return Capture(scene, reads)


def one_spin_scene(n_tags: int = 1000, seed: int = 0) -> Scene:
    """``n_tags`` targets scattered 0.5-4 m around one antenna that turns once in 120 s: the
    simulator's throughput scene (its reads come from ``antspin.sim.simulate``)."""
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(0.5, 4.0, n_tags), rng.uniform(0, 2 * np.pi, n_tags)
    z = rng.uniform(0.1, 2.0, n_tags)
    tags = [Tag(epc=f"E2{k:022X}", role="target",
                position_m=np.array([r[k] * np.cos(a[k]), r[k] * np.sin(a[k]), z[k]]))
            for k in range(n_tags)]
    return Scene(antennas=[Antenna("A", np.array([0.0, 0.0, 1.3]))],
                 spins=[Spin("A1", "A", 1.0, 121.0, 0.0, 2 * np.pi, 1)], tags=tags)
