"""GRBL and Pelco-D rotator drivers against their emulators, on real pseudo-terminals.

The world's turntable starts 30 ms late and runs 2 % fast (fixed, no randomness), so the
drivers' reports must follow the true table, not the nominal one. No test asserts a
duration: deadlines are generous and only bound the waiting.
"""

import math
import time

import pytest
import serial
from synthetic import scene_2d

from antspin.devices.base import DeviceError
from antspin.devices.grbl import GrblRotator, parse_status
from antspin.devices.pelco import PelcoRotator, checksum, frame, pan_frame, stop_frame
from antspin.emulators.grbl import GrblEmulator
from antspin.emulators.pelco import PelcoEmulator
from antspin.emulators.world import EmulatedWorld
from antspin.sim import SimParams

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

PARAMS = SimParams(turntable_latency_s=0.03, turntable_latency_sigma_s=0.0,
                   turntable_speed_error_frac=0.02, turntable_speed_error_sigma_frac=0.0)
FAST = {0x10: 20.0, 0x20: 45.0, 0x3F: 90.0}  # a head's speed table, deg/s


@pytest.fixture
def world():
    return EmulatedWorld(scene_2d(), PARAMS, seed=1)


def truth_deg(world, host_t_s=None):
    """The true boresight azimuth of antenna A, degrees, now or at host time ``host_t_s``."""
    t = world.now_s() if host_t_s is None else host_t_s - world.to_monotonic(0.0)
    return math.degrees(float(world.motions["A"].azimuth_rad(t)))


def wait_until(predicate, deadline_s=5.0, step_s=0.01):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def spin_out(rot, deadline_s=5.0):
    """Reports until the rotator is no longer busy, and a little after."""
    out = []
    assert wait_until(lambda: (out.extend(rot.reports()), not rot.busy())[1], deadline_s)
    time.sleep(0.15)
    out.extend(rot.reports())
    return out


def fault(rot, deadline_s=5.0) -> DeviceError:
    """The DeviceError the rotator's reports end with."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        try:
            rot.reports()
        except DeviceError as e:
            return e
        time.sleep(0.02)
    pytest.fail("no DeviceError from reports()")


@pytest.fixture
def grbl(world, request):
    opts = getattr(request, "param", {})
    emu = GrblEmulator(world, settings=opts.get("settings"))
    emu.start()
    rot = GrblRotator(emu.path, start_azimuth_deg=truth_deg(world), **opts.get("driver", {}))
    yield emu, rot
    rot.close()
    emu.stop()


# ---------------------------------------------------------------------------- GRBL
def test_grbl_jog_turns_the_antenna_and_reports_follow_the_truth(world, grbl):
    emu, rot = grbl
    rot.open()
    start = truth_deg(world)
    assert rot.has_encoder and rot.info["version"] == "1.1h"
    t_cmd = rot.rotate(45.0, 90.0, 1)
    assert rot.busy()
    reports = spin_out(rot)
    assert truth_deg(world) == pytest.approx(start + 45.0, abs=1e-6)
    assert emu.lines[-1] == "$J=G91G21X45.0000F5400.0000"
    during = [r for r in reports if r.host_t_s > t_cmd]
    assert len(during) >= 3
    for r in reports:  # each report is the true angle when it was taken, within one report interval
        assert r.azimuth_deg == pytest.approx(truth_deg(world, r.host_t_s), abs=90.0 / rot.status_hz)
    assert reports[-1].azimuth_deg == pytest.approx(start + 45.0, abs=1e-3)
    assert not rot.busy()


def test_grbl_jog_cancel_stops_the_table(world, grbl):
    emu, rot = grbl
    rot.open()
    start = truth_deg(world)
    rot.rotate(360.0, 90.0, -1)
    assert wait_until(lambda: truth_deg(world) < start - 10.0)
    rot.stop()
    assert not rot.busy()
    stopped = truth_deg(world)
    time.sleep(0.2)
    assert truth_deg(world) == stopped
    assert start - 360.0 < stopped < start - 10.0
    assert emu.state == "Idle"
    rot.reports()  # no fault


def test_grbl_alarm_mid_jog_fails_with_its_meaning(world, grbl):
    emu, rot = grbl
    rot.open()
    start = truth_deg(world)
    rot.rotate(360.0, 90.0, 1)
    assert wait_until(lambda: truth_deg(world) > start + 5.0)
    emu.alarm(1)
    e = fault(rot)
    assert "ALARM:1" in str(e) and "hard limit" in str(e)
    stopped = truth_deg(world)
    time.sleep(0.1)
    assert truth_deg(world) == stopped
    with pytest.raises(DeviceError):
        rot.rotate(10.0, 90.0, 1)


@pytest.mark.parametrize("grbl", [{"driver": {"stall_timeout_s": 1.0}}], indirect=True)
def test_grbl_stalled_table_is_a_fault(world, grbl):
    emu, rot = grbl
    rot.open()
    start = truth_deg(world)
    rot.rotate(360.0, 90.0, 1)
    assert wait_until(lambda: truth_deg(world) > start + 5.0)
    emu.stall()
    e = fault(rot, deadline_s=6.0)
    assert "not turning" in str(e) and "stalled" in str(e)
    assert emu.state == "Jog"  # GRBL itself still thinks it jogs


def test_grbl_unplugged_is_a_fault_naming_the_port(world, grbl):
    emu, rot = grbl
    rot.open()
    rot.rotate(360.0, 90.0, 1)
    emu.unplug()
    e = fault(rot)
    assert emu.path in str(e)
    assert not rot.busy()
    rot.stop()  # never raises
    rot.close()
    rot.close()


@pytest.mark.parametrize("grbl", [{"settings": {22: 1}}], indirect=True)
def test_grbl_alarm_lock_at_open_is_refused_or_cleared(world, grbl):
    emu, rot = grbl
    with pytest.raises(DeviceError, match=r"\$X") as e:
        rot.open()
    assert "homing is enabled" in str(e.value)
    for opts in ({"unlock": True}, {"homing": True}):
        other = GrblRotator(emu.path, start_azimuth_deg=0.0, **opts)
        other.open()
        assert emu.state == "Idle"
        other.home()
        other.close()
    assert "$X" in emu.lines and "$H" in emu.lines


@pytest.mark.parametrize("grbl", [{"settings": {10: 0, 13: 1, 110: 3000}}], indirect=True)
def test_grbl_work_position_in_inches_and_the_max_rate(world, grbl):
    emu, rot = grbl
    rot.open()
    start = truth_deg(world)
    assert rot.info["position_reported"] == "WPos+WCO" and rot.info["report_inches"]
    with pytest.raises(DeviceError, match=r"\$110"):
        rot.rotate(45.0, 90.0, 1)  # 5400 deg/min > $110
    rot.rotate(9.0, 45.0, 1)
    reports = spin_out(rot)
    assert truth_deg(world) == pytest.approx(start + 9.0, abs=1e-6)
    assert reports[-1].azimuth_deg == pytest.approx(start + 9.0, abs=0.03)  # 0.001 inch resolution


def test_grbl_emulator_answers_lines_as_grbl_does(world):
    emu = GrblEmulator(world)
    emu.start()
    try:
        with serial.Serial(emu.path, 115200, timeout=1.0) as ser:
            def ask(line):
                ser.write(line.encode() + b"\n")
                while True:
                    got = ser.readline().decode().strip()
                    if got == "ok" or got.startswith("error:"):
                        return got

            ser.write(b"\x18")
            assert "Grbl 1.1h ['$' for help]" in ser.read_until(b"help]").decode()
            assert ask("$J=G91 X10") == "error:22"        # no feed rate
            assert ask("$J=G91 X10 F0") == "error:22"
            assert ask("$J=G1 G91 X10 F100") == "error:16"  # G1 is not allowed in a jog
            assert ask("$J=G91 M3 X10 F100") == "error:16"
            assert ask("$J=G91 X1 X2 F100") == "error:25"   # repeated word
            assert ask("$J=G90 G91 X1 F100") == "error:21"  # same modal group
            assert ask("$J=G91 X1 F-5") == "error:4"
            assert ask("$J=G91 X1 S100 F100") == "error:36"
            assert ask("$J=G91 B1 F100") == "error:20"
            assert ask("$J=G91 X1.2.3 F100") == "error:1"
            assert ask("$J=G91 X F100") == "error:2"
            assert ask("$J G91 X10 F100") == "error:3"
            assert ask("$J=G91 X" + "0" * 80 + "1 F100") == "error:11"
            assert ask("$Q") == "error:3"
            assert ask("G0 X10") == "error:20"  # jogs only
            assert ask("$J=G91 G21 X0 F600 (no motion)") == "ok"
            assert emu.state == "Idle"
            ser.write(b"?")
            status = parse_status(ser.readline().decode())
            assert status is not None and status.state == "Idle" and status.wco == (0.0, 0.0, 0.0)
    finally:
        emu.stop()


def test_grbl_status_report_parsing():
    s = parse_status("<Idle|MPos:0.000,0.000,0.000|FS:0,0>")
    assert s.state == "Idle" and s.mpos == (0.0, 0.0, 0.0) and s.feed == 0.0
    s = parse_status("<Hold:1|WPos:-2.500,0.000,11.000|Bf:15,128|FS:500,8000|WCO:0.000,1.551,5.664>")
    assert (s.state, s.substate, s.wpos, s.wco, s.feed) == ("Hold", 1, (-2.5, 0.0, 11.0), (0.0, 1.551, 5.664),
                                                              500.0)
    assert parse_status("ok") is None and parse_status("<Jog|MPos:x,1,2>") is None


def test_no_serial_exception_escapes_open():
    for rot in (GrblRotator("/dev/antspin-no-such-port"), PelcoRotator("/dev/antspin-no-such-port")):
        with pytest.raises(DeviceError, match="no-such-port"):
            rot.open()
        rot.close()


# ---------------------------------------------------------------------------- Pelco-D
def test_pelco_checksum_matches_published_examples():
    # Appendix 3 of the OXIC XPM9A261A installation manual ("Example: No.1 address"):
    assert frame(1, 0x00, 0x02, 0x20, 0x00) == bytes.fromhex("FF 01 00 02 20 00 23")  # right
    assert frame(1, 0x00, 0x04, 0x23, 0x00) == bytes.fromhex("FF 01 00 04 23 00 28")  # left
    assert frame(1, 0x00, 0x08, 0x00, 0x23) == bytes.fromhex("FF 01 00 08 00 23 2C")  # up
    # fantasywow/Pelco-D README: left at speed 0xFF, the sum wrapping past 256; stop.
    assert frame(1, 0x00, 0x04, 0xFF, 0x00) == bytes.fromhex("FF 01 00 04 FF 00 04")
    assert stop_frame(1) == bytes.fromhex("FF 01 00 00 00 00 01")
    assert checksum(0x01, 0x00, 0x51, 0x00, 0x00) == 0x52


@pytest.fixture
def pelco(world, request):
    opts = getattr(request, "param", {})
    emu = PelcoEmulator(world, speed_table=FAST, **opts.get("emulator", {}))
    emu.start()
    rot = PelcoRotator(emu.path, start_azimuth_deg=truth_deg(world), speed_table=FAST, query_hz=10.0,
                       **opts.get("driver", {}))
    yield emu, rot
    rot.close()
    emu.stop()


@pytest.mark.parametrize("pelco", [{"emulator": {"pan_offset_deg": 10.0}}], indirect=True)
def test_pelco_pan_and_stop_with_position_answers(world, pelco):
    emu, rot = pelco
    rot.open()
    start = truth_deg(world)
    assert rot.has_encoder
    assert rot.speed_for(50.0) == (0x20, 45.0)
    # 45 deg/s (0x20), not the top speed: the stop lands speed x (scheduling delay) late,
    # and 3 deg is 66 ms here, where a loaded 2-core machine can hold a thread for 35 ms
    t_cmd = rot.rotate(45.0, 45.0, 1)  # ccw = pan left; the head's angle goes 10 -> 325 (wraps)
    reports = spin_out(rot)
    commands = [m for m in emu.messages if m[3] != 0x51]  # all but the position queries
    assert commands[-2:] == [pan_frame(1, True, 0x20), stop_frame(1)]
    assert truth_deg(world) == pytest.approx(start + 45.0, abs=3.0)
    assert emu.head_angle_deg() == pytest.approx(325.0, abs=3.0)
    during = [r for r in reports if r.host_t_s > t_cmd]
    assert len(during) >= 3
    for r in reports:
        assert r.azimuth_deg == pytest.approx(truth_deg(world, r.host_t_s), abs=45.0 / rot.query_hz)
    assert reports[-1].azimuth_deg == pytest.approx(truth_deg(world), abs=0.02)
    rate = (truth_deg(world, t_cmd + 0.4) - truth_deg(world, t_cmd + 0.2)) / 0.2
    assert rate == pytest.approx(45.0 * 1.02, rel=1e-3)  # the table's speed for 0x20, +2 %


@pytest.mark.parametrize("pelco", [{"emulator": {"supports_query": False},
                                    "driver": {"query_timeout_s": 0.1}}], indirect=True)
def test_pelco_head_without_position_query_stops_by_time(world, pelco):
    emu, rot = pelco
    rot.open()
    start = truth_deg(world)
    assert not rot.has_encoder and "did not answer" in rot.info["position_query"]
    with pytest.raises(DeviceError, match="within 5%"):
        rot.rotate(45.0, 60.0, -1)  # no table speed near 60 deg/s, and nothing to correct it
    t_cmd = rot.rotate(45.0, 90.0, -1)  # cw = pan right
    assert spin_out(rot) == []
    assert pan_frame(1, False, 0x3F) in emu.messages and emu.messages[-1] == stop_frame(1)
    moved = truth_deg(world) - start
    # the stop by time: 0.5 s after the pan (later on a loaded machine, never sooner), and the
    # head turned at 90 deg/s * 1.02 in between, less the 30 ms it started late
    pan_at = emu.received_s[emu.messages.index(pan_frame(1, False, 0x3F))]
    held_s = emu.received_s[-1] - pan_at
    assert 0.5 - 0.02 <= held_s < 0.5 + 0.5
    assert moved == pytest.approx(-(held_s - 0.03) * 90.0 * 1.02, abs=2.0)
    rate = (truth_deg(world, t_cmd + 0.3) - truth_deg(world, t_cmd + 0.1)) / 0.2
    assert rate == pytest.approx(-90.0 * 1.02, rel=1e-3)


def test_pelco_emulator_ignores_bad_checksums(world):
    emu = PelcoEmulator(world, speed_table=FAST)
    emu.start()
    try:
        with serial.Serial(emu.path, 2400, timeout=0.5) as ser:
            bad = bytearray(pan_frame(1, True, 0x3F))
            bad[-1] ^= 0x01
            ser.write(bytes(bad) + pan_frame(2, True, 0x3F))  # a bad message, then another head's
            time.sleep(0.1)
            assert emu.bad_messages == 1 and not world.motions["A"].turning(world.now_s())
            ser.write(b"\x00\x17" + pan_frame(1, True, 0x3F))  # noise, then a good one
            assert wait_until(lambda: world.motions["A"].turning(world.now_s()))
            ser.write(stop_frame(1) + frame(1, 0, 0x51))
            answer = ser.read(7)
            assert answer[:4] == bytes([0xFF, 0x01, 0x00, 0x59]) and checksum(*answer[1:6]) == answer[6]
            assert not world.motions["A"].turning(world.now_s())
    finally:
        emu.stop()


@pytest.mark.parametrize("query", [True, False])
def test_pelco_unplugged_is_a_fault_naming_the_port(world, query):
    emu = PelcoEmulator(world, speed_table=FAST, supports_query=query)
    emu.start()
    rot = PelcoRotator(emu.path, speed_table=FAST, query_timeout_s=0.1, query_hz=10.0)
    try:
        rot.open()
        assert rot.has_encoder is query
        rot.rotate(360.0, 90.0, 1)
        emu.unplug()
        e = fault(rot)
        assert emu.path in str(e)
        assert not rot.busy()
        rot.stop()
    finally:
        rot.close()
        emu.stop()
