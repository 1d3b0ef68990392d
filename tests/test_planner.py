"""The deployment planner (`antspin.planner`, `antspin plan`): its forecast against a Monte
Carlo it did not see, the paper's finding on reference pairs, the risks it names, the command."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from shelves import PAPER_2D, front_shelf

from antspin.methods import get_method
from antspin.planner import antenna_layouts, evaluate, reference_layouts
from antspin.scene import Tag
from antspin.sim import load_scene, simulate
from antspin.sim.family import draw_world
from app.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_forecast_agrees_with_a_monte_carlo_on_other_worlds_within_their_noise():
    """The forecast (3 worlds) against 6 worlds it never drew: the worlds' means spread by
    about 40 % of their mean here, so the two agree to their combined standard error (twice
    it), not to a fixed share; a forecast of the nominal world (about 5 cm) would not."""
    scene, params = front_shelf()
    forecast = evaluate(scene, params, worlds=3, seed=0)
    means = []
    for seed in range(50, 56):
        est = get_method("fused").locate(simulate(scene, draw_world(params, seed, scene).params, seed=seed))
        means.append(float(np.mean([t.error_m for t in est.tags if t.located])))
    measured, se = float(np.mean(means)), float(np.std(means, ddof=1) / np.sqrt(len(means)))
    assert abs(forecast.mean_m - measured) <= 2 * np.hypot(forecast.spread_m, se), (forecast.mean_m, measured)
    assert 0 < forecast.spread_m < forecast.mean_m
    assert all(t.bound_m is not None and t.bound_m < t.mean_m for t in forecast.targets if t.located)


def test_a_diagonal_reference_pair_beats_an_adjacent_one_as_shen_found():
    """Shen §6.4 with the paper's method: references at one height leave its path loss blind
    to height; the planner says so, and forecasts the diagonal pair better."""
    scene, params = front_shelf()
    layouts = {name: other for name, _, other in reference_layouts(scene)}
    diagonal = evaluate(layouts["diagonal /"], params, worlds=2, method="paper")
    adjacent = evaluate(layouts["bottom pair"], params, worlds=2, method="paper")
    assert diagonal.mean_m < adjacent.mean_m
    assert any("one height" in r for r in adjacent.risks)
    assert not any("one height" in r for r in diagonal.risks)
    # the layouts move the references only, in the scene's order
    moved = layouts["diagonal /"]
    assert [t.epc for t in moved.tags] == [t.epc for t in scene.tags]
    assert all(np.array_equal(a.position_m, b.position_m)
               for a, b in zip(moved.targets, scene.targets, strict=True))


def test_risks_name_the_unpowered_the_crowded_and_the_grazing():
    scene, params = front_shelf(6)
    far = Tag("E2801160600002040000FA01", "target", np.array([9.0, 0.75, 0.45]), "front")
    first = scene.targets[0]
    twin = dataclasses.replace(first, epc="E2801160600002040000FA02",
                               position_m=first.position_m + np.array([0.03, 0.0, 0.0]))
    scene = dataclasses.replace(scene, tags=[*scene.tags, far, twin])
    plan = {t.epc: t for t in evaluate(scene, params, worlds=1).targets}
    assert any("outside the powered zone" in r for r in plan[far.epc].risks)
    assert any("grazing" in r for r in plan[far.epc].risks)
    assert any("crowded" in r for r in plan[twin.epc].risks)
    assert any("crowded" in r for r in plan[first.epc].risks)
    quiet = [t for t in plan.values() if t.epc not in {far.epc, twin.epc, first.epc}]
    assert quiet and not any("powered zone" in r or "crowded" in r for t in quiet for r in t.risks)
    assert any(r.startswith("far: 9.") for r in plan[far.epc].risks)
    assert not any(r.startswith("far") or "beam's edge" in r for t in quiet for r in t.risks)


def test_risks_name_the_beams_edge_and_a_spin_that_reads_too_few_references():
    """Shen's near side of the U-shape: a tag steeply below the antenna, weakly powered; a tag
    level with the antenna, whose height only its range gives; and a reference out of reach
    leaves the spin one to correct its timing with."""
    scene, params = front_shelf(6)
    under = Tag("E2801160600002040000FA03", "target", np.array([0.0, 0.35, 0.05]), "front")
    level = Tag("E2801160600002040000FA04", "target", np.array([0.1, 0.75, 1.2]), "front")
    lost = dataclasses.replace(scene.references[1], position_m=np.array([6.0, 0.75, 0.85]))
    tags = [lost if t.epc == lost.epc else t for t in scene.tags] + [under, level]
    layout = evaluate(dataclasses.replace(scene, tags=tags), params, worlds=1)
    edge = next(t for t in layout.targets if t.epc == under.epc)
    assert any("beam's edge" in r and "below antenna A" in r for r in edge.risks), edge.risks
    assert any("reads 1 of the 2 references" in r for r in layout.risks), layout.risks
    # level with the antenna, its height comes from range, 7.6 times over
    flat = next(t for t in layout.targets if t.epc == level.epc)
    assert any(r.startswith("height from range: 10 cm below antenna A") and "7.6 cm" in r for r in flat.risks)
    assert not any(r.startswith("height from range") for t in layout.targets if t.epc != level.epc
                   for r in t.risks)


def test_plan_command_prints_the_forecast_and_writes_a_heat_map(tmp_path, capsys):
    doc = json.loads(PAPER_2D.read_text())
    front = [t for t in doc["tags"] if t.get("plane") == "front"]
    doc["tags"] = [t for t in front if t.get("role") == "reference"] + \
        [t for t in front if t.get("role") != "reference"][:10]
    path = tmp_path / "front.json"
    path.write_text(json.dumps(doc))
    plan_json = tmp_path / "plan.json"
    assert main(["plan", str(path), "--worlds", "1", "--no-alternatives", "--out", str(tmp_path),
                 "--json", str(plan_json)]) == 0
    out = capsys.readouterr().out
    assert "Predicted error: mean" in out and "Coverage:" in out
    doc = json.loads(plan_json.read_text())
    assert doc["format"] == "antspin-plan" and doc["recommended"] == "current"
    assert len(doc["current"]["targets"]) == 10 and len(doc["current"]["references"]) == 2
    first = doc["current"]["targets"][0]
    assert first["mean_error_m"] > 0 and first["coverage"]["A1"]["reads"] > 0
    png = tmp_path / "plan-front-front.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plan", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err


@pytest.mark.parametrize("scene_name", ["paper-2d", "courier-room", "dense-shelf", "paper-3d"])
def test_reference_layouts_put_references_on_their_planes_or_at_the_racks_corners(scene_name):
    scene, _ = load_scene(ROOT / "assets" / "scenes" / f"{scene_name}.json")
    layouts = reference_layouts(scene)
    assert len(layouts) == 5
    for _, _, other in layouts:
        assert len(other.targets) == len(scene.targets)
        for r in other.references:
            if r.plane is None:  # paper-3d: inside its rack, at a corner
                rack = scene.shelves[0]
                inset = np.abs(r.position_m - rack.center_m) - 0.5 * np.asarray(rack.size_m)
                assert np.allclose(inset, -0.05)
                continue
            plane = other.plane(r.plane)
            n = plane.normal / np.linalg.norm(plane.normal)
            assert abs(float((r.position_m - plane.point_m) @ n)) < 1e-9


def test_antenna_layouts_move_every_antenna_towards_and_away_from_its_targets():
    scene, _ = load_scene(ROOT / "assets" / "scenes" / "dense-shelf.json")
    layouts = {name: other for name, _, other in antenna_layouts(scene)}
    assert set(layouts) == {"25 cm lower", "25 cm higher", "25 cm closer", "25 cm farther"}
    a = scene.antennas[0].position_m
    shelf_y = float(np.mean([t.position_m[1] for t in scene.targets]))
    assert layouts["25 cm lower"].antennas[0].position_m[2] == pytest.approx(a[2] - 0.25)
    closer = layouts["25 cm closer"].antennas[0].position_m
    farther = layouts["25 cm farther"].antennas[0].position_m
    assert abs(closer[1] - shelf_y) == pytest.approx(abs(a[1] - shelf_y) - 0.25)
    assert abs(farther[1] - shelf_y) == pytest.approx(abs(a[1] - shelf_y) + 0.25)
    assert all(o.tags == scene.tags for o in layouts.values())
    # paper-2d's antenna stands between its two shelves: no side to move to
    two_sided, _ = load_scene(PAPER_2D)
    assert {name for name, _, _ in antenna_layouts(two_sided)} == {"25 cm lower", "25 cm higher"}


def test_layouts_survive_odd_scenes_new_references_get_unique_epcs():
    """A plane with a single target keeps its references (no face to lay them on) while the
    others are laid out; added references never share an EPC, across planes too."""
    scene, _ = load_scene(PAPER_2D)
    back = [t for t in scene.targets if t.plane == "back"]
    lone = dataclasses.replace(scene, tags=[t for t in scene.tags if t.plane != "back" or t.is_reference
                                            or t is back[0]])
    layouts = {name: other for name, _, other in reference_layouts(lone)}
    assert len(layouts) == 5
    four = layouts["four corners"]
    epcs = [t.epc for t in four.tags]
    assert len(epcs) == len(set(epcs))
    assert sum(1 for r in four.references if r.plane == "front") == 4
    kept = {r.epc: r.position_m for r in scene.references if r.plane == "back"}
    assert all(np.array_equal(r.position_m, kept[r.epc]) for r in four.references if r.plane == "back")
    # every plane laid out: each plane's two new corners get EPCs of their own
    both = {name: other for name, _, other in reference_layouts(scene)}["four corners"]
    assert len({t.epc for t in both.tags}) == len(both.tags) == len(scene.tags) + 4


def test_a_quick_forecast_of_the_same_layout_is_its_monte_carlo_and_a_moved_one_follows_the_physics():
    from antspin.planner import moved_antennas, quick

    scene, params = front_shelf(8)
    far = Tag("E2801160600002040000FA09", "target", np.array([9.0, 0.75, 0.45]), "front")  # never located
    scene = dataclasses.replace(scene, tags=[*scene.tags, far])
    base = evaluate(scene, params, worlds=2)
    same = quick(base, scene, params)
    assert same.kind == "quick" and base.kind == "monte-carlo"
    assert [t.mean_m for t in same.targets] == pytest.approx([t.mean_m for t in base.targets], rel=1e-9,
                                                             nan_ok=True)
    assert same.mean_m == pytest.approx(base.mean_m, rel=1e-9)  # every (target, world) error, as evaluate
    lost = next(t for t in same.targets if t.epc == far.epc)
    assert lost.located == 0 and "not located in any world" in lost.risks
    lower = quick(base, moved_antennas(scene, up_m=-0.5), params)
    assert lower.mean_m != pytest.approx(same.mean_m, rel=0.02)
    # coverage from the layout model: the antenna moved, so did the reads and the margins
    a = [c.margin_db for t in same.targets for c in t.coverage.values()]
    b = [c.margin_db for t in lower.targets for c in t.coverage.values()]
    assert a != pytest.approx(b, abs=0.1)


def test_half_sweeps_centre_a_one_sided_layout_and_refuse_one_all_round():
    from antspin.planner import half_sweeps

    scene, _ = load_scene(ROOT / "assets" / "scenes" / "dense-shelf.json")
    half = half_sweeps(scene)
    assert half is not None and half.tags is scene.tags
    for old, new in zip(scene.spins, half.spins, strict=True):
        assert new.sweep_rad == pytest.approx(np.pi) and new.duration_s == old.duration_s
        ant = scene.antenna(new.antenna).position_m
        mid = new.start_azimuth_rad + new.direction * np.pi / 2
        for t in scene.tags:
            off = np.angle(np.exp(1j * (np.arctan2(*(t.position_m - ant)[1::-1]) - mid)))
            assert abs(off) < np.radians(80)
    two_sided, _ = load_scene(PAPER_2D)
    assert half_sweeps(two_sided) is None


def test_plan_searches_by_quick_forecast_and_verifies_the_best_by_monte_carlo():
    from antspin.planner import plan
    from app.plan import summary

    scene, params = front_shelf(6)
    p = plan(scene, params, worlds=1, verify=1)
    assert len(p.screened) > 30 and all(lay.kind == "quick" for lay in p.screened)
    assert [lay.mean_m for lay in p.screened] == sorted(lay.mean_m for lay in p.screened)
    names = {lay.name for lay in p.screened}
    assert {"diagonal /", "bottom pair", "25 cm lower"} <= names  # the named ones keep their names
    assert any(n.startswith("antennas ") for n in names)
    assert any(n.startswith("references at ") for n in names)
    (verified,) = p.alternatives
    assert verified.kind == "monte-carlo" and verified.quick_m == p.screened[0].mean_m
    doc = p.to_json()
    assert doc["screened"][0]["forecast"] == "quick" and doc["alternatives"][0]["quick_error_m"] > 0
    assert doc["current"]["targets"][0]["model_m"] > 0 and doc["current"]["spins"][0]["sweep_deg"] == 360
    text = summary(p)
    assert "Searched" in text and "Verified by Monte Carlo" in text and "Recommended:" in text
    assert "Diagonal references" in text and "Shen §6.4" in text
