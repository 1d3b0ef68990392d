"""A method is one module and a registry entry: a tiny method defined here, registered, runs
through every path the built-in ones do (`get_method`, `antspin locate --method`, Rerun,
the accuracy bench) with none of them changed, and leaves the registry as it found it."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import synthetic as S

from antspin import geometry as geo
from antspin.capture import Capture, write_capture
from antspin.estimate import SpinEstimate, TagEstimate
from antspin.methods import METHODS, Method, get_method, register, registered, unregister
from antspin.methods.base import MethodOptions, SpinView
from antspin.methods.steps import ReferenceBook, SpinPeak, raise_peak_flags, range_from_references, spin_peaks
from antspin.scene import Scene, Tag

NAME = "test-peak-ray"


@dataclass
class PeakRayState:
    peaks: dict[str, dict[str, SpinPeak]]
    book: ReferenceBook
    scene: Scene


class PeakRay(Method[PeakRayState]):
    """The bearing of the §5.2 peak (Eq. 8, no Eq. 9 correction) at the paper's distance
    (Eq. 11–14 and its fallbacks); in 3-D the first such spin's ray at the antenna's
    height. Everything else is the base class's."""

    name = NAME
    summary = "test: the peak's bearing ray at the paper's distance"
    Options = MethodOptions

    def prepare(self, capture: Capture, views: dict[str, SpinView]) -> PeakRayState:
        peaks = {sid: spin_peaks(v, capture, self.options.peaks) for sid, v in views.items()}
        return PeakRayState(peaks, ReferenceBook.build(views, peaks, capture.scene.references), capture.scene)

    def observe(self, tag: TagEstimate, target: Tag, view: SpinView, state: PeakRayState) -> SpinEstimate:
        est = state.peaks[view.spin.id][target.epc].est
        if raise_peak_flags(tag, est):
            est.bearing_rad = float(view.rotation.azimuth_rad(est.peak_t_s))
            got = range_from_references(est.peak_rssi_dbm, view.spin.id, state.scene.references_for(target),
                                        state.book, 20.0, plane=target.plane)
            est.distance_m = got.distance_m
        return est

    def locate_3d(self, tag: TagEstimate, views: dict[str, SpinView]) -> None:
        for sid, e in tag.spins.items():
            if e.bearing_rad is not None and e.distance_m is not None:
                origin = views[sid].antenna.phase_centre_m(e.bearing_rad)
                tag.position_m = origin + e.distance_m * geo.horizontal(e.bearing_rad)
                return


@pytest.fixture
def peak_ray():
    before = dict(METHODS)
    with registered(PeakRay):
        yield NAME
    assert METHODS == before  # nothing leaks into the next test


@pytest.fixture(scope="module")
def capture_2d() -> Capture:
    return S.capture(S.scene_2d())


def test_get_method_locates_through_the_hooks(peak_ray, capture_2d):
    est = get_method(peak_ray).locate(capture_2d)
    assert est.method == NAME and len(est.tags) == len(capture_2d.scene.targets)
    assert all(t.located and t.error_m < 0.01 for t in est.tags), {t.epc: t.error_m for t in est.tags}
    assert est.references == []  # reports_references is off by default
    # 3-D through locate_3d: the ray at the antenna's height
    three = get_method(peak_ray).locate(S.capture(S.scene_3d()))
    heights = {round(float(t.position_m[2]), 6) for t in three.tags if t.located}
    assert heights == {1.3}


def test_locate_ends_in_the_plausibility_check(peak_ray):
    # a target 20 cm below the floor, seen there by every step: flagged, not moved
    scene = S.scene_2d()
    deep = Tag(S.epc(200), "target", np.array([0.15, 0.75, -0.2]), "front")
    scene = Scene(scene.antennas, scene.spins, [*scene.tags, deep], scene.planes)
    tag = get_method(peak_ray).locate(S.capture(scene)).tag(deep.epc)
    assert "below_floor" in tag.flags and tag.position_m[2] == pytest.approx(-0.2, abs=0.01)


def test_the_cli_accepts_a_registered_method(peak_ray, capture_2d, tmp_path, capsys):
    from app.cli import main

    folder = write_capture(tmp_path / "cap", capture_2d)
    assert main(["locate", str(folder), "--method", peak_ray, "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == NAME and doc["summary"]["located"] == len(capture_2d.scene.targets)
    assert main(["locate", str(folder), "--method", peak_ray]) == 0
    assert f"method {NAME}" in capsys.readouterr().out
    assert main(["methods"]) == 0 and NAME in capsys.readouterr().out


def test_rerun_logs_a_registered_method(peak_ray, capture_2d):
    pytest.importorskip("rerun")
    from app.viewer import rerun_view as rv

    est = get_method(peak_ray).locate(capture_2d)
    rec = rv.new_recording()
    rec.memory_recording()
    timings = rv.log_capture(rec, capture_2d, est)
    assert {"estimates", "traces"} <= set(timings)


def test_the_accuracy_bench_runs_a_registered_method(peak_ray):
    from antspin.sim import load_scene

    try:
        from app.bench.accuracy import SCENES, run, stats
    except ImportError:  # before the benches moved into app/bench/
        from app.accuracy import SCENES, run, stats

    scene, params = load_scene(SCENES / "paper-2d.json")
    errors = run(scene, params, [peak_ray], range(1))[peak_ray]
    assert errors.total == len(scene.targets) and errors.failed < errors.total
    assert math.isfinite(stats(errors.position_m)["mean"])


def test_the_registry_guards_its_entries():
    with pytest.raises(ValueError, match="already registered"):
        register(METHODS["paper"])

    class Loop(PeakRay):
        name = "test-own-loop"

        def estimate(self, capture):
            return super().estimate(capture)

    with pytest.raises(TypeError, match="overrides estimate"):
        register(Loop)
    assert "test-own-loop" not in METHODS
    with pytest.raises(ValueError, match="no method"):
        unregister("test-never-registered")
    with pytest.raises(RuntimeError), registered(PeakRay):
        assert NAME in METHODS
        raise RuntimeError  # left by an exception: still unregistered
    assert NAME not in METHODS


def test_no_built_in_method_replaces_the_loop():
    for name, cls in METHODS.items():
        for hook in ("locate", "estimate", "place"):
            assert getattr(cls, hook) is getattr(Method, hook), (name, hook)
