"""Small scenes cut from the bundled ones, for the tests that simulate or plan them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from antspin.sim import load_scene

PAPER_2D = Path(__file__).resolve().parents[1] / "assets" / "scenes" / "paper-2d.json"


def front_shelf(n_targets: int = 12):
    """paper-2d's front shelf alone: its two diagonal references and ``n_targets`` targets,
    with the scene's simulation parameters."""
    scene, params = load_scene(PAPER_2D)
    targets = [t for t in scene.targets if t.plane == "front"][:n_targets]
    refs = [t for t in scene.references if t.plane == "front"]
    return dataclasses.replace(scene, tags=refs + targets, planes=[scene.plane("front")]), params
