"""The command line as a user runs it: table, JSON, CSV, exit codes."""

import csv
import json
import subprocess
import sys

import pytest
import synthetic as S

from antspin.capture import write_capture
from antspin.methods import DEFAULT_METHOD
from app.cli import main


@pytest.fixture(scope="module")
def cap(tmp_path_factory):
    return write_capture(tmp_path_factory.mktemp("cli") / "cap", S.capture(S.scene_2d(side_tags=True)))


def test_locate_defaults_to_fused(cap, tmp_path, capsys):
    assert main(["locate", str(cap), "--json", str(tmp_path / "e.json")]) == 0
    assert "27 located, 0 not located" in capsys.readouterr().out
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["method"] == DEFAULT_METHOD == "fused"
    assert all(0.0 <= t["quality"] <= 1.0 for t in doc["tags"])


def test_locate_prints_table_and_writes_json_and_csv(cap, tmp_path, capsys):
    # the synthetic world is the paper's own model (RSSI a function of distance only), so
    # the paper's method recovers it exactly
    assert main(["locate", str(cap), "--method", "paper", "--json", str(tmp_path / "e.json"), "--csv",
                 str(tmp_path / "e.csv")]) == 0
    out = capsys.readouterr().out
    assert "EPC" in out and "err cm" in out and "27 located, 0 not located" in out
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["format"] == "antspin-estimates" and doc["version"] == 1 and doc["method"] == "paper"
    targets = [t.epc for t in S.scene_2d(side_tags=True).targets]
    epcs = [t["epc"] for t in doc["tags"]]
    assert sorted(epcs) == sorted(targets) and len(set(epcs)) == len(epcs)
    t0 = doc["tags"][0]
    assert set(t0["spins"]["A1"]) >= {"bearing_deg", "distance_m", "peak_t"}
    assert t0["error_m"] < 0.01 and doc["summary"]["mean_error_m"] < 0.01
    rows = list(csv.DictReader(open(tmp_path / "e.csv")))
    assert len(rows) == len(targets) and float(rows[0]["error_m"]) < 0.01


def test_locate_json_to_stdout_is_pure_json(cap):
    out = subprocess.run([sys.executable, "-m", "app.cli", "locate", str(cap), "--json", "-",
                          "--method", "wang"], capture_output=True, text=True, check=True).stdout
    doc = json.loads(out)
    assert doc["method"] == "wang" and len(doc["tags"]) == 27


def test_bad_capture_exits_2_with_one_line(cap, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "capture.json").write_text((cap / "capture.json").read_text())
    (bad / "reads.csv").write_text("t,antenna,epc,rssi_dbm,phase_rad,doppler_hz,channel_mhz\n"
                                   "10,A,E28011606000020000000002,loud,,,\n")
    r = subprocess.run([sys.executable, "-m", "app.cli", "locate", str(bad)], capture_output=True,
                       text=True)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().count("\n") == 0
    assert "reads.csv line 2, field rssi_dbm: 'loud' is not a number" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_method_exits_2(cap, capsys):
    with pytest.raises(SystemExit) as e:
        main(["locate", str(cap), "--method", "magic"])
    assert e.value.code == 2


def test_methods_lists_registry(capsys):
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    assert "paper-3d-sphere" in out and "wang" in out


def test_estimates_json_is_strict(cap, tmp_path):
    import math as _math

    from antspin.capture import read_capture
    from antspin.methods import get_method

    est = get_method("paper", max_distance_m=_math.inf).locate(read_capture(cap))
    est.write_json(tmp_path / "e.json")  # allow_nan=False: would raise on inf/NaN
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["options"]["max_distance_m"] is None


def _assert_columns_line_up(table: str) -> int:
    """Every row's cells sit in the columns the dashed rule marks: each word of a row lies
    inside one column, each column of a data row holds at most one word, and the two
    spaces between columns are blank on every row (same offsets). Returns the columns."""
    import re

    lines = table.splitlines()
    rule = lines[1]
    assert set(rule) <= {"-", " "}
    spans = [(m.start(), m.end()) for m in re.finditer(r"-+", rule)]
    rows = lines[2:lines.index("")]
    assert rows
    for n, line in enumerate([lines[0], *rows]):
        assert len(line) <= spans[-1][1], line
        for gap_start, gap_end in zip([e for _, e in spans[:-1]], [s for s, _ in spans[1:]], strict=True):
            assert line[gap_start:gap_end].strip() == "", (line, gap_start)
        words = [(m.start(), m.end()) for m in re.finditer(r"\S+", line)]
        per_column = [sum(a <= ws and we <= b for ws, we in words) for a, b in spans]
        assert sum(per_column) == len(words), line  # no word crosses a column's edge
        if n:  # a data row: one value per cell
            assert max(per_column) <= 1, line
    return len(spans)


def test_locate_table_lines_up_for_one_and_two_spins():
    import dataclasses
    from pathlib import Path

    from antspin.capture import read_capture
    from antspin.methods import get_method
    from app.cli import format_table

    root = Path(__file__).resolve().parents[1] / "captures"
    two = read_capture(root / "paper-3d-sample")
    assert len(two.scene.spins) == 2
    est = get_method("paper").locate(two)
    table = format_table(est)
    header = table.splitlines()[0]
    assert "A1 bearing deg" in header and "B1 bearing deg" in header and "B1 dist cm" in header
    assert _assert_columns_line_up(table) == 5 + 2 * 2 + 2
    # a tag seen by one spin only leaves the other spin's cells blank, in their columns
    t0 = est.tags[0]
    one_missing = dataclasses.replace(t0, spins={k: v for k, v in t0.spins.items() if k != "A1"})
    _assert_columns_line_up(format_table(dataclasses.replace(est, tags=[one_missing, *est.tags[1:]])))
    one = read_capture(root / "paper-2d-sample")
    assert _assert_columns_line_up(format_table(get_method("paper").locate(one))) == 5 + 2 + 2
