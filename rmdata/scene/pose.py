"""Pose algebra of the axis representation: the paper's rotation formula R = l·l0ᵀ + b·b0ᵀ + (l×b)(l0×b0)ᵀ, the
gripper frame from its (longitudinal, binormal) axes and back, quaternions and Euler angles (scipy's ``Rotation``),
and angles between rotations and directions. Units: unit vectors in the task's world frame, angles in degrees where
a name says ``_deg``, radians otherwise.
"""

from __future__ import annotations

import numpy as np


def cross3(a, b) -> np.ndarray:
    """a x b of two 3-vectors (arrays or sequences) in float64: the very products and differences ``np.cross``
    computes, so the same bits, without its general-shape set-up, which costs ~20 times the arithmetic on one pair
    (a box fit takes a dozen; the exporters build rotations per part per round)."""
    a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else a
    b0, b1, b2 = b.tolist() if isinstance(b, np.ndarray) else b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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


def direction_angle_deg(a: np.ndarray, b: np.ndarray, *, signed: bool = True) -> float:
    """Angle between two directions in degrees; ``signed=False`` when a direction and its opposite are the same
    (a gripper's two fingers are alike, a part's axis has no sign of its own): then at most 90. A zero vector is as
    far as can be (180, or 90 sign-free).

    >>> direction_angle_deg([1, 0, 0], [-1, 0, 0]), direction_angle_deg([1, 0, 0], [-1, 0, 0], signed=False)
    (180.0, 0.0)
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return 180.0 if signed else 90.0
    c = float(a @ b) / (na * nb)
    return float(np.degrees(np.arccos(np.clip(c if signed else abs(c), -1.0, 1.0))))

