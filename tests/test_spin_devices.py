"""Whole live spins through the real drivers and their emulators: accuracy against the
offline simulation of the same scene and seed, faults mid-spin, and SIGKILL at random
moments. Real sockets and pseudo-terminals; the emulators run in this process, `antspin
spin` in another where it is killed."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from live_noise import SPEED, fast_scene, offline_errors, within_noise_m

from antspin.capture import read_capture
from antspin.devices import open_reader, open_rotator
from antspin.devices.relay import LcusRelay
from antspin.devices.session import SpinSession
from antspin.emulators.llrp import LlrpEmulator
from antspin.emulators.relay import RelayEmulator
from antspin.emulators.world import EmulatedWorld
from antspin.methods import get_method
from antspin.sim import load_scene
from app.bench import SCENES

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[1]
SEED = 3


def spin_with(tmp_path: Path, name: str, reader: str = "llrp", rotator: str = "relay", fault=None,
              fault_after_s: float = 2.0, interrupt: bool = False):
    """A paper-2d spin through real drivers and emulators: ``reader`` llrp or m100,
    ``rotator`` grbl (an encoder) or relay (a timed table switched by a USB relay).
    ``fault(reader_emulator, rotator_emulator)`` is called ``fault_after_s`` into the spin;
    ``interrupt``: Ctrl-C then instead (SIGINT to this process)."""
    from antspin.emulators.grbl import GrblEmulator
    from antspin.emulators.m100 import M100Emulator

    scene, params = fast_scene()
    world = EmulatedWorld(scene, params, seed=SEED)
    reader_emu = LlrpEmulator(world) if reader == "llrp" else M100Emulator(world)
    rotator_emu = RelayEmulator(world) if rotator == "relay" else GrblEmulator(world)
    with reader_emu, rotator_emu:
        switch = None
        if rotator == "relay":
            switch = LcusRelay(rotator_emu.path)
            turning = open_rotator(f"timed:{SPEED}", switch=switch)
        else:
            turning = open_rotator(rotator_emu.address)
        session = SpinSession(open_reader(reader_emu.address, (1,)), {"A": turning}, scene, tmp_path / name)
        if fault is not None or interrupt:
            def later():
                while world.motions["A"].turns == 0:
                    time.sleep(0.01)
                time.sleep(fault_after_s)
                if interrupt:
                    os.kill(os.getpid(), signal.SIGINT)
                else:
                    fault(reader_emu, rotator_emu)
            threading.Thread(target=later, daemon=True).start()
        result = session.run()
        if switch is not None:
            switch.close()
    return result, read_capture(tmp_path / name)


@pytest.mark.parametrize("reader,rotator", [("llrp", "grbl"), ("m100", "relay")])
def test_a_whole_spin_locates_as_well_as_the_offline_simulation(tmp_path, reader, rotator):
    result, cap = spin_with(tmp_path, "live", reader, rotator)
    assert result.ended["how"] == "completed" and len(cap.reads) == result.reads > 500
    live = get_method("paper").locate(cap).summary()
    fewest, errors = offline_errors()
    assert live["located"] >= fewest - 2
    # within noise: at 72 deg/s one spin's mean error varies by ~12 cm from seed to seed,
    # and a live spin is one more draw of the same physics
    assert live["median_error_m"] < within_noise_m(errors), (live["median_error_m"], np.round(errors, 3))
    if rotator == "grbl":  # the encoder's angles are in motion.csv, from 0 to the whole turn
        t, az = cap.motion["A"]
        assert len(t) > 20 and np.degrees(np.ptp(np.unwrap(az))) == pytest.approx(360.0, abs=2.0)
    if reader == "llrp":
        assert np.isfinite(cap.reads.phase_rad).all() and np.isfinite(cap.reads.channel_mhz).all()
        assert cap.scene.source["reader"].startswith("Impinj")


def _cut(result, cap, words: str, fault_after_s: float) -> None:
    """The spin ended early: said so in the result and in capture.json, cut where it
    stopped (after the fault, which came ``fault_after_s`` into the turn, and before the
    planned end), every read until then kept."""
    assert result.ended["how"] in ("fault", "interrupted"), result.ended
    assert words in result.ended["message"], result.ended["message"]
    spin = cap.scene.spins[0]
    assert spin.extra["end"] == result.ended
    planned_s = fast_scene()[0].spins[0].duration_s
    assert 0.8 * fault_after_s < spin.duration_s < planned_s, (spin.duration_s, result.ended)
    assert len(cap.reads) == result.reads > 50, (len(cap.reads), result.reads, result.ended)
    assert cap.reads.t_s.max() > spin.t_start_s + 0.8, (cap.reads.t_s.max(), spin.t_start_s)


def test_the_reader_link_lost_mid_spin(tmp_path):
    result, cap = spin_with(tmp_path, "cut", fault=lambda r, _: r.unplug())
    _cut(result, cap, "127.0.0.1", 2.0)


def test_the_serial_reader_unplugged_mid_spin(tmp_path):
    result, cap = spin_with(tmp_path, "cut", reader="m100", fault=lambda r, _: r.unplug(), fault_after_s=1.0)
    _cut(result, cap, "M100", 1.0)


def test_a_grbl_alarm_mid_spin(tmp_path):
    result, cap = spin_with(tmp_path, "cut", rotator="grbl", fault=lambda _, g: g.alarm(1), fault_after_s=1.0)
    _cut(result, cap, "ALARM:1", 1.0)


def test_the_table_stalling_mid_spin(tmp_path):
    result, cap = spin_with(tmp_path, "cut", rotator="grbl", fault=lambda _, g: g.stall(), fault_after_s=1.0)
    _cut(result, cap, "not turning", 1.0)


def test_ctrl_c_mid_spin(tmp_path):
    result, cap = spin_with(tmp_path, "cut", interrupt=True, fault_after_s=1.0)
    assert result.ended["how"] == "interrupted", result.ended
    _cut(result, cap, "Ctrl-C", 1.0)


KILL_SPEED = 180.0  # deg/s: the killed spins need reads, not accuracy


def _kill_one(tmp_path: Path, k: int, scene_file: Path, world_seed: int, kill_after_s: float) -> dict:
    scene, params = load_scene(scene_file)
    world = EmulatedWorld(scene, params, seed=world_seed)
    out = tmp_path / f"kill{k}"
    with LlrpEmulator(world) as llrp, RelayEmulator(world) as relay:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "spin", "--reader", llrp.address, "--rotator",
             f"timed:{KILL_SPEED:g}?relay={relay.path}", "--scene", str(scene_file), "--out", str(out)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        started = time.monotonic()
        while not relay.switches and time.monotonic() - started < 30 and proc.poll() is None:
            time.sleep(0.01)
        time.sleep(kill_after_s)
        killed_at = datetime.now().astimezone()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    return {"out": out, "killed_at": killed_at, "after": kill_after_s, "switched": bool(relay.switches)}


def test_sigkill_at_any_moment_leaves_a_capture_that_loads(tmp_path):
    scene_file = tmp_path / "fast.json"
    doc = json.loads((SCENES / "paper-2d.json").read_text())
    doc["spins"][0]["t_end"] = doc["spins"][0]["t_start"] + 360.0 / KILL_SPEED
    scene_file.write_text(json.dumps(doc))
    rng = random.Random(7)
    plans = [(k, rng.uniform(0.0, 2.2)) for k in range(20)]  # from the switch-on to past the spin's end
    results = []
    def run(k: int, after: float, into: list) -> None:
        into.append(_kill_one(tmp_path, k, scene_file, k, after))

    # two at a time, each with its own reader and relay: the emulators share this process's
    # GIL, and four of them on two cores sent their reads late enough to look like a loss
    for first in range(0, len(plans), 2):
        threads = [threading.Thread(target=run, args=(k, a, results)) for k, a in plans[first:first + 2]]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
    assert len(results) == 20 and all(r["switched"] for r in results)
    for r in results:
        cap = read_capture(r["out"])  # loads: every read inside its spin, a cut last line dropped
        spin = cap.scene.spins[0]
        zero = datetime.fromisoformat(cap.scene.source["clock_zero_utc"])
        killed = (r["killed_at"] - zero).total_seconds()  # on the capture clock
        assert spin.t_start_s < killed
        last_due = min(killed, spin.t_end_s) - 1.0  # at most the last second may be lost
        if last_due > spin.t_start_s + 0.2:
            assert len(cap.reads) and cap.reads.t_s.max() > last_due, (r["after"], killed)
