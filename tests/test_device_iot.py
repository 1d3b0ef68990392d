"""The Impinj IoT device interface driver (`antspin.devices.iot`) against its emulator
(`antspin.emulators.iot`) over real sockets on 127.0.0.1: reads and their units, clock
mapping, the reader's error messages, and lost links. Fixed seeds; the only timing in here
is generous deadlines against hangs."""

from __future__ import annotations

import dataclasses
import functools
import math
import socket
import threading
import time
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

import httpx
import pytest

from antspin.devices.base import DeviceError
from antspin.devices.iot import IotReader, parse_iso_time
from antspin.emulators.iot import IotEmulator
from antspin.emulators.world import EmulatedWorld
from antspin.sim import load_scene

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

SCENE = Path(__file__).resolve().parents[1] / "assets" / "scenes" / "paper-2d.json"
DEADLINE_S = 15.0  # against hangs only


@functools.cache
def _scene():
    return load_scene(SCENE)


def fast_world(seed: int = 1) -> EmulatedWorld:
    """paper-2d with its spin at 90 deg/s (4 s a turn) instead of 3 deg/s."""
    scene, params = _scene()
    spins = [dataclasses.replace(s, t_end_s=s.t_start_s + 4.0) for s in scene.spins]
    return EmulatedWorld(dataclasses.replace(scene, spins=spins), params, seed=seed)


@contextmanager
def serving(**options):
    emu = IotEmulator(fast_world(), **options)
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


def reader_for(emu: IotEmulator, **options) -> IotReader:
    host, port = emu.address.removeprefix("iot://").rsplit(":", 1)
    return IotReader(host, port=int(port), timeout_s=3.0, **options)


def collect(reader: IotReader, n: int, handed: list | None = None) -> list:
    """At least ``n`` reads (or what came before the deadline); ``handed`` gets, per read,
    this machine's monotonic time just after the driver handed it over."""
    got: list = []
    deadline = time.monotonic() + DEADLINE_S
    while len(got) < n and time.monotonic() < deadline:
        batch = reader.reads(0.1)
        got += batch
        if handed is not None:
            handed += [time.monotonic()] * len(batch)
    return got


def until_error(reader: IotReader) -> DeviceError | None:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        try:
            reader.reads(0.1)
        except DeviceError as exc:
            return exc
    return None


@pytest.mark.parametrize("clock", [dict(clock_offset_s=-5 * 3600.0 + 0.123, zone_h=2.0),
                                   dict(clock_unset=True)], ids=["offset-and-zone", "unset-1970"])
def test_reads_carry_the_simulators_values_on_host_time(clock):
    with serving(turn_on_start=True, **clock) as emu:
        world = emu.world
        reader = reader_for(emu)
        reader.open()
        assert reader.info["model"] == "R700"
        assert reader.info["firmware"] and reader.info["serial"] == emu.serial
        assert emu.stream_config["keepAliveIntervalSeconds"] == 1  # set for the run
        reader.start()
        handed: list[float] = []
        got = collect(reader, 100, handed)
        reader.stop()
        reader.close()
        assert emu.stream_config["keepAliveIntervalSeconds"] == 30  # the reader's own, given back
        assert world.motions["A"].turns == 1  # the preset's start switched the table on

    assert len(got) >= 100
    epcs = {t.epc for t in world.scene.tags}
    assert {r.port for r in got} == {1}
    assert {r.epc for r in got} <= epcs and len({r.epc for r in got}) > 3
    sent = emu.log[: len(got)]
    assert len(sent) == len(got)
    late = []  # how late each read's host time is: the clock map's offset, a running minimum
    for read, handed_t, (t, port, epc, rssi, phase, mhz) in zip(got, handed, sent, strict=True):
        assert read.epc == epc and read.port == port
        assert abs(read.rssi_dbm - rssi) <= 0.005 + 1e-9  # peakRssiCdbm: centi-dBm
        assert 0.0 <= read.phase_rad < 2 * math.pi
        d = (read.phase_rad - phase + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 1e-3  # phaseAngle: degrees, two decimals
        assert abs(read.channel_mhz - mhz) < 1e-9  # frequency: kHz
        assert math.isnan(read.doppler_hz)  # the interface reports none
        assert abs(read.reader_t_s - emu.reader_time(t)) < 2e-6  # lastSeenTime, microseconds
        # the reader's clock (hours off, or 1970) mapped onto this machine's monotonic clock:
        # never before the read happened (the lower envelope), never after the driver handed
        # it over, however slow the machine
        assert world.to_monotonic(t) - 1e-4 <= read.host_t_s <= handed_t, (read, handed_t)
        late.append(read.host_t_s - world.to_monotonic(t))
    assert all(b <= a + 1e-5 for a, b in zip(late, late[1:], strict=False)), late
    assert reader.events["tag"] >= len(got)


@pytest.mark.parametrize("options, words", [
    (dict(tx_power_dbm=50.0), ("transmitPowerCdbm", "5000", "3300")),
    (dict(search_mode="sideways"), ("inventorySearchMode", "sideways")),
])
def test_a_bad_preset_gives_the_readers_message(options, words):
    with serving() as emu:
        reader = reader_for(emu, **options)
        with pytest.raises(DeviceError) as caught:
            reader.open()
        reader.close()
    text = str(caught.value)
    assert "HTTP 400" in text and f"127.0.0.1:{emu.port}" in text
    for w in words:
        assert w in text


def test_a_wrong_password_says_so():
    with serving(password="secret") as emu:
        reader = reader_for(emu, password="impinj")
        with pytest.raises(DeviceError, match="401") as caught:
            reader.open()
        reader.close()
    assert "password" in str(caught.value) and "root" in str(caught.value)


def test_the_right_password_opens():
    with serving(user="admin", password="s3cret") as emu:
        reader = reader_for(emu, user="admin", password="s3cret")
        reader.open()
        reader.close()


def test_an_unplugged_reader_is_detected():
    with serving(turn_on_start=True) as emu:
        reader = reader_for(emu)
        reader.open()
        reader.start()
        assert collect(reader, 1)
        emu.unplug()
        error = until_error(reader)
        reader.close()
        reader.close()
    assert error is not None, "the lost link was not reported"
    assert f"127.0.0.1:{emu.port}" in str(error) and "lost" in str(error)


def test_a_frozen_stream_is_detected_by_its_missing_keepalives():
    with serving(turn_on_start=True) as emu:
        reader = reader_for(emu)
        reader.open()
        reader.start()
        assert collect(reader, 1)
        emu.freeze()
        error = until_error(reader)
        reader.close()
        assert emu.running is None  # the REST side still answered: the preset was stopped
    assert error is not None, "the silent stream was not reported"
    assert "keep-alive" in str(error) and f"127.0.0.1:{emu.port}" in str(error)


def test_connection_refused_names_host_and_port():
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    reader = IotReader("127.0.0.1", port=port, timeout_s=3.0)
    with pytest.raises(DeviceError) as caught:
        reader.open()
    reader.close()
    assert f"127.0.0.1:{port}" in str(caught.value) and "refused" in str(caught.value)


@pytest.mark.parametrize("reply", [b"", b"HTTP/1.1 200 OK\r\nContent-Length: 13\r\n\r\n<html></html>"],
                         ids=["hangs-up", "not-json"])
def test_something_else_on_the_port_gives_a_device_error(reply):
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]

        def answer():
            conn, _ = server.accept()
            with conn:
                conn.recv(4096)
                conn.sendall(reply)

        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        reader = IotReader("127.0.0.1", port=port, timeout_s=3.0)
        with pytest.raises(DeviceError, match=f"127.0.0.1:{port}"):
            reader.open()
        reader.close()
        thread.join(DEADLINE_S)


def test_close_is_safe_twice_and_before_open():
    reader = IotReader("127.0.0.1", port=1)
    reader.close()
    reader.close()
    with serving() as emu:
        reader = reader_for(emu)
        reader.open()
        reader.start()
        reader.close()
        reader.close()
        assert emu.running is None  # close stopped the preset


def test_events_buffered_before_the_run_are_not_taken_for_reads():
    with serving(clock_offset_s=3600.0) as emu:
        base = f"http://127.0.0.1:{emu.port}/api/v1"
        with httpx.Client(base_url=base, auth=("root", "impinj")) as client:  # someone else's run
            assert client.post("/profiles/inventory/presets/default/start").status_code == 204
            deadline = time.monotonic() + DEADLINE_S
            while len(emu.log) < 20 and time.monotonic() < deadline:
                time.sleep(0.05)
        buffered = len(emu.log)
        reader = reader_for(emu)
        reader.open()  # stops the running preset
        reader.start()
        got = collect(reader, 20)
        reader.close()
    assert buffered >= 20 and got
    assert reader.events["history_dropped"] >= 20
    last_buffered = max(emu.reader_time(t) for t, *_ in emu.log[:buffered])
    assert min(r.reader_t_s for r in got) > last_buffered


def test_a_reader_set_to_llrp_says_what_to_switch():
    with serving(rfid_interface="llrp") as emu:
        reader = reader_for(emu)
        with pytest.raises(DeviceError, match="llrp") as caught:
            reader.open()
        reader.close()
    assert "IoT device interface" in str(caught.value)


def test_iso_times_as_readers_write_them():
    assert parse_iso_time("1970-01-01T00:00:00Z") == 0.0
    t = datetime(2023, 6, 28, 7, 24, tzinfo=UTC).timestamp()
    assert abs(parse_iso_time("2023-06-28T07:24:00.277766184Z") - (t + 0.277766184)) < 1e-6
    assert abs(parse_iso_time("2023-06-28T07:24:00.225324Z") - (t + 0.225324)) < 1e-6
    assert parse_iso_time("2023-06-28T09:24:00+02:00") == t
    assert parse_iso_time("2023-06-28T02:24:00-0500") == t
    assert parse_iso_time("2023-06-28T07:24:00") == t  # no zone: UTC, as the spec says
    with pytest.raises(ValueError):
        parse_iso_time("yesterday")


def test_a_web_page_cannot_drive_the_emulator():
    # A page in the user's browser (any Origin) or a DNS-rebinding name (a foreign Host) is
    # refused before the credentials are even looked at; the driver, a program, gets in.
    import base64
    import http.client

    with serving() as emu:
        auth = "Basic " + base64.b64encode(b"root:impinj").decode()
        for headers in ({"Origin": "http://evil.example"}, {"Host": f"evil.example:{emu.port}"},
                        {"Origin": "null"}):
            conn = http.client.HTTPConnection("127.0.0.1", emu.port, timeout=5)
            conn.request("POST", "/api/v1/profiles/inventory/presets/default/start",
                         headers={"Authorization": auth, **headers})
            r = conn.getresponse()
            assert r.status == 403 and b"refused" in r.read(), headers
        assert emu.running is None
        reader = reader_for(emu)
        reader.open()
        reader.close()
