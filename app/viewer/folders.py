"""The folders the studio may read and write, and nothing else.

The studio is driven from a browser, so every path it is given is a stranger's text.
It opens and saves only under the folders it was started with (``antspin studio --data
DIR ...``; by default the project's ``captures/`` and ``assets/scenes/`` and a work folder).
It resolves symlinks and ``..`` before it checks, and it gives the same answer for a path
outside those folders as for a path that does not exist, so a prober learns nothing
about the rest of the disk.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def default_data() -> list[Path]:
    """The project's sample captures and scenes."""
    return [ROOT / "captures", ROOT / "assets" / "scenes"]


class AccessError(ValueError):
    """A path the studio will not open or write (outside its folders, or missing)."""


@dataclass(frozen=True)
class Folder:
    label: str  # what the dropdowns show before the path inside it
    path: Path  # resolved


class DataFolders:
    """Named, resolved folders. ``work`` is where saves and recordings go by default."""

    def __init__(self, folders: Iterable[Path], work: Path):
        self.folders: list[Folder] = []
        for p in [*folders, work]:
            p = Path(p).expanduser().resolve()
            if any(f.path == p for f in self.folders):
                continue
            label = p.name or str(p)
            n = sum(f.label == label or f.label.startswith(label + "-") for f in self.folders)
            self.folders.append(Folder(label if n == 0 else f"{label}-{n + 1}", p))
        self.work = next(f for f in self.folders if f.path == Path(work).expanduser().resolve())

    @classmethod
    def default(cls, data: Iterable[Path] | None = None, work: Path | None = None) -> DataFolders:
        return cls(list(data) if data else default_data(), work or Path.cwd() / "antspin-work")

    def describe(self) -> str:
        return ", ".join(f"{f.label} ({f.path})" for f in self.folders)

    def _refuse(self, text: str, doing: str) -> AccessError:
        names = ", ".join(f.label for f in self.folders)
        return AccessError(f"cannot {doing} {text!r}: not found in the studio's folders ({names}). "
                           f"Pick from the Open list, or start the studio with --data DIR")

    def _inside(self, p: Path) -> Folder | None:
        return next((f for f in self.folders if p == f.path or p.is_relative_to(f.path)), None)

    def _candidates(self, text: str) -> list[Path]:
        """Where ``text`` may point: absolute; ``label/rest``; or relative to each folder."""
        raw = Path(text).expanduser()
        if raw.is_absolute():
            return [raw]
        first, *rest = raw.parts or ("",)
        out = [f.path.joinpath(*rest) for f in self.folders if f.label == first]
        return out + [f.path / raw for f in self.folders]

    # -------------------------------------------------------------- the two questions

    def find(self, text: str | Path, doing: str = "open") -> Path:
        """An existing file or folder under one of the folders, resolved."""
        text = str(text).strip()
        if text:
            for c in self._candidates(text):
                p = c.resolve()
                if self._inside(p) is not None and p.exists():
                    return p
        raise self._refuse(text, doing)

    def target(self, text: str | Path, doing: str = "save to") -> Path:
        """A path to write under one of the folders (relative text goes to ``work``). Its
        parent folders are created; whether it already exists is the caller's question."""
        text = str(text).strip()
        if not text:
            raise AccessError(f"nothing to {doing}: type a file name (it goes under {self.work.label}/)")
        raw = Path(text).expanduser()
        if raw.is_absolute():
            cands = [raw]
        else:
            first, *rest = raw.parts
            cands = [f.path.joinpath(*rest) for f in self.folders if f.label == first and rest]
            cands.append(self.work.path / raw)
        p = cands[0].resolve()
        if self._inside(p) is None or p in {f.path for f in self.folders}:
            raise self._refuse(text, doing)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def shown(self, path: Path) -> str:
        """``label/inside`` for a path under a folder (the dropdowns' text)."""
        p = Path(path).resolve()
        f = self._inside(p)
        if f is None:
            return str(p)
        rel = p.relative_to(f.path)
        return f.label if str(rel) == "." else f"{f.label}/{rel.as_posix()}"

    # -------------------------------------------------------------- listings

    def captures(self) -> list[Path]:
        """Capture folders (with a capture.json) at most two levels down."""
        patterns = ("capture.json", "*/capture.json", "*/*/capture.json")
        found = {c.parent for f in self.folders for pat in patterns for c in f.path.glob(pat)}
        return sorted((p for p in found if self._inside(p.resolve()) is not None), key=self.shown)

    def scenes(self) -> list[Path]:
        """Scene files: .json directly in a folder that are not a capture's own files."""
        out = [p for f in self.folders for p in f.path.glob("*.json")
               if p.name != "capture.json" and not (p.parent / "capture.json").exists()
               and _looks_like_scene(p)]
        return sorted({p.resolve() for p in out if self._inside(p.resolve()) is not None}, key=self.shown)


def _looks_like_scene(path: Path) -> bool:
    """A scene declares its antennas (saved estimates and other JSON in the work folder do not)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return '"antennas"' in fh.read(1 << 20)
    except OSError:
        return False
