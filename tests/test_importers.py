"""ItemTest exports and sllurp CSV logs into captures: locales, units, bad fields."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antspin.capture import CaptureError
from antspin.importers import hop_table, read_itemtest, read_sllurp_csv
from antspin.sim import load_scene
from app.bench import SCENES

HEADER = ("// 02/07/2024 11.22.52\n"
          "// ReaderName=SpeedwayR-11-22-33, AntennaIDs=1, InventoryMode=DualTarget, ModeIndex=1002, "
          "Population=32, PowerInDbm=30, Session=1\n"
          "// Timestamp, EPC, TID, Antenna, RSSI, Frequency, Hostname, PhaseAngle, DopplerFrequency\n")
E1, E2 = "E28011606000020100000001", "E28011606000020100000002"


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENES / "paper-2d.json")[0]


def test_itemtest_with_decimal_commas(tmp_path, scene):
    f = tmp_path / "export.csv"
    f.write_text(HEADER
                 + f'2024-07-02T11:32:44.6458200+03:00,{E1},,1,"-77,5","865,7",R,"0,9633399347921826",\n'
                 + f'2024-07-02T11:32:45.1458200+03:00,{E2},,1,-77,"865,7",R,"1,5","-1,25"\n',
                 encoding="utf-8")
    cap = read_itemtest(f, scene)
    r = cap.reads
    assert len(r) == 2 and r.epcs[r.epc[0]] == E1
    assert r.t_s.tolist() == pytest.approx([1.0, 1.5])  # the first read at the first spin's start
    assert r.rssi_dbm.tolist() == [-77.5, -77.0] and r.channel_mhz.tolist() == [865.7, 865.7]
    assert r.phase_rad[0] == pytest.approx(0.9633399347921826)
    assert math.isnan(r.doppler_hz[0]) and r.doppler_hz[1] == -1.25


def test_itemtest_semicolons_degrees_and_a_given_start(tmp_path, scene):
    f = tmp_path / "export.csv"
    head = HEADER.replace("PhaseAngle", "PhaseAngle(deg)").replace(", ", ";")
    f.write_text(head + f"2024-07-02T08:32:50.0000000+00:00;{E1};;1;-70,5;902,75;h;90;\n")
    from datetime import datetime

    start = datetime.fromisoformat("2024-07-02T11:32:44+03:00").timestamp()
    r = read_itemtest(f, scene, start_epoch_s=start).reads
    assert r.t_s[0] == pytest.approx(7.0)  # 6 s after the start, on a spin starting at 1 s
    assert r.rssi_dbm[0] == -70.5 and r.phase_rad[0] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("row,field,what", [
    (f'2024-07-02T11:32:44.6+03:00,{E1},,1,"loud","865,7",h,"0,9",', "RSSI", "'loud' is not a number"),
    (f'yesterday,{E1},,1,"-77,5","865,7",h,"0,9",', "Timestamp", "not an ISO 8601 time"),
    (f'2024-07-02T11:32:44.6,{E1},,1,"-77,5","865,7",h,"0,9",', "Timestamp", "no UTC offset"),
    ('2024-07-02T11:32:44.6+03:00,XYZ,,1,"-77,5","865,7",h,"0,9",', "EPC", "hexadecimal"),
    (f'2024-07-02T11:32:44.6+03:00,{E1},,7,"-77,5","865,7",h,"0,9",', "Antenna",
     "port 7 is not in the scene"),
])
def test_itemtest_bad_fields_name_the_line(tmp_path, scene, row, field, what):
    f = tmp_path / "export.csv"
    f.write_text(HEADER + f'2024-07-02T11:32:44.0+03:00,{E1},,1,-70,"865,7",h,"0,5",\n' + row + "\n")
    with pytest.raises(CaptureError, match=f"line 5, field {field}: .*{what}"):
        read_itemtest(f, scene)


def test_sllurp_log_with_phase_and_channel_indices(tmp_path, scene):
    f = tmp_path / "log.csv"
    f.write_text("timestamp,reader,antenna,rssi,epc,phase_angle,channel_index,doppler_frequency\n"
                 f"1720000000.25,10.0.0.9:5084,1,-60,b'{E1.lower()}',1024,1,12\n"
                 f"1720000000.75,10.0.0.9:5084,1,-61,b'{E2.lower()}',2048,50,\n")
    with pytest.raises(CaptureError, match="field channel_index: .*hop table"):
        read_sllurp_csv(f, scene)
    r = read_sllurp_csv(f, scene, hop_table_mhz=hop_table("902.75:0.5:50")).reads
    assert [r.epcs[k] for k in r.epc] == [E1, E2]
    assert r.phase_rad.tolist() == pytest.approx([math.pi / 2, math.pi])
    assert r.channel_mhz.tolist() == [902.75, 927.25] and r.doppler_hz[0] == 12.0
    assert np.isnan(r.doppler_hz[1])
    f.write_text(f.read_text().replace(",1024,", ",5000,"))
    with pytest.raises(CaptureError, match="line 2, field phase_angle: 5000 is outside 0-4095"):
        read_sllurp_csv(f, scene, hop_table_mhz=hop_table("902.75:0.5:50"))


def test_reads_outside_the_spins_are_left_out_and_counted(tmp_path, scene):
    f = tmp_path / "log.csv"
    f.write_text("timestamp,reader,antenna,rssi,epc\n"
                 f"1720000000.0,r,1,-60,{E1}\n1720000500.0,r,1,-60,{E1}\n")  # 500 s later: past the spin
    cap = read_sllurp_csv(f, scene)
    assert len(cap.reads) == 1 and "1 of 2 reads fall outside every spin" in cap.warnings[0]
