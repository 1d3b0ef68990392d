"""The M100/QM100 serial driver against the documentation's worked examples, and against
the emulator on real pseudo-terminals (no mocks; fixed seeds; deadlines only as limits).

Example frames: the M100/QM100 command manual as M5Stack ships it (Unit-RFID-UHF-
Protocol-EN.pdf; the same frames are in m5stack/M5-ProductExampleCodes
Unit/UHF_RFID/RFID_command.h). CRC examples: that manual's notification, a tag reply on
community.st.com (ST25RU3993 thread) and the reveng catalogue's CRC-16/EPC check value.
"""

import math
import random
import time
from pathlib import Path

import pytest

from antspin.devices.base import DeviceError
from antspin.devices.m100 import (
    CMD_INFO,
    CMD_MULTI_POLL,
    CMD_SET_HOPPING,
    REGIONS,
    FrameDecoder,
    M100Reader,
    TagCrcError,
    build_frame,
    command_frame,
    crc16_epc,
    describe_error,
    multi_poll_params,
    parse_tag,
    power_params,
    region_for,
    tag_params,
)
from antspin.emulators.base import PseudoTerminal
from antspin.emulators.m100 import M100Emulator
from antspin.emulators.world import EmulatedWorld
from antspin.sim.simulate import load_scene

# devices on real time: run apart from the CPU-heavy tests (make test's second phase)
pytestmark = pytest.mark.realtime

SCENES = Path(__file__).resolve().parent.parent / "assets" / "scenes"
H = bytes.fromhex

# the manual's single polling notification: RSSI C9 (-55 dBm), PC 3400, a 96-bit EPC, CRC 3A76
MANUAL_NOTIFICATION = H("BB 02 22 00 11 C9 34 00 30 75 1F EB 70 5C 59 04 E3 D5 0D 70 3A 76 EF 7E")


# ------------------------------------------------------------------ the codec, offline

def test_frames_and_checksums_match_the_manual_examples():
    assert command_frame(CMD_INFO, b"\x00") == H("BB 00 03 00 01 00 04 7E")  # hardware version
    assert command_frame(CMD_INFO, b"\x02") == H("BB 00 03 00 01 02 06 7E")  # manufacturer
    assert command_frame(0x22) == H("BB 00 22 00 00 22 7E")  # single polling
    assert command_frame(CMD_MULTI_POLL, multi_poll_params(10000)) == H("BB 00 27 00 03 22 27 10 83 7E")
    assert command_frame(0x28) == H("BB 00 28 00 00 28 7E")  # stop multiple polling
    assert command_frame(0x07, bytes([region_for("china900").code])) == H("BB 00 07 00 01 01 09 7E")
    # channel 1 (the manual's frame; M5Stack's example code has AC, which breaks the checksum rule)
    assert command_frame(0xAB, b"\x01") == H("BB 00 AB 00 01 01 AD 7E")
    assert command_frame(CMD_SET_HOPPING, b"\xff") == H("BB 00 AD 00 01 FF AD 7E")
    assert command_frame(0xA9, H("05 01 02 03 04 05")) == H("BB 00 A9 00 06 05 01 02 03 04 05 C3 7E")
    assert command_frame(0xB6, power_params(20.0)) == H("BB 00 B6 00 02 07 D0 8F 7E")
    assert command_frame(0x0E, H("10 20")) == H("BB 00 0E 00 02 10 20 40 7E")  # Query parameters
    # responses
    hardware = H("BB 01 03 00 0B 00 4D 31 30 30 20 56 31 2E 30 30 22 7E")  # "M100 V1.00"
    assert build_frame(1, 0x03, b"\x00" + b"M100 V1.00") == hardware
    assert build_frame(1, 0xB7, H("07 D0")) == H("BB 01 B7 00 02 07 D0 91 7E")  # 20 dBm
    assert build_frame(1, 0x28, b"\x00") == H("BB 01 28 00 01 00 2A 7E")
    assert build_frame(1, 0xFF, b"\x15") == H("BB 01 FF 00 01 15 16 7E")  # no tag
    assert build_frame(1, 0xFF, b"\x09") == H("BB 01 FF 00 01 09 0A 7E")  # read fail
    assert build_frame(2, 0x22, MANUAL_NOTIFICATION[5:-2]) == MANUAL_NOTIFICATION


def test_region_channel_frequencies_follow_the_manual_formulas():
    assert REGIONS["china900"].channel_mhz(1) == 920.375  # the manual's example for channel 1
    assert region_for("us").channel_mhz(0) == 902.25 and region_for(2).channel_mhz(51) == 927.75
    assert region_for("eu").channel_mhz(14) == pytest.approx(867.9)
    assert region_for("cn800").channel_mhz(19) == 844.875
    assert region_for("korea").channel_mhz(31) == pytest.approx(923.3)
    with pytest.raises(ValueError, match="unknown M100 region"):
        region_for("mars")


def test_crc16_matches_the_worked_examples():
    assert crc16_epc(H("3400 30751FEB705C5904E3D50D70")) == 0x3A76  # the M100 manual
    assert crc16_epc(H("3000 E2004216CB60601500951ED6")) == 0xB91F  # the ST25RU3993 thread
    assert crc16_epc(b"123456789") == 0xD64E  # CRC-16/EPC (= CRC-16/GENIBUS) check value
    tag = parse_tag(MANUAL_NOTIFICATION[5:-2])
    assert (tag.rssi_dbm, tag.pc, tag.epc.hex().upper(), tag.crc) == (-55, 0x3400, "30751FEB705C5904E3D50D70",
                                                                      0x3A76)
    bad = bytearray(MANUAL_NOTIFICATION[5:-2])
    bad[8] ^= 0x10
    with pytest.raises(TagCrcError):
        parse_tag(bytes(bad))
    assert parse_tag(tag_params(H("1122334455667788"), -61)).epc == H("1122334455667788")  # a 64-bit EPC


def test_error_codes_are_decoded_to_their_meaning():
    assert "command error" in describe_error(0x17)
    assert "no tag" in describe_error(0x15)
    assert "frequency hopping" in describe_error(0x20)
    assert "access password" in describe_error(0x16)
    assert "read" in describe_error(0xA3) and "memory overrun" in describe_error(0xA3)
    assert "write" in describe_error(0xB4) and "memory locked" in describe_error(0xB4)
    assert "insufficient power" in describe_error(0xBB)
    assert "ReadProtect" in describe_error(0x2A)
    assert "does not list" in describe_error(0x99)


def test_decoder_resynchronises_after_garbage_and_cut_off_frames():
    good = [MANUAL_NOTIFICATION, H("BB 01 FF 00 01 15 16 7E"),
            build_frame(2, 0x22, tag_params(H("E280" * 6), -70)), H("BB 01 28 00 01 00 2A 7E")]
    noise = [b"\x00\xff\x13", MANUAL_NOTIFICATION[:9],  # a frame cut off after 9 bytes
             b"\xbb\x02\x22\x00\x11\xc9",  # a header whose frame never comes
             b"\xbb\x07\x00\x00\x00\x00\x00\x7e",  # a frame type that does not exist
             H("BB 01 FF 00 01 15 17 7E"),  # wrong checksum
             b"\xbb\xbb\x7e\x7e"]
    rng = random.Random(8)
    stream = bytearray()
    for k in range(40):
        stream += noise[k % len(noise)] + good[k % len(good)]
    decoder = FrameDecoder()
    frames, pos = [], 0
    while pos < len(stream):  # fed in pieces of random size, as a serial port hands them over
        n = rng.randint(1, 30)
        frames += [f for f, _ in decoder.feed(bytes(stream[pos:pos + n]))]
        pos += n
    assert [(f.type, f.command, f.params) for f in frames] == [
        (g[1], g[2], g[5:-2]) for g in (good[k % len(good)] for k in range(40))]
    assert decoder.garbage_bytes > 0 and decoder.bad_frames > 0


def test_frame_times_step_back_by_the_bytes_behind_them():
    decoder = FrameDecoder()
    two = MANUAL_NOTIFICATION + H("BB 01 FF 00 01 15 16 7E")
    (f1, t1), (f2, t2) = decoder.feed(two, t_recv_s=10.0, byte_s=10 / 115200)
    assert t2 == 10.0 and t1 == pytest.approx(10.0 - 8 * 10 / 115200)
    assert f1.size == 24 and f2.error_code == 0x15


# ------------------------------------------------------------------ driver <-> emulator

def world(name="paper-2d", seed=1):
    scene, params = load_scene(SCENES / f"{name}.json")
    return scene, EmulatedWorld(scene, params, seed=seed)


def collect(reader, n, deadline_s=10.0):
    """Reads until there are ``n`` (or the generous deadline passes)."""
    got, end = [], time.monotonic() + deadline_s
    while len(got) < n and time.monotonic() < end:
        got += reader.reads(0.2)
    return got


def wait_for(cond, deadline_s=10.0):
    end = time.monotonic() + deadline_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


@pytest.fixture
def paper():
    scene, w = world()
    emu = M100Emulator(w, turn_on_start=True)
    emu.start()
    yield scene, w, emu
    emu.stop()


def test_the_driver_inventories_the_emulator(paper):
    scene, w, emu = paper
    t0 = time.monotonic()
    with M100Reader(emu.address) as reader:
        assert reader.path == emu.path
        assert (reader.info["hardware"], reader.info["manufacturer"]) == ("M100 26dBm V1.0", "MagicRF")
        assert reader.info["region"] == "us" and reader.info["hopping"] is True
        assert reader.info["tx_power_dbm"] == 26.0 and reader.info["antenna_ports"] == [1]
        reader.start()
        # turn_on_start: the scene's spin began with the inventory
        assert wait_for(lambda: w.motions["A"].turns == 1)
        got = collect(reader, 100)
        reader.stop()
        got += reader.reads(0.0)  # every notification sent before the stop's answer is in
        t1 = time.monotonic()
    assert len(got) >= 100
    epcs = {t.epc for t in scene.tags}
    assert {r.epc for r in got} <= epcs
    # the driver saw what the emulator sent, in order: EPC and RSSI (the world's, rounded)
    assert [(r.epc, r.rssi_dbm) for r in got] == [(e, float(d)) for _, e, d, _ in list(emu.sent)]
    assert all(-100 <= r.rssi_dbm <= -20 for r in got)
    assert all(r.port == 1 and math.isnan(r.phase_rad) and math.isnan(r.doppler_hz) for r in got)
    # hopping: the carrier is unknown; the module has no clock
    assert all(math.isnan(r.channel_mhz) and math.isnan(r.reader_t_s) for r in got)
    times = [r.host_t_s for r in got]
    assert times == sorted(times) and t0 <= times[0] and times[-1] <= t1
    assert reader.stats["crc_errors"] == 0
    assert reader.stats["no_tag_rounds"] == emu.empty_rounds  # each "no tag" frame seen as one


def test_a_fixed_channel_the_reissued_poll_and_the_qm100_room():
    scene, w = world("wang-room", seed=2)
    emu = M100Emulator(w, turn_on_start=True, region="china900")
    emu.start()
    try:
        with M100Reader(emu.address, region="china800", channel=19, tx_power_dbm=20, poll_count=4,
                        timeout_s=1.0) as reader:
            assert emu.region.name == "china800" and (emu.hopping, emu.channel) == (False, 19)
            assert emu.tx_power_cdbm == 2000 and reader.info["tx_power_dbm"] == 20.0
            assert reader.info["channel_mhz"] == 844.875
            reader.start()
            got = collect(reader, 10)
            # 4 rounds of 25 ms run out; the driver re-issues multiple polling and reads go on
            assert wait_for(lambda: reader.stats["reissued"] >= 1)
            n = len(got)
            got += collect(reader, n + 10)
            reader.stop()
            got += reader.reads(0.0)
    finally:
        emu.stop()
    assert len(got) >= n + 10 and emu.commands.count(CMD_MULTI_POLL) >= 2
    assert {r.channel_mhz for r in got} == {844.875}
    assert {mhz for *_, mhz in emu.sent} == {844.875}  # the world's reads on that carrier only
    assert not emu.carrier_mismatch
    assert {r.epc for r in got} <= {t.epc for t in scene.tags}
    assert [(r.epc, r.rssi_dbm) for r in got] == [(e, float(d)) for _, e, d, _ in list(emu.sent)]


def test_garbage_and_cut_off_frames_between_frames_are_skipped(paper):
    scene, w, emu = paper
    with M100Reader(emu.address) as reader:
        reader.start()
        got = collect(reader, 20)
        for k in range(10):
            emu.inject_garbage(b"\x00\x55\xff" + MANUAL_NOTIFICATION[: 5 + k] + b"\x13\x37")
            got += reader.reads(0.03)
        got += collect(reader, len(got) + 20)
        reader.stop()
        got += reader.reads(0.0)
        stats = dict(reader.stats)
    assert stats["garbage_bytes"] > 0
    # the cut-off copies of the manual's frame never became reads; every real frame did
    assert "30751FEB705C5904E3D50D70" not in {r.epc for r in got}
    assert [(r.epc, r.rssi_dbm) for r in got] == [(e, float(d)) for _, e, d, _ in list(emu.sent)]


def test_a_notification_with_a_bad_crc_is_dropped_and_counted(paper):
    scene, w, emu = paper
    with M100Reader(emu.address) as reader:
        reader.start()
        got = collect(reader, 10)
        emu.corrupt_next(3)
        assert wait_for(lambda: reader.stats["crc_errors"] == 3)
        got += collect(reader, len(got) + 10)
        reader.stop()
        got += reader.reads(0.0)
    assert emu.corrupted_sent == 3
    assert {r.epc for r in got} <= {t.epc for t in scene.tags}  # no read with a flipped EPC bit
    assert [(r.epc, r.rssi_dbm) for r in got] == [(e, float(d)) for _, e, d, _ in list(emu.sent)]


def test_error_frames_are_decoded_to_device_errors(paper):
    scene, w, emu = paper
    with pytest.raises(DeviceError, match=r"transmit power 33.*0x17 command error") as e:
        M100Reader(emu.address, tx_power_dbm=33).open()  # this module goes to 26 dBm
    assert emu.path in str(e.value)
    emu.error_next(0x20, command=CMD_SET_HOPPING)
    with pytest.raises(DeviceError, match=r"automatic frequency hopping.*0x20 frequency hopping"):
        M100Reader(emu.address).open()
    # during inventory: "no tag" rounds are normal, other errors are reported and reads go on
    with M100Reader(emu.address) as reader:
        reader.start()
        emu.error_in_round(0x20)
        assert wait_for(lambda: reader.stats["module_errors"] == 1)
        assert "frequency hopping" in reader.module_errors[0]
        assert collect(reader, 5)
        reader.stop()


def test_unplugged_mid_inventory_fails_the_reads_naming_the_port(paper):
    scene, w, emu = paper
    reader = M100Reader(emu.address)
    reader.open()
    reader.start()
    assert collect(reader, 5)
    emu.unplug()
    end, error = time.monotonic() + 10.0, None
    while error is None and time.monotonic() < end:
        try:
            reader.reads(0.2)
        except DeviceError as exc:
            error = exc
    assert error is not None and emu.path in str(error) and "unplugged" in str(error)
    assert "USB cable" in str(error)
    reader.stop()  # after a failure: no exception from stop or close, twice
    reader.close()
    reader.close()


def test_a_module_that_goes_silent_mid_inventory_fails_the_reads(paper):
    scene, w, emu = paper
    with M100Reader(emu.address, timeout_s=0.4) as reader:
        reader.start()
        assert collect(reader, 5)
        emu.hang()
        with pytest.raises(DeviceError, match="stopped answering") as e:
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                reader.reads(0.2)
        assert emu.path in str(e.value) and reader.stats["reissued"] >= 1


def test_a_port_that_does_not_exist_or_does_not_answer():
    with pytest.raises(DeviceError, match="/dev/no-such-m100") as e:
        M100Reader("m100:/dev/no-such-m100").open()
    assert "dialout" in str(e.value)
    pty = PseudoTerminal()  # a line with nothing behind it
    try:
        reader = M100Reader(pty.path, timeout_s=0.2)
        with pytest.raises(DeviceError, match="did not answer") as e:
            reader.open()
        assert pty.path in str(e.value) and "115200" in str(e.value)
        reader.close()
    finally:
        pty.close()
    with pytest.raises(DeviceError, match="not open"):
        M100Reader(pty.path).start()
    with pytest.raises(DeviceError, match="outside the US"):
        M100Reader(pty.path, channel=60)
    with pytest.raises(DeviceError, match="unknown M100 region"):
        M100Reader(pty.path, region="mars")


def test_close_twice_and_reopen(paper):
    scene, w, emu = paper
    reader = M100Reader(emu.address)
    reader.close()  # never opened
    reader.open()
    reader.close()
    reader.close()
    reader.open()  # the same object again
    reader.start()
    assert collect(reader, 3)
    reader.close()  # stops the inventory on the way
    assert emu.commands[-1] == 0x28 and not emu.polling


def test_a_channel_list_and_carriers_the_world_does_not_have(paper):
    scene, w, emu = paper  # the world hops the FCC plan; the module is told China 800 MHz
    # channel="0,19" as an address option gives it (m100:/dev/ttyUSB0?region=cn800&channel=0,19)
    with M100Reader(emu.address, region="cn800", channel="0,19") as reader:
        assert (emu.channel_list, emu.hopping) == ((0, 19), True)
        assert reader.info["hop_table_mhz"] == [840.125, 844.875] and reader.info["channel_mhz"] is None
        reader.start()
        got = collect(reader, 5)
        reader.stop()
    assert got and all(math.isnan(r.channel_mhz) for r in got)
    assert emu.carrier_mismatch  # none of the world's carriers is on the list: every read relabelled
