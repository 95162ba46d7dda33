"""PCA axes (part_from_points), the paper's rotation formula and the frame/quaternion/Euler helpers.

Expected values come from the construction of each synthetic cloud (a box or cylinder built in its own frame, then
rotated by a scipy Rotation with a fixed seed and translated), never from the code under test.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.axes import (
    DegenerateCloudError,
    _canonical_sign,
    angle_between_deg,
    axes_from_matrix,
    frame_from_axes,
    matrix_to_euler_xyz,
    matrix_to_quat_wxyz,
    part_from_points,
    quat_wxyz_to_matrix,
    rotation_from_axes,
)
from rmdata.errors import RmdataError

SQRT_HALF = np.sqrt(0.5)


# --------------------------------------------------------------------------------------------------------------------
# Synthetic clouds, built in the object's own frame: x = longest edge, y = middle, z = shortest.

def box_volume_grid(l, w, h, n=(21, 13, 7)):
    """A regular grid filling the box, corners included (so the extents are exact)."""
    xs, ys, zs = (np.linspace(-s / 2, s / 2, k) for s, k in zip((l, w, h), n, strict=True))
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)


def box_surface_random(l, w, h, n, rng):
    """Uniform random samples on the six faces (area weighted), plus the eight corners."""
    half = np.array([l, w, h]) / 2
    areas = np.array([w * h, w * h, l * h, l * h, l * w, l * w])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    pts = rng.uniform(-half, half, size=(n, 3))
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    pts[np.arange(n), axis] = sign * half[axis]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return np.vstack([pts, corners])


def box_volume_random(l, w, h, n, rng):
    return rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([l, w, h])


def cylinder_surface(length, radius, n, rng):
    """Side and caps of a cylinder whose axis is local x."""
    t = rng.uniform(0, 2 * np.pi, n)
    x = rng.uniform(-length / 2, length / 2, n)
    side = np.stack([x, radius * np.cos(t), radius * np.sin(t)], 1)
    r = radius * np.sqrt(rng.uniform(0, 1, n // 4))
    t2 = rng.uniform(0, 2 * np.pi, n // 4)
    caps = np.stack([np.where(np.arange(n // 4) % 2 == 0, length / 2, -length / 2), r * np.cos(t2), r * np.sin(t2)], 1)
    return np.vstack([side, caps])


def place(local, Q, t):
    return local @ Q.T + np.asarray(t)


def rot(seed):
    return Rotation.random(random_state=seed).as_matrix()


def abs_cos(a, b):
    return abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))


def assert_frame_ok(p):
    for v in (p.longitudinal, p.normal, p.binormal):
        assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-12)
    assert abs(p.longitudinal @ p.normal) < 1e-10
    np.testing.assert_allclose(p.binormal, np.cross(p.longitudinal, p.normal), atol=1e-12)
    # (longitudinal, normal, binormal) right-handed
    assert np.linalg.det(np.stack([p.longitudinal, p.normal, p.binormal], 1)) == pytest.approx(1.0, abs=1e-10)


def assert_sign_convention(p):
    """The documented rule, checked on the output alone."""
    l, n = p.longitudinal, p.normal
    k = int(np.argmax(np.abs(l)))
    assert l[k] > 0, f"longitudinal {l} does not point to its largest component's positive side"
    if abs(n[2]) >= SQRT_HALF:
        assert n[2] > 0, f"mostly vertical normal {n} does not point up"
    else:
        k = int(np.argmax(np.abs(n)))
        assert n[k] > 0, f"normal {n} does not point to its largest component's positive side"


# --------------------------------------------------------------------------------------------------------------------
# Boxes

BOX = (0.30, 0.12, 0.05)  # l > w > h, well separated


@pytest.mark.parametrize("seed", range(8))
def test_box_volume_grid_exact_axes_sizes_center(seed):
    Q = rot(seed)
    t = np.random.default_rng(100 + seed).uniform(-1, 1, 3)
    p = part_from_points("box", place(box_volume_grid(*BOX), Q, t))
    assert abs_cos(p.longitudinal, Q[:, 0]) == pytest.approx(1.0, abs=1e-10)  # longest edge
    assert abs_cos(p.normal, Q[:, 2]) == pytest.approx(1.0, abs=1e-10)  # shortest edge
    assert abs_cos(p.binormal, Q[:, 1]) == pytest.approx(1.0, abs=1e-10)
    np.testing.assert_allclose(p.size, BOX, atol=1e-9)
    np.testing.assert_allclose(p.center, t, atol=1e-9)
    assert p.n_points == 21 * 13 * 7
    assert p.name == "box" and p.source == "points"
    assert_frame_ok(p)
    assert_sign_convention(p)


@pytest.mark.parametrize("seed", range(6))
def test_box_dense_surface_samples(seed):
    rng = np.random.default_rng(seed)
    Q = rot(50 + seed)
    t = rng.uniform(-0.5, 0.5, 3)
    p = part_from_points("crate", place(box_surface_random(*BOX, 6000, rng), Q, t))
    assert abs_cos(p.longitudinal, Q[:, 0]) > np.cos(np.radians(2.0))
    assert abs_cos(p.normal, Q[:, 2]) > np.cos(np.radians(2.0))
    assert abs_cos(p.binormal, Q[:, 1]) > np.cos(np.radians(2.0))
    # random sampling tilts the PCA axes by up to ~1.5 degrees, which widens the extents by a few millimetres
    np.testing.assert_allclose(p.size, BOX, atol=0.006)
    assert (p.size > np.array(BOX) - 1e-9).all()  # the corners are in the cloud: extents can only grow
    np.testing.assert_allclose(p.center, t, atol=0.004)
    assert_frame_ok(p)
    assert_sign_convention(p)


@pytest.mark.parametrize("seed", range(4))
def test_box_random_volume_samples(seed):
    rng = np.random.default_rng(200 + seed)
    Q = rot(300 + seed)
    t = rng.uniform(-2, 2, 3)
    p = part_from_points("brick", place(box_volume_random(*BOX, 8000, rng), Q, t))
    assert abs_cos(p.longitudinal, Q[:, 0]) > np.cos(np.radians(2.0))
    assert abs_cos(p.normal, Q[:, 2]) > np.cos(np.radians(2.0))
    np.testing.assert_allclose(p.size, BOX, rtol=0.05)
    np.testing.assert_allclose(p.center, t, atol=0.005)


@pytest.mark.parametrize("seed", range(4))
def test_box_center_is_box_centre_not_biased_mean(seed):
    """A depth camera sees the top face densely: the mean moves toward it, the box centre must not."""
    Q = rot(400 + seed)
    t = np.array([0.4, -0.2, 0.1]) + seed * 0.1
    l, w, h = BOX
    vol = box_volume_grid(l, w, h, n=(11, 7, 5))
    xs, ys = np.linspace(-l / 2, l / 2, 61), np.linspace(-w / 2, w / 2, 31)
    top = np.stack(np.meshgrid(xs, ys, [h / 2], indexing="ij"), -1).reshape(-1, 3)  # dense top face
    pts = place(np.vstack([vol, top, top]), Q, t)
    mean_offset = np.linalg.norm(pts.mean(axis=0) - t)
    assert mean_offset > 0.01, "the test cloud should be uneven enough to bias the mean"
    p = part_from_points("box", pts)
    np.testing.assert_allclose(p.center, t, atol=1e-9)
    np.testing.assert_allclose(p.size, BOX, atol=1e-9)
    assert abs_cos(p.longitudinal, Q[:, 0]) == pytest.approx(1.0, abs=1e-9)
    assert abs_cos(p.normal, Q[:, 2]) == pytest.approx(1.0, abs=1e-9)


def test_axis_aligned_box_exact_values():
    # A box lying along world y, 0.2 x 0.5 x 0.04, centred at (0.1, -0.3, 0.02): every number is known.
    local = box_volume_grid(0.5, 0.2, 0.04, n=(11, 5, 3))
    # local x -> world y, local y -> world x, local z -> world -z (a proper rotation; the sign convention must still
    # give a +z normal and a +y longitudinal)
    Q = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], float)
    p = part_from_points("plank", place(local, Q, [0.1, -0.3, 0.02]))
    np.testing.assert_allclose(p.longitudinal, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(p.binormal, [1, 0, 0], atol=1e-12)  # y x z = x
    np.testing.assert_allclose(p.size, [0.5, 0.2, 0.04], atol=1e-12)
    np.testing.assert_allclose(p.center, [0.1, -0.3, 0.02], atol=1e-12)


# --------------------------------------------------------------------------------------------------------------------
# Cylinders

@pytest.mark.parametrize("seed", range(5))
def test_long_rod_longitudinal_is_rod_axis(seed):
    rng = np.random.default_rng(seed)
    Q = rot(500 + seed)
    t = rng.uniform(-1, 1, 3)
    length, radius = 0.5, 0.02
    p = part_from_points("rod", place(cylinder_surface(length, radius, 4000, rng), Q, t))
    assert abs_cos(p.longitudinal, Q[:, 0]) > np.cos(np.radians(0.5))
    assert p.size[0] == pytest.approx(length, rel=0.01)
    assert p.size[1] == pytest.approx(2 * radius, rel=0.05)
    assert p.size[2] == pytest.approx(2 * radius, rel=0.05)
    # the cross-section axes are arbitrary but must lie across the rod
    assert abs_cos(p.normal, Q[:, 0]) < 0.02 and abs_cos(p.binormal, Q[:, 0]) < 0.02
    np.testing.assert_allclose(p.center, t, atol=0.003)
    assert_frame_ok(p)
    assert_sign_convention(p)


@pytest.mark.parametrize("seed", range(3))
def test_flat_puck_normal_is_cylinder_axis(seed):
    rng = np.random.default_rng(seed)
    Q = rot(600 + seed)
    p = part_from_points("puck", place(cylinder_surface(0.01, 0.06, 6000, rng), Q, [0, 0, 0.005]))
    assert abs_cos(p.normal, Q[:, 0]) > np.cos(np.radians(1.0))
    assert p.size[2] == pytest.approx(0.01, rel=0.05)


# --------------------------------------------------------------------------------------------------------------------
# Sign convention

@pytest.mark.parametrize("yaw_deg", [0, 17, 60, 100, 170, 210, 300])
@pytest.mark.parametrize("upside_down", [False, True])
def test_table_top_slab_normal_is_plus_z(yaw_deg, upside_down):
    Q = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    if upside_down:  # the same slab built with its local z pointing down
        Q = Q @ Rotation.from_euler("x", 180, degrees=True).as_matrix()
    p = part_from_points("table top", place(box_volume_grid(0.8, 0.5, 0.03), Q, [0.2, 0.0, -0.015]))
    np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-10)
    assert abs_cos(p.longitudinal, Q[:, 0]) == pytest.approx(1.0, abs=1e-10)
    assert_sign_convention(p)


@pytest.mark.parametrize("tilt_deg, expect", [
    # a shortest edge tilted from vertical toward -x, pointing down-ish, built as local z = (-sin t, 0, -cos t)
    (40.0, "up"),  # |z| = cos 40 = 0.77 >= sqrt(.5): flipped to point up
    (50.0, "x"),  # |z| = cos 50 = 0.64 < sqrt(.5): largest component (x) made positive
])
def test_normal_vertical_threshold(tilt_deg, expect):
    t = np.radians(tilt_deg)
    z = np.array([-np.sin(t), 0.0, -np.cos(t)])
    x = np.array([0.0, 1.0, 0.0])
    Q = np.stack([x, np.cross(z, x), z], 1)
    p = part_from_points("slab", place(box_volume_grid(*BOX), Q, [0, 0, 0]))
    want = -z  # both rules flip this particular vector
    np.testing.assert_allclose(p.normal, want, atol=1e-10)
    if expect == "up":
        assert p.normal[2] > 0 and abs(p.normal[2]) > abs(p.normal[0])
    else:
        assert p.normal[0] > 0 and abs(p.normal[0]) > abs(p.normal[2])


def test_canonical_sign_rules_on_exact_vectors():
    """The rule itself, on vectors where the cases differ (used directly by the simulator adapter too)."""
    h = SQRT_HALF
    cases = [
        # (vector, prefer_up, expected)
        ([0.0, -1.0, 0.0], False, [0.0, 1.0, 0.0]),
        ([0.2, -0.9, 0.1], False, [-0.2, 0.9, -0.1]),
        ([-h, h, 0.0], False, [h, -h, 0.0]),  # |x| == |y|: x decides
        ([0.0, -h, h], False, [0.0, h, -h]),  # |y| == |z|: y decides
        ([h, 0.0, -h], False, [h, 0.0, -h]),  # |x| == |z|: x decides ...
        ([h, 0.0, -h], True, [-h, 0.0, h]),  # ... unless a normal at 45 degrees or steeper: up
        ([0.1, 0.3, -0.95], True, [-0.1, -0.3, 0.95]),
        ([-0.9, 0.1, -0.4], True, [0.9, -0.1, 0.4]),  # shallow normal: largest component decides
    ]
    for v, up, want in cases:
        np.testing.assert_array_equal(_canonical_sign(np.array(v), prefer_up=up), want, err_msg=f"{v} {up}")


def test_part_along_minus_y_gets_plus_y():
    for yaw in (90.0, -90.0):  # longest edge along +y, then along -y
        Q = Rotation.from_euler("z", yaw, degrees=True).as_matrix()
        p = part_from_points("bar", place(box_volume_grid(*BOX), Q, [0.3, 0.1, 0.0]))
        np.testing.assert_allclose(p.longitudinal, [0, 1, 0], atol=1e-10)
        np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-10)
        np.testing.assert_allclose(p.binormal, [1, 0, 0], atol=1e-10)


@pytest.mark.parametrize("yaw_deg", [45.0, 135.0, -45.0, -135.0])
def test_sign_tie_broken_toward_x(yaw_deg):
    """At 45 degrees |x| == |y|: the tie goes to x, which is made positive."""
    Q = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    p = part_from_points("bar", place(box_volume_grid(*BOX), Q, [0, 0, 0]))
    assert abs(abs(p.longitudinal[0]) - abs(p.longitudinal[1])) < 1e-9
    assert p.longitudinal[0] > 0
    assert abs_cos(p.longitudinal, Q[:, 0]) == pytest.approx(1.0, abs=1e-10)


@pytest.mark.parametrize("seed", range(6))
def test_same_cloud_reordered_or_mirrored_gives_same_axes(seed):
    rng = np.random.default_rng(seed)
    pts = place(box_surface_random(*BOX, 3000, rng), rot(700 + seed), rng.uniform(-1, 1, 3))
    ref = part_from_points("p", pts)
    assert_sign_convention(ref)
    for other in (pts[::-1], pts[rng.permutation(len(pts))], np.ascontiguousarray(pts.T).T):
        q = part_from_points("p", other)
        for f in ("center", "size", "longitudinal", "normal", "binormal"):
            np.testing.assert_allclose(getattr(q, f), getattr(ref, f), atol=1e-12, err_msg=f)
    # the point-mirrored cloud spans the same lines: same signed axes, mirrored centre
    m = part_from_points("p", -pts)
    for f in ("size", "longitudinal", "normal", "binormal"):
        np.testing.assert_allclose(getattr(m, f), getattr(ref, f), atol=1e-10, err_msg=f)
    np.testing.assert_allclose(m.center, -ref.center, atol=1e-10)


def test_accepts_python_lists_and_float32():
    pts = place(box_volume_grid(*BOX), rot(1), [0.1, 0.2, 0.3])
    a = part_from_points("a", pts)
    b = part_from_points("a", pts.tolist())
    c = part_from_points("a", pts.astype(np.float32))
    np.testing.assert_allclose(b.longitudinal, a.longitudinal, atol=1e-12)
    np.testing.assert_allclose(c.longitudinal, a.longitudinal, atol=1e-5)
    np.testing.assert_allclose(c.size, a.size, atol=1e-5)


def test_flat_sheet_zero_thickness_is_fine():
    xs, ys = np.linspace(-0.2, 0.2, 21), np.linspace(-0.05, 0.05, 11)
    local = np.stack(np.meshgrid(xs, ys, [0.0], indexing="ij"), -1).reshape(-1, 3)
    Q = rot(9)
    p = part_from_points("sheet", place(local, Q, [0, 0, 0]))
    assert abs_cos(p.normal, Q[:, 2]) == pytest.approx(1.0, abs=1e-10)
    np.testing.assert_allclose(p.size, [0.4, 0.1, 0.0], atol=1e-10)


# --------------------------------------------------------------------------------------------------------------------
# Degenerate input

def _degenerate_cases():
    rng = np.random.default_rng(0)
    d = rng.normal(size=3)
    line = np.linspace(-1, 1, 50)[:, None] * d + np.array([0.3, 0.2, 0.1])
    nan = rng.normal(size=(20, 3))
    nan[7, 1] = np.nan
    inf = rng.normal(size=(20, 3))
    inf[3, 2] = np.inf
    ninf = rng.normal(size=(20, 3))
    ninf[0, 0] = -np.inf
    return [
        ("three points", rng.normal(size=(3, 3)), ["3 points", "at least 4"]),
        ("no points", np.zeros((0, 3)), ["0 points", "at least 4"]),
        ("nan", nan, ["NaN"]),
        ("inf", inf, ["infinite"]),
        ("minus inf", ninf, ["infinite"]),
        ("identical", np.tile([0.4, -0.1, 0.05], (30, 1)), ["all the same"]),
        ("identical far away", np.tile([1234.5, -987.25, 3.0], (30, 1)), ["all the same"]),
        ("collinear", line, ["collinear"]),
        ("collinear axis aligned", np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], 1), ["collinear"]),
        ("two columns", rng.normal(size=(10, 2)), ["(N, 3)", "(10, 2)"]),
        ("four columns", rng.normal(size=(10, 4)), ["(N, 3)"]),
        ("one point 1-D", np.array([0.1, 0.2, 0.3]), ["(N, 3)"]),
        ("3-D array", rng.normal(size=(5, 3, 1)), ["(N, 3)"]),
    ]


@pytest.mark.parametrize("label, pts, words", _degenerate_cases(), ids=[c[0] for c in _degenerate_cases()])
def test_degenerate_clouds_raise_helpful_error(label, pts, words):
    with pytest.raises(DegenerateCloudError) as ei:
        part_from_points("red cube", pts)
    err = ei.value
    assert isinstance(err, RmdataError) and isinstance(err, ValueError)
    msg = str(err)
    assert "red cube" in msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_four_points_is_enough():
    p = part_from_points("tetra", np.array([[0, 0, 0], [1, 0, 0], [0, 0.5, 0], [0, 0, 0.2]], float))
    assert p.n_points == 4
    assert_frame_ok(p)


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
