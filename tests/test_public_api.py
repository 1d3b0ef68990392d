"""The public API of ``import antspin``: read a capture, locate its tags, simulate a scene,
list the methods; each the same as the engine's own calls, and ``import antspin`` light."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import antspin

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "captures" / "paper-2d-sample"
WANG = ROOT / "assets" / "scenes" / "wang-room.json"  # 3 tags: quick to simulate


def _positions(est) -> list:
    return [(t.epc, None if t.position_m is None else t.position_m.round(9).tolist(), t.flags)
            for t in est.tags]


def test_read_capture_is_the_readers():
    from antspin.capture import read_capture

    capture = antspin.read_capture(SAMPLE)
    assert isinstance(capture, antspin.Capture)
    assert capture.path == SAMPLE and len(capture.reads) == len(read_capture(str(SAMPLE)).reads) > 0
    with pytest.raises(antspin.CaptureError, match="not a capture folder"):
        antspin.read_capture(ROOT / "no-such-capture")


def test_locate_a_path_or_a_capture_with_options():
    from antspin.methods import DEFAULT_METHOD, get_method

    capture = antspin.read_capture(SAMPLE)
    est = antspin.locate(SAMPLE)  # the default method, from a path
    assert isinstance(est, antspin.Estimates) and est.method == DEFAULT_METHOD
    assert _positions(est) == _positions(get_method(DEFAULT_METHOD).locate(capture))
    assert len(est.tags) == sum(t.role == "target" for t in capture.scene.tags)
    alone = antspin.locate(capture, method="paper", fallback=False, branch="below")
    assert alone.options["fallback"] is False
    assert _positions(alone) == _positions(get_method("paper", fallback=False).locate(capture))


def test_locate_refuses_what_a_method_does_not_take():
    with pytest.raises(TypeError) as e:
        antspin.locate(SAMPLE, method="wang", fallback=False)
    assert "'fallback'" in str(e.value) and "zone_half_width_deg" in str(e.value)
    with pytest.raises(ValueError, match="unknown method 'nope'; available: paper"):
        antspin.locate(SAMPLE, method="nope")
    with pytest.raises(ValueError, match="branch"):  # a bad value: the method's own check
        antspin.locate(SAMPLE, branch="sideways")


def test_methods_lists_the_registry():
    from antspin.methods import _BUILT_IN, METHODS

    listed = antspin.methods()
    assert listed == {name: cls.summary for name, cls in METHODS.items()}
    # the registry lists the built-ins before importing them: as their classes say
    for name, (_, _, summary) in _BUILT_IN.items():
        assert METHODS[name].name == name and METHODS[name].summary == summary
    assert {"paper", "wang", "multichannel"} <= set(listed)
    assert all(text and "\n" not in text for text in listed.values())
    # the name is also the registry's package, as before
    import antspin.methods as package

    assert package.get_method is antspin.methods.get_method and callable(package)


@pytest.mark.parametrize("first", ["", "import antspin.methods", "from antspin.methods import get_method",
                                   "from antspin import methods"])
def test_methods_is_callable_whatever_was_imported_first(first):
    code = f"{first}\nimport antspin\nprint(sorted(antspin.methods()))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout
    assert "'paper'" in out and "'wang'" in out


def test_simulate_a_path_a_scene_or_a_loaded_scene():
    from antspin.sim import load_scene, simulate

    scene, params = antspin.load_scene(WANG)
    again, again_params = load_scene(WANG)
    assert params == again_params and [t.epc for t in scene.tags] == [t.epc for t in again.tags]
    sim = antspin.simulate(WANG, seed=3)
    assert isinstance(sim, antspin.Capture) and sim.path is None and len(sim.reads) > 0
    same = simulate(scene, params, seed=3)
    assert np.array_equal(sim.reads.t_s, same.reads.t_s)
    assert np.array_equal(sim.reads.rssi_dbm, same.reads.rssi_dbm)
    # a Scene (its own "simulation" object) and what load_scene gives: the same reads
    assert np.array_equal(antspin.simulate(scene, seed=3).reads.t_s, sim.reads.t_s)
    assert np.array_equal(antspin.simulate((scene, params), seed=3).reads.t_s, sim.reads.t_s)
    assert antspin.locate(sim, method="wang").summary()["located"] > 0


def test_simulate_overrides_are_simulation_parameters():
    scene, params = antspin.load_scene(WANG)
    sparse = antspin.simulate(WANG, seed=3, read_rate_scale=0.25)
    dense = antspin.simulate(WANG, seed=3)
    assert 0 < len(sparse.reads) < 0.5 * len(dense.reads)
    assert sparse.scene.extra["simulation"]["read_rate_scale"] == 0.25
    # the scene's own parameters are kept beside the override
    assert sparse.scene.extra["simulation"]["channels_mhz"] == list(params.channels_mhz)
    with pytest.raises(TypeError, match=r"'read_rate' \(did you mean 'read_rate_scale'"):
        antspin.simulate(WANG, read_rate=0.5)
    with pytest.raises(ValueError, match="read_rate_scale"):
        antspin.simulate(WANG, read_rate_scale="fast")


def test_the_public_names():
    for name in antspin.__all__:
        assert getattr(antspin, name) is not None and name in dir(antspin)
    assert dataclasses.is_dataclass(antspin.Capture) and dataclasses.is_dataclass(antspin.Estimates)
    assert issubclass(antspin.CaptureError, ValueError)
    for f in (antspin.read_capture, antspin.locate, antspin.simulate, antspin.load_scene):
        assert "Example::" in f.__doc__
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        antspin.nothing  # noqa: B018


def test_import_antspin_is_light():
    """``import antspin``, and its types, import no scipy, pandas, pywt, rerun or viser."""
    heavy = ["scipy", "pandas", "pywt", "rerun", "viser"]
    code = ("import antspin, sys\n"
            f"assert not {set(heavy)!r} & set(sys.modules), sorted({set(heavy)!r} & set(sys.modules))\n"
            "antspin.Capture, antspin.CaptureError, antspin.Scene, antspin.locate, antspin.simulate\n"
            f"print(sorted({set(heavy)!r} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
