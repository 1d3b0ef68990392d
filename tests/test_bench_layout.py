"""The benchmarks live in `app.bench` and import the viewers, never the reverse; `antspin
bench` still offers every bench."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
VIEWER = ROOT / "app" / "viewer"
BENCH_MODULES = ("app.bench", "app.accuracy", "app.stress")


def _imports(path: Path, root: Path = ROOT) -> set[str]:
    """Every module a source file under ``root`` imports (absolute names; relative ones
    resolved against its package), wherever the import statement sits."""
    package = ".".join(path.relative_to(root).with_suffix("").parts)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parent = ".".join(parts[:len(parts) - node.level + 1])
                base = f"{parent}.{base}" if base else parent
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _viewer_sources() -> list[Path]:
    return sorted(VIEWER.rglob("*.py"))


def test_the_viewer_modules_are_found():
    names = {p.name for p in _viewer_sources()}
    assert {"rerun_view.py", "rerun_log.py", "rerun_columns.py", "live.py", "cli.py"} <= names


@pytest.mark.parametrize("path", _viewer_sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_viewer_module_imports_a_bench(path):
    bad = sorted(m for m in _imports(path)
                 if any(m == b or m.startswith(b + ".") for b in BENCH_MODULES))
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_the_import_check_sees_relative_and_lazy_imports(tmp_path):
    """The check above would catch the old cycle (`from app.bench import ...` inside a function,
    `from ..bench import ...` at the top)."""
    probe = tmp_path / "app" / "viewer" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text("from ..bench import run\n\n\ndef f():\n    from app.accuracy import SCENES\n")
    assert {"app.bench", "app.bench.run", "app.accuracy"} <= _imports(probe, tmp_path)


def test_the_old_bench_modules_are_gone():
    for old in ("bench.py", "accuracy.py", "stress.py"):
        assert not (ROOT / "app" / old).exists()


def test_bench_help_lists_its_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["bench", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for what in ("throughput", "viewer", "accuracy", "stress", "plan", "all"):
        assert what in text


def test_antspin_bench_help_runs_as_a_command():
    out = subprocess.run([sys.executable, "-m", "app.cli", "bench", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "{throughput,viewer,accuracy,stress,plan,all}" in out.stdout
    out = subprocess.run([sys.executable, "-m", "app.bench", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "{throughput,viewer,accuracy,stress,plan,all}" in out.stdout


def test_importing_the_viewers_does_not_load_the_benches():
    code = ("import sys; import app.viewer.rerun_view, app.viewer.live, app.viewer.cli; "
            f"print(sorted(m for m in sys.modules if m.startswith({BENCH_MODULES!r})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
