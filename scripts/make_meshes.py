"""Build the meshes the viewers draw and save them as assets/meshes/*.glb.

    python scripts/make_meshes.py [--out assets/meshes]

The geometry lives in ``app/viewer/meshes.py`` (`build_parts`); this script only writes
it, so the small .glb files in the repository can be regenerated after a change.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.viewer.meshes import ASSETS, part, save_parts  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ASSETS, help=f"output folder (default: {ASSETS})")
    args = p.parse_args(argv)
    for path in save_parts(args.out):
        m = part(path.stem) if args.out == ASSETS else None
        size = path.stat().st_size
        tris = f", {m.faces.shape[0]} triangles" if m is not None else ""
        print(f"{path} ({size / 1024:.1f} KiB{tris})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
