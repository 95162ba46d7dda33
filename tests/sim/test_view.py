"""rmdata.sim.view on synthetic frames: what the image shows beyond the table is said only when true in the frame."""

from __future__ import annotations

import numpy as np

from rmdata.sim.view import Outline, occluded_outline, outline_cover, view_notes

CUBE, GRIPPER, ARM, PLATE, BOWL = 1, 2, 3, 4, 5


def frame():
    """A 64x64 frame: a cube (id 1) 1 m from the camera on a background 1.2 m away."""
    seg = np.zeros((64, 64), dtype=np.int64)
    depth = np.full((64, 64), 1.2)
    seg[20:40, 20:40], depth[20:40, 20:40] = CUBE, 1.0
    return seg, depth


def notes(seg, depth, held=(), parts=None):
    parts = parts or {"cube": np.array([CUBE]), "plate": np.array([PLATE])}
    outlines = {name: Outline(np.isin(seg, ids), depth, seg) for name, ids in parts.items()}
    return view_notes(outlines, parts, np.array([GRIPPER]), np.array([ARM]), held)


def test_a_free_part_in_full_view_gets_no_note():
    seg, depth = frame()
    assert notes(seg, depth) == ("the camera sees almost none of the plate",)


def test_a_gripper_in_front_hides_part_of_it_and_one_behind_does_not():
    seg, depth = frame()
    seg[10:30, 15:22], depth[10:30, 15:22] = GRIPPER, 0.8  # over the cube's left edge, nearer to the camera
    assert "the gripper hides part of the cube" in notes(seg, depth)
    depth[seg == GRIPPER] = 1.1  # the same pixels, behind the cube
    assert "the gripper hides part of the cube" not in notes(seg, depth)
    # the arm is told apart from the gripper
    seg[seg == GRIPPER] = ARM
    depth[seg == ARM] = 0.8
    out = notes(seg, depth)
    assert "the robot arm hides part of the cube" in out and "the gripper hides part of the cube" not in out


def test_touching_parts_at_one_depth_do_not_hide_each_other():
    seg, depth = frame()
    seg[20:40, 40:50], depth[20:40, 40:50] = PLATE, 0.995  # beside the cube, 5 mm nearer: touching, not in front
    assert not any("hides" in n for n in notes(seg, depth))
    depth[seg == PLATE] = 0.9
    assert "the plate hides part of the cube" in notes(seg, depth)
    # parts of one object never "hide" each other
    seg[seg == PLATE] = BOWL
    parts = {"spoon handle": np.array([CUBE]), "spoon bowl": np.array([BOWL])}
    assert not any("hides" in n for n in notes(seg, depth, parts=parts))


def test_held_border_and_hidden_parts():
    seg, depth = frame()
    seg[0:10, 50:64], depth[0:10, 50:64] = PLATE, 1.0
    out = notes(seg, depth, held=("cube",))
    assert out[0] == "the cube is held between the gripper's fingers"
    assert "the plate runs off the edge of the image" in out
    seg[seg == CUBE] = GRIPPER  # the gripper in front of all of it
    assert "the camera sees almost none of the cube" in notes(seg, depth)


def test_occluded_outline_is_the_one_group_cover_with_no_margin():
    seg, depth = frame()
    seg[10:30, 15:22], depth[10:30, 15:22] = GRIPPER, 0.995
    mask = seg == CUBE
    share = occluded_outline(mask, depth, seg, [GRIPPER])
    assert 0.05 < share < 0.5
    assert outline_cover(mask, depth, seg, {"g": np.array([GRIPPER])})["g"] == 0.0  # 5 mm is within the margin


def _scipy_outline_cover(mask, depth, seg, groups, ring, in_front):
    """outline_cover written out with scipy's morphology over the whole frame: the reference for the cropped one."""
    from scipy.ndimage import binary_dilation, grey_dilation

    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return dict.fromkeys(groups, 0.0)
    m = 2 * ring + 1
    y0, y1 = max(0, ys.min() - m), min(mask.shape[0], ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(mask.shape[1], xs.max() + m + 1)
    mask, depth, seg = mask[y0:y1, x0:x1], depth[y0:y1, x0:x1], seg[y0:y1, x0:x1]
    outline = binary_dilation(mask, iterations=ring) & ~mask
    n = int(outline.sum())
    if n == 0:
        return dict.fromkeys(groups, 0.0)
    beside = grey_dilation(np.where(mask, depth, 0.0), size=2 * ring + 1)
    front = outline & (depth > 0) & (depth < beside - in_front)
    return {g: float((front & np.isin(seg, ids)).sum()) / n for g, ids in groups.items()}


def test_outline_cover_equals_scipys_morphology_exactly():
    rng = np.random.default_rng(0)
    groups = {"a": np.array([1, 2]), "b": np.array([3]), "none": np.array([], dtype=np.int64)}
    covered = 0
    for _ in range(1500):  # masks cut by the image border, empty, full, one pixel wide
        h, w = (int(x) for x in rng.integers(2, 40, 2))
        seg = rng.integers(-1, 6, (h, w))
        depth = np.where(rng.random((h, w)) < 0.1, 0.0, rng.random((h, w)))
        mask = seg == 0 if rng.random() < 0.3 else rng.random((h, w)) < rng.random() * 0.6
        ring, in_front = int(rng.integers(1, 4)), float(rng.choice([0.0, 0.01, 0.3]))
        got = outline_cover(mask, depth, seg, groups, ring, in_front)
        assert got == _scipy_outline_cover(mask, depth, seg, groups, ring, in_front)
        covered += any(v > 0 for v in got.values())
    assert covered > 500


def test_an_outline_bounds_its_mask_and_deprojecting_within_them_gives_numpys_points():
    from rmdata.sim.simulator import deproject

    rng = np.random.default_rng(1)
    K = np.array([[120.0, 0.0, 64.0], [0.0, 120.0, 48.0], [0.0, 0.0, 1.0]])
    E = np.concatenate([np.linalg.qr(rng.normal(size=(3, 3)))[0], rng.normal(size=(3, 1))], axis=1)
    for _ in range(200):
        h, w = (int(x) for x in rng.integers(2, 60, 2))
        mask = rng.random((h, w)) < rng.random() * 0.3
        if rng.random() < 0.5:  # a blob, as a part is
            mask[:] = False
            y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
            mask[y:y + int(rng.integers(1, 9)), x:x + int(rng.integers(1, 9))] = True
        depth = np.where(rng.random((h, w)) < 0.1, 0.0, rng.random((h, w)) + 0.5)
        outline = Outline(mask, depth, np.zeros((h, w), np.int32))
        ys, xs = np.nonzero(mask)
        assert outline.area == len(ys)
        if len(ys):
            assert outline.bounds == (ys.min(), ys.max() + 1, xs.min(), xs.max() + 1)
            assert outline.border == bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        full = deproject(depth, mask, K, E)
        assert np.allclose(deproject(depth, mask, K, E, bounds=outline.bounds), full, rtol=0, atol=1e-9)  # 1 nm
        # numpy's form over the whole frame, the reference the windowed one is held to
        v, u = np.nonzero(mask & (depth > 0))
        z = depth[v, u]
        cam = np.stack([(u + 0.5 - K[0, 2]) * z / K[0, 0], (v + 0.5 - K[1, 2]) * z / K[1, 1], z], axis=1)
        assert np.allclose(full, (cam - E[:3, 3]) @ E[:3, :3], rtol=0, atol=1e-9)
