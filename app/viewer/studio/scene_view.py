"""The 3-D scene the studio draws: shelves, antennas with their beam, tags (truth, references,
located, failed, implausible), error lines, bearing rays, read flashes."""

from __future__ import annotations

import math

import numpy as np

from antspin.estimate import TagEstimate

from .. import model
from ..meshes import Mesh, icosphere, part, quat_xyzw, quats_xyzw, shelf_mesh, stand_mesh, tag_rotations, trs


def _wxyz_yaw(az: float) -> tuple[float, float, float, float]:
    return (math.cos(az / 2), 0.0, 0.0, math.sin(az / 2))


def _wxyz(rot: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = quat_xyzw(rot)
    return (float(w), float(x), float(y), float(z))


def _hex(rgb) -> str:
    r, g, b = (int(c) for c in rgb[:3])
    return f"#{r:02x}{g:02x}{b:02x}"


class SceneView:
    """Owns ``nodes`` (every scene node by name) and ``picks`` (batched node -> EPC per instance)."""

    def _add_mesh(self, name: str, mesh: Mesh, **kw) -> list:
        """A multi-coloured `Mesh` as one Viser mesh per colour, under ``name``."""
        handles = []
        colours = np.unique(mesh.colors, axis=0)
        for k, c in enumerate(colours):
            sel = np.all(mesh.colors[mesh.faces[:, 0]] == c, axis=1)
            faces = mesh.faces[sel]
            used, inverse = np.unique(faces, return_inverse=True)
            handles.append(self.server.scene.add_mesh_simple(
                f"{name}/c{k}", mesh.vertices[used], inverse.reshape(-1, 3).astype(np.uint32),
                color=tuple(int(v) for v in c), flat_shading=False, **kw))
        return handles

    def _remove(self, prefix: str) -> None:
        """Remove the nodes under ``prefix`` (Viser removes a node's children with it)."""
        names = sorted(n for n in self.nodes if n == prefix or n.startswith(prefix + "/"))
        removed: list[str] = []
        for name in names:
            node = self.nodes.pop(name)
            if not any(name.startswith(r + "/") for r in removed):
                node.remove()
                removed.append(name)
        for name in [n for n in self.picks if n == prefix or n.startswith(prefix + "/")]:
            self.picks.pop(name)

    def draw_scene(self) -> None:
        """Shelves, antennas (stand, turntable, rotor with panel and beam), references, truth."""
        scene, s = self.scene, self.server.scene
        for prefix in ("/shelves", "/antennas", "/tags", "/labels", "/selection", "/rays", "/errors"):
            self._remove(prefix)
        self.show_gizmos(False)
        for shelf in scene.shelves:
            name = f"/shelves/{shelf.id}"
            self.nodes[name] = s.add_frame(name, show_axes=False, visible=self.layers["shelves"])
            self._add_mesh(name, shelf_mesh(shelf))
        lobe_len = model.lobe_length_m(scene)
        for ant in scene.antennas:
            base = f"/antennas/{ant.id}"
            self.nodes[base] = s.add_frame(base, show_axes=False, position=tuple(ant.position_m))
            self._add_mesh(f"{base}/stand", stand_mesh(float(ant.position_m[2])))
            self._add_mesh(f"{base}/turntable", part("turntable"))
            spin = next((sp for sp in scene.spins if sp.antenna == ant.id), None)
            az0 = spin.start_azimuth_rad if spin else 0.0
            self.nodes[f"{base}/rotor"] = s.add_frame(f"{base}/rotor", show_axes=False, wxyz=_wxyz_yaw(az0))
            self._add_mesh(f"{base}/rotor/platter", part("rotor"))
            pose = trs((ant.arm_m, 0, 0), pitch_rad=-ant.tilt_rad)
            s.add_frame(f"{base}/rotor/panel", show_axes=False, position=tuple(pose[:3, 3]),
                        wxyz=_wxyz(pose[:3, :3]))
            self._add_mesh(f"{base}/rotor/panel/body", part("antenna"))
            v, f = model.beam_lobe(model.beamwidth_rad(ant), lobe_len)
            self.nodes[f"{base}/rotor/panel/beam"] = s.add_mesh_simple(
                f"{base}/rotor/panel/beam", v, f, color=model.BEAM, opacity=0.28, side="double",
                cast_shadow=False, receive_shadow=False, visible=self.layers["beam"])
            self.nodes[f"/labels/antenna/{ant.id}"] = s.add_label(
                f"/labels/antenna/{ant.id}", f"antenna {ant.id}",
                position=tuple(ant.position_m + [0, 0, 0.22]), visible=self.layers["labels"],
                anchor="bottom-center")
        refs = [t for t in scene.references if t.position_m is not None]
        names = model.tag_names(scene)
        if refs:
            pos = np.array([t.position_m for t in refs])
            self._batched("/tags/references", icosphere(0.028), pos, [t.epc for t in refs],
                          np.tile(model.REFERENCE, (len(refs), 1)))
            for t in refs:
                self.nodes[f"/labels/ref/{t.epc}"] = s.add_label(
                    f"/labels/ref/{t.epc}", f"ref {names[t.epc]}",
                    position=tuple(t.position_m + [0, 0, 0.05]), visible=self.layers["labels"],
                    anchor="bottom-center")
        targets = [t for t in scene.targets if t.position_m is not None]
        if targets:
            pos = np.array([t.position_m for t in targets])
            normals = model.tag_normals(scene, targets, pos)
            wxyz = quats_xyzw(tag_rotations(normals))[:, [3, 0, 1, 2]]
            tag = part("tag")
            self._batched("/tags/truth", Mesh(tag.vertices, tag.faces, tag.normals, tag.colors),
                          pos + 0.005 * normals, [t.epc for t in targets],
                          np.tile(model.TRUTH, (len(targets), 1)), wxyz=wxyz, visible=self.layers["truth"])
        eye, target = model.camera_pose(scene, zoom=1.15)
        self.server.initial_camera.position = tuple(float(v) for v in eye)
        self.server.initial_camera.look_at = tuple(float(v) for v in target)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            client.camera.position, client.camera.look_at = tuple(eye), tuple(target)
        if self.g_edit.value:
            self.show_gizmos(True)

    def _batched(self, name: str, mesh: Mesh, positions: np.ndarray, epcs: list[str], colors: np.ndarray,
                 wxyz: np.ndarray | None = None, visible: bool = True, material: str = "standard"):
        n = len(epcs)
        handle = self.server.scene.add_batched_meshes_simple(
            name, mesh.vertices, mesh.faces,
            batched_wxyzs=wxyz if wxyz is not None else np.tile([1.0, 0, 0, 0], (n, 1)),
            batched_positions=np.asarray(positions, dtype=np.float32),
            batched_colors=np.asarray(colors, dtype=np.uint8), visible=visible, material=material)
        self.nodes[name] = handle
        self.picks[name] = list(epcs)

        @handle.on_click
        def _(event, name=name) -> None:
            self.on_pick(name, event.instance_index)

        return handle

    def draw_estimates(self) -> None:
        """Located tags (clickable, coloured by quality), failed tags, error lines, bearing rays."""
        for prefix in ("/tags/located", "/tags/failed", "/tags/implausible", "/labels/implausible", "/errors",
                       "/rays", "/tags/uncertainty"):
            self._remove(prefix)
        est, s = self.estimates, self.server.scene
        if est is None or self.capture is None:
            return
        located = [t for t in est.tags if t.located]
        if located:
            self._batched("/tags/located", icosphere(0.038), np.array([t.position_m for t in located]),
                          [t.epc for t in located], np.array([model.quality_color(t) for t in located]))
        failed = [t for t in est.tags if not t.located and t.truth_m is not None]
        if failed:
            self._batched("/tags/failed", icosphere(0.02), np.array([t.truth_m for t in failed]),
                          [t.epc for t in failed], np.tile(model.QUALITY["failed"][0], (len(failed), 1)))
        err = [t for t in located if t.truth_m is not None]
        if err:
            pts = np.array([[t.truth_m, t.position_m] for t in err], dtype=np.float32)
            self.nodes["/errors"] = s.add_line_segments(
                "/errors", pts, np.tile(np.array(model.ERROR_LINE, np.uint8), (len(err), 2, 1)),
                thickness=2.5, thickness_units="screen", visible=self.layers["errors"])
        self._draw_implausible([t for t in located if t.implausible])
        self._draw_uncertainty([t for t in located if t.covariance_m2 is not None])
        rays = model.bearing_rays(self.capture, est, include_references=False)
        if rays.strips:
            pts = np.array(rays.strips, dtype=np.float32)
            self.nodes["/rays"] = s.add_line_segments(
                "/rays", pts, np.tile(np.array(model.RAY, np.uint8), (len(pts), 2, 1)),
                thickness=1.5, thickness_units="screen", visible=self.layers["rays"])

    def _draw_uncertainty(self, tags: list[TagEstimate]) -> None:
        """Every located tag's 95 % error ellipsoid (`model.ellipsoids_95`), see-through, as one
        mesh: a unit sphere scaled along each tag's principal axes."""
        if not tags:
            return
        unit = icosphere(1.0, subdivisions=1)
        half, axes = model.ellipsoids_95(tags)
        verts = np.einsum("nij,nj,vj->nvi", axes, half, unit.vertices) + np.array(
            [t.position_m for t in tags])[:, None, :]
        faces = (unit.faces[None, :, :] + unit.vertices.shape[0] * np.arange(len(tags))[:, None, None])
        self.nodes["/tags/uncertainty"] = self.server.scene.add_mesh_simple(
            "/tags/uncertainty", verts.reshape(-1, 3).astype(np.float32),
            faces.reshape(-1, 3).astype(np.uint32),
            color=(255, 255, 255), opacity=0.18, flat_shading=False, side="double", cast_shadow=False,
            receive_shadow=False, visible=self.layers.get("uncertainty", True))

    def _draw_implausible(self, tags: list[TagEstimate]) -> None:
        """A located tag where no tag can be stays where it was estimated, boxed in
        `model.IMPLAUSIBLE` and labelled with what is wrong; one below the floor also gets a
        line up to the floor (the floor is translucent, so it is seen through it)."""
        if not tags:
            return
        s, h = self.server.scene, model.IMPLAUSIBLE_HALF_M
        corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        segs = [[t.position_m + corners[a], t.position_m + corners[b]] for t in tags for a, b in edges]
        segs += [[t.position_m, [t.position_m[0], t.position_m[1], 0.0]] for t in tags
                 if "below_floor" in t.flags]
        pts = np.array(segs, dtype=np.float32)
        self.nodes["/tags/implausible"] = s.add_frame("/tags/implausible", show_axes=False)
        s.add_line_segments("/tags/implausible/outline", pts,
                            np.tile(np.array(model.IMPLAUSIBLE, np.uint8), (len(pts), 2, 1)),
                            thickness=2.5, thickness_units="screen")
        names = model.tag_names(self.capture.scene)
        for t in tags:
            name = f"/labels/implausible/{t.epc}"
            self.nodes[name] = s.add_label(name, f"{names.get(t.epc, t.epc)}: {model.implausible_label(t)}",
                                           position=tuple(t.position_m + [0, 0, h + 0.02]),
                                           anchor="bottom-center", visible=self.layers["labels"])

    def _flash_reads(self, rssi_by_epc: dict[str, float]) -> None:
        """Light up the tags read since the last frame, where they are, by their RSSI (a tag
        read faintly, off the beam, barely glows)."""
        from ..rerun_view import rssi_colors

        pos = {t.epc: t.position_m for t in self.scene.tags if t.position_m is not None}
        strongest = max(rssi_by_epc.values(), default=-np.inf)
        # Within 12 dB of the strongest read of the frame: the beam's footprint, not the
        # faint reads the back lobe and reflections give from everywhere.
        epcs = sorted(e for e in set(rssi_by_epc) & set(pos) if rssi_by_epc[e] >= strongest - 12.0)
        if not epcs:
            return
        pts = np.array([pos[e] for e in epcs], dtype=np.float32)
        cols = rssi_colors(np.array([rssi_by_epc[e] for e in epcs]), -70.0, -38.0)
        node = self.nodes.get("/reads")
        if node is None:
            self.nodes["/reads"] = self.server.scene.add_point_cloud(
                "/reads", pts, colors=cols, point_size=0.05, point_shape="circle")
        else:
            node.points, node.colors = pts, cols

    def set_azimuth(self, antenna_id: str, az_rad: float) -> None:
        node = self.nodes.get(f"/antennas/{antenna_id}/rotor")
        if node is not None:
            node.wxyz = _wxyz_yaw(az_rad)
