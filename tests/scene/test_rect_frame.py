"""The box fit's building blocks that now come from OpenCV and numpy: the minimum-area rectangle frame (OpenCV's
``minAreaRect``) and the share of points inside a box. Expected values come from constructions (rectangles of known
size and angle) and from an independent brute-force search over the hull's edge directions (scipy's Qhull), held
to tolerances that matter: a tenth of a degree, a micrometre, one part in a million of the area."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from rmdata.records import Part
from rmdata.scene.fit import _rect_frame, share_inside

NORMALS = {"up": [0.0, 0.0, 1.0], "x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "tilted": [0.3, -0.5, 0.81]}


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    return np.stack([a, np.cross(normal, a)])


def _min_area_by_hull_edges(xy: np.ndarray) -> float:
    """The smallest area over the rectangles aligned with each hull edge (the minimum-area rectangle has a side on
    one): the reference, by brute force."""
    hull = xy[ConvexHull(xy).vertices]
    best = np.inf
    for p, q in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        u = (q - p) / np.linalg.norm(q - p)
        v = np.array([-u[1], u[0]])
        best = min(best, float(np.ptp(hull @ u) * np.ptp(hull @ v)))
    return best


@pytest.mark.parametrize("normal", NORMALS.values(), ids=NORMALS.keys())
def test_the_frame_is_right_handed_with_the_normal_last(normal):
    rng = np.random.default_rng(3)
    n = _unit(normal)
    pts = rng.normal(size=(300, 3)) * [0.05, 0.02, 0.01]
    f = _rect_frame(pts - pts.mean(axis=0), n)
    assert np.allclose(f @ f.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(f) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(f[2], n)


@pytest.mark.parametrize("normal", NORMALS.values(), ids=NORMALS.keys())
def test_a_rectangle_in_the_plane_gives_its_long_side(normal):
    rng = np.random.default_rng(4)
    n = _unit(normal)
    basis = _plane_basis(n)
    for _ in range(50):
        angle = rng.uniform(-np.pi, np.pi)
        long, short = rng.uniform(0.03, 0.3), rng.uniform(0.005, 0.025)
        d = np.array([np.cos(angle), np.sin(angle)])
        corners = np.array([[s * long / 2, t * short / 2] for s in (-1, 1) for t in (-1, 1)])
        inner = rng.uniform(-0.5, 0.5, (200, 2)) * [long, short]
        rot2 = np.stack([d, [-d[1], d[0]]], axis=1)
        xy = np.concatenate([corners, inner]) @ rot2.T
        pts = xy @ basis + np.outer(rng.uniform(-0.01, 0.01, len(xy)), n)
        f = _rect_frame(pts - pts.mean(axis=0), n)
        want = d @ basis
        assert np.degrees(np.arccos(min(1.0, abs(float(f[0] @ want))))) < 0.1


def test_the_rectangle_has_the_minimum_area_over_random_clouds():
    rng = np.random.default_rng(5)
    for _ in range(300):
        k = int(rng.integers(5, 800))
        pts = rng.normal(size=(k, 3)) * rng.uniform(0.005, 0.1, 3)
        n = _unit(rng.normal(size=3))
        centred = pts - pts.mean(axis=0)
        f = _rect_frame(centred, n)
        local = centred @ f[:2].T
        got = float(np.ptp(local[:, 0]) * np.ptp(local[:, 1]))
        assert got <= _min_area_by_hull_edges(centred @ _plane_basis(n).T) * (1 + 1e-6) + 1e-12
        assert np.ptp(local[:, 0]) >= np.ptp(local[:, 1]) - 1e-9  # the long side first


def test_points_on_one_line_in_the_plane_give_that_line():
    t = np.linspace(-0.05, 0.05, 40)
    pts = np.stack([t * 0.6, t * 0.8, np.linspace(0.0, 0.02, 40)], axis=1)  # a line seen from above, any height
    f = _rect_frame(pts - pts.mean(axis=0), np.array([0.0, 0.0, 1.0]))
    assert abs(float(f[0] @ [0.6, 0.8, 0.0])) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("margin", [0.0, 0.005, 0.02])
def test_share_inside_counts_the_points_within_the_margin_of_a_turned_box(margin):
    rng = np.random.default_rng(6)
    c = np.cos(np.radians(30.0))
    s = np.sin(np.radians(30.0))
    lon, nor = np.array([c, s, 0.0]), np.array([0.0, 0.0, 1.0])
    part = Part("box", np.array([0.1, -0.2, 0.05]), np.array([0.08, 0.04, 0.02]), lon, nor, np.cross(lon, nor))
    local = rng.uniform(-0.08, 0.08, (4000, 3))
    frame = np.stack([part.longitudinal, part.binormal, part.normal])
    pts = part.center + local @ frame
    want = np.mean(np.all(np.abs(local) <= part.size / 2 + margin, axis=1))
    assert share_inside(pts, part, margin) == pytest.approx(want, abs=1e-12)
    assert share_inside(np.zeros((0, 3)), part, margin) == 0.0
