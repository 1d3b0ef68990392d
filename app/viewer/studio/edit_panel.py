"""The Edit panel: gizmos on the antennas and reference tags, and Re-run on the edited scene."""

from __future__ import annotations

import dataclasses

import numpy as np


class EditPanel:
    """Owns ``g_edit``, ``g_rerun`` and ``gizmos``."""

    def _build_edit_panel(self, gui) -> None:
        with gui.add_folder("Edit", expand_by_default=False):
            self.g_edit = gui.add_checkbox("Move antennas & references", False)
            self.g_rerun = gui.add_button("Re-run on the edited scene")
        self.g_edit.on_update(lambda e: self._safely(lambda: self.show_gizmos(e.target.value)))
        self.g_rerun.on_click(lambda e: self._safely(self.run_again))

    def show_gizmos(self, on: bool) -> None:
        self.gizmos.clear()
        self._remove("/gizmos")
        if not on or self.scene is None:
            return
        s = self.server.scene
        self.nodes["/gizmos"] = s.add_frame("/gizmos", show_axes=False)
        for ant in self.scene.antennas:
            gz = s.add_transform_controls(f"/gizmos/antenna/{ant.id}", scale=0.35, disable_rotations=True,
                                          position=tuple(ant.position_m), depth_test=False)
            gz.on_update(lambda e, a=ant.id: self._safely(lambda: self.move_antenna(a, e.target.position)))
            self.gizmos[f"antenna/{ant.id}"] = gz
        for ref in self.scene.references:
            if ref.position_m is None:
                continue
            gz = s.add_transform_controls(f"/gizmos/ref/{ref.epc}", scale=0.18, disable_rotations=True,
                                          position=tuple(ref.position_m), depth_test=False)
            gz.on_update(lambda e, r=ref.epc: self._safely(lambda: self.move_reference(r, e.target.position)))
            self.gizmos[f"ref/{ref.epc}"] = gz

    def move_antenna(self, antenna_id: str, position) -> None:
        """Put an antenna (its spin axis) elsewhere; `rerun` then simulates/locates again."""
        with self.lock:
            p = np.asarray(position, dtype=float)
            ants = [dataclasses.replace(a, position_m=p) if a.id == antenna_id else a
                    for a in self.scene.antennas]
            self.scene = dataclasses.replace(self.scene, antennas=ants)
            node = self.nodes.get(f"/antennas/{antenna_id}")
            if node is not None:
                node.position = tuple(p)
            self.g_summary.content = self._summary_text() + f"\n\nantenna {antenna_id} moved: press *Re-run*"
        self.layout_moved()

    def move_reference(self, epc: str, position) -> None:
        """Put a reference tag elsewhere (for a scene: physically; for a capture: its declared position)."""
        with self.lock:
            p = np.asarray(position, dtype=float)
            tags = [dataclasses.replace(t, position_m=p) if t.epc == epc else t for t in self.scene.tags]
            self.scene = dataclasses.replace(self.scene, tags=tags)
            refs = [t for t in self.scene.references if t.position_m is not None]
            node = self.nodes.get("/tags/references")
            if node is not None:
                node.batched_positions = np.array([t.position_m for t in refs], dtype=np.float32)
            lab = self.nodes.get(f"/labels/ref/{epc}")
            if lab is not None:
                lab.position = tuple(p + [0, 0, 0.05])
            self.g_summary.content = self._summary_text() + f"\n\nreference {epc[-4:]} moved: press *Re-run*"
        self.layout_moved()
