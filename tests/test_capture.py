"""Reading and writing captures: round trips, streaming, and every error message."""

import json
import shutil

import numpy as np
import pytest
import synthetic as S

from antspin.capture import CaptureError, CaptureWriter, read_capture, write_capture
from antspin.reads import Read


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return write_capture(tmp_path_factory.mktemp("template") / "cap", S.capture(S.scene_2d()))


@pytest.fixture
def cap_dir(template, tmp_path):
    return shutil.copytree(template, tmp_path / "cap")


def edit_json(folder, fn):
    doc = json.loads((folder / "capture.json").read_text())
    fn(doc)
    (folder / "capture.json").write_text(json.dumps(doc, indent=2))


def set_line(folder, line_no, text, name="reads.csv"):
    lines = (folder / name).read_text().splitlines()
    lines[line_no - 1] = text
    (folder / name).write_text("\n".join(lines) + "\n")


def error_of(folder):
    with pytest.raises(CaptureError) as e:
        read_capture(folder)
    return e.value


def test_round_trip(cap_dir):
    original = S.capture(S.scene_2d())
    back = read_capture(cap_dir)
    assert len(back.reads) == len(original.reads)
    assert back.warnings == []
    np.testing.assert_allclose(back.reads.rssi_dbm, original.reads.rssi_dbm, atol=1e-6)
    np.testing.assert_allclose(back.reads.phase_rad, original.reads.phase_rad, atol=1e-6)
    assert [t.epc for t in back.scene.tags] == [t.epc for t in original.scene.tags]
    assert back.scene.planes[0].normal.tolist() == [0.0, -1.0, 0.0]


def test_a_batch_is_written_as_the_row_writer_rounds_it(tmp_path):
    """The batch writer (pyarrow's, in C++) gives back what ``%.6f`` of every number would:
    the same values to the last bit, NaN as an empty field, the EPC and antenna tables."""
    from antspin.reads import Reads

    rng = np.random.default_rng(7)
    n = 20_000
    values = [np.sort(rng.uniform(2, 122, n)), rng.uniform(-80, -30, n), rng.uniform(0, 2 * np.pi, n),
              np.where(rng.random(n) < 0.3, np.nan, rng.normal(0, 2, n)),
              902.75 + 0.5 * rng.integers(0, 50, n)]
    values[1][::97] = np.round(values[1][::97] * 2) / 2  # the half-dB steps readers report
    reads = Reads(values[0], np.zeros(n, dtype=np.int32), rng.integers(0, 3, n).astype(np.int32), values[1],
                  values[2], values[3], values[4], ("A",), ("E2AA", "E2BB", "E2CC"))
    scene = S.scene_2d()
    with CaptureWriter(tmp_path / "cap", scene) as w:
        w.write_many(reads)
    back = read_capture(tmp_path / "cap").reads
    for got, sent in zip((back.t_s, back.rssi_dbm, back.phase_rad, back.doppler_hz, back.channel_mhz), values,
                         strict=True):
        expected = np.array([float(f"{x:.6f}") if np.isfinite(x) else np.nan for x in sent])
        np.testing.assert_array_equal(got, expected)
    assert [back.epcs[k] for k in back.epc] == [reads.epcs[k] for k in reads.epc]


def test_unknown_keys_are_kept_and_ignored(cap_dir, tmp_path):
    edit_json(cap_dir, lambda d: (d.update(future={"x": 1}), d["tags"][0].update(colour="red"),
                                  d["antennas"][0].update(serial="123")))
    cap = read_capture(cap_dir)
    assert cap.scene.extra["future"] == {"x": 1}
    assert cap.scene.tags[0].extra == {"colour": "red"}
    write_capture(tmp_path / "again", cap)
    doc = json.loads((tmp_path / "again" / "capture.json").read_text())
    assert doc["future"] == {"x": 1} and doc["tags"][0]["colour"] == "red"


def test_rows_out_of_order_are_sorted_with_a_warning(cap_dir):
    lines = (cap_dir / "reads.csv").read_text().splitlines()
    lines.append(lines.pop(1))  # the first read now comes last
    (cap_dir / "reads.csv").write_text("\n".join(lines) + "\n")
    cap = read_capture(cap_dir)
    assert np.all(np.diff(cap.reads.t_s) >= 0)
    assert any("out of time order" in w for w in cap.warnings)


def test_writer_streams_and_a_spin_cut_short_is_valid(tmp_path):
    scene = S.scene_2d()
    w = CaptureWriter(tmp_path / "live", scene)
    w.write(Read(3.0, "A", scene.tags[2].epc, -55.5, 1.25, 0.5, 915.25))
    w.write_many([Read(3.1, "A", scene.tags[3].epc, -60.0)])
    # no close(): as if the process died here
    cap = read_capture(tmp_path / "live")
    assert len(cap.reads) == 2 and np.isnan(cap.reads.phase_rad[1])
    # a line half written when the fault hit is dropped, with a warning
    with open(tmp_path / "live" / "reads.csv", "a") as fh:
        fh.write("3.2,A,E28")
    cap = read_capture(tmp_path / "live")
    assert len(cap.reads) == 2 and any("incomplete" in x for x in cap.warnings)
    w.close()


def test_writer_adds_tags_first_seen_during_the_spin(tmp_path):
    scene = S.scene_2d()
    with CaptureWriter(tmp_path / "live", scene) as w:
        w.write(Read(3.0, "A", "abcdef01", -55.5))
    cap = read_capture(tmp_path / "live")
    assert cap.scene.tag("ABCDEF01").role == "target"


@pytest.mark.parametrize("line,field,message", [
    ("t,antenna,epc,phase_rad,doppler_hz,channel_mhz", "rssi_dbm", "missing column 'rssi_dbm'"),
])
def test_missing_column(cap_dir, line, field, message):
    set_line(cap_dir, 1, line)
    e = error_of(cap_dir)
    assert e.line == 1 and e.field == field and message in str(e) and "reads.csv" in str(e)


@pytest.mark.parametrize("row,field,message", [
    ("10.0,Z,E2801160600002000000000A,-50.0,,,", "antenna", "unknown antenna id 'Z'"),
    ("10.0,A,E2801160600002000000000A,strong,,,", "rssi_dbm", "'strong' is not a number"),
    ("10.0,A,E2801160600002000000000A,,,,", "rssi_dbm", "empty RSSI"),
    ("ten,A,E2801160600002000000000A,-50,,,", "t", "'ten' is not a number"),
    ("10.0,A,NOT-HEX,-50,,,", "epc", "unknown EPC 'NOT-HEX'"),
    ("10.0,A,E2801160600002000000000A,-50,1.0,x,", "doppler_hz", "'x' is not a number"),
    ("500.0,A,E2801160600002000000000A,-50,,,", "t", "outside every spin of antenna 'A'"),
    ("10.0,A,E2801160600002000000000A,-50,,", None, "expected 7 fields, found 6"),
])
def test_bad_rows_name_file_line_field(cap_dir, row, field, message):
    set_line(cap_dir, 5, row)
    e = error_of(cap_dir)
    assert e.file.endswith("reads.csv") and e.line == 5 and e.field == field, str(e)
    assert message in str(e)
    assert str(e).startswith(f"{cap_dir / 'reads.csv'} line 5")


def test_reference_without_position(cap_dir):
    edit_json(cap_dir, lambda d: d["tags"][1].pop("position"))
    e = error_of(cap_dir)
    assert e.field == "tags[1].position" and "has no position" in str(e)
    text = (cap_dir / "capture.json").read_text().splitlines()
    # the line named is the one that opens tags[1]'s own object (the nearest value that is
    # there): a "{" alone, followed by tags[1]'s EPC, found here by its value
    epc = json.loads("\n".join(text))["tags"][1]["epc"]
    own = [i for i, s in enumerate(text, start=1) if s.strip() == f'"epc": "{epc}",']
    assert len(own) == 1 and text[e.line - 1].strip() == "{" and e.line == own[0] - 1, (e.line, own)


@pytest.mark.parametrize("edit,field,message", [
    (lambda d: d["spins"][0].update(antenna="Q"), "spins[0].antenna", "unknown antenna id 'Q'"),
    (lambda d: d["tags"][3].update(plane="roof"), "tags[3].plane", "unknown plane 'roof'"),
    (lambda d: d["antennas"][0].update(position=[0, 1]), "antennas[0].position", "expected [x, y, z]"),
    (lambda d: d["spins"][0].update(t_end=1.0), "spins[0].t_end", "must be after t_start"),
    (lambda d: d["spins"][0].update(direction="up"), "spins[0].direction", "'ccw' or 'cw'"),
    (lambda d: d["tags"][2].update(role="boss"), "tags[2].role", "'reference' or 'target'"),
    (lambda d: d.update(format="other"), "format", "expected 'antspin-capture'"),
    (lambda d: d.pop("tags"), "tags", "missing required field 'tags'"),
    (lambda d: d["tags"][4].update(epc=d["tags"][3]["epc"]), "tags[4].epc", "duplicate tag"),
])
def test_bad_json_fields(cap_dir, edit, field, message):
    edit_json(cap_dir, edit)
    e = error_of(cap_dir)
    assert e.field == field and message in str(e) and e.line is not None, str(e)
    assert "capture.json line" in str(e)


def test_json_field_line_is_right(cap_dir):
    edit_json(cap_dir, lambda d: d["spins"][0].update(direction="up"))
    e = error_of(cap_dir)
    assert '"direction": "up"' in (cap_dir / "capture.json").read_text().splitlines()[e.line - 1]


def test_invalid_json_names_line(cap_dir):
    text = (cap_dir / "capture.json").read_text().splitlines()
    text[3] = text[3] + " oops"
    (cap_dir / "capture.json").write_text("\n".join(text))
    e = error_of(cap_dir)
    assert e.line == 4 and "invalid JSON" in str(e)


def test_missing_files(tmp_path, cap_dir):
    assert "not a capture folder" in str(error_of(tmp_path / "nothing"))
    (cap_dir / "reads.csv").unlink()
    assert "reads.csv" in str(error_of(cap_dir))
    shutil.rmtree(cap_dir)


def test_motion_csv_read(cap_dir):
    (cap_dir / "motion.csv").write_text("t,antenna,azimuth_deg\n2.0,A,0.0\n62.0,A,180.0\n122,A,359.9\n")
    cap = read_capture(cap_dir)
    assert cap.motion["A"][1][-1] == pytest.approx(np.radians(359.9))
    (cap_dir / "motion.csv").write_text("t,antenna,azimuth_deg\n2.0,B,0.0\n")
    e = error_of(cap_dir)
    assert e.file.endswith("motion.csv") and e.line == 2 and e.field == "antenna"


def test_spreadsheet_exports_load(cap_dir):
    """A UTF-8 BOM, CRLF line ends with a blank last line, spaces around header names."""
    text = (cap_dir / "reads.csv").read_text()
    lines = text.splitlines()
    lines[0] = " t, antenna ,epc,rssi_dbm,phase_rad,doppler_hz,channel_mhz"
    (cap_dir / "reads.csv").write_bytes(("\ufeff" + "\r\n".join(lines) + "\r\n\r\n").encode("utf-8"))
    (cap_dir / "capture.json").write_bytes("\ufeff".encode() + (cap_dir / "capture.json").read_bytes())
    cap = read_capture(cap_dir)
    assert len(cap.reads) == len(lines) - 1 and cap.warnings == []


@pytest.mark.parametrize("stream", [False, True])
def test_pyarrow_blocks_give_the_careful_reads(tmp_path, monkeypatch, stream):
    """reads.csv in many small pyarrow blocks, streamed from the file or parsed at once:
    the codes unified across blocks (EPCs numbered by first appearance), every column as
    the careful path reads it."""
    import antspin.capture.csvtable as csvtable
    import antspin.capture.reader as reader

    folder = write_capture(tmp_path / "cap", S.capture(S.scene_2d()))
    monkeypatch.setattr(csvtable, "CSV_BLOCK_BYTES", 1 << 12)
    monkeypatch.setattr(csvtable, "STREAM_CSV_BYTES", 0 if stream else 1 << 40)
    blocks = (folder / "reads.csv").stat().st_size / csvtable.CSV_BLOCK_BYTES
    assert blocks > 20
    answered = []
    real = reader._fast_reads
    monkeypatch.setattr(reader, "_fast_reads", lambda *a: answered.append(real(*a)) or answered[-1])
    fast = read_capture(folder)
    assert answered and answered[0] is not None  # pyarrow read it
    taken = []
    monkeypatch.setattr(reader, "_fast_reads", lambda *a: taken.append(a) and None)
    careful = read_capture(folder)
    assert taken  # the careful path did run
    for name in ("t_s", "antenna", "epc", "rssi_dbm", "phase_rad", "doppler_hz", "channel_mhz"):
        a, b = getattr(fast.reads, name), getattr(careful.reads, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert fast.reads.epcs == careful.reads.epcs and fast.warnings == careful.warnings
