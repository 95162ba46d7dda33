"""Box fits of whole clouds (part_from_points): boxes, cylinders, the sign convention and degenerate input. What a
camera sees of a part (partial views, round parts) and the tracking across rounds are in test_fit_views.py, the
rotation formula and the frame/quaternion/Euler helpers in test_pose.py, the per-simulator tracker in
tests/sim/test_parts.py.

Expected values come from the construction of each synthetic cloud (a box or cylinder built in its own frame, then
rotated by a scipy Rotation with a fixed seed and translated), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.errors import RmdataError
from rmdata.scene.fit import DegenerateCloudError, _canonical_sign, part_from_points
from rmdata.testing.clouds import (
    abs_cos,
    assert_frame_ok,
    assert_sign_convention,
    box_surface_random,
    box_volume_grid,
    box_volume_random,
    cylinder_surface,
    place,
    rot,
)

SQRT_HALF = np.sqrt(0.5)


# --------------------------------------------------------------------------------------------------------------------
# Synthetic clouds, built in the object's own frame: x = longest edge, y = middle, z = shortest.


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


def test_row_medians_equal_numpys_median_of_each_rows_masked_values():
    from rmdata.scene.fit import _row_medians

    rng = np.random.default_rng(7)
    for _ in range(100):
        n, k = int(rng.integers(1, 12)), int(rng.integers(1, 50))
        values = rng.normal(size=(n, k))
        mask = rng.random((n, k)) < 0.4
        mask[np.arange(n), rng.integers(0, k, n)] = True  # at least one value per row
        want = np.array([np.median(values[i, mask[i]]) for i in range(n)])
        assert np.array_equal(_row_medians(values, mask), want)


def test_subset_medians_equal_numpys_median_of_each_rows_subset():
    """One vector under many masks, with ties among its values (what a cap's side distances hold)."""
    from rmdata.scene.fit import _subset_medians

    rng = np.random.default_rng(8)
    for _ in range(100):
        n, k = int(rng.integers(1, 12)), int(rng.integers(1, 60))
        values = rng.integers(0, 6, k) * 0.25 if rng.random() < 0.5 else rng.normal(size=k)
        mask = rng.random((n, k)) < rng.random()
        mask[np.arange(n), rng.integers(0, k, n)] = True
        want = np.array([np.median(values[mask[i]]) for i in range(n)])
        assert np.array_equal(_subset_medians(values, mask), want)


def test_cross_is_numpys_bit_for_bit():
    from rmdata.scene.pose import cross3

    rng = np.random.default_rng(9)
    for _ in range(2000):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-8, 8), rng.normal(size=3)
        if rng.random() < 0.2:
            b = np.array([1.0, 0.0, 0.0]) if rng.random() < 0.5 else [0.0, 1.0, 0.0]
        assert np.array_equal(cross3(a, b), np.cross(a, b))
        assert np.array_equal(np.signbit(cross3(a, b)), np.signbit(np.cross(a, b)))
