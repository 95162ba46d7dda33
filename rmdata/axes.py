"""The axis representation: PCA of a part's point cloud, and the paper's rotation formula.

Sign convention of ``part_from_points`` (deterministic, so that the same cloud always gives the same numbers):
the longitudinal axis points toward the side of its largest absolute world component being positive (e.g. a part
lying along y gets +y); the normal axis gets the same rule, except that a normal that is mostly vertical points up
(+z), so the normal of a table-top slab is [0, 0, 1]; the binormal is then longitudinal x normal, so that
(longitudinal, normal, binormal) is a right-handed frame.
Ties (|component| equal within 1e-9) are broken in x, y, z order.
"""

from __future__ import annotations

import numpy as np

from rmdata.errors import RmdataError
from rmdata.records import Part

MIN_POINTS = 4
# Eigenvalue ratio above which two PCA axes count as undetermined (a cube's faces give 1.0; a 4:3 box gives 0.56).
ISOTROPIC_RATIO = 0.8
# A gravity-aligned box replaces the PCA box when its volume is below this fraction of the PCA box's.
GRAVITY_BOX_GAIN = 0.8


def _box_volume(centered: np.ndarray, longitudinal: np.ndarray, normal: np.ndarray) -> float:
    frame = np.stack([longitudinal, np.cross(longitudinal, normal), normal])
    local = centered @ frame.T
    return float(np.prod(local.max(axis=0) - local.min(axis=0)))


class DegenerateCloudError(RmdataError, ValueError):
    """A point cloud from which no axes can be derived (too few points, NaN, all on one line)."""


def _canonical_sign(v: np.ndarray, prefer_up: bool = False) -> np.ndarray:
    if prefer_up and abs(v[2]) >= np.sqrt(0.5):
        return v if v[2] > 0 else -v
    a = np.abs(v)
    k = int(np.flatnonzero(a >= a.max() - 1e-9)[0])
    return v if v[k] > 0 else -v


def _min_area_rect_axis(centered: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Direction of the longer side of the smallest rectangle around the points projected on the plane ⟂ normal."""
    from scipy.spatial import ConvexHull, QhullError

    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    xy = centered @ np.stack([e1, e2], axis=1)
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        hull = xy
    best = None
    for i in range(len(hull)):
        edge = hull[(i + 1) % len(hull)] - hull[i]
        n = np.linalg.norm(edge)
        if n < 1e-12:
            continue
        u = edge / n
        v = np.array([-u[1], u[0]])
        a, b = hull @ u, hull @ v
        du, dv = a.max() - a.min(), b.max() - b.min()
        area = du * dv
        if best is None or area < best[0] - 1e-15:
            best = (area, u if du >= dv else v)
    d = best[1] if best is not None else np.array([1.0, 0.0])
    return d[0] * e1 + d[1] * e2


def part_from_points(name: str, points: np.ndarray, *, source: str = "points") -> Part:
    """PCA of an (N, 3) cloud into a Part: center, (l, w, h) extents and the three unit axes.

    ``center`` is the centre of the cloud's box in the PCA frame (not the mean, which is biased toward dense faces);
    l, w, h are the extents along longitudinal, binormal and normal. When PCA leaves the axes undetermined (the two
    largest eigenvalues within ``ISOTROPIC_RATIO``, as for a cube) the in-plane axes come from the minimum-area
    bounding rectangle, and when all three are, the normal is the world's up axis (parts rest under gravity).
    When a gravity-aligned box (normal = +z, in-plane axes from the footprint) encloses the points in less than
    ``GRAVITY_BOX_GAIN`` of the PCA box's volume — a camera's partial view of a box tilts PCA's axes — it is used.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DegenerateCloudError(f"part {name!r}: expected an (N, 3) point cloud, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise DegenerateCloudError(f"part {name!r}: the point cloud holds NaN or infinite values")
    if len(pts) < MIN_POINTS:
        raise DegenerateCloudError(f"part {name!r}: {len(pts)} points, at least {MIN_POINTS} are needed")
    mean = pts.mean(axis=0)
    centered = pts - mean
    cov = centered.T @ centered / len(pts)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    scale = max(float(evals[-1]), 1e-300)
    if evals[-1] <= 1e-14 or evals[1] / scale < 1e-10:
        raise DegenerateCloudError(
            f"part {name!r}: the points are {'all the same' if evals[-1] <= 1e-14 else 'collinear'}; "
            "no plane, so no normal axis")
    up = np.array([0.0, 0.0, 1.0])
    if evals[1] / scale > ISOTROPIC_RATIO:
        # The two largest eigenvalues are nearly equal (a cube, a square, a disc): PCA's in-plane axes are then
        # arbitrary, so keep the normal (gravity's when all three are nearly equal) and take the in-plane axes from
        # the minimum-area bounding rectangle, which follows the faces.
        normal = up if evals[0] / scale > ISOTROPIC_RATIO else _canonical_sign(evecs[:, 0], prefer_up=True)
        longitudinal = _canonical_sign(_min_area_rect_axis(centered, normal))
    else:
        longitudinal = _canonical_sign(evecs[:, 2])
        normal = _canonical_sign(evecs[:, 0], prefer_up=True)
    normal = normal - longitudinal * float(normal @ longitudinal)
    normal /= np.linalg.norm(normal)
    # A camera sees only the faces turned toward it: the PCA of a box's top and front faces tilts its axes toward the
    # camera. A gravity-aligned box (normal up, in-plane axes from the footprint's minimum-area rectangle) then fits
    # the points much tighter; take it when it does, so that a partly seen cube still gets its true faces.
    g_long = _canonical_sign(_min_area_rect_axis(centered, up))
    if _box_volume(centered, g_long, up) < GRAVITY_BOX_GAIN * _box_volume(centered, longitudinal, normal):
        longitudinal, normal = g_long, up.copy()
    binormal = np.cross(longitudinal, normal)
    frame = np.stack([longitudinal, binormal, normal])  # rows
    local = centered @ frame.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    center = mean + frame.T @ ((lo + hi) / 2)
    return Part(name=name, center=center, size=hi - lo, longitudinal=longitudinal, normal=normal,
                binormal=binormal, n_points=len(pts), source=source)


def part_from_box(name: str, points: np.ndarray, R: np.ndarray, source: str = "mesh") -> Part:
    """A Part from exact geometry: the box of ``points`` (world) in the frame ``R`` (columns: the object's axes), its
    axes ordered by extent. Ties (within 0.1 mm) keep x, y, z order for the longitudinal axis and prefer the most
    vertical axis as the normal, so that a cube or a ball resting on the table gets normal = up."""
    local = np.asarray(points, dtype=np.float64) @ R
    lo, hi = local.min(axis=0), local.max(axis=0)
    ext = hi - lo
    li = sorted(range(3), key=lambda k: (-round(ext[k], 4), k))[0]
    rest = [k for k in range(3) if k != li]
    ni = min(rest, key=lambda k: (round(ext[k], 4), -abs(R[2, k])))
    bi = next(k for k in rest if k != ni)
    lon = _canonical_sign(R[:, li])
    nor = _canonical_sign(R[:, ni], prefer_up=True)
    return Part(name, R @ ((lo + hi) / 2), [ext[li], ext[bi], ext[ni]], lon, nor, np.cross(lon, nor),
                n_points=len(local), source=source)


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"{what} has zero length")
    return v / n


def rotation_from_axes(l: np.ndarray, b: np.ndarray, l0: np.ndarray, b0: np.ndarray) -> np.ndarray:
    """The paper's formula R = l·l0ᵀ + b·b0ᵀ + (l×b)(l0×b0)ᵀ: the rotation that takes the gripper's initial
    longitudinal/binormal axes (l0, b0) to the target ones (l, b). All four must be unit and l ⟂ b, l0 ⟂ b0.
    """
    l, b, l0, b0 = (_unit(v, n) for v, n in ((l, "l"), (b, "b"), (l0, "l0"), (b0, "b0")))
    return np.outer(l, l0) + np.outer(b, b0) + np.outer(np.cross(l, b), np.cross(l0, b0))


def frame_from_axes(l: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrix whose columns are the gripper's local x, y, z in the world, for a gripper whose local z is the
    longitudinal (pointing) axis and local y the binormal (finger-opening) axis — the Panda TCP convention."""
    l, b = _unit(l, "l"), _unit(b, "b")
    return np.stack([np.cross(b, l), b, l], axis=1)


def axes_from_matrix(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``frame_from_axes``: (longitudinal, binormal) = (local z, local y) in the world."""
    R = np.asarray(R, dtype=np.float64)
    return R[:, 2].copy(), R[:, 1].copy()


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def matrix_to_euler_xyz(R: np.ndarray) -> np.ndarray:
    """Intrinsic XYZ Euler angles (radians; R = Rx·Ry·Rz), the form ManiSkill3's ``pd_ee_pose`` controller takes."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():
        # At gimbal lock scipy still returns angles that compose to R (it fixes the third at zero); only the
        # decomposition is not unique, which the controller does not care about.
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(R).as_euler("XYZ")


def angle_between_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
