"""The scene edits behind the §6.4 sweeps, and the error bookkeeping of the accuracy bench."""

import dataclasses

import numpy as np
import pytest
import synthetic as S

from antspin.methods import get_method
from antspin.sim import load_scene
from app.bench.accuracy import (
    SCENES,
    Errors,
    stats,
    with_corner_references,
    with_distance,
    with_spacing,
    with_speed,
)


@pytest.fixture(scope="module")
def paper_2d():
    return load_scene(SCENES / "paper-2d.json")[0]


def test_with_distance_moves_each_array_along_its_normal(paper_2d):
    moved = with_distance(paper_2d, 1.2)
    axis = paper_2d.antennas[0].position_m
    for p in moved.planes:
        assert abs(np.dot(p.point_m - axis, p.normal)) == pytest.approx(1.2)
    for a, b in zip(paper_2d.tags, moved.tags, strict=True):
        assert abs(b.position_m[1]) == pytest.approx(abs(a.position_m[1]) + 0.45)
        assert b.position_m[[0, 2]] == pytest.approx(a.position_m[[0, 2]])
    assert {abs(round(s.center_m[1], 3)) for s in moved.shelves} == {round(0.88 + 0.45, 3)}


def test_with_spacing_keeps_grid_shape_and_centre(paper_2d):
    for pitch in (0.05, 0.30):
        edited = with_spacing(paper_2d, pitch)
        front = np.array([t.position_m for t in edited.targets if t.plane == "front"])
        orig = np.array([t.position_m for t in paper_2d.targets if t.plane == "front"])
        assert len(front) == len(orig)
        assert front.mean(axis=0) == pytest.approx(orig.mean(axis=0))
        xs = np.unique(np.round(front[:, 0], 6))
        assert np.diff(xs) == pytest.approx(pitch)
    assert [r.epc for r in edited.references] == [r.epc for r in paper_2d.references]


def test_corner_references_and_speed(paper_2d):
    corners, names = with_corner_references(paper_2d)
    assert len(names) == 4 and len(corners.references) == 4 * len(paper_2d.planes)
    fast = with_speed(paper_2d, 6.0)
    assert fast.spins[0].duration_s == pytest.approx(60.0)


def test_errors_bookkeeping():
    scene = S.scene_2d()
    cap = S.capture(scene, channels_mhz=tuple(902.75 + 0.5 * k for k in range(50)))
    e = Errors()
    e.add(cap, get_method("multichannel").locate(cap))
    assert e.total == len(scene.targets) and e.failed == 0
    assert stats(e.position_m)["max"] < 0.01 and len(e.bearing_deg) == e.total
    assert len(e.mahalanobis2) == e.total and set(e.dof) == {2}


def test_lobe_read_counts_targets_the_beam_faced():
    from app.bench.stress import lobe_read

    cap = S.capture(S.scene_2d())  # ideal spins: every target read across its lobe
    assert lobe_read(cap) == {t.epc for t in cap.scene.targets}
    front = [t.epc for t in cap.scene.targets if t.plane == "front"]
    keep = ~np.isin(cap.reads.epc, [cap.reads.epcs.index(e) for e in front])
    assert lobe_read(dataclasses.replace(cap, reads=cap.reads.take(keep))).isdisjoint(front)


def test_stress_one_randomised_world_per_scene():
    # the bar on every scene with references: >= 98 % of the targets whose lobe
    # was read are located, by the paper's method and by ours, and nothing crashes
    from app.bench.stress import run_stress, stress_markdown

    result = run_stress(1, methods=["paper", "multichannel"], nominal_too=False)
    for (scene, method), per in result.items():
        r = per["randomised"]
        assert not r.crashes, (scene, method, r.crashes)
        if scene != "wang-room":
            assert r.lobe_total > 0 and r.lobe_located >= 0.98 * r.lobe_total, (scene, method)
    text = stress_markdown(result, 1)
    assert "| wang-room | `paper` | no references" in text and "Crashes: 0." in text
