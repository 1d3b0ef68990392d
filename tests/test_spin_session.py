"""Live spins through `SpinSession`: the simulator as the reader, a timed table (switched by
an emulated USB relay where it matters), the capture written as the spin goes."""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np
import pytest
from live_noise import SPEED, fast_scene, offline_errors, within_noise_m

from antspin.capture import read_capture
from antspin.devices import DeviceError, open_reader, open_rotator
from antspin.devices.relay import LcusRelay, relay_frame
from antspin.devices.session import SpinSession
from antspin.emulators.relay import RelayEmulator
from antspin.emulators.world import EmulatedWorld
from antspin.methods import get_method
from antspin.scene import Tag
from antspin.sim import simulate
from app.bench import SCENES

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

def world_switch(world: EmulatedWorld, antenna: str = "A"):
    def switch(on: bool) -> None:
        if on:
            world.motions[antenna].turn(world.now_s(), *world.spin_motion(antenna))
        else:
            world.motions[antenna].halt(world.now_s())
    return switch


def session(tmp_path, scene, params, **kw):
    world = EmulatedWorld(scene, params, seed=1)
    reader = open_reader("sim", (1,), world=world)
    rotator = open_rotator(f"timed:{SPEED}", switch=world_switch(world))
    return SpinSession(reader, {"A": rotator}, scene, tmp_path / "cap", **kw), world


def test_a_whole_spin_is_recorded_and_located(tmp_path):
    scene, params = fast_scene()
    s, _ = session(tmp_path, scene, params)
    result = s.run()
    assert result.ended["how"] == "completed" and result.reads > 500
    cap = read_capture(tmp_path / "cap")
    spin = cap.scene.spins[0]
    assert spin.extra["end"]["how"] == "completed"
    assert spin.duration_s == pytest.approx(5.0)
    assert len(cap.reads) == result.reads
    assert np.all((cap.reads.t_s >= spin.t_start_s) & (cap.reads.t_s <= spin.t_end_s))
    assert cap.scene.source["reader"] == "simulated (antspin.sim)"
    live = get_method("paper").locate(cap).summary()
    fewest, errors = offline_errors()  # one more draw of the same physics, within noise
    assert live["located"] >= fewest - 2, (live["located"], fewest)
    assert live["median_error_m"] < within_noise_m(errors), (live["median_error_m"], np.round(errors, 3))
    # the references behind the antenna at its start could not be checked, and say so
    assert len(result.unchecked_references) == 2


def test_a_reference_not_read_stops_the_spin_before_it_starts(tmp_path):
    scene, params = fast_scene()
    far = Tag("E2801160600002FFEF000099", "reference", np.array([12.0, 0.5, 1.0]), "front")
    scene = dataclasses.replace(scene, tags=[*scene.tags, far])
    s, world = session(tmp_path, scene, params, reference_timeout_s=1.0)
    with pytest.raises(DeviceError, match=f"reference tag\\(s\\) {far.epc} not read by antenna A"):
        s.run()
    assert not (tmp_path / "cap").exists()
    assert world.motions["A"].turns == 0  # nothing turned


def test_stop_cuts_the_spin_and_says_so(tmp_path):
    scene, params = fast_scene()
    s, world = session(tmp_path, scene, params)

    def stop_once_turning():  # a stop half a second into the turn, however long set-up took
        end = time.monotonic() + 60.0
        while world.motions["A"].turns == 0 and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.5)
        s.stop()

    stopper = threading.Thread(target=stop_once_turning, daemon=True)
    stopper.start()
    result = s.run()
    stopper.join()
    assert result.ended["how"] == "stopped" and result.ended["message"] == "stopped by the user"
    cap = read_capture(tmp_path / "cap")
    spin = cap.scene.spins[0]
    assert spin.extra["end"]["how"] == "stopped"
    # cut short of the planned turn, and its sweep is what was turned until then
    assert spin.duration_s < scene.spins[0].duration_s
    assert math.degrees(spin.sweep_rad) == pytest.approx(SPEED * spin.duration_s)
    assert math.degrees(spin.sweep_rad) < 360.0
    assert len(cap.reads) and cap.reads.t_s.max() <= spin.t_end_s
    assert not world.motions["A"].turning(world.now_s())  # the table was switched off


def test_the_relay_switches_the_table(tmp_path):
    assert relay_frame(True) == bytes.fromhex("A00101A2") and relay_frame(False) == bytes.fromhex("A00100A1")
    # 24 deg/s, not the suite's 72: the table turns when the relay's frame is read, so a
    # loaded machine's scheduling delay leaves speed x delay of the turn unswept at the end
    speed = 24.0
    scene, params = fast_scene(speed)
    world = EmulatedWorld(scene, params.replace(turntable_latency_s=0.0, turntable_latency_sigma_s=0.0))
    with RelayEmulator(world) as relay:
        switch = LcusRelay(relay.path)
        reader = open_reader("sim", (1,), world=world)
        rotator = open_rotator(f"timed:{speed}", switch=switch)
        result = SpinSession(reader, {"A": rotator}, scene, tmp_path / "cap").run()
        switch.close()
        assert result.ended["how"] == "completed"
        deadline = time.monotonic() + 5.0  # the emulator reads the off frame in its own time
        while len(relay.switches) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [on for _, on in relay.switches] == [True, False]
        on_t, off_t = relay.switches[0][0], relay.switches[1][0]
        assert off_t - on_t == pytest.approx(360.0 / speed, abs=0.5), (on_t, off_t)
    located = get_method("paper").locate(read_capture(tmp_path / "cap")).summary()["located"]
    # a real-time spin is one more draw of the same physics: offline, seeds 0-11 of this
    # scene locate 36 to 40 of its 40 tags, so the live one must do as well within noise
    offline = [get_method("paper").locate(simulate(scene, world.params, seed=s)).summary()["located"]
               for s in range(12)]
    assert located >= min(offline) - 2, (located, sorted(offline))


def test_the_command_line_spins_the_simulator(tmp_path, capsys):
    import json

    from app.cli import main

    scene_file = tmp_path / "fast.json"
    doc = json.loads((SCENES / "paper-2d.json").read_text())
    doc["spins"][0]["t_end"] = doc["spins"][0]["t_start"] + 360.0 / SPEED
    scene_file.write_text(json.dumps(doc))
    rc = main(["spin", "--reader", "sim", "--rotator", f"timed:{SPEED:g}", "--scene", str(scene_file),
               "--out", str(tmp_path / "cli-cap")])
    out = capsys.readouterr()
    assert rc == 0
    assert "the spin completed" in out.out and "located" in out.out
    assert "antenna A turning 360 deg" in out.err
    assert main(["spin", "--reader", "carrier-pigeon://x", "--rotator", "timed:3", "--scene", str(scene_file),
                 "--out", str(tmp_path / "x")]) == 2
    assert "unknown reader" in capsys.readouterr().err
