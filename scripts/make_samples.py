"""Regenerate the sample captures under captures/ from the scenes in assets/scenes/.

    python scripts/make_samples.py        (or: make samples)

Each sample is one simulated spin with a fixed seed, so the files only change when the
simulator or a scene does.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from antspin.sim import load_scene, simulate_to

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = {  # capture name: (scene, seed)
    "paper-2d-sample": ("paper-2d", 1),
    "paper-3d-sample": ("paper-3d", 1),
    "wang-room-sample": ("wang-room", 1),
}


def main() -> None:
    for name, (scene_name, seed) in SAMPLES.items():
        scene, params = load_scene(ROOT / "assets" / "scenes" / f"{scene_name}.json")
        out = ROOT / "captures" / name
        shutil.rmtree(out, ignore_errors=True)
        simulate_to(out, scene, params, seed=seed)
        size_kb = sum(f.stat().st_size for f in out.iterdir()) / 1024
        print(f"{out.relative_to(ROOT)}: {scene_name}, seed {seed}, {size_kb:.0f} kB")


if __name__ == "__main__":
    main()
