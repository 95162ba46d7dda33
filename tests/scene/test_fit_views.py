"""Box fits of what a camera sees (part_from_points on partial views): a cube from a corner, gravity-aligned boxes,
round parts completed behind their visible half (balls, lying capsules, and cans that must not be stretched), and the
tracking across rounds (``prior``, ``follow_prior``): the choice among symmetry-equivalent axes and signs is kept,
a real turn is followed. The clouds come from rmdata.testing.clouds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rmdata.records import Part
from rmdata.scene.fit import TIE_RATIO, follow_prior, part_from_points
from rmdata.testing.clouds import (
    angle_deg,
    assert_frame_ok,
    assert_sign_convention,
    cylinder_surface,
    seen_box,
    seen_capsule,
    seen_ellipsoid,
    view_from,
    yaw,
)

# --------------------------------------------------------------------------------------------------------------------
# What a camera sees: only the surface turned toward it. Faces are sampled as a depth camera's pixel grid would (density
# by projected area), with 0.3 mm of depth noise along the line of sight.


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

