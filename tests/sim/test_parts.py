"""rmdata.sim.parts on synthetic clouds (no simulator): the per-simulator part tracker holds a still part's box
while something hides some of it and labels an exact box standing in as the last estimate was, and the occlusion
checks on pixel masks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.records import Part
from rmdata.scene.fit import part_from_points
from rmdata.sim.parts import POINTS_OCCLUDED, PartTracker
from rmdata.sim.view import Outline, is_occluded, touches_border

CUBE = 0.04


def seen_box(size, Q, t, view, rng, n=500):
    """Points on the faces of a box (size along its own axes, rotation Q, centre t) turned toward ``view``."""
    half = np.asarray(size, float) / 2
    faces = [(k, sgn) for k in range(3) for sgn in (1.0, -1.0) if sgn * (Q[:, k] @ view) > 0.05]
    out = []
    for k, sgn in faces:
        local = rng.uniform(-half, half, size=(n // len(faces), 3))
        local[:, k] = sgn * half[k]
        out.append(local)
    return np.vstack(out) @ Q.T + t


def view_from(azimuth_deg, elevation_deg):
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def yaw(deg):
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def test_the_tracker_holds_a_still_part_while_it_is_partly_hidden():
    rng = np.random.default_rng(6)
    view = view_from(-150, 40)
    pts = seen_box([CUBE] * 3, yaw(20), [0.1, 0, 0.02], view, rng)
    tracker = PartTracker()
    full = tracker.from_points("cube", pts, occluded=False)
    tracker.remember([full])
    cut = pts[pts[:, 2] > 0.015]  # the arm hides its lower part: the box of what is left is 2.5 cm high
    assert part_from_points("cube", cut).size.min() < 0.03
    held = tracker.from_points("cube", cut, occluded=True)
    assert held.source == POINTS_OCCLUDED and held.n_points == len(cut)
    np.testing.assert_allclose(held.size, full.size, atol=1e-12)
    np.testing.assert_allclose(held.center, full.center, atol=1e-12)
    # seen whole, a fresh estimate; moved while hidden, a fresh estimate too
    assert tracker.from_points("cube", cut, occluded=False).size.min() < 0.03
    moved = tracker.from_points("cube", cut + [0.03, 0, 0], occluded=True)
    assert moved.center[0] == pytest.approx(full.center[0] + 0.03, abs=0.004)
    tracker.reset()
    assert tracker.from_points("cube", cut, occluded=True).size.min() < 0.03  # a new episode: nothing to hold


def test_an_exact_box_standing_in_is_labelled_as_last_round():
    tracker = PartTracker()
    seen = Part("cube", [0, 0, 0.02], [0.040, 0.040, 0.040], [0, 1, 0], [0, 0, 1], [1, 0, 0])
    tracker.remember([seen])
    exact = Part("cube", [0, 0, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0], source="mesh")
    out = tracker.from_exact(exact)
    np.testing.assert_allclose(out.longitudinal, [0, 1, 0], atol=1e-12)
    assert out.source == "mesh"


def test_a_part_cut_by_the_image_border_counts_as_occluded():
    mask = np.zeros((40, 40), dtype=bool)
    depth = np.ones((40, 40))
    seg = np.zeros((40, 40), dtype=np.int32)
    mask[10:20, 10:20] = True
    assert not touches_border(mask) and not is_occluded(Outline(mask, depth, seg), [7])
    mask[10:20, 0:5] = True
    assert touches_border(mask) and is_occluded(Outline(mask, depth, seg), [7])
