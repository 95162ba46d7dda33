"""The paper's rotation formula (rotation_from_axes) and the frame/quaternion/Euler helpers of rmdata.scene.pose.

Expected values come from constructions independent of the code under test (scipy Rotations with fixed seeds, the
elementary rotations built by hand, ManiSkill's own conversions).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.scene.pose import (
    angle_between_deg,
    axes_from_matrix,
    frame_from_axes,
    matrix_to_euler_xyz,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    rotation_from_axes,
)


def rot(seed):
    return Rotation.random(random_state=seed).as_matrix()


# --------------------------------------------------------------------------------------------------------------------
# rotation_from_axes: R = l l0^T + b b0^T + (l x b)(l0 x b0)^T

@pytest.mark.parametrize("seed", range(20))
def test_rotation_from_axes_recovers_independent_rotation(seed):
    Q = rot(1000 + seed)
    F = rot(2000 + seed)  # a random initial orthonormal pair
    l0, b0 = F[:, 0], F[:, 1]
    R = rotation_from_axes(Q @ l0, Q @ b0, l0, b0)
    np.testing.assert_allclose(R, Q, atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_rotation_from_axes_is_proper_rotation_mapping_axes(seed):
    A, B = rot(3000 + seed), rot(4000 + seed)
    l, b, l0, b0 = A[:, 0], A[:, 2], B[:, 1], B[:, 0]
    R = rotation_from_axes(l, b, l0, b0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R @ l0, l, atol=1e-12)
    np.testing.assert_allclose(R @ b0, b, atol=1e-12)
    np.testing.assert_allclose(R @ np.cross(l0, b0), np.cross(l, b), atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_rotation_from_axes_identity(seed):
    F = rot(5000 + seed)
    np.testing.assert_allclose(rotation_from_axes(F[:, 0], F[:, 1], F[:, 0], F[:, 1]), np.eye(3), atol=1e-12)


def test_rotation_from_axes_top_down_yaw_example():
    # gripper pointing down with fingers opening along y; turn the fingers to open along x: -90 deg about z
    R = rotation_from_axes([0, 0, -1], [1, 0, 0], [0, 0, -1], [0, 1, 0])
    np.testing.assert_allclose(R, Rotation.from_euler("z", -90, degrees=True).as_matrix(), atol=1e-12)


def test_rotation_from_axes_normalises_lengths_and_rejects_zero():
    Q, F = rot(11), rot(12)
    l0, b0 = F[:, 0], F[:, 1]
    R = rotation_from_axes(3.0 * (Q @ l0), 0.5 * (Q @ b0), 2.0 * l0, 7.0 * b0)
    np.testing.assert_allclose(R, Q, atol=1e-12)
    with pytest.raises(ValueError, match="zero length"):
        rotation_from_axes([0, 0, 0], [0, 1, 0], [0, 0, -1], [0, 1, 0])


@pytest.mark.parametrize("seed", range(6))
def test_rotation_from_axes_composes_with_gripper_frames(seed):
    """R_goal = rotation_from_axes(l, b, l0, b0) @ frame(l0, b0) must be the goal frame (how the simulator uses it)."""
    A, B = rot(6000 + seed), rot(7000 + seed)
    l, b, l0, b0 = A[:, 2], A[:, 1], B[:, 2], B[:, 1]
    np.testing.assert_allclose(rotation_from_axes(l, b, l0, b0) @ frame_from_axes(l0, b0), frame_from_axes(l, b),
                               atol=1e-12)


# --------------------------------------------------------------------------------------------------------------------
# frames, quaternions, Euler angles

def test_frame_from_axes_top_down_grasp():
    R = frame_from_axes([0, 0, -1], [0, 1, 0])
    np.testing.assert_allclose(R, [[-1, 0, 0], [0, 1, 0], [0, 0, -1]], atol=1e-15)  # x = y cross z = -x_world


@pytest.mark.parametrize("seed", range(10))
def test_frame_and_axes_are_inverse(seed):
    R = rot(8000 + seed)
    l, b = axes_from_matrix(R)
    np.testing.assert_allclose(l, R[:, 2], atol=0)
    np.testing.assert_allclose(b, R[:, 1], atol=0)
    np.testing.assert_allclose(frame_from_axes(l, b), R, atol=1e-12)
    F = frame_from_axes(l, b)
    assert np.linalg.det(F) == pytest.approx(1.0, abs=1e-12)
    l2, b2 = axes_from_matrix(frame_from_axes(2 * l, 3 * b))
    np.testing.assert_allclose(l2, l, atol=1e-12)
    np.testing.assert_allclose(b2, b, atol=1e-12)
    # axes_from_matrix returns copies, not views
    l[0] += 1.0
    assert R[0, 2] != l[0]


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("angles", [(0.3, -0.7, 1.2), (-2.5, 1.1, -0.4), (0.0, 0.0, 0.0), (3.0, -1.4, 3.1),
                                    (np.pi / 2, 0.0, 0.0), (0.0, 0.0, -np.pi / 2)])
def test_euler_xyz_is_intrinsic_rx_ry_rz(angles):
    a, b, c = angles
    R = _rx(a) @ _ry(b) @ _rz(c)  # built by hand, independent of scipy
    np.testing.assert_allclose(matrix_to_euler_xyz(R), angles, atol=1e-12)


def _maniskill_rc():
    # Imported here, not at module level (it pulls in torch and mani_skill); a missing install is an error, not a skip.
    import torch
    from mani_skill.utils.geometry import rotation_conversions

    return torch, rotation_conversions


def _torch_euler_to_matrix(e):
    torch, rc = _maniskill_rc()
    return rc.euler_angles_to_matrix(torch.as_tensor(np.asarray(e), dtype=torch.float64), "XYZ").numpy()


@pytest.mark.parametrize("seed", range(25))
def test_euler_matches_maniskill_pd_ee_pose_convention(seed):
    R = rot(9000 + seed)
    e = matrix_to_euler_xyz(R)
    assert e.shape == (3,)
    np.testing.assert_allclose(_torch_euler_to_matrix(e), R, atol=1e-12)


def test_euler_round_trip_from_maniskill_angles_batch():
    rng = np.random.default_rng(3)
    angles = np.column_stack([rng.uniform(-np.pi, np.pi, 40), rng.uniform(-1.5, 1.5, 40),
                              rng.uniform(-np.pi, np.pi, 40)])
    Ms = _torch_euler_to_matrix(angles)
    for ang, M in zip(angles, Ms, strict=True):
        e = matrix_to_euler_xyz(M)
        np.testing.assert_allclose(e, ang, atol=1e-10)  # principal range: the angles themselves come back
        np.testing.assert_allclose(_torch_euler_to_matrix(e), M, atol=1e-12)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_euler_gimbal_lock_still_reproduces_matrix(pitch):
    R = _rx(0.4) @ _ry(pitch) @ _rz(-0.9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        e = matrix_to_euler_xyz(R)
    np.testing.assert_allclose(_torch_euler_to_matrix(e), R, atol=1e-9)


def test_quaternion_known_values():
    h = np.sqrt(0.5)
    q = matrix_to_quat_wxyz(_rz(np.pi / 2))
    np.testing.assert_allclose(q * np.sign(q[0]), [h, 0, 0, h], atol=1e-12)  # w first
    np.testing.assert_allclose(quat_wxyz_to_matrix([1, 0, 0, 0]), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(quat_wxyz_to_matrix([0, 1, 0, 0]), np.diag([1, -1, -1]), atol=1e-15)  # 180 about x
    np.testing.assert_allclose(quat_wxyz_to_matrix([h, 0, h, 0]), _ry(np.pi / 2), atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_quaternion_round_trip_and_maniskill_agreement(seed):
    torch, rc = _maniskill_rc()
    R = rot(10000 + seed)
    q = matrix_to_quat_wxyz(R)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_to_matrix(-q), R, atol=1e-12)
    qm = rc.matrix_to_quaternion(torch.as_tensor(R, dtype=torch.float64)).numpy()  # pytorch3d: (w, x, y, z)
    assert min(np.abs(qm - q).max(), np.abs(qm + q).max()) < 1e-10
    np.testing.assert_allclose(rc.quaternion_to_matrix(torch.as_tensor(q)).numpy(), R, atol=1e-12)


@pytest.mark.parametrize("deg", [0.0, 1.0, 30.0, 90.0, 179.0, 180.0])
def test_angle_between_deg(deg):
    Ra = rot(77)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    Rb = Ra @ Rotation.from_rotvec(np.radians(deg) * axis).as_matrix()
    assert angle_between_deg(Ra, Rb) == pytest.approx(deg, abs=1e-5)
    assert angle_between_deg(Rb, Ra) == pytest.approx(deg, abs=1e-5)
