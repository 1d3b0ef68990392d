"""The import structure: no cycles, the engine never imports the app or a viewer, and
``import antspin`` stays light.

Imports are read statically (``ast``) from every module of ``antspin/`` and ``app/``:
``import x`` and ``from x import y`` (relative ones resolved; ``from pkg import mod`` is an
edge to the submodule ``pkg.mod``). An import at module level (class bodies, ``try`` and
``if`` blocks included) runs when the module is imported; one inside a function runs when
the function is called, so it is how a module defers a heavy or circular import. Imports
under ``if TYPE_CHECKING:`` never run and are left out. Dynamic imports
(``importlib.import_module``) are not seen.

The rules: no cycle among module-level imports; ``antspin`` imports ``app`` nowhere; and
``antspin`` imports no viewer (``rerun``, ``viser``) at module level. Cycles that appear
only once function-level imports are counted are allowed, and listed (``pytest -rA``
shows them) so that one can see which deferred import keeps a cycle open.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("antspin", "app")
VIEWERS = ("rerun", "viser")
HEAVY = ("scipy", "pandas", "pywt", "rerun", "viser")


@dataclass(frozen=True)
class Import:
    source: str  # the importing module
    target: str  # a module of antspin/ or app/, else the top-level name (numpy, rerun...)
    line: int
    deferred: bool  # inside a function: runs when the function is called


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Every module of `PACKAGES`, by dotted name (a package by its own name)."""
    out = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def imports_of(name: str, source: str, known: set[str], is_package: bool = False) -> list[Import]:
    """The imports that module ``name`` (its text ``source``) runs; ``known``: the modules
    an import can name (the longest known prefix of a dotted name is its target)."""
    package = name if is_package else name.rpartition(".")[0]
    found: list[Import] = []

    def target(dotted: str) -> str:
        parts = dotted.split(".")
        if parts[0] not in PACKAGES:
            return parts[0]
        while len(parts) > 1 and ".".join(parts) not in known:
            parts.pop()
        return ".".join(parts)

    def visit(node: ast.AST, deferred: bool) -> None:
        if isinstance(node, ast.Import):
            found.extend(Import(name, target(a.name), node.lineno, deferred) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                base = ".".join([*base, node.module] if node.module else base)
            else:
                base = node.module or ""
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append(Import(name, target(sub if sub in known else base), node.lineno,
                                    deferred))
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:  # (the body never runs)
                visit(child, deferred)
        else:
            inner = deferred or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            for child in ast.iter_child_nodes(node):
                visit(child, inner)

    visit(ast.parse(source), False)
    return found


def all_imports() -> list[Import]:
    files = module_files()
    known = set(files)
    out = []
    for name, path in files.items():
        out += imports_of(name, path.read_text(encoding="utf-8"), known,
                          is_package=path.name == "__init__.py")
    return out


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component that has one (Tarjan, then a
    shortest way back to the component's first module), each as [a, b, ..., a]."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(v: str) -> None:  # (recursive: the graph is a few hundred modules)
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            components.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            connect(v)
    out = []
    for component in components:
        inside, start = set(component), component[0]
        if len(component) == 1 and start not in edges.get(start, ()):
            continue
        previous: dict[str, str] = {}
        frontier = [start]
        while frontier and start not in previous:
            nxt = []
            for v in frontier:
                for w in sorted(edges.get(v, ())):
                    if w in inside and w not in previous:
                        previous[w] = v
                        nxt.append(w)
            frontier = nxt
        path = [start]
        while path[-1] != start or len(path) == 1:
            path.append(previous[path[-1]])
        out.append(path[::-1])
    return out


def _graph(imports: list[Import], deferred: bool) -> dict[str, set[str]]:
    internal = set(module_files())
    edges: dict[str, set[str]] = defaultdict(set)
    for i in imports:
        if i.target in internal and i.target != i.source and (deferred or not i.deferred):
            edges[i.source].add(i.target)
    return edges


def _show(cycle: list[str], imports: list[Import]) -> str:
    where = {(i.source, i.target): i for i in sorted(imports, key=lambda i: not i.deferred)}
    steps = []
    for a, b in zip(cycle, cycle[1:], strict=False):
        i = where[(a, b)]
        steps.append(f"  {a} -> {b}  ({module_files()[a].relative_to(ROOT)}:{i.line}"
                     f"{', in a function' if i.deferred else ''})")
    return "\n".join(steps)


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    return all_imports()


def test_the_walker_sees_relative_deferred_and_type_only_imports():
    known = {"antspin", "antspin.capture", "antspin.capture.reader", "antspin.scene", "app.cli"}
    source = (
        "import numpy as np\n"
        "from .. import scene, __version__\n"
        "from .reader import read_capture\n"
        "from . import reader\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    import app.cli\n"
        "class C:\n"
        "    import rerun\n"
        "def f():\n"
        "    import app.cli\n"
        "    from antspin.capture.reader import x\n")
    got = {(i.target, i.line, i.deferred)
           for i in imports_of("antspin.capture.writer", source, known)}
    assert got == {("numpy", 1, False), ("antspin.scene", 2, False), ("antspin", 2, False),
                   ("antspin.capture.reader", 3, False), ("antspin.capture.reader", 4, False),
                   ("typing", 5, False), ("rerun", 9, False), ("app.cli", 11, True),
                   ("antspin.capture.reader", 12, True)}
    # a package's own relative imports are from inside it
    got = {i.target for i in imports_of("antspin.capture", "from .reader import y", known, True)}
    assert got == {"antspin.capture.reader"}


def test_the_walker_reads_the_real_tree(imports):
    """Not vacuous: edges that are known to exist are found."""
    edges = {(i.source, i.target, i.deferred) for i in imports}
    assert ("antspin.capture.reader", "antspin.capture.csvtable", False) in edges
    assert ("antspin.capture.schema", "antspin", False) in edges  # from .. import __version__
    assert ("antspin", "antspin.methods", True) in edges  # antspin.locate's
    assert any(s.startswith("antspin.methods") and t == "antspin.geometry" and not d
               for s, t, d in edges)  # from .. import geometry as geo
    assert any(s == "app.cli" and t.startswith("antspin") for s, t, _ in edges)
    assert len(module_files()) > 50


def test_no_import_cycles(imports):
    found = cycles(_graph(imports, deferred=False))
    assert not found, "import cycles among module-level imports:\n" + "\n\n".join(
        _show(c, imports) for c in found)


def test_cycles_left_open_by_deferred_imports(imports):
    """Allowed, and listed: cycles that exist only through imports inside functions."""
    eager = {frozenset(c) for c in cycles(_graph(imports, deferred=False))}
    deferred = [c for c in cycles(_graph(imports, deferred=True)) if frozenset(c) not in eager]
    for c in deferred:
        print("a cycle closed only by a function-level import:\n" + _show(c, imports))
    assert all(c[0] == c[-1] for c in deferred)


def test_the_engine_never_imports_the_app(imports):
    bad = [i for i in imports if i.source.split(".")[0] == "antspin" and i.target.split(".")[0] == "app"]
    assert not bad, "antspin imports app:\n" + "\n".join(
        f"  {module_files()[i.source].relative_to(ROOT)}:{i.line} imports {i.target}" for i in bad)


def test_the_engine_imports_no_viewer_at_module_level(imports):
    bad = [i for i in imports if i.source.split(".")[0] == "antspin" and i.target in VIEWERS
           and not i.deferred]
    assert not bad, "antspin imports a viewer at module level:\n" + "\n".join(
        f"  {module_files()[i.source].relative_to(ROOT)}:{i.line} imports {i.target}" for i in bad)


@pytest.mark.parametrize("statement, heavy", [
    ("import antspin", HEAVY),
    ("from antspin.capture import Capture, CaptureError", ("pandas", *HEAVY)),
    # the command line's --help and `antspin methods` start at once: no engine loaded
    ("import app.cli, contextlib, io\n"
     "with contextlib.redirect_stdout(io.StringIO()): app.cli.main(['methods'])",
     ("numpy", "pandas", "pyarrow", *HEAVY)),
    ("import app.cli\napp.cli.build_parser().format_help()", ("numpy", "pandas", "pyarrow", *HEAVY)),
    # a capture on known planes is located without scipy (a quarter to a third of a second
    # to load): `paper`'s steps and `multichannel`'s (its Student t is antspin.robust's own)
    *[(f"from antspin.capture import read_capture\nfrom antspin.methods import get_method\n"
       f"get_method({m!r}).locate(read_capture('captures/paper-2d-sample'))", ("scipy", "pandas"))
      for m in ("paper", "multichannel")],
    # `fused` solves with scipy.optimize, but never loads scipy.stats (another 0.3 s)
    ("from antspin.capture import read_capture\nfrom antspin.methods import get_method\n"
     "get_method('fused').locate(read_capture('captures/paper-3d-sample'))", ("scipy.stats", "pandas")),
])
def test_light_imports(statement, heavy):
    """What ``statement`` imports, in a fresh interpreter: none of ``heavy``."""
    code = f"{statement}\nimport sys\nprint(' '.join(sorted(set({list(heavy)!r}) & set(sys.modules))))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.split()
    assert not out, f"{statement!r} imports {out}"
