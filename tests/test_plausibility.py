"""Impossible estimates are flagged, counted and drawn, never moved (antspin/plausibility.py)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import synthetic as S

from antspin.capture import CaptureError, parse_scene, read_capture, scene_to_json
from antspin.estimate import IMPLAUSIBLE, Estimates, TagEstimate
from antspin.methods import METHODS, Method, get_method
from antspin.plausibility import (
    FLOOR_TOLERANCE_M,
    VOLUME_MARGIN_M,
    PlausibleVolume,
    check_plausibility,
    implausible_text,
)
from antspin.scene import Antenna, Plane, Room, Shelf, Tag
from antspin.sim import load_scene
from app.cli import main
from app.viewer import model

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_3D = ROOT / "captures" / "paper-3d-sample"


def _est(scene, *positions, plane: str | None = "front", flags=()) -> Estimates:
    """Target estimates at ``positions`` (None: not located), each with ``flags`` raised."""
    tags = []
    for k, p in enumerate(positions):
        t = TagEstimate(epc=S.epc(900 + k), plane=plane,
                        position_m=None if p is None else np.array(p, dtype=float))
        for f in flags:
            t.flag(f, "spin A1: distance 0.700 m is shorter than the horizontal reach 0.750 m")
        tags.append(t)
    return Estimates("test", tags)


@pytest.fixture(scope="module")
def sample_3d():
    cap = read_capture(SAMPLE_3D)
    method = get_method("paper-3d-aoa")
    return cap, method.locate(cap), method.estimate(cap)


# ---------------------------------------------------------------------------- the check


def test_below_the_floor_is_flagged_and_not_moved():
    scene = S.scene_2d()
    est = _est(scene, [0.1, 0.75, -0.44], [0.1, 0.75, 0.40], [0.1, 0.75, -0.02], None)
    check_plausibility(est, scene)
    low, inside, just, failed = est.tags
    assert low.flags == ["below_floor"] and low.implausible
    assert "z = -44.0 cm, 44.0 cm below the floor at z = 0.0 cm" in low.reasons["below_floor"]
    assert low.position_m.tolist() == [0.1, 0.75, -0.44]  # kept where it was estimated
    assert inside.flags == [] and not inside.implausible
    assert just.flags == []  # 2 cm under: within what the scene's heights are good to
    assert failed.flags == [] and not failed.implausible  # nothing to check
    assert est.implausible_tags == [low] and est.implausible_counts() == {"below_floor": 1}
    assert FLOOR_TOLERANCE_M == pytest.approx(0.03)


def test_outside_the_scene_from_its_references_antennas_and_shelves():
    scene = S.scene_2d()  # references at x = +-0.6, y = +-0.75; the antenna at the origin
    v = PlausibleVolume.of_scene(scene)
    assert v.min_m[:2] == pytest.approx([-0.6 - VOLUME_MARGIN_M, -0.75 - VOLUME_MARGIN_M])
    assert v.max_m[2] == pytest.approx(1.30 + VOLUME_MARGIN_M) and v.floor_z_m == 0.0
    est = _est(scene, [2.0, 0.75, 0.5], [1.05, 0.75, 0.5], [0.0, 0.75, 2.2])
    check_plausibility(est, scene)
    far, near, high = est.tags
    assert far.flags == ["outside_volume"]
    assert far.reasons["outside_volume"].startswith("x = 200.0 cm is 90.0 cm outside the capture's "
                                                    "shelves, references and antennas grown by 50 cm")
    assert near.flags == []  # 45 cm past the references: inside the margin
    assert high.flags == ["outside_volume"] and high.reasons["outside_volume"].startswith("z = 220.0 cm")
    # a shelf widens the volume: the same far tag is then on it
    shelf = Shelf("S1", np.array([0.0, 0.88, 0.445]), np.array([3.4, 0.26, 0.89]))
    est = check_plausibility(_est(scene, [2.0, 0.75, 0.5]), dataclasses.replace(scene, shelves=[shelf]))
    assert est.tags[0].flags == []


def test_a_declared_room_is_the_volume_and_its_floor_the_floor():
    room = Room(np.array([-1.0, -1.0, 0.2]), np.array([1.0, 1.0, 2.5]))
    scene = dataclasses.replace(S.scene_2d(), room=room)
    est = check_plausibility(_est(scene, [0.0, 1.2, 0.5], [0.0, 0.75, 0.1], [0.0, 0.75, 2.4]), scene)
    wall, floor, ceiling_ok = est.tags
    assert wall.flags == ["outside_volume"]
    assert "the room declared in capture.json" in wall.reasons["outside_volume"]
    assert floor.flags == ["below_floor"] and "at z = 20.0 cm" in floor.reasons["below_floor"]
    assert ceiling_ok.flags == []  # above the derived box's top, but inside the room


def test_antennas_alone_do_not_bound_how_far_a_tag_is():
    scene = S.scene_3d()
    alone = dataclasses.replace(scene, tags=[t for t in scene.tags if not t.is_reference])
    assert not PlausibleVolume.of_scene(alone).bounded_xy
    est = check_plausibility(_est(alone, [3.0, 3.0, 1.0], [3.0, 3.0, 2.5], plane=None), alone)
    assert est.tags[0].flags == [] and est.tags[1].flags == ["outside_volume"]


def test_a_short_distance_is_a_clamped_height_except_on_a_horizontal_plane():
    scene = S.scene_2d()
    table = Plane("table", np.array([0.0, 0.0, 0.7]), np.array([0.0, 0.0, 1.0]))
    scene = dataclasses.replace(scene, planes=[*scene.planes, table])
    est = _est(scene, [0.1, 0.75, 1.30], flags=["distance_short"])
    check_plausibility(est, scene)
    t = est.tags[0]
    assert t.flags == ["distance_short", "height_clamped"] and t.implausible_flags == ["height_clamped"]
    assert t.reasons["height_clamped"].startswith("z = 130.0 cm is antenna A's height")
    assert "shorter than the horizontal reach" in t.reasons["height_clamped"]
    on_table = _est(scene, [0.5, 0.2, 0.7], plane="table", flags=["distance_short"])
    check_plausibility(on_table, scene)
    assert on_table.tags[0].flags == ["distance_short"]  # its height is the table's


def test_multichannel_flags_a_fit_held_at_its_height_bound():
    # B lower than A: a tag between their heights cannot be mirrored below both, so the
    # 'below' branch's bound (the lowest antenna's height) holds it
    scene = S.scene_3d()
    antennas = [scene.antennas[0], Antenna("B", np.array([0.0, 1.5, 0.9]))]
    between = Tag(S.epc(99), "target", np.array([0.3, 0.75, 1.1]))
    below = Tag(S.epc(98), "target", np.array([0.3, 0.75, 0.5]))
    scene = dataclasses.replace(scene, antennas=antennas,
                                tags=[*(t for t in scene.tags if t.is_reference), between, below])
    fcc = tuple(902.75 + 0.5 * k for k in range(50))
    est = get_method("multichannel").locate(S.capture(scene, channels_mhz=fcc))
    held, free = est.tag(between.epc), est.tag(below.epc)
    assert held.flags == ["height_clamped"] and held.position_m[2] == pytest.approx(0.9)
    assert "lowest antenna's height 90.0 cm" in held.reasons["height_clamped"]
    assert free.flags == [] and free.error_m < 0.01


def test_every_method_goes_through_the_check():
    for name, cls in METHODS.items():
        assert cls.locate is Method.locate, name  # no method can skip the plausibility flags


def test_the_truth_of_every_scene_is_plausible():
    for path in sorted((ROOT / "assets" / "scenes").glob("*.json")):
        scene, _ = load_scene(path)
        truth = Estimates("truth", [TagEstimate(t.epc, plane=t.plane, position_m=t.position_m)
                                    for t in scene.targets])
        check_plausibility(truth, scene)
        assert truth.implausible_tags == [], (path.name, [t.reasons for t in truth.implausible_tags])


# ---------------------------------------------------------------------------- a real capture


def test_paper_3d_aoa_on_the_sample_flags_the_tags_below_the_floor(sample_3d):
    cap, est, raw = sample_3d
    z = np.array([t.position_m[2] for t in est.tags if t.located])
    below = [t for t in est.tags if "below_floor" in t.flags]
    assert len(below) == int(np.sum(z < -FLOOR_TOLERANCE_M)) == 8
    assert all(t.position_m[2] < -FLOOR_TOLERANCE_M for t in below)
    short = {t.epc for t in est.tags if "distance_short" in t.flags}
    assert short and short == {t.epc for t in est.tags if "height_clamped" in t.flags}
    assert est.implausible_counts() == {"below_floor": 8, "height_clamped": len(short)}
    assert est.summary()["implausible"] == len(est.implausible_tags) == 8 + len(short)
    # the check moves nothing: the method's own positions, and so the accuracy, are unchanged
    for a, b in zip(est.tags, raw.tags, strict=True):
        assert np.array_equal(a.position_m, b.position_m)
        assert [f for f in a.flags if f not in IMPLAUSIBLE] == b.flags
    assert est.summary()["mean_error_m"] == raw.summary()["mean_error_m"]


def test_json_carries_the_flags_reasons_and_counts(sample_3d, tmp_path):
    _, est, _ = sample_3d
    est.write_json(tmp_path / "e.json")
    doc = json.loads((tmp_path / "e.json").read_text())
    flagged = [t for t in doc["tags"] if "below_floor" in t["flags"]]
    assert len(flagged) == 8
    assert all(t["position"][2] < -FLOOR_TOLERANCE_M and "below the floor" in t["flag_reasons"]["below_floor"]
               for t in flagged)
    assert doc["summary"]["implausible"] == len(est.implausible_tags)
    assert doc["summary"]["implausible_flags"]["below_floor"] == 8


def test_summary_line_and_table_count_them(sample_3d, capsys):
    _, est, _ = sample_3d
    n_short = est.implausible_counts()["height_clamped"]
    words = f"{8 + n_short} implausible (8 below floor, {n_short} height clamped)"
    assert implausible_text(est) == words
    assert model.summary_line(est).startswith(f"20 located, 0 not located, {words} · error mean")
    scene = S.scene_2d()
    one_kind = check_plausibility(_est(scene, [0, 0.75, -0.3], [0.1, 0.75, -0.2], [0.2, 0.75, 0.5]), scene)
    assert model.summary_line(one_kind) == "3 located, 0 not located, 2 implausible (below floor)"
    assert implausible_text(check_plausibility(_est(scene, [0, 0.75, 0.5]), scene)) == ""
    # the command line: the flag in the row, the count in the footer, the reason below it
    assert main(["locate", str(SAMPLE_3D), "--method", "paper-3d-aoa"]) == 0
    out = capsys.readouterr().out
    assert f"20 located, 0 not located, {words}; error mean" in out
    row = next(line for line in out.splitlines() if line.startswith(est.implausible_tags[0].epc))
    assert est.implausible_tags[0].implausible_flags[0] in row
    assert out.count(" implausible: ") == len(est.implausible_tags)


def test_model_gives_the_studio_a_colour_and_words():
    assert model.IMPLAUSIBLE == model.QUALITY["implausible"][0]
    assert model.IMPLAUSIBLE not in [c for k, (c, _) in model.QUALITY.items() if k != "implausible"]
    scene = S.scene_2d()
    est = check_plausibility(_est(scene, [2.0, 0.75, -0.5], [0, 0.75, 0.5]), scene)
    assert model.implausible_label(est.tags[0]) == "below floor, outside the scene"
    assert model.implausible_label(est.tags[1]) == ""


# ---------------------------------------------------------------------------- the room key


def test_room_round_trips_and_a_bad_one_is_refused():
    doc = scene_to_json(S.scene_2d())
    doc["room"] = {"min": [-2, -2, 0], "max": [2, 2, 3], "walls": "plaster"}
    scene = parse_scene(json.dumps(doc))
    assert scene.room.min_m.tolist() == [-2, -2, 0] and scene.room.extra == {"walls": "plaster"}
    assert scene_to_json(scene)["room"] == doc["room"]
    assert "room" not in scene.extra
    for bad, field in (({"min": [0, 0, 0], "max": [1, 0, 1]}, "room.max"), ([0, 1], "room"),
                       ({"min": [0, 0, 0]}, "room.max")):
        doc["room"] = bad
        with pytest.raises(CaptureError) as e:
            parse_scene(json.dumps(doc))
        assert e.value.field == field, (bad, str(e.value))


# ---------------------------------------------------------------------------- Rerun


def test_rerun_outlines_them_where_estimated(sample_3d, tmp_path):
    pytest.importorskip("rerun")
    pytest.importorskip("rerun.chunk")
    from rerun.chunk import RrdReader

    from app.viewer import rerun_view as rv
    from app.viewer import sinks

    cap, est, _ = sample_3d
    rv.save_rrd(tmp_path / "p.rrd", cap, est)
    out = subprocess.run([sinks.rerun_binary(), "rrd", "verify", str(tmp_path / "p.rrd")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows: dict[str, list] = {}
    static: dict[str, dict] = {}
    for c in RrdReader(tmp_path / "p.rrd").stream():
        rb = c.to_record_batch()
        for name in rb.schema.names:
            values = [v for v in rb.column(name).to_pylist() if v is not None]
            if c.is_static and values:
                static.setdefault(c.entity_path, {})[name] = values[-1]
            elif not c.is_static and values and ":" in name:
                rows.setdefault(f"{c.entity_path}|{name}", []).extend(values)
    boxes = rows["/world/tags/implausible|Boxes3D:centers"][-1]  # the last snapshot: all revealed
    want = np.array([t.position_m for t in est.implausible_tags])
    assert len(boxes) == len(want)
    assert all(np.min(np.linalg.norm(want - b, axis=1)) < 1e-5 for b in boxes)  # where estimated
    labels = rows["/world/tags/implausible/why|Points3D:labels"][-1]
    assert sum("below floor" in s for s in labels) == 8
    drops = rows["/world/tags/implausible/below_floor|LineStrips3D:strips"][-1]
    assert len(drops) == 8 and all(s[0][2] == 0.0 and s[1][2] < -FLOOR_TOLERANCE_M for s in drops)
    # the rack's bottom board would hide the tags under it: it is drawn translucent
    albedo = static["/world/shelves/RACK"]["Mesh3D:albedo_factor"][0]
    assert albedo & 0xFF == rv.SEE_THROUGH_ALPHA
    legend = static["/legend"]["TextDocument:text"][0]
    assert implausible_text(est) in legend and "magenta box" in legend
