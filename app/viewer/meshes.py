"""Meshes the viewers draw: turntable, antenna panel, stand, shelf parts, tag.

The parts are built with trimesh by `build_parts` (``scripts/make_meshes.py`` saves them as
``assets/meshes/*.glb``); the viewers load the .glb files (`part`) and fall back to building
them when a file is missing. Each part is in its own frame, in metres:

- ``antenna``: a 26 x 26 cm panel, boresight +x, centred on its phase centre.
- ``rotor``: the turntable's platter (with an orange index mark on +x) and the post that
  holds the panel; rotates with the antenna. Origin on the spin axis at phase-centre height.
- ``turntable``: the motor housing under the platter (static), same origin.
- ``stand``: a unit-height pole (z 0..1) scaled to the floor; ``stand_base``: its feet.
- ``shelf_board`` / ``shelf_side``: unit boxes (centred, 1 m each way) scaled per shelf.
- ``tag``: a 9.5 x 2.5 cm inlay, face normal +x, long side along y.

`shelf_mesh` assembles a shelf from the scene's ``shelves`` entry: a board at every
``layers_z`` (relative to the shelf's bottom) and a side panel at both ends.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "meshes"

# Colours (sRGB 0-255) of the parts.
WOOD = (201, 164, 118)
WOOD_EDGE = (168, 128, 86)
STEEL = (112, 120, 132)
DARK = (52, 55, 62)
ALU = (176, 182, 190)
RADOME = (236, 238, 240)
ORANGE = (255, 140, 30)
LABEL = (246, 246, 240)
COPPER = (196, 120, 60)

BOARD_T_M = 0.018  # shelf board thickness
SIDE_T_M = 0.02  # side panel thickness
HOUSING_TOP_M = -0.20  # turntable housing top, below the phase centre
PLATTER_TOP_M = -0.188


@dataclass(frozen=True)
class Mesh:
    """Triangles with per-vertex normals and colours (what Rerun's Mesh3D and Viser take)."""

    vertices: np.ndarray  # (n, 3) float32
    faces: np.ndarray  # (m, 3) uint32
    normals: np.ndarray  # (n, 3) float32
    colors: np.ndarray  # (n, 3) uint8

    def transformed(self, matrix: np.ndarray) -> Mesh:
        """Apply a 4x4 affine transform (normals by its inverse transpose)."""
        m = np.asarray(matrix, dtype=float)
        v = self.vertices @ m[:3, :3].T + m[:3, 3]
        n = self.normals @ np.linalg.inv(m[:3, :3])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return Mesh(v.astype(np.float32), self.faces, n.astype(np.float32), self.colors)

    def recoloured(self, color) -> Mesh:
        return Mesh(self.vertices, self.faces, self.normals,
                    np.broadcast_to(np.asarray(color, dtype=np.uint8), self.colors.shape).copy())

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        meshes = [m for m in meshes if m.faces.size]
        if not meshes:
            return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32),
                        np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
        offsets = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
        return Mesh(np.concatenate([m.vertices for m in meshes]),
                    np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]).astype(
                        np.uint32),
                    np.concatenate([m.normals for m in meshes]),
                    np.concatenate([m.colors for m in meshes]))


def trs(translation=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, scale=(1.0, 1.0, 1.0),
        pitch_rad: float = 0.0) -> np.ndarray:
    """4x4 matrix: scale, then pitch about y (positive tilts +x down), then yaw about z, then move."""
    s = np.diag([*np.broadcast_to(np.asarray(scale, dtype=float), 3), 1.0])
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    pitch = np.array([[cp, 0, sp, 0], [0, 1, 0, 0], [-sp, 0, cp, 0], [0, 0, 0, 1]], dtype=float)
    c, si = math.cos(yaw_rad), math.sin(yaw_rad)
    yaw = np.array([[c, -si, 0, 0], [si, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    m = yaw @ pitch @ s
    m[:3, 3] = translation
    return m


# ---------------------------------------------------------------------------- building (trimesh)


def _coloured(mesh, color, flat: bool = True):
    """A trimesh with one colour; ``flat`` unmerges vertices so boxes shade with hard edges."""
    import trimesh

    mesh = mesh.copy()
    if flat:
        mesh.unmerge_vertices()
    rgba = np.tile([*color, 255], (len(mesh.vertices), 1))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
    return mesh


def _box(size, center, color):
    import trimesh

    return _coloured(trimesh.creation.box(extents=size, transform=trimesh.transformations.translation_matrix(
        center)), color)


def _cylinder(radius, z0, z1, color, center_xy=(0.0, 0.0), sections=48, axis="z"):
    import trimesh

    h = z1 - z0
    m = trimesh.creation.cylinder(radius=radius, height=h, sections=sections)
    if axis == "x":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
        m.apply_translation([z0 + h / 2, *center_xy])
    else:
        m.apply_translation([*center_xy, z0 + h / 2])
    c = _coloured(m, color, flat=False)
    return c


def _prism(points_xy, z0, z1, color):
    """A vertical prism over a convex polygon (counter-clockwise), without shapely."""
    import trimesh

    p = np.asarray(points_xy, dtype=float)
    n = len(p)
    v = np.concatenate([np.c_[p, np.full(n, z0)], np.c_[p, np.full(n, z1)]])
    faces = [[0, k + 1, k] for k in range(1, n - 1)] + [[n, n + k, n + k + 1] for k in range(1, n - 1)]
    for k in range(n):
        j = (k + 1) % n
        faces += [[k, j, n + j], [k, n + j, n + k]]
    return _coloured(trimesh.Trimesh(v, np.array(faces), process=False), color)


def build_parts() -> dict:
    """Every part as a trimesh.Trimesh (vertex colours), by name."""
    import trimesh

    parts = {}
    # Antenna panel: dark back shell, white radome front, N connector behind.
    parts["antenna"] = trimesh.util.concatenate([
        _box((0.030, 0.260, 0.260), (-0.005, 0, 0), DARK),
        _box((0.012, 0.246, 0.246), (0.016, 0, 0), RADOME),
        _cylinder(0.009, -0.045, -0.020, ALU, axis="x", sections=24),
        _box((0.006, 0.08, 0.05), (-0.023, 0, 0.0), DARK),
    ])
    # Rotor: platter + orange index arrow pointing at +x (boresight) + post under the panel.
    parts["rotor"] = trimesh.util.concatenate([
        _cylinder(0.150, HOUSING_TOP_M, PLATTER_TOP_M, ALU, sections=64),
        _cylinder(0.018, PLATTER_TOP_M, -0.125, DARK, sections=24),
        _box((0.05, 0.10, 0.012), (-0.005, 0, -0.131), DARK),
        _prism([(0.150, 0.0), (0.090, 0.030), (0.090, -0.030)], PLATTER_TOP_M, PLATTER_TOP_M + 0.004,
               ORANGE),
    ])
    # Static housing with a dark top ring.
    parts["turntable"] = trimesh.util.concatenate([
        _cylinder(0.120, -0.270, HOUSING_TOP_M - 0.004, DARK, sections=64),
        _cylinder(0.126, HOUSING_TOP_M - 0.004, HOUSING_TOP_M, STEEL, sections=64),
    ])
    parts["stand"] = _cylinder(0.022, 0.0, 1.0, STEEL, sections=24)
    feet = [_cylinder(0.06, 0.0, 0.03, DARK, sections=32)]
    for k in range(3):
        a = 2 * math.pi * k / 3
        leg = trimesh.creation.box(extents=(0.32, 0.03, 0.02))
        leg.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
        leg.apply_translation([0.16 * math.cos(a), 0.16 * math.sin(a), 0.01])
        feet.append(_coloured(leg, DARK))
    parts["stand_base"] = trimesh.util.concatenate(feet)
    parts["shelf_board"] = _box((1, 1, 1), (0, 0, 0), WOOD)
    parts["shelf_side"] = _box((1, 1, 1), (0, 0, 0), WOOD_EDGE)
    # Tag: white label, copper dipole arms and a chip, face +x.
    parts["tag"] = trimesh.util.concatenate([
        _box((0.0015, 0.095, 0.025), (0, 0, 0), LABEL),
        _box((0.0005, 0.040, 0.012), (0.001, -0.026, 0), COPPER),
        _box((0.0005, 0.040, 0.012), (0.001, 0.026, 0), COPPER),
        _box((0.0005, 0.012, 0.006), (0.001, 0, 0), COPPER),
    ])
    return parts


def save_parts(folder: Path = ASSETS) -> list[Path]:
    """Build every part and save it as ``folder/NAME.glb``."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, mesh in build_parts().items():
        path = folder / f"{name}.glb"
        mesh.export(path, file_type="glb")
        out.append(path)
    return out


# ---------------------------------------------------------------------------- loading


def _from_trimesh(mesh) -> Mesh:
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3] if hasattr(mesh.visual, "vertex_colors") \
        else np.full((len(mesh.vertices), 3), 200)
    return Mesh(np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32),
                np.asarray(mesh.vertex_normals, dtype=np.float32), colors.astype(np.uint8))


@functools.cache
def part(name: str) -> Mesh:
    """A part from ``assets/meshes/NAME.glb`` (built on the fly if the file is missing)."""
    import trimesh

    path = ASSETS / f"{name}.glb"
    if path.exists():
        loaded = trimesh.load(path, force="mesh", process=False)
    else:
        loaded = build_parts()[name]
    return _from_trimesh(loaded)


# ---------------------------------------------------------------------------- assemblies


def shelf_mesh(shelf) -> Mesh:
    """A shelf (`antspin.scene.Shelf`) in world coordinates: boards at ``layers_z_m`` + sides."""
    w, d, h = (float(v) for v in shelf.size_m)
    cx, cy, cz = (float(v) for v in shelf.center_m)
    bottom = cz - h / 2
    parts = []
    inner = max(w - 2 * SIDE_T_M, 0.01)
    layers = shelf.layers_z_m or (0.0, h)
    for z in layers:
        zc = min(max(float(z), BOARD_T_M / 2), h - BOARD_T_M / 2)
        parts.append(part("shelf_board").transformed(trs((0, 0, zc - h / 2), scale=(inner, d, BOARD_T_M))))
    for sx in (-1, 1):
        parts.append(part("shelf_side").transformed(
            trs((sx * (w - SIDE_T_M) / 2, 0, 0), scale=(SIDE_T_M, d, h))))
    # Two thin back rails so the shelf reads as a shelf from any side.
    for zr in (0.25 * h, 0.75 * h):
        parts.append(part("shelf_side").transformed(
            trs((0, d / 2 - 0.006, zr - h / 2), scale=(inner, 0.012, 0.03))))
    return Mesh.concat(parts).transformed(trs((cx, cy, bottom + h / 2), yaw_rad=shelf.yaw_rad))


def stand_mesh(height_m: float) -> Mesh:
    """The stand from the floor (z = -height_m in the antenna frame) up to the turntable housing."""
    pole = max(height_m - 0.27, 0.0)
    return Mesh.concat([
        part("stand").transformed(trs((0, 0, -height_m), scale=(1, 1, pole))),
        part("stand_base").transformed(trs((0, 0, -height_m))),
    ])


def tag_rotations(normals: np.ndarray) -> np.ndarray:
    """3x3 rotations taking the tag's face normal (+x) to each of (n, 3) ``normals``, long side
    horizontal: (n, 3, 3)."""
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    n = n / np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
    side = np.stack([-n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)  # z x n
    flat = np.linalg.norm(side, axis=1) < 1e-6
    side[flat] = (0.0, 1.0, 0.0)
    side /= np.linalg.norm(side, axis=1)[:, None]
    up = np.cross(n, side)
    return np.stack([n, side, up], axis=2)


def quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) of a 3x3 rotation matrix."""
    return quats_xyzw(np.asarray(rot, dtype=float)[None])[0]


def quats_xyzw(rots: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of (n, 3, 3) rotation matrices, each from the largest of the
    trace and the diagonal (Shepperd, J. Guidance and Control 1(3), 1978: the stable branch)."""
    m = np.asarray(rots, dtype=float).reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    tr = d0 + d1 + d2
    xy, yx, xz, zx, yz, zy = m[:, 0, 1], m[:, 1, 0], m[:, 0, 2], m[:, 2, 0], m[:, 1, 2], m[:, 2, 1]
    case = np.where(tr > 0, 0, np.where((d0 > d1) & (d0 > d2), 1, np.where(d1 > d2, 2, 3)))
    s = 2 * np.sqrt(np.maximum(np.choose(case, [tr + 1, 1 + d0 - d1 - d2, 1 + d1 - d0 - d2,
                                                1 + d2 - d0 - d1]), 1e-300))
    q = np.stack([
        np.choose(case, [(zy - yz) / s, 0.25 * s, (xy + yx) / s, (xz + zx) / s]),
        np.choose(case, [(xz - zx) / s, (xy + yx) / s, 0.25 * s, (yz + zy) / s]),
        np.choose(case, [(yx - xy) / s, (xz + zx) / s, (yz + zy) / s, 0.25 * s]),
        np.choose(case, [0.25 * s, (zy - yz) / s, (xz - zx) / s, (yx - xy) / s]),
    ], axis=1)
    return q / np.linalg.norm(q, axis=1)[:, None]


def icosphere(radius: float = 1.0, subdivisions: int = 2) -> Mesh:
    """A unit-ish sphere for tag markers (numpy only, no trimesh needed)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = v.shape[0] + inv.reshape(3, -1).T
        v = np.concatenate([v, (v[uniq[:, 0]] + v[uniq[:, 1]]) / 2])
        a, b, c = f.T
        ab, bc, ca = mid.T
        f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1), np.stack([c, ca, bc], 1),
                            np.stack([ab, bc, ca], 1)])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return Mesh((v * radius).astype(np.float32), f.astype(np.uint32), v.astype(np.float32),
                np.full(v.shape, 255, np.uint8))
