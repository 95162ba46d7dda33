"""The box fit's compiled kernels against the numpy and scipy forms they replaced, written out here as references."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from rmdata.scene import kernels as K
from rmdata.scene.fit import TIE_RATIO, UP, _median, _upright_ellipsoid


def _clouds(rng: np.random.Generator):
    """2-D point sets: random, a pixel grid (collinear points on every edge), a thin band, duplicates, a disc."""
    yield rng.normal(size=(500, 2))
    g = np.stack(np.meshgrid(np.arange(12.0), np.arange(7.0)), -1).reshape(-1, 2) * 0.003
    yield g
    yield g @ np.array([[np.cos(0.4), np.sin(0.4)], [-np.sin(0.4), np.cos(0.4)]])
    yield np.c_[rng.uniform(0, 0.2, 800), rng.uniform(0, 0.004, 800)]
    yield np.repeat(rng.normal(size=(40, 2)), 3, axis=0)
    a = rng.uniform(0, 2 * np.pi, 300)
    yield np.c_[np.cos(a), np.sin(a)] * rng.uniform(0, 1, (300, 1))


def _reference_rect(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """The minimum-area rectangle's long side and area over qhull's hull edges (the code the kernel replaced)."""
    hull = xy[ConvexHull(xy).vertices]
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.linalg.norm(edges, axis=1)
    u = edges[lengths >= 1e-12] / lengths[lengths >= 1e-12, None]
    v = np.stack([-u[:, 1], u[:, 0]], axis=1)
    du, dv = np.ptp(u @ hull.T, axis=1), np.ptp(v @ hull.T, axis=1)
    area = du * dv
    i = int(np.flatnonzero(area <= area.min() + 1e-15)[0])
    return (u[i] if du[i] >= dv[i] else v[i]), float(area[i])


def _area(xy: np.ndarray, d: np.ndarray) -> float:
    return float(np.ptp(xy @ d) * np.ptp(xy @ np.array([-d[1], d[0]])))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def test_convex_hull_has_qhulls_vertices_counter_clockwise_from_the_lowest_leftmost():
    for xy in _clouds(np.random.default_rng(0)):
        xy = np.ascontiguousarray(xy)
        got = K.convex_hull(xy)
        hull = ConvexHull(xy)
        want = set(map(tuple, xy[hull.vertices]))
        assert want <= set(map(tuple, xy[got]))
        # Any other vertex is a point qhull's precision merged into an edge: on the hull's boundary, to rounding.
        for p in set(map(tuple, xy[got])) - want:
            assert np.abs(hull.equations[:, :2] @ p + hull.equations[:, 2]).min() < 1e-12
        first = min(range(len(got)), key=lambda i: tuple(xy[got[i]]))
        assert first == 0
        p = xy[got]
        turns = _cross(np.roll(p, -1, 0) - p, np.roll(p, -2, 0) - np.roll(p, -1, 0))
        assert (turns > 0).all()  # convex, counter-clockwise: no exactly collinear point is a vertex


def test_convex_hull_of_degenerate_sets():
    one = np.array([[0.2, 0.3]] * 5)
    assert len(K.convex_hull(one)) == 1
    line = np.c_[np.linspace(0, 1, 9), np.linspace(0, 2, 9)]
    assert sorted(K.convex_hull(line).tolist()) == [0, 8]


def test_min_area_rect_direction_gives_qhulls_rectangle():
    for xy in _clouds(np.random.default_rng(1)):
        xy = np.ascontiguousarray(xy)
        d = np.array(K.min_area_rect_direction(xy))
        ref, area = _reference_rect(xy)
        assert np.isclose(np.linalg.norm(d), 1.0)
        assert _area(xy, d) == pytest.approx(area, rel=1e-12, abs=1e-18)
        # Its long side: the extent along d is the larger one, and the rectangle is qhull's (a square's sides tie).
        along, across = np.ptp(xy @ d), np.ptp(xy @ np.array([-d[1], d[0]]))
        assert along >= across * (1 - 1e-12)
        assert abs(float(d @ ref)) == pytest.approx(1.0, abs=1e-9) or along == pytest.approx(across, rel=1e-9)


def test_rect_frame_is_the_minimum_area_rectangle_around_the_projected_points():
    rng = np.random.default_rng(5)
    for normal in (UP, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]), rng.normal(size=3)):
        normal = normal / np.linalg.norm(normal)
        for xy2 in _clouds(rng):
            pts = np.c_[xy2, rng.normal(size=len(xy2)) * 0.01] @ np.linalg.qr(rng.normal(size=(3, 3)))[0]
            centered = np.ascontiguousarray(pts - pts.mean(axis=0))
            frame = K.rect_frame(centered, normal)
            assert np.allclose(frame @ frame.T, np.eye(3), atol=1e-12) and np.allclose(frame[2], normal)
            assert np.allclose(np.cross(frame[2], frame[0]), frame[1], atol=1e-12)
            e1 = np.cross(normal, [1.0, 0.0, 0.0]) if np.linalg.norm(np.cross(normal, [1.0, 0.0, 0.0])) >= 1e-6 \
                else np.cross(normal, [0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            xy = centered @ np.stack([e1, np.cross(normal, e1)], axis=1)
            _, area = _reference_rect(xy)
            along, across = np.ptp(centered @ frame[0]), np.ptp(centered @ frame[1])
            assert along * across == pytest.approx(area, rel=1e-9, abs=1e-18) and along >= across * (1 - 1e-12)


def test_the_hull_sort_is_numpys_lexicographic_order():
    rng = np.random.default_rng(6)
    for xy in _clouds(rng):
        xy = np.ascontiguousarray(xy)
        idx = np.arange(len(xy))
        got = K._sorted_xy(xy, idx)
        want = np.lexsort((xy[:, 1], xy[:, 0]))
        assert np.array_equal(xy[got], xy[want])


def test_min_area_rect_direction_without_an_edge():
    assert K.min_area_rect_direction(np.zeros((4, 2))) == (1.0, 0.0)


def test_box_faces_equals_numpy():
    rng = np.random.default_rng(2)
    for n in (4, 5, 120, 1301):
        local = np.ascontiguousarray(rng.normal(size=(3, n)))
        lo, hi, face = K.box_faces(local)
        assert np.array_equal(lo, local.min(axis=1)) and np.array_equal(hi, local.max(axis=1))
        assert face == np.median(np.minimum(local - lo[:, None], hi[:, None] - local).min(axis=0))


def test_median_is_numpys_to_the_bit():
    rng = np.random.default_rng(3)
    for trial in range(3000):
        n = int(rng.integers(1, 60)) if trial % 3 else int(rng.integers(60, 3000))
        kind = trial % 5
        if kind == 0:
            x = rng.normal(size=n)
        elif kind == 1:
            x = np.round(rng.normal(size=n) * 3) / 7  # many equal values
        elif kind == 2:
            x = np.sort(rng.normal(size=n))  # sorted, and reversed below
        elif kind == 3:
            x = np.sort(rng.normal(size=n))[::-1].copy()
        else:
            x = np.full(n, rng.normal())
        x = x * 10.0 ** rng.integers(-9, 3)
        assert K.median(x) == np.median(x), (trial, n)
        assert _median(x) == np.median(x)
    y = rng.normal(size=101)
    before = y.copy()
    K.median(y)
    assert np.array_equal(y, before)  # the input is left as it was


def test_the_quadric_kernels_equal_numpy():
    rng = np.random.default_rng(4)
    u = rng.normal(size=(300, 3))
    x, y, z = u.T
    M = np.stack([x * x, y * y, x * y, z * z, x, y, z, np.ones_like(x)], axis=1)
    assert np.allclose(K.quadric_gram(u), M.T @ M, rtol=1e-12, atol=1e-12)
    A = rng.normal(size=(3, 3))
    A = A + A.T
    c0, k = rng.normal(size=3), 0.7
    d = u - c0
    want = np.abs(np.einsum("ij,jk,ik->i", d, A, d) - k) / np.maximum(2 * np.linalg.norm(d @ A, axis=1), 1e-12)
    assert np.allclose(K.quadric_distances(u, A, c0, k), want, rtol=1e-12, atol=1e-15)
    frame = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    assert np.allclose(K.spans(u, frame), np.ptp(u @ frame.T, axis=0), rtol=1e-12)


def _reference_ellipsoid(centered, frame_in, ext_in):
    """rmdata.scene.fit._upright_ellipsoid as numpy wrote it before the kernels."""
    s = float(ext_in.max())
    u = centered / s
    x, y, z = u.T
    M = np.stack([x * x, y * y, x * y, z * z, x, y, z, np.ones_like(x)], axis=1)
    theta = np.linalg.eigh(M.T @ M)[1][:, 0]
    A = np.array([[theta[0], theta[2] / 2, 0.0], [theta[2] / 2, theta[1], 0.0], [0.0, 0.0, theta[3]]])
    if theta[3] < 0:
        A, theta = -A, -theta
    plane, vec = np.linalg.eigh(A[:2, :2])
    if min(plane.min(), theta[3]) <= 1e-9 * max(plane.max(), theta[3]):
        return None
    c0 = -0.5 * np.linalg.solve(A, theta[4:7])
    K_ = float(c0 @ A @ c0 - theta[7])
    if K_ <= 0:
        return None
    d = u - c0
    grad = 2 * np.linalg.norm(d @ A, axis=1)
    dist = float(np.median(np.abs(np.einsum("ij,jk,ik->i", d, A, d) - K_) / np.maximum(grad, 1e-12))) * s
    if abs(frame_in[:, 2]).max() > 1 - 1e-9 and plane.max() <= TIE_RATIO ** 2 * plane.min():
        frame = frame_in.copy()
    else:
        frame = np.stack([[*vec[:, 0], 0.0], [*vec[:, 1], 0.0], UP])
    ext = 2 * s * np.sqrt(K_ / np.einsum("ij,jk,ik->i", frame, A, frame))
    seen = np.ptp(centered @ frame.T, axis=0)
    if np.any(ext < seen - 0.002) or np.any(ext > 2.2 * seen + 0.002):
        return None
    return frame, c0 * s, ext, dist


def _half_ellipsoid(rng, radii, yaw, n=600):
    a = rng.uniform(0, 2 * np.pi, n)
    b = rng.uniform(0, np.pi / 2, n)  # the upper half, as a camera above sees it
    p = np.c_[np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), np.sin(b)] * radii
    c, s = np.cos(yaw), np.sin(yaw)
    return p @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + rng.normal(0, 2e-4, (n, 3))


@pytest.mark.parametrize("case", ["ball", "egg", "box"])
def test_upright_ellipsoid_equals_numpy(case):
    rng = np.random.default_rng(3)
    if case == "box":
        pts = np.c_[rng.uniform(-0.04, 0.04, 500), rng.uniform(-0.02, 0.02, 500), np.full(500, 0.01)]
    else:
        pts = _half_ellipsoid(rng, [0.03, 0.03, 0.03] if case == "ball" else [0.05, 0.03, 0.02], 0.3)
    centered = pts - pts.mean(axis=0)
    frame = np.eye(3)
    ext = np.ptp(centered, axis=0)
    want = _reference_ellipsoid(centered, frame, ext)
    got = _upright_ellipsoid(centered, SimpleNamespace(frame=frame, ext=ext))
    assert (got is None) == (want is None) == (case == "box")
    if want is not None:
        assert np.allclose(got[0], want[0], atol=1e-12)
        assert np.allclose(got[1], want[1], atol=1e-12) and np.allclose(got[2], want[2], rtol=1e-12)
        assert got[3] == pytest.approx(want[3], rel=1e-12, abs=1e-15)


def test_share_inside_counts_as_numpy():
    from rmdata.records import Part
    from rmdata.scene.fit import share_inside

    rng = np.random.default_rng(7)
    for _ in range(300):
        l = rng.normal(size=3)
        l /= np.linalg.norm(l)
        n = rng.normal(size=3)
        n -= l * (n @ l)
        n /= np.linalg.norm(n)
        p = Part("p", rng.normal(size=3) * 0.1, np.abs(rng.normal(size=3)) * 0.1, l, n, np.cross(l, n))
        pts = p.center + rng.normal(size=(int(rng.integers(1, 400)), 3)) * 0.06
        local = np.abs((pts - p.center) @ np.stack([p.longitudinal, p.binormal, p.normal]).T)
        want = float(np.mean(np.all(local <= np.asarray(p.size) / 2 + 0.003, axis=1)))
        assert share_inside(pts, p, 0.003) == want
    assert share_inside(np.zeros((0, 3)), p, 0.003) == 0.0
