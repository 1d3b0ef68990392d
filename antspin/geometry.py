"""From bearings and distances to positions: Shen et al. 2019, §5.3 (Fig. 12), §5.5 (Eq. 15)
and §5.6 (Eq. 16–18), generalised from the paper's axes to the capture's world frame.

The paper's 2-D frame has the antenna at the origin at height H, the tag array on the
plane y = L and theta measured from the Y axis; in the world frame the array is any
`Plane` and theta is measured from the plane's normal as seen from the antenna. The 3-D
frame has antenna A at the origin and B at y = L'; here the local y axis runs from A to B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scene import Plane

UP = np.array([0.0, 0.0, 1.0])


def horizontal(azimuth_rad: float) -> np.ndarray:
    """Unit vector in the x-y plane at ``azimuth_rad``."""
    return np.array([math.cos(azimuth_rad), math.sin(azimuth_rad), 0.0])


@dataclass(frozen=True)
class PlaneFix:
    """A 2-D solution; ``short`` when the distance was shorter than the ray's reach (W)."""

    position_m: np.ndarray | None
    theta_rad: float
    short: bool = False
    reason: str | None = None


def plane_frame(origin_m: np.ndarray, plane: Plane) -> tuple[float, np.ndarray, np.ndarray]:
    """For a vertical plane: distance L from ``origin_m`` and the unit vectors of the paper's
    Y axis (horizontal, from the antenna towards the plane) and X axis (along the plane,
    so that X, Y, Z are right-handed... X = Y x Z)."""
    n = plane.normal
    signed = float(np.dot(plane.point_m - origin_m, n))
    y_axis = n * math.copysign(1.0, signed) if signed != 0 else n
    x_axis = np.array([y_axis[1], -y_axis[0], 0.0])  # Y x Z (np.cross's numbers, a tenth of its time)
    return abs(signed), y_axis, x_axis


def relative_incident_angle(bearing_rad: float, origin_m: np.ndarray, plane: Plane) -> float:
    """§5.3, Fig. 12: theta, the angle between the antenna's direction and the Y axis
    (the normal from the antenna to the tag plane). Positive towards +X (X = Y x Z), so
    the tag sits at X = L tan(theta) as in Eq. 15; |theta| >= 90 deg faces away."""
    _, y_axis, x_axis = plane_frame(origin_m, plane)
    u = horizontal(bearing_rad)
    return math.atan2(float(np.dot(u, x_axis)), float(np.dot(u, y_axis)))


def position_2d(theta_rad: float, plane_distance_m: float, distance_m: float, height_m: float,
                branch: str = "below") -> tuple[float, float, float]:
    """Eq. 15 in the paper's frame: (X_T, Y_T, Z_T) = (L tan theta, L, H - sqrt(d^2 - W^2)),
    with W = |L / cos theta| the horizontal reach. ``branch`` 'above' takes H + sqrt(...)
    (the paper puts every tag below the antenna). When d < W the square root is taken of 0:
    the nearest point, flagged by the caller."""
    w = abs(plane_distance_m / math.cos(theta_rad))
    dz = math.sqrt(max(distance_m**2 - w**2, 0.0))
    z = height_m - dz if branch == "below" else height_m + dz
    return plane_distance_m * math.tan(theta_rad), plane_distance_m, z


def locate_on_plane(origin_m: np.ndarray, bearing_rad: float, distance_m: float, plane: Plane,
                    branch: str = "below") -> PlaneFix:
    """Generalised Eq. 15: the point of ``plane`` in the vertical half-plane at
    ``bearing_rad`` through ``origin_m`` that lies ``distance_m`` from ``origin_m``.

    A vertical plane is Eq. 15 itself in the plane's own frame. A tilted or horizontal
    plane (tags on a table) meets the vertical half-plane in a line; the point on it at
    the distance is a quadratic's root, chosen by ``branch`` (below/above the antenna).
    """
    if plane.is_vertical:
        theta = relative_incident_angle(bearing_rad, origin_m, plane)
        if abs(theta) >= math.pi / 2 - 1e-6:
            return PlaneFix(None, theta, reason=f"bearing is {math.degrees(theta):.1f} deg from "
                            "the plane's normal: the ray never meets the plane")
        L, y_axis, x_axis = plane_frame(origin_m, plane)
        x, y, z = position_2d(theta, L, distance_m, float(origin_m[2]), branch)
        w = abs(L / math.cos(theta))
        p = origin_m + x * x_axis + y * y_axis
        p[2] = z
        return PlaneFix(p, theta, short=distance_m < w,
                        reason=(f"distance {distance_m:.3f} m is shorter than the horizontal "
                                f"reach {w:.3f} m; placed at the antenna's height")
                        if distance_m < w else None)
    # Points origin + rho*u + h*UP (rho >= 0) with n.(p - p0) = 0 and rho^2 + h^2 = d^2.
    u = horizontal(bearing_rad)
    n = plane.normal
    nu, nz = float(np.dot(n, u)), float(n[2])
    k = float(np.dot(n, plane.point_m - origin_m))  # nu*rho + nz*h = k
    # h = (k - nu*rho)/nz  ->  (1 + (nu/nz)^2) rho^2 - 2 k nu/nz^2 rho + (k/nz)^2 - d^2 = 0
    qa = 1.0 + (nu / nz) ** 2
    qb = -2.0 * k * nu / nz**2
    qc = (k / nz) ** 2 - distance_m**2
    disc = qb * qb - 4 * qa * qc
    short = disc < 0
    roots = np.array([(-qb - math.sqrt(max(disc, 0))) / (2 * qa),
                      (-qb + math.sqrt(max(disc, 0))) / (2 * qa)])
    roots = roots[roots >= 0]
    if roots.size == 0:
        return PlaneFix(None, math.nan, reason="the plane does not meet the bearing's half-plane "
                        "in front of the antenna")
    hs = (k - nu * roots) / nz
    pick = int(np.argmin(hs)) if branch == "below" else int(np.argmax(hs))
    p = origin_m + roots[pick] * u + hs[pick] * UP
    return PlaneFix(p, math.nan, short=short,
                    reason="distance too short to reach the plane; nearest point" if short else None)


# ---------------------------------------------------------------------------- 3-D (§5.6)


@dataclass(frozen=True)
class PairFrame:
    """The paper's 3-D frame: origin at antenna A, Y from A to B (length L'), Z up."""

    origin_m: np.ndarray
    x_axis: np.ndarray
    y_axis: np.ndarray
    z_axis: np.ndarray
    baseline_m: float

    @classmethod
    def between(cls, a_m: np.ndarray, b_m: np.ndarray) -> PairFrame:
        ab = b_m - a_m
        baseline = float(np.linalg.norm(ab))
        y = ab / baseline
        x = np.cross(y, UP)
        x /= np.linalg.norm(x)
        return cls(a_m, x, y, np.cross(x, y), baseline)

    def to_world(self, x: float, y: float, z: float) -> np.ndarray:
        return self.origin_m + x * self.x_axis + y * self.y_axis + z * self.z_axis

    def angle_from_baseline(self, bearing_rad: float, at_b: bool) -> float:
        """alpha of Eq. 18: angle of a bearing from the baseline (from B: towards A), positive
        towards +X."""
        u = horizontal(bearing_rad)
        along = float(np.dot(u, self.y_axis)) * (-1.0 if at_b else 1.0)
        return math.atan2(float(np.dot(u, self.x_axis)), along)


def intersect_bearings(a_m: np.ndarray, bearing_a_rad: float, b_m: np.ndarray,
                       bearing_b_rad: float, min_crossing_rad: float = math.radians(2.0)
                       ) -> np.ndarray | None:
    """§5.6 method 1 (AoA): where the two horizontal bearing rays cross, as (x, y).

    None when the rays cross behind either antenna, or at less than ``min_crossing_rad``
    (a tag in line with both antennas: the crossing point is then arbitrarily sensitive
    to the bearings, 1 deg of bearing error moving it by metres).
    """
    ua, ub = horizontal(bearing_a_rad)[:2], horizontal(bearing_b_rad)[:2]
    m = np.column_stack([ua, -ub])
    if abs(np.linalg.det(m)) < math.sin(min_crossing_rad):  # det = sin(crossing angle)
        return None
    s, t = np.linalg.solve(m, (b_m - a_m)[:2])
    if s < 0 or t < 0:
        return None
    return a_m[:2] + s * ua


def height_from_distance(xy_m: np.ndarray, antenna_m: np.ndarray, distance_m: float,
                         branch: str = "below") -> tuple[float, bool]:
    """Z from a horizontal position and a slant distance (Pythagoras, as in Eq. 15):
    Z = H -/+ sqrt(d^2 - W^2). Returns (z, short) where short means d < W."""
    w = float(np.linalg.norm(xy_m - antenna_m[:2]))
    dz = math.sqrt(max(distance_m**2 - w**2, 0.0))
    return (float(antenna_m[2]) - dz if branch == "below" else float(antenna_m[2]) + dz,
            distance_m < w)


def sphere_loop(d1_m: float, d2_m: float, baseline_m: float) -> tuple[float, float]:
    """Eq. 16–17: the circle where spheres of radius d1 (about A) and d2 (about B, at
    y = L') meet: its plane y = (d1^2 - d2^2 + L'^2) / 2L' and radius r = sqrt(d1^2 - y^2).
    r is 0 when the spheres do not meet (the nearest point on the baseline)."""
    y = (d1_m**2 - d2_m**2 + baseline_m**2) / (2.0 * baseline_m)
    return y, math.sqrt(max(d1_m**2 - y**2, 0.0))


def eq18_x(d1_m: float, d2_m: float, loop_radius_m: float, alpha1_rad: float,
           alpha2_rad: float, y_loop_m: float | None = None, baseline_m: float | None = None) -> float:
    """Eq. 18: X_T = [sqrt(d1^2 - r^2) tan(alpha1) + sqrt(d2^2 - r^2) tan(alpha2)] / 2, the
    mean of the two antennas' bearings projected onto the loop's plane.

    sqrt(d1^2 - r^2) is |y| and sqrt(d2^2 - r^2) is |L' - y|: the paper's tags lie between
    the antennas, where both are positive. Given ``y_loop_m`` and ``baseline_m`` the signed
    lengths are used, so a tag beyond A or B is placed right too."""
    r2 = loop_radius_m**2
    along1 = math.sqrt(max(d1_m**2 - r2, 0.0))
    along2 = math.sqrt(max(d2_m**2 - r2, 0.0))
    if y_loop_m is not None and baseline_m is not None:
        along1 = math.copysign(along1, y_loop_m)
        along2 = math.copysign(along2, baseline_m - y_loop_m)
    return (along1 * math.tan(alpha1_rad) + along2 * math.tan(alpha2_rad)) / 2.0


def z_on_loop(x_m: float, loop_radius_m: float, branch: str = "below") -> tuple[float, bool]:
    """Eq. 17's loop x^2 + (z - H)^2 = r^2 solved for z - H: G1 (below, the paper's choice)
    or G2 (above). Returns (z - H, short) where short means |x| > r."""
    dz = math.sqrt(max(loop_radius_m**2 - x_m**2, 0.0))
    return (-dz if branch == "below" else dz), abs(x_m) > loop_radius_m


__all__ = ["PairFrame", "PlaneFix", "eq18_x", "height_from_distance", "horizontal",
           "intersect_bearings", "locate_on_plane", "plane_frame", "position_2d",
           "relative_incident_angle", "sphere_loop", "z_on_loop"]
