"""Box fits (part_from_points), the axis convention and its tracking across rounds (``prior``, ``follow_prior``).
The rotation formula and the frame/quaternion/Euler helpers are in test_rotations.py, the per-simulator tracker in
tests/sim/test_parts.py.

Expected values come from the construction of each synthetic cloud (a box or cylinder built in its own frame, then
rotated by a scipy Rotation with a fixed seed and translated), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.axes import TIE_RATIO, DegenerateCloudError, _canonical_sign, follow_prior, part_from_points
from rmdata.errors import RmdataError
from rmdata.records import Part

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
# What a camera sees: only the surface turned toward it. Faces are sampled as a depth camera's pixel grid would (density
# by projected area), with 0.3 mm of depth noise along the line of sight.

def seen_box(size, Q, t, view, rng, n=500, noise=3e-4):
    """Points on the faces of the box (size in its own x, y, z; rotation Q, centre t) that face ``view`` (unit vector
    from the box toward the camera)."""
    half = np.asarray(size, float) / 2
    faces = [(k, sgn) for k in range(3) for sgn in (1.0, -1.0) if sgn * (Q[:, k] @ view) > 0.05]
    weight = np.array([np.prod(np.delete(2 * half, k)) * sgn * (Q[:, k] @ view) for k, sgn in faces])
    out = []
    for (k, sgn), m in zip(faces, rng.multinomial(n, weight / weight.sum()), strict=True):
        local = rng.uniform(-half, half, size=(m, 3))
        local[:, k] = sgn * half[k]
        out.append(local)
    pts = np.vstack(out) @ Q.T + t
    return pts + rng.normal(0.0, noise, size=(len(pts), 1)) * view


def view_from(azimuth_deg, elevation_deg):
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def yaw(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def angle_deg(a, b):
    """Sign-free angle between two directions."""
    return float(np.degrees(np.arccos(np.clip(abs_cos(a, b), 0.0, 1.0))))


CUBE = 0.04


@pytest.mark.parametrize("seed", range(12))
def test_a_cube_seen_from_a_corner_is_a_4cm_cube_with_its_normal_up(seed):
    """Three faces seen (the top and two sides). Looking nearly straight at one side, the third is seen at a grazing
    angle (a few points): PCA of the top and that side tilts its box by ~45 degrees (5.6 x 4.0 x 2.9 cm, the volume
    of the true box); the points lie on the faces of the true box and inside the tilted one."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(0, 90)
    # odd seeds: toward a side face, 2-12 degrees off its normal; even seeds: toward a vertical edge
    off = rng.uniform(2, 12) * rng.choice([-1, 1]) if seed % 2 else 45 + rng.uniform(-20, 20)
    view = view_from(psi + 90 * rng.integers(4) + off, rng.uniform(40, 60))
    t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), CUBE / 2])
    p = part_from_points("cube", seen_box([CUBE] * 3, yaw(psi), t, view, rng))
    np.testing.assert_allclose(p.size, CUBE, atol=0.005)
    assert p.normal @ [0, 0, 1] > np.cos(np.radians(5))
    assert min(angle_deg(p.longitudinal, yaw(psi)[:, k]) for k in (0, 1)) < 3  # along a face
    np.testing.assert_allclose(p.center, t, atol=0.003)
    assert_frame_ok(p)
    assert_sign_convention(p)


UPRIGHT = [  # (x, y, z) extents of upright boxes and what the convention makes of them: (l, w, h), and which of the
    # box's own axes are longitudinal and normal
    ((0.30, 0.02, 0.15), (0.30, 0.15, 0.02), 0, 1),  # a board standing on its long edge (a drawer front)
    ((0.06, 0.06, 0.12), (0.12, 0.06, 0.06), 2, None),  # a tall block: longitudinal up, normal across
    ((0.20, 0.12, 0.16), (0.20, 0.16, 0.12), 0, 1),  # a gate-like box, taller than deep
    ((0.10, 0.03, 0.02), (0.10, 0.03, 0.02), 0, 2),  # a bar lying flat: normal up
]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("size, want, lon_axis, normal_axis", UPRIGHT)
def test_the_convention_holds_for_gravity_aligned_boxes(size, want, lon_axis, normal_axis, seed):
    """Longitudinal = largest extent, normal = smallest, size in that order: also when the box is the gravity-aligned
    one (whose vertical axis need not be the smallest)."""
    rng = np.random.default_rng(40 + seed)
    psi = rng.uniform(-80, 80)
    Q = yaw(psi)
    view = view_from(psi + rng.choice([30, 60, 120, 150, -30, -60]), rng.uniform(25, 55))
    t = np.array([0.1, 0.0, size[2] / 2])
    p = part_from_points("box", seen_box(size, Q, t, view, rng, n=1500))
    np.testing.assert_allclose(p.size, want, atol=0.004)
    assert p.size[0] >= p.size[1] >= p.size[2]
    assert angle_deg(p.longitudinal, Q[:, lon_axis]) < 3
    if normal_axis is not None:
        assert angle_deg(p.normal, Q[:, normal_axis]) < 3
    else:  # the two equal extents: the normal is across the block
        assert abs(p.normal[2]) < 0.05
    assert_frame_ok(p)
    assert_sign_convention(p)


def test_tied_extents_give_the_normal_to_the_most_vertical_axis():
    # A box 4.2 x 4.0 x 3.9 cm lying on its 4.2 x 3.9 face: its extents are tied (within TIE_RATIO), so the normal
    # is the vertical axis even though it is not the smallest.
    assert 0.042 <= TIE_RATIO * 0.039
    rng = np.random.default_rng(5)
    Q = yaw(20) @ Rotation.from_euler("x", 90, degrees=True).as_matrix()  # local y (4.0 cm) now vertical
    p = part_from_points("block", seen_box([0.042, 0.040, 0.039], Q, [0, 0, 0.02], view_from(0, 40), rng))
    assert p.normal @ [0, 0, 1] > 0.999
    assert p.size[2] == pytest.approx(0.040, abs=0.002)


# --------------------------------------------------------------------------------------------------------------------
# Round parts: a camera sees about half of a ball; the box of that half is half as deep.

def seen_ellipsoid(radii, Q, t, view, rng, n=600, noise=3e-4):
    u = rng.normal(size=(20 * n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    normal_local = u / np.asarray(radii)  # the outward normal of the ellipsoid at radii * u, in its frame
    seen = (normal_local @ Q.T) @ view > 0
    pts = (u[seen][:n] * np.asarray(radii)) @ Q.T + t
    return pts + rng.normal(0.0, noise, size=(len(pts), 1)) * view


def seen_capsule(length, radius, Q, t, view, rng, n=800):
    pts = cylinder_surface(length, radius, 4 * n, rng)
    pts = pts[np.abs(pts[:, 0]) < length / 2 - 1e-9]  # the side only, then two hemispherical caps
    caps = rng.normal(size=(2 * n, 3))
    caps = radius * caps / np.linalg.norm(caps, axis=1, keepdims=True)
    caps[:, 0] = np.where(caps[:, 0] > 0, caps[:, 0] + length / 2, caps[:, 0] - length / 2)
    local = np.vstack([pts, caps])
    axis = np.clip(local[:, 0], -length / 2, length / 2)
    normal_local = local - np.stack([axis, np.zeros_like(axis), np.zeros_like(axis)], 1)
    keep = (normal_local @ Q.T) @ view > 0
    return rng.permutation(local[keep])[:n] @ Q.T + t


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("radii", [(0.03, 0.03, 0.03), (0.021, 0.021, 0.018), (0.028, 0.02, 0.01)],
                         ids=["ball", "apple", "spoon bowl"])
def test_a_round_part_is_completed_behind_what_the_camera_sees(radii, seed):
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-90, 90)
    t = np.array([0.1, -0.1, radii[2]])
    p = part_from_points("round", seen_ellipsoid(radii, yaw(psi), t, view_from(rng.uniform(0, 360), 40), rng))
    np.testing.assert_allclose(p.center, t, atol=0.002)
    np.testing.assert_allclose(np.sort(p.size), np.sort(2 * np.asarray(radii)), atol=0.003)
    assert p.normal @ [0, 0, 1] > np.cos(np.radians(3))
    if radii[0] > TIE_RATIO * radii[1]:  # an elongated one: its long axis is measured
        assert angle_deg(p.longitudinal, yaw(psi)[:, 0]) < 3


@pytest.mark.parametrize("seed", range(4))
def test_a_lying_capsule_keeps_its_box(seed):
    """A capsule is no ellipsoid: seen from the side its whole length shows, and no completion may stretch it; across
    it, the hidden underside is completed from the round section."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-90, 90)
    Q = yaw(psi)
    p = part_from_points("carrot", seen_capsule(0.088, 0.012, Q, [0.0, 0.1, 0.012],
                                                view_from(psi + rng.uniform(60, 120), 40), rng))
    assert p.size[0] == pytest.approx(0.112, abs=0.005)
    np.testing.assert_allclose(p.size[1:], 0.024, atol=0.0015)
    np.testing.assert_allclose(p.center, [0.0, 0.1, 0.012], atol=0.0015)
    assert angle_deg(p.longitudinal, Q[:, 0]) < 2
    assert p.normal @ [0, 0, 1] > 0.99


@pytest.mark.parametrize("seed", range(6))
def test_a_capsule_seen_along_its_length_gets_its_far_cap(seed):
    """Looking along a lying capsule, the far cap shows only its top: the pole, where the length ends, is hidden and
    the seen length falls short by a third of a radius or more. The cap's sphere puts the end back."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-90, 90)
    Q = yaw(psi)
    view = view_from(psi + rng.choice([0.0, 180.0]) + rng.uniform(-25, 25), rng.uniform(35, 50))
    pts = seen_capsule(0.084, 0.014, Q, [0.0, 0.1, 0.014], view, rng)
    pts += rng.normal(0.0, 3e-4, size=(len(pts), 1)) * view  # depth noise along the ray
    seen = np.ptp(pts @ Q[:, 0])
    assert seen < 0.112 - 0.003  # the far pole is not among the points
    p = part_from_points("carrot", pts)
    assert p.size[0] == pytest.approx(0.112, abs=0.0015)
    np.testing.assert_allclose(p.center, [0.0, 0.1, 0.014], atol=0.0015)


@pytest.mark.parametrize("seed", range(4))
def test_a_lying_can_seen_along_its_length_is_not_stretched(seed):
    """A flat end is no cap: seen along its length, a lying cylinder keeps the length its points show."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-90, 90)
    Q = yaw(psi)
    view = view_from(psi + rng.uniform(-25, 25), rng.uniform(35, 50))
    local = cylinder_surface(0.11, 0.014, 6000, rng)
    normal = np.where(np.abs(np.abs(local[:, :1]) - 0.055) < 1e-12, np.sign(local[:, :1]) * [1.0, 0, 0],
                      local * [0.0, 1.0, 1.0])
    pts = local[(normal @ Q.T) @ view > 0][:800] @ Q.T + [0.0, 0.1, 0.014]
    p = part_from_points("can", pts)
    assert p.size[0] == pytest.approx(0.11, abs=0.0015)


# --------------------------------------------------------------------------------------------------------------------
# Tracking: last round's part (``prior``) keeps the choice among symmetry-equivalent axes and signs; a real turn is
# followed.

def test_a_cube_turned_across_45_degrees_keeps_its_face_as_longitudinal():
    rng = np.random.default_rng(1)
    view = view_from(200, 40)
    first = part_from_points("cube", seen_box([CUBE] * 3, yaw(44), [0, 0, 0.02], view, rng))
    assert angle_deg(first.longitudinal, yaw(44)[:, 0]) < 1  # the face nearest to world x
    again = seen_box([CUBE] * 3, yaw(46), [0, 0, 0.02], view, rng)
    fresh = part_from_points("cube", again)
    assert angle_deg(fresh.longitudinal, yaw(46)[:, 1]) < 1  # on its own, the other face is now nearest to x
    kept = part_from_points("cube", again, prior=first)
    assert angle_deg(kept.longitudinal, yaw(46)[:, 0]) < 1  # tracked: the same face, turned by 2 degrees
    assert kept.longitudinal @ first.longitudinal > 0.99 and kept.normal @ first.normal > 0.99
    np.testing.assert_allclose(kept.size, CUBE, atol=0.003)


def test_a_symmetric_re_estimate_keeps_the_labelling_of_last_round():
    # The same cube, its box re-estimated with the two in-plane axes swapped and w now slightly the larger: the
    # earlier labelling holds the convention up to ties, so it stays.
    prior = Part("cube", [0, 0, 0.02], [0.0405, 0.0398, 0.0401], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    swapped = Part("cube", [0, 0, 0.02], [0.0404, 0.0399, 0.0400], [0, -1, 0], [0, 0, 1], [-1, 0, 0])
    kept = follow_prior(prior, swapped)
    np.testing.assert_allclose(kept.longitudinal, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(kept.normal, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(kept.binormal, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(kept.size, [0.0399, 0.0404, 0.0400], atol=1e-12)  # the sizes go with their axes
    # not equivalent: a bar turned by 90 degrees is not relabelled to keep last round's longitudinal
    bar = Part("bar", [0, 0, 0.01], [0.10, 0.03, 0.02], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    turned = Part("bar", [0, 0, 0.01], [0.10, 0.03, 0.02], [0, 1, 0], [0, 0, 1], [1, 0, 0])
    out = follow_prior(bar, turned)
    np.testing.assert_allclose(out.longitudinal, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(out.size, [0.10, 0.03, 0.02], atol=1e-12)


def test_a_tracked_axis_keeps_its_sign_where_the_sign_rule_flips():
    # A bar at 134 degrees points to +y (its largest component); at 136 degrees the rule would make it point to +x,
    # reversing it: tracked, it keeps pointing the same way.
    rng = np.random.default_rng(2)
    view = view_from(-60, 40)
    first = part_from_points("bar", seen_box([0.10, 0.03, 0.02], yaw(134), [0, 0, 0.01], view, rng))
    assert first.longitudinal[1] > 0
    pts = seen_box([0.10, 0.03, 0.02], yaw(136), [0, 0, 0.01], view, rng)
    assert part_from_points("bar", pts).longitudinal[0] > 0
    kept = part_from_points("bar", pts, prior=first)
    assert kept.longitudinal @ first.longitudinal > 0.99 and angle_deg(kept.longitudinal, yaw(136)[:, 0]) < 1
    assert_frame_ok(kept)


@pytest.mark.parametrize("turn", [30.0, 60.0, 90.0])
def test_a_real_turn_is_followed(turn):
    rng = np.random.default_rng(3)
    view = view_from(-150, 40)
    first = part_from_points("bar", seen_box([0.10, 0.03, 0.02], yaw(10), [0, 0, 0.01], view, rng))
    pts = seen_box([0.10, 0.03, 0.02], yaw(10 + turn), [0, 0, 0.01], view, rng)
    turned = part_from_points("bar", pts, prior=first)
    assert angle_deg(turned.longitudinal, yaw(10 + turn)[:, 0]) < 1
    np.testing.assert_allclose(turned.size, [0.10, 0.03, 0.02], atol=0.003)
    # a cube turned by 30 degrees: its faces are followed, not last round's directions
    cube0 = part_from_points("cube", seen_box([CUBE] * 3, yaw(0), [0, 0, 0.02], view, rng))
    cube1 = part_from_points("cube", seen_box([CUBE] * 3, yaw(30), [0, 0, 0.02], view, rng), prior=cube0)
    assert min(angle_deg(cube1.longitudinal, yaw(30)[:, k]) for k in (0, 1)) < 1.5


def test_a_ball_keeps_its_in_plane_axes():
    # Every yaw fits a ball equally: on its own each estimate picks one; tracked, the first one stays.
    rng = np.random.default_rng(4)
    r, view = 0.03, view_from(-120, 40)
    first = part_from_points("ball", seen_ellipsoid([r] * 3, np.eye(3), [0, 0, r], view, rng))
    for _ in range(5):
        nxt = part_from_points("ball", seen_ellipsoid([r] * 3, np.eye(3), [0, 0, r], view, rng), prior=first)
        assert angle_deg(nxt.longitudinal, first.longitudinal) < 0.5 and nxt.longitudinal @ first.longitudinal > 0
        np.testing.assert_allclose(nxt.size, 2 * r, atol=0.003)
        first = nxt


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
