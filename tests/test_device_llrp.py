"""The LLRP driver and the LLRP reader emulator against each other, over real sockets on
127.0.0.1: an unmodified sllurp client inventories the emulator (the emulator speaks LLRP
as a client expects), `LlrpReader` reads a scene through it (units, channel and power
tables, clock mapping), and the faults end in `DeviceError`s that say what to check.

Fixed seeds; nothing is timed, every wait has a generous deadline so a broken link fails
the test instead of hanging it."""

from __future__ import annotations

import dataclasses
import math
import socket
import struct
import threading
import time

import pytest
from sllurp.llrp import LLRPMessage, LLRPReaderClient, LLRPReaderConfig

from antspin.devices.base import DeviceError
from antspin.devices.llrp import LlrpReader
from antspin.emulators.llrp import LlrpEmulator
from antspin.emulators.world import EmulatedWorld
from antspin.sim import load_scene

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

DEADLINE_S = 10.0
ETSI_MHZ = (865.7, 866.3, 866.9, 867.5)   # a plan no FCC-only table holds
POWER_TABLE = (15.0, 20.0, 25.0, 31.5)    # no Impinj table either


def fast_scene():
    """paper-2d with its 360-degree spin in 8 s (45 deg/s) instead of 120 s."""
    scene, params = load_scene("assets/scenes/paper-2d.json")
    spin = scene.spins[0]
    return dataclasses.replace(scene, spins=[dataclasses.replace(spin, t_end_s=spin.t_start_s + 8.0)]), params


def make_world(seed=3, **changes) -> EmulatedWorld:
    scene, params = fast_scene()
    return EmulatedWorld(scene, dataclasses.replace(params, **changes), seed=seed)


def turn(world: EmulatedWorld) -> None:
    """What a rotator emulator does: start the scene's spin now."""
    sweep, rate, direction = world.spin_motion("A")
    world.motions["A"].turn(world.now_s(), sweep, rate, direction)


def wait_for(predicate, what: str, deadline_s: float = DEADLINE_S):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"gave up waiting for {what}")


def collect(reader: LlrpReader, n: int, handed: list | None = None) -> list:
    """At least ``n`` reads; ``handed`` gets, per read, this machine's monotonic time just
    after the driver handed it over."""
    out: list = []
    end = time.monotonic() + DEADLINE_S
    while len(out) < n:
        assert time.monotonic() < end, f"only {len(out)} reads arrived"
        batch = reader.reads(0.1)
        out += batch
        if handed is not None:
            handed += [time.monotonic()] * len(batch)
    return out


def until_error(reader: LlrpReader) -> tuple[DeviceError, list]:
    """Reads until the link's DeviceError; returns it and the reads handed over before it."""
    drained: list = []
    end = time.monotonic() + DEADLINE_S
    while time.monotonic() < end:
        try:
            drained += reader.reads(0.1)
        except DeviceError as e:
            return e, drained
    raise AssertionError("the lost link was never reported")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def emulator():
    made = []

    def make(world=None, **kwargs) -> LlrpEmulator:
        emu = LlrpEmulator(world or make_world(), **kwargs)
        emu.start()
        made.append(emu)
        return emu

    yield make
    for emu in made:
        emu.stop()


# ---------------------------------------------------------------- an unmodified sllurp client
def sllurp_inventory(emu: LlrpEmulator, config: LLRPReaderConfig, n: int = 20):
    client = LLRPReaderClient("127.0.0.1", emu.port, config, timeout=5.0)
    tags: list[dict] = []
    lock = threading.Lock()

    def on_tags(_, reports):
        with lock:
            tags.extend(reports)

    client.add_tag_report_callback(on_tags)
    client.connect()
    try:
        wait_for(lambda: len(tags) >= n, f"{n} tag reports through sllurp")
        return client, list(tags)
    finally:
        # Not sllurp's polite disconnect(): it sends DELETE_ACCESSSPEC before it registers
        # the callback for the answer, which a reader on 127.0.0.1 beats (LlrpReader holds a
        # lock around both); it would wait out its timeout.
        client.hard_disconnect()
        client.join(5.0)


def test_sllurp_inventories_the_emulator_with_impinj_reports(emulator):
    world = make_world()
    emu = emulator(world, turn_on_start=True)
    config = LLRPReaderConfig({"impinj_tag_content_selector": {
        "EnableRFPhaseAngle": True, "EnablePeakRSSI": True, "EnableRFDopplerFrequency": True}})
    client, tags = sllurp_inventory(emu, config)

    # The full handshake, as sllurp drives it: extensions, capabilities, configuration,
    # the reset of leftover specs, ADD_ROSPEC and ENABLE_ROSPEC (its start trigger is Immediate).
    assert list(emu.received)[:9] == [1023, 1, 2, 64, 3, 41, 21, 20, 24]
    assert world.motions["A"].turns == 1  # turn_on_start: the spin began with the ROSpec
    band = client.llrp.capabilities["RegulatoryCapabilities"]["UHFBandCapabilities"]
    hop = band["FrequencyInformation"]["FrequencyHopTable"][0]
    assert hop["Frequency"] == emu.frequencies_khz and len(hop["Frequency"]) == 50
    assert client.llrp.tx_power_table[1:] == list(emu.power_table_dbm)
    assert client.llrp.capabilities["ImpinjDetailedVersion"]["ModelName"] == emu.model.encode()

    epcs = {t.epc.lower().encode() for t in world.scene.tags}
    for tag in tags:
        assert tag["EPC"] in epcs
        assert -9000 < tag["ImpinjPeakRSSI"] < -1000               # dBm x 100
        assert 0 <= tag["ImpinjRFPhaseAngle"] <= 4095
        assert 1 <= tag["ChannelIndex"] <= 50
        assert isinstance(tag["ImpinjRFDopplerFrequency"], int)
        assert tag["TagSeenCount"] == 1 and "LastSeenTimestampUTC" in tag
        assert "AntennaID" not in tag and "PeakRSSI" not in tag   # sllurp's default selector


def test_sllurp_default_config_gets_core_reports_only(emulator):
    world = make_world()
    turn(world)
    emu = emulator(world)
    client, tags = sllurp_inventory(emu, LLRPReaderConfig(), n=5)
    assert 1023 not in emu.received  # no Impinj extensions asked, none used
    assert "ImpinjDetailedVersion" not in client.llrp.capabilities
    for tag in tags:
        assert {"EPC", "ChannelIndex", "LastSeenTimestampUTC", "TagSeenCount"} <= set(tag)
        assert not any(k.startswith("Impinj") for k in tag)


def test_emulator_answers_what_it_does_not_know_and_keeps_the_session(emulator):
    emu = emulator()
    with socket.create_connection(("127.0.0.1", emu.port), timeout=5.0) as s:
        s.settimeout(5.0)
        buffer = bytearray()

        def receive() -> LLRPMessage:
            while True:
                if len(buffer) >= 10:
                    length = struct.unpack_from(">I", buffer, 2)[0]
                    if len(buffer) >= length:
                        msg = LLRPMessage(msgbytes=bytes(buffer[:length]))
                        del buffer[:length]
                        return msg
                data = s.recv(65536)
                assert data, "the emulator closed the connection"
                buffer.extend(data)

        hello = receive().msgdict["READER_EVENT_NOTIFICATION"]["ReaderEventNotificationData"]
        assert hello["ConnectionAttemptEvent"]["Status"] == "Success"
        s.sendall(struct.pack(">HII", (1 << 10) | 999, 10, 7))          # no such message type
        error = receive().msgdict["ERROR_MESSAGE"]
        assert error["ID"] == 7 and error["LLRPStatus"]["StatusCode"] == "UnsupportedMessage"
        s.sendall(struct.pack(">HII", (2 << 10) | 1, 11, 8) + b"\x00")   # LLRP 1.1 framing
        assert receive().msgdict["ERROR_MESSAGE"]["LLRPStatus"]["StatusCode"] == "UnsupportedVersion"
        # An ADD_ROSPEC whose ROSpec is cut short: refused with a status, not a dead reader.
        s.sendall(struct.pack(">HII", (1 << 10) | 20, 10 + 8, 9) + struct.pack(">HHI", 177, 40, 1))
        refused = receive().msgdict["ADD_ROSPEC_RESPONSE"]
        assert refused["ID"] == 9 and refused["LLRPStatus"]["StatusCode"] != "Success"
        s.sendall(LLRPMessage(msgdict={"GET_READER_CAPABILITIES": {"ID": 10, "RequestedData": 0}}).msgbytes)
        caps = receive().msgdict["GET_READER_CAPABILITIES_RESPONSE"]
        assert caps["ID"] == 10 and caps["GeneralDeviceCapabilities"]["MaxNumberOfAntennaSupported"] == 4
        s.sendall(LLRPMessage(msgdict={"CLOSE_CONNECTION": {"ID": 11}}).msgbytes)
        assert receive().msgdict["CLOSE_CONNECTION_RESPONSE"]["LLRPStatus"]["StatusCode"] == "Success"
        assert s.recv(1) == b""  # and the reader closes the connection


# ---------------------------------------------------------------- the driver
def test_llrp_reader_reads_the_world(emulator):
    world = make_world(channels_mhz=ETSI_MHZ)
    turn(world)
    emu = emulator(world, power_table_dbm=POWER_TABLE, record=True)
    with LlrpReader("127.0.0.1", emu.port, tx_power_dbm=24.0, search_mode=2) as reader:
        assert reader.info["manufacturer"] == "Impinj" and reader.info["model"] == emu.model
        assert reader.info["antenna_count"] == 4 and reader.info["hopping"] is True
        assert reader.info["power_table_dbm"] == list(POWER_TABLE)
        hop_mhz = [f / 1000 for f in emu.frequencies_khz]
        assert reader.info["channels_mhz"] == hop_mhz and sorted(hop_mhz) == list(ETSI_MHZ)
        reader.start()
        assert reader.info["tx_power_dbm"] == {1: 25.0} and emu.tx_power_dbm == {1: 25.0}
        assert emu.rospecs and next(iter(emu.rospecs.values())).search_mode == 2
        handed: list[float] = []
        reads = collect(reader, 60, handed)
        reader.stop()
        sent = list(emu.sent)

    epcs = {t.epc.upper() for t in world.scene.tags}
    assert len(sent) >= len(reads)
    late = []  # how late each read's host time is: the clock map's offset, a running minimum
    for got, handed_t, (t_s, port, epc, rssi, phase, doppler, mhz) in zip(reads, handed, sent, strict=False):
        assert got.port == port == 1 and got.epc == epc and got.epc in epcs
        assert abs(got.rssi_dbm - rssi) < 0.006                        # ImpinjPeakRSSI, centi-dBm
        assert 0 <= got.phase_rad < 2 * math.pi
        assert abs(math.remainder(got.phase_rad - phase, 2 * math.pi)) < math.pi / 4096 + 1e-9
        assert abs(got.doppler_hz - doppler) <= 1 / 32 + 1e-9          # 1/16 Hz steps
        assert got.channel_mhz == pytest.approx(mhz) and got.channel_mhz in ETSI_MHZ
        # The reader's clock is ~1970 (unset), yet host times land on time.monotonic(): never
        # before the read (the lower envelope), never after the driver handed it over.
        assert abs(got.reader_t_s - got.host_t_s) > 1e6
        assert world.to_monotonic(t_s) - 1e-4 < got.host_t_s <= handed_t, (got, handed_t)
        late.append(got.host_t_s - world.to_monotonic(t_s))
    assert all(b <= a + 1e-5 for a, b in zip(late, late[1:], strict=False)), late
    assert len({r.channel_mhz for r in reads}) >= 2  # the hop table was used, not one channel


def test_fixed_frequency_table_and_power_defaults(emulator):
    world = make_world(channels_mhz=ETSI_MHZ)
    turn(world)
    emu = emulator(world, hopping=False, power_table_dbm=POWER_TABLE)
    with LlrpReader("127.0.0.1", emu.port) as reader:
        assert reader.info["hopping"] is False and reader.info["channels_mhz"] == list(ETSI_MHZ)
        reader.start()
        reads = collect(reader, 10)
        assert reader.info["tx_power_dbm"] == {1: 31.5} and emu.tx_power_dbm == {1: 31.5}
    assert all(r.channel_mhz in ETSI_MHZ for r in reads)


def test_stop_start_and_close_twice(emulator):
    world = make_world()
    turn(world)
    emu = emulator(world)
    reader = LlrpReader("127.0.0.1", emu.port)
    reader.open()
    reader.start()
    collect(reader, 5)
    reader.stop()
    assert all(r.state != "active" for r in emu.rospecs.values())
    reader.start()
    collect(reader, 5)
    reader.close()
    reader.close()
    wait_for(lambda: not emu.connected, "the emulator to see the client go")
    assert 14 in emu.received  # CLOSE_CONNECTION before the socket closed
    with pytest.raises(DeviceError, match="closed"):
        reader.start()


def test_bad_antenna_and_mode_are_refused_on_open(emulator):
    emu = emulator()
    with pytest.raises(DeviceError, match="antenna port 7 does not exist"):
        LlrpReader("127.0.0.1", emu.port, antennas=(1, 7)).open()
    with pytest.raises(DeviceError, match="RF mode 99"):
        LlrpReader("127.0.0.1", emu.port, mode=99).open()
    with LlrpReader("127.0.0.1", emu.port, mode=1002, session=1) as reader:
        reader.start()
        spec = next(iter(emu.rospecs.values()))
        assert (spec.mode_id, spec.session) == (1002, 1)


def test_refused_rospec_names_the_refusal(emulator):
    emu = emulator()
    reader = LlrpReader("127.0.0.1", emu.port, search_mode=9)
    reader.open()
    with pytest.raises(DeviceError, match="ADD_ROSPEC.*search mode 9"):
        reader.start()
    reader.close()


def test_open_can_be_tried_again(emulator):
    emu = emulator()
    reader = LlrpReader("127.0.0.1", emu.port, antennas=(5,))
    with pytest.raises(DeviceError, match="antenna port 5"):
        reader.open()
    reader.antennas = (4,)  # the user fixes the wiring
    reader.open()
    assert reader.info["antennas"] == [4]
    reader.close()


# ---------------------------------------------------------------- faults
def test_unplug_mid_inventory_raises_naming_the_host(emulator):
    world = make_world()
    turn(world)
    emu = emulator(world)
    reader = LlrpReader("127.0.0.1", emu.port)
    reader.open()
    reader.start()
    before = collect(reader, 5)
    emu.unplug()
    error, drained = until_error(reader)
    assert f"127.0.0.1:{emu.port}" in str(error) and "lost the LLRP link" in str(error)
    assert before and all(r.epc for r in drained)
    with pytest.raises(DeviceError):
        reader.reads(0.01)  # and it keeps saying so
    reader.stop()   # after a failure: nothing to do, nothing raised
    reader.close()
    reader.close()


def test_frozen_reader_is_caught_by_the_keepalive_watchdog(emulator):
    world = make_world()
    turn(world)
    emu = emulator(world)
    reader = LlrpReader("127.0.0.1", emu.port, keepalive_s=0.2, link_timeout_s=0.8)
    reader.open()
    assert emu.keepalive_s == pytest.approx(0.2)
    reader.start()
    collect(reader, 5)
    emu.freeze()
    error, _ = until_error(reader)
    assert "nothing received" in str(error) and f"127.0.0.1:{emu.port}" in str(error)
    reader.close()
    reader.close()


def test_connection_refused_names_host_and_port():
    port = free_port()
    with pytest.raises(DeviceError, match=f"127.0.0.1:{port}.*refused.*one client"):
        LlrpReader("127.0.0.1", port).open()


def test_silent_server_fails_the_handshake():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = server.getsockname()[1]
        reader = LlrpReader("127.0.0.1", port, timeout_s=0.5)
        with pytest.raises(DeviceError, match=f"handshake with 127.0.0.1:{port} failed.*LLRP reader"):
            reader.open()
        reader.close()


def test_second_client_is_told_the_reader_is_taken(emulator):
    emu = emulator()
    with LlrpReader("127.0.0.1", emu.port) as first:
        with pytest.raises(DeviceError, match="one client at a time"):
            LlrpReader("127.0.0.1", emu.port).open()
        assert emu.rejected == 1
        first.start()  # the first session is untouched
        wait_for(lambda: first.info.get("warning"), "the 'another connection attempted' event")


def test_from_address():
    reader = LlrpReader.from_address("llrp://192.0.2.7", antennas=(1, 2))
    assert (reader.host, reader.port, reader.antennas) == ("192.0.2.7", 5084, (1, 2))
    assert LlrpReader.from_address("llrp://reader.local:6000").port == 6000
    with pytest.raises(ValueError):
        LlrpReader.from_address("http://x")
    tuned = LlrpReader.from_address("llrp://10.0.0.9?antennas=1,3&tx_power_dbm=27.5&session=1&search_mode=2")
    assert (tuned.antennas, tuned.tx_power_dbm, tuned.session, tuned.search_mode) == ((1, 3), 27.5, 1, 2)
    with pytest.raises(ValueError, match="unknown option"):
        LlrpReader.from_address("llrp://10.0.0.9?power=3")


def test_a_web_page_posting_to_the_reader_port_is_dropped(emulator):
    # A browser can send HTTP to any port; its request line read as an LLRP header claims an
    # impossible length, so the emulator closes that connection and serves a real client next.
    import socket

    emu = emulator(make_world(), turn_on_start=True)
    with socket.create_connection(("127.0.0.1", emu.port), timeout=5) as s:
        s.sendall(b"POST /start HTTP/1.1\r\nHost: 127.0.0.1\r\nOrigin: http://evil.example\r\n"
                  b"Content-Type: text/plain\r\nContent-Length: 4\r\n\r\nspin")
        s.settimeout(5)
        got = b""
        while chunk := s.recv(4096):
            got += chunk
    assert got, "the emulator said nothing before closing"
    assert not emu.rospecs
    config = LLRPReaderConfig({"impinj_tag_content_selector": {
        "EnableRFPhaseAngle": True, "EnablePeakRSSI": True, "EnableRFDopplerFrequency": True}})
    client, tags = sllurp_inventory(emu, config, n=5)
    assert len(tags) >= 5
