"""The README's figures are what `scripts/readme_figures.py` writes from the committed
reports, so README and reports cannot drift apart (`make bench` rewrites both)."""

from __future__ import annotations

import importlib.util
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("readme_figures", ROOT / "scripts" / "readme_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


F = _script()


def sections(text: str) -> dict[str, str]:
    return {m[1]: m[2] for m in F.MARKER.finditer(text)}


def test_the_readme_figures_are_the_reports():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert set(sections(readme)) == set(F.SECTIONS)  # every section is marked, once
    written = F.render(readme, F.Reports(ROOT / "reports"))
    for name, text in sections(written).items():
        assert sections(readme)[name] == text, (
            f"README section '{name}' differs from reports/: run python scripts/readme_figures.py")
    assert written == readme


@pytest.fixture
def reports(tmp_path):
    only_md = shutil.ignore_patterns("*.png")
    return Path(shutil.copytree(ROOT / "reports", tmp_path / "reports", ignore=only_md))


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text(encoding="utf-8")
    assert text.count(old) >= 1, old
    path.write_text(text.replace(old, new), encoding="utf-8")


def test_a_changed_report_changes_the_readme(reports):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    # paper-2d's mean for ours, nominal, in the report's position table -> 9.9 cm
    row = next(line for line in (reports / "accuracy.md").read_text(encoding="utf-8").splitlines()
               if line.startswith("| paper-2d | `fused` |"))
    cells = row.split(" | ")
    p90 = cells[5]
    edit(reports / "accuracy.md", row, row.replace(f"| {cells[3]} |", "| 9.9 |", 1))
    wang = re.search(r"^\| locate `wang` \| [\d.]+ \|", (reports / "bench-throughput.md").read_text(
        encoding="utf-8"), re.M)[0]
    edit(reports / "bench-throughput.md", wang, "| locate `wang` | 1.234 |")
    new = sections(F.render(readme, F.Reports(reports)))
    old = sections(readme)
    assert new["accuracy"] != old["accuracy"] and f"**9.9 / {p90}**" in new["accuracy"]
    assert "| locate `wang` | 1.234 |" in new["speed"]
    assert new["sweeps"] == old["sweeps"] and new["ablation"] == old["ablation"]


def test_a_claim_the_numbers_no_longer_support_stops_the_script(reports):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    text = (reports / "accuracy.md").read_text(encoding="utf-8")
    speed = text.split("### speed", 1)[1]
    six = re.search(r"^\| 6 deg/s \| (\d+)/(\d+) \|", speed, re.M)
    edit(reports / "accuracy.md", six[0], f"| 6 deg/s | 179/{six[2]} |")
    with pytest.raises(F.ClaimBroken, match="no effect of speed"):
        F.render(readme, F.Reports(reports))


def test_markers_must_all_be_there_once():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    start, end = "<!-- figures:speed -->\n", "<!-- /figures:speed -->"
    without = readme.replace(start, "").replace(end, "")
    with pytest.raises(ValueError, match="missing \\['speed'\\]"):
        F.render(without, F.Reports(ROOT / "reports"))
    with pytest.raises(ValueError, match="unknown \\['nope'\\]"):
        F.render(readme + "<!-- figures:nope -->\n<!-- /figures:nope -->\n", F.Reports(ROOT / "reports"))
