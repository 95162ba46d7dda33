"""RGB-D frames → scene tables (rmdata.segment.rgbd) and their files and ROS bags (rmdata.segment.rgbd_io).

Frames are rendered here by ray casting: a box of known pose and size on a table (z = 0), seen by a pinhole camera of
known K and pose, with 0.3 mm depth noise. Expected values come from that construction: seen from straight above, a
camera sees only the box's top face (its centre is the top face's centre, its long side the box's); seen from the
front at 45 degrees, the top and front faces, whose tight box is the whole box. Bags are written with rosbags' own
writers (the typestores and message builder of rmdata.format.rosbag_export) and read back by ``read_bag_frame``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion

from rmdata.dialogue.prompt import first_prompt, render_scene
from rmdata.errors import ConfigError
from rmdata.records import GripperPose, SceneInfo
from rmdata.segment.rgbd import (
    NEUTRAL_GRIPPER,
    Cleaning,
    RgbdFrame,
    clean_mask,
    frame_from_observation,
    scene_from_rgbd,
    scene_text,
)
from rmdata.segment.rgbd_io import (
    load_depth,
    load_extrinsics,
    load_frame_files,
    load_intrinsics,
    load_rgb,
    read_bag_frame,
)
from rmdata.sim.parts import PartTracker
from rmdata.sim.simulator import Observation
from rmdata.testing.bags import RS_COLOR, RS_DEPTH, RS_INFO, T0, write_realsense_bag
from rmdata.testing.clouds import abs_cos

W, H, F = 320, 240, 300.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
SIZE = np.array([0.12, 0.05, 0.03])  # l, w, h: the long side is the box's local x
YAW = np.radians(30.0)
BOX_R = np.array([[np.cos(YAW), -np.sin(YAW), 0.0], [np.sin(YAW), np.cos(YAW), 0.0], [0.0, 0.0, 1.0]])
CENTRE = np.array([0.45, 0.05, SIZE[2] / 2])  # resting on the table
COS_2DEG = np.cos(np.radians(2.0))


@dataclass
class Rendered:
    frame: RgbdFrame
    mask: np.ndarray  # the box's pixels
    table_depth: np.ndarray  # the table behind every pixel (the background a loose mask takes in)


def _extrinsic(R_wc: np.ndarray, eye: np.ndarray) -> np.ndarray:
    return np.hstack([R_wc.T, (-R_wc.T @ eye)[:, None]])


def top_down_camera() -> tuple[np.ndarray, np.ndarray]:
    """Straight down from 0.5 m above the top face (a little off its centre, turned 70 degrees): only the top face
    is visible, since the camera is inside every side face's slab."""
    a = np.radians(70.0)
    x = np.array([np.cos(a), np.sin(a), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([x, np.cross(z, x), z], axis=1), CENTRE + [0.004, -0.003, SIZE[2] / 2 + 0.5]


def front_camera() -> tuple[np.ndarray, np.ndarray]:
    """0.5 m away along the box's -y, 45 degrees up, looking at its centre: the top and the front face."""
    eye = CENTRE + 0.5 * (-np.sqrt(0.5) * BOX_R[:, 1] + np.sqrt(0.5) * np.array([0.0, 0.0, 1.0]))
    z = (CENTRE - eye) / np.linalg.norm(CENTRE - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), eye


def render(camera=top_down_camera, noise: float = 3e-4, seed: int = 0) -> Rendered:
    R_wc, eye = camera()
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    ray = np.stack([(u + 0.5 - K[0, 2]) / F, (v + 0.5 - K[1, 2]) / F, np.ones((H, W))], axis=-1)  # camera z = 1
    d = ray @ R_wc.T  # world directions; the ray parameter is then the camera depth
    o, dl = BOX_R.T @ (eye - CENTRE), d @ BOX_R  # in the box's frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-SIZE / 2 - o) / dl, (SIZE / 2 - o) / dl
    near, far = np.minimum(t1, t2).max(axis=-1), np.maximum(t1, t2).min(axis=-1)
    t_box = np.where((far >= near) & (near > 0), near, np.inf)
    t_table = np.where(d[..., 2] < 0, -eye[2] / np.where(d[..., 2] < 0, d[..., 2], -1.0), np.inf)
    mask = t_box < t_table
    depth = np.minimum(t_box, t_table) + np.random.default_rng(seed).normal(0.0, noise, (H, W))
    rgb = np.where(mask[..., None], [200, 40, 30], [90, 90, 90]).astype(np.uint8)
    return Rendered(RgbdFrame(rgb, depth, K, _extrinsic(R_wc, eye), "synthetic"), mask, t_table)


def one_part(r: Rendered, mask=None, **kw):
    result = scene_from_rgbd(r.frame, {"red box": r.mask if mask is None else mask}, **kw)
    return result, (result.scene.parts[0] if result.scene.parts else None), result.parts[0]


def with_depth(r: Rendered, depth: np.ndarray) -> RgbdFrame:
    f = r.frame
    return RgbdFrame(f.rgb, depth, f.intrinsic, f.extrinsic, f.camera)


# ------------------------------------------------------------------------------------------------ the box fit
def test_seen_from_above_the_part_is_the_top_face_along_the_long_side():
    r = render()
    _, part, note = one_part(r)
    top = CENTRE + [0.0, 0.0, SIZE[2] / 2]
    assert np.linalg.norm(part.center - top) < 0.002, part.center - top
    assert abs_cos(part.longitudinal, BOX_R[:, 0]) > COS_2DEG
    assert abs_cos(part.normal, [0.0, 0.0, 1.0]) > COS_2DEG
    # Erosion takes 2 px (1.6 mm each at 0.47 m) off every edge: the seen face is that much smaller, no more.
    pixel = 0.47 / F
    for got, true in zip(part.size[:2], SIZE[:2], strict=True):
        assert true - 2 * 3 * pixel <= got <= true + 0.001, (got, true)
    assert note.ok and note.eroded_px == 2 and note.source == "points"
    assert (note.holes, note.out_of_range, note.depth_outliers, note.spikes) == (0, 0, 0, 0)  # a clean face loses none
    assert note.points == note.after_erosion < note.pixels


def test_seen_from_the_front_the_top_and_front_faces_give_the_whole_box():
    r = render(front_camera)
    _, exact, _ = one_part(r, cleaning=Cleaning(erode_px=0))
    assert np.linalg.norm(exact.center - CENTRE) < 0.002  # exact to a pixel and the noise: deprojection, extrinsic
    _, part, note = one_part(r)
    # Erosion takes the outer edges in: symmetrically along the length; along the width (the top face's back edge)
    # and the height (the front face's bottom edge) by up to 2 px, plus the pixel sampling's up to 1, of faces at
    # 45 degrees (a pixel spans sqrt(2) of its footprint there): half of that moves the centre.
    pixel = 0.5 / F
    off = BOX_R.T @ (part.center - CENTRE)
    assert abs(off[0]) < 0.0015 and np.all(np.abs(off[1:]) < (2 + 1) * pixel * np.sqrt(2) / 2 + 0.001), off
    assert abs_cos(part.longitudinal, BOX_R[:, 0]) > COS_2DEG
    assert abs_cos(part.normal, [0.0, 0.0, 1.0]) > COS_2DEG
    assert np.all(np.abs(part.size - SIZE) < 0.008), part.size
    assert (note.depth_outliers, note.spikes) == (0, 0)  # a face at 45 degrees is no outlier


def dirty(r: Rendered, seed: int = 1) -> tuple[RgbdFrame, np.ndarray, dict[str, int]]:
    """The frame with what a real camera and segmenter get wrong, and how many pixels of each kind were planted:
    the box's edge pixels at a depth between the box and the table (flying pixels) and the mask grown by one more
    pixel into the table (two bad pixels at the edge: what the default erosion takes off),
    isolated spikes (1.5 cm: inside the depth band; 20 cm: outside it), a 3x3 blob at 2.5 m, holes and out-of-range
    returns. The planted pixels lie 5 px apart, in the box's interior: the counts are exact."""
    rng = np.random.default_rng(seed)
    depth = r.frame.depth.copy()
    edge = r.mask & ~binary_erosion(r.mask)
    depth[edge] = (depth[edge] + r.table_depth[edge]) / 2
    interior = binary_erosion(r.mask, np.ones((3, 3)), iterations=4)
    v, u = np.nonzero(interior & (np.arange(W)[None, :] % 5 == 0) & (np.arange(H)[:, None] % 5 == 0))
    k = rng.permutation(len(v))
    kinds = {"small": 12, "big": 12, "hole": 6, "far": 3, "near": 3}
    start = 0
    for kind, n in kinds.items():
        sel = k[start:start + n]
        start += n
        pv, pu = v[sel], u[sel]
        depth[pv, pu] = {"small": depth[pv, pu] + 0.015 * rng.choice([-1, 1], n), "big": depth[pv, pu] + 0.2,
                         "hole": np.where(np.arange(n) % 2, 0.0, np.nan), "far": 5.0, "near": 0.05}[kind]
    bv, bu = v[k[start]], u[k[start]]
    depth[bv - 1:bv + 2, bu - 1:bu + 2] = 2.5
    counts = {"spikes": kinds["small"], "depth_outliers": kinds["big"] + 9, "holes": kinds["hole"],
              "out_of_range": kinds["far"] + kinds["near"]}
    return with_depth(r, depth), binary_dilation(r.mask), counts


@pytest.mark.parametrize("camera", [top_down_camera, front_camera])
def test_mask_bleed_flying_pixels_spikes_and_holes_do_not_move_the_part(camera):
    r = render(camera)
    frame, loose, counts = dirty(r)
    _, clean, _ = one_part(r, loose)  # the same mask on the clean depth: its table pixels eroded the same way
    result = scene_from_rgbd(frame, {"red box": loose})
    part, note = result.scene.parts[0], result.parts[0]
    assert np.linalg.norm(part.center - clean.center) < 0.001, part.center - clean.center
    assert np.all(np.abs(part.size - clean.size) < 0.002), (part.size, clean.size)
    assert abs_cos(part.longitudinal, clean.longitudinal) > COS_2DEG
    assert {k: getattr(note, k) for k in counts} == counts
    # The same frame fit without the cleaning is far off: what the rules remove does matter.
    off = Cleaning(erode_px=0, near=0.0, far=10.0, band_min=100.0, min_support=0)
    raw = scene_from_rgbd(frame, {"red box": loose}, cleaning=off).scene.parts[0]
    assert np.linalg.norm(raw.center - clean.center) > 0.05


def test_what_is_seen_through_the_part_is_dropped():
    # A net over the box's top face: 3x3 gaps, 6 px apart, through which the camera sees 5 cm deeper (inside the depth
    # band of a 12 cm part, and each gap's pixels support each other: neither the band nor the spike rule takes them).
    r = render()
    depth = r.frame.depth.copy()
    inner = binary_erosion(r.mask, np.ones((3, 3)), iterations=4)
    gaps = np.zeros_like(r.mask)
    for v, u in zip(*np.nonzero(inner & (np.arange(W)[None, :] % 6 == 0) & (np.arange(H)[:, None] % 6 == 0)),
                    strict=True):
        gaps[v - 1:v + 2, u - 1:u + 2] = True
    gaps &= inner
    depth[gaps] += 0.05
    _, clean, _ = one_part(r)
    result = scene_from_rgbd(with_depth(r, depth), {"red box": r.mask})
    part, note = result.scene.parts[0], result.parts[0]
    assert note.behind == int(gaps.sum()) and (note.depth_outliers, note.spikes) == (0, 0)
    assert np.linalg.norm(part.center - clean.center) < 0.001 and abs(part.size[2] - clean.size[2]) < 0.002
    off = scene_from_rgbd(with_depth(r, depth), {"red box": r.mask}, cleaning=Cleaning(behind_px=0))
    assert off.parts[0].behind == 0 and off.scene.parts[0].size[2] > clean.size[2] + 0.03  # the gaps' floor counted
    # The box seen from the front at 45 degrees: its top face slopes away from the camera, and none of it is behind.
    _, _, note = one_part(render(front_camera))
    assert note.behind == 0


def test_a_thin_mask_is_eroded_less_and_the_note_says_so():
    r = render()
    v, u = np.nonzero(r.mask)
    strip = np.zeros_like(r.mask)
    v0, u0 = int(np.median(v)), int(np.median(u))
    strip[v0:v0 + 8, u0:u0 + 4] = True  # 32 px: 2 px of erosion would leave none, 1 px leaves 12 (< 20)
    _, part, note = one_part(r, strip)
    assert part is not None and (note.eroded_px, note.after_erosion, note.points) == (0, 32, 32)


def test_erosion_leaves_at_least_erode_keep_of_a_thin_mask():
    r = render()
    outline = r.mask & ~binary_erosion(r.mask, iterations=3)  # the top face's rim, 3 px wide: a hoop's ring
    _, ring, note = one_part(r, outline)
    # 1 px of erosion leaves about a third of a 3 px rim and 2 px nothing: it is not eroded at all, and its box is the
    # face's own (the full mask's, minus nothing) rather than a shrunk or fragmented one.
    assert (note.eroded_px, note.after_erosion) == (0, note.pixels)
    _, face, _ = one_part(r, cleaning=Cleaning(erode_px=0))
    assert np.linalg.norm(ring.center - face.center) < 0.001
    assert np.allclose(ring.size[:2], face.size[:2], atol=0.001)
    wide = r.mask & ~binary_erosion(r.mask, iterations=6)  # 6 px wide: 1 px of erosion leaves 4/6, 2 px 2/6
    _, _, note = one_part(r, wide)
    assert note.eroded_px == 1 and note.after_erosion >= 0.5 * note.pixels
    _, _, note = one_part(r, wide, cleaning=Cleaning(erode_keep=0.0))  # the older rule: min_points alone
    assert note.eroded_px == 2
    with pytest.raises(ConfigError, match="erode_keep is 1.5"):
        scene_from_rgbd(r.frame, {"box": r.mask}, cleaning=Cleaning(erode_keep=1.5))


def test_a_part_without_enough_points_is_reported_not_dropped():
    r = render()
    depth = r.frame.depth.copy()
    v, u = np.nonzero(r.mask)
    tiny = np.zeros_like(r.mask)
    tiny[v[:10], u[:10]] = True
    v0, u0 = int(np.median(v)), int(np.median(u))
    depth[r.mask] = np.nan
    depth[v0:v0 + 3, u0:u0 + 5] = r.frame.depth[v0:v0 + 3, u0:u0 + 5]  # all but 15 pixels: no return
    line = np.zeros_like(r.mask)
    line[int(np.median(v)), u.min() + 12:u.min() + 50] = True  # one row of the top face: collinear points
    masks = {"red box": r.mask, "speck": tiny, "ghost": np.zeros_like(r.mask), "line": line}
    full = scene_from_rgbd(render(noise=0.0).frame, masks)  # without noise, so that the line's points stay on it
    assert [p.name for p in full.scene.parts] == ["red box"]
    notes = {n.name: n for n in full.parts}
    assert [n.name for n in full.parts] == list(masks) and [n.name for n in full.failed] == ["speck", "ghost", "line"]
    assert "10 points left of 10 mask pixels" in notes["speck"].error and "at least 20" in notes["speck"].error
    assert "empty" in notes["ghost"].error
    assert notes["line"].error.startswith("no box from the points") and "collinear" in notes["line"].error
    holes = scene_from_rgbd(with_depth(r, depth), {"red box": r.mask}).parts[0]
    assert not holes.ok and holes.holes == holes.after_erosion - 15 and holes.points == 15
    assert f"15 points left of {holes.pixels} mask pixels" in holes.error and f"{holes.holes} holes" in holes.error


def test_a_part_cut_by_the_image_border_is_occluded_and_its_border_pixels_kept():
    r = render()
    u0 = int(np.nonzero(r.mask)[1].min()) + 20
    crop = K.copy()
    crop[0, 2] -= u0
    f = r.frame
    frame = RgbdFrame(f.rgb[:, u0:].copy(), f.depth[:, u0:], crop, f.extrinsic, f.camera)
    result = scene_from_rgbd(frame, {"red box": r.mask[:, u0:]})
    assert result.scene.parts[0].source == "points-occluded"
    assert "the red box runs off the edge of the image" in result.scene.seen
    keep, _ = clean_mask(frame.depth, r.mask[:, u0:], frame.intrinsic, Cleaning())
    assert keep[:, 0].any()  # the image border is no mask edge: not eroded


# ------------------------------------------------------------------------------------------------ the result
def test_the_gripper_is_the_robots_or_a_flagged_stand_in():
    r = render()
    assumed = scene_from_rgbd(r.frame, {"red box": r.mask})
    assert assumed.gripper_assumed and assumed.scene.gripper == NEUTRAL_GRIPPER
    assert any("stand-in" in n for n in assumed.notes)
    tcp = GripperPose([0.3, 0.0, 0.4], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], closed=True)
    given = scene_from_rgbd(r.frame, {"red box": r.mask}, gripper=tcp)
    assert not given.gripper_assumed and given.scene.gripper == tcp and not any("stand-in" in n for n in given.notes)


def test_scene_text_is_the_collectors_prompt_and_the_json_reads_back():
    r = render()
    result = scene_from_rgbd(r.frame, {"red box": r.mask, "ghost": np.zeros_like(r.mask)})
    assert scene_text(result) == render_scene(result.scene)
    assert scene_text(result, "pick up the red box") == first_prompt(result.scene, "pick up the red box")
    assert "orientation (roll, pitch, yaw)" in scene_text(result, representation="euler")
    data = json.loads(json.dumps(result.to_dict()))
    assert SceneInfo.from_dict(data["scene"]).to_dict() == result.scene.to_dict()
    assert data["gripper_assumed"] is True and [p["name"] for p in data["parts"]] == ["red box", "ghost"]
    assert data["parts"][1]["ok"] is False and data["parts"][0]["points"] == result.parts[0].points


def test_a_tracker_and_a_simulator_observation_go_the_adapters_way():
    r = render(front_camera)
    tracker = PartTracker()
    first = scene_from_rgbd(r.frame, {"red box": r.mask}, tracker=tracker).scene.parts[0]
    assert tracker.snapshot()["red box"] == first
    again = scene_from_rgbd(render(front_camera, seed=5).frame, {"red box": r.mask}, tracker=tracker).scene.parts[0]
    assert np.allclose(again.longitudinal, first.longitudinal, atol=0.02)  # labelled as last round's, same signs
    f = r.frame
    obs = Observation(f.rgb, f.depth, r.mask.astype(np.int64), f.intrinsic, f.extrinsic, "sim")
    via_obs = scene_from_rgbd(frame_from_observation(obs), {"red box": r.mask}).scene.parts[0]
    assert np.allclose(via_obs.center, scene_from_rgbd(f, {"red box": r.mask}).scene.parts[0].center)


def test_bad_frames_masks_and_settings_are_config_errors_that_say_why():
    r = render()
    f = r.frame
    with pytest.raises(ConfigError) as e:
        RgbdFrame(f.rgb[:100], (f.depth * 1000).astype(np.uint16), np.zeros((3, 3)), f.extrinsic * 2)
    msg = str(e.value)
    assert all(s in msg for s in ("float metres", "focal lengths", "not orthonormal")), msg
    with pytest.raises(ConfigError, match="depth is 320x240, the RGB image 320x100"):
        RgbdFrame(f.rgb[:100], f.depth, K)
    with pytest.raises(ConfigError, match=r"mask is 10x10, the frame 320x240.*'a:b'"):
        scene_from_rgbd(f, {"box": np.ones((10, 10), bool), "a:b": r.mask})
    with pytest.raises(ConfigError, match="float64"):
        scene_from_rgbd(f, {"box": r.mask.astype(float)})
    with pytest.raises(ConfigError, match="erode_px is -1.*depth range"):
        scene_from_rgbd(f, {"box": r.mask}, cleaning=Cleaning(erode_px=-1, near=2.0, far=1.0))
    with pytest.raises(ConfigError, match="at least one part"):
        scene_from_rgbd(f, {})
    assert scene_from_rgbd(f, {"box": r.mask.astype(np.uint8) * 255}).scene.parts  # a grey mask is thresholded


# ------------------------------------------------------------------------------------------------ files
def write_json(path: Path, data) -> Path:
    path.write_text(json.dumps(data))
    return path


def test_rgb_files_are_read_in_rgb_order(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])  # cv2 writes BGR
    np.testing.assert_array_equal(load_rgb(tmp_path / "c.png"), rgb)
    with pytest.raises(ConfigError, match="no such file"):
        load_rgb(tmp_path / "missing.png")
    (tmp_path / "x.png").write_text("not an image")
    with pytest.raises(ConfigError, match="not a readable image"):
        load_rgb(tmp_path / "x.png")


def test_depth_files_png_millimetres_and_npy(tmp_path):
    mm = np.array([[0, 500, 1234], [65535, 1, 800]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    np.testing.assert_allclose(load_depth(tmp_path / "d.png"), mm / 1000.0)
    np.testing.assert_allclose(load_depth(tmp_path / "d.png", depth_scale=0.0001), mm / 10000.0)
    np.save(tmp_path / "mm.npy", mm)
    np.testing.assert_allclose(load_depth(tmp_path / "mm.npy"), mm / 1000.0)
    metres = np.array([[0.5, np.nan], [0.0, 1.25]], dtype=np.float32)
    np.save(tmp_path / "m.npy", metres)
    np.testing.assert_allclose(load_depth(tmp_path / "m.npy"), metres)  # floats are metres: depth_scale not applied


@pytest.mark.parametrize("write, reason", [
    (lambda p: cv2.imwrite(str(p.with_suffix(".png")), np.full((4, 4), 200, np.uint8)), "8-bit"),
    (lambda p: cv2.imwrite(str(p.with_suffix(".png")), np.zeros((4, 4, 3), np.uint16)), "3 channels"),
    (lambda p: np.save(p.with_suffix(".npy"), np.full((4, 4), 612.0)), "millimetres"),
    (lambda p: np.save(p.with_suffix(".npy"), np.array([[{"a": 1}]], dtype=object), allow_pickle=True),
     "Python objects"),
    (lambda p: p.with_suffix(".npy").write_bytes(b"junk"), "not a numeric .npy"),
])
def test_bad_depth_files_say_why(tmp_path, write, reason):
    write(tmp_path / "d")
    path = next(tmp_path.iterdir())
    with pytest.raises(ConfigError, match=reason):
        load_depth(path)


KS = np.array([[610.5, 0.0, 321.25], [0.0, 609.75, 241.5], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("data", [
    {"K": KS.tolist()},
    {"fx": 610.5, "fy": 609.75, "cx": 321.25, "cy": 241.5, "width": 640, "height": 480},
    {"k": KS.reshape(-1).tolist(), "width": 640, "height": 480, "d": [0.0] * 5, "distortion_model": "plumb_bob"},
    {"K": KS.reshape(-1).tolist()},  # ROS 1's camera_info spells it K
], ids=["K", "fx", "ros2", "ros1"])
def test_intrinsics_in_every_accepted_form(tmp_path, data):
    np.testing.assert_array_equal(load_intrinsics(write_json(tmp_path / "k.json", data), (640, 480)), KS)


@pytest.mark.parametrize("data, reason", [
    ({"focal": 600}, "the file has keys: focal"),
    ({"K": KS.tolist(), "fx": 1.0}, "expected one of"),
    ({"fx": 600, "fy": 600, "cx": 320}, "missing cy"),
    ({"fx": "600", "fy": 600, "cx": 320, "cy": 240}, "fx is '600', not a number"),
    ({"fx": 0, "fy": 600, "cx": 320, "cy": 240}, "both must be positive"),
    ({"k": [1.0] * 8}, r"expected 3x3 \(9 numbers\)"),
    ({"K": [[600, 0, 320], [0, 600, 240], [0, 1, 1]]}, "not of the form"),
    ({"K": KS.tolist(), "width": 1280, "height": 720}, "for a 1280x720 image, the image is 640x480"),
    ([1, 2, 3], "a JSON object"),
], ids=["no-keys", "two-forms", "missing", "string", "zero-focal", "eight", "last-row", "size", "list"])
def test_bad_intrinsics_say_why(tmp_path, data, reason):
    with pytest.raises(ConfigError, match=reason):
        load_intrinsics(write_json(tmp_path / "k.json", data), (640, 480))
    (tmp_path / "bad.json").write_text("{'K': 1}")
    with pytest.raises(ConfigError, match="not JSON.*line 1"):
        load_intrinsics(tmp_path / "bad.json")


def test_extrinsics_either_way_round_give_world_to_camera(tmp_path):
    R_wc, eye = front_camera()
    pose = np.vstack([np.hstack([R_wc, eye[:, None]]), [0, 0, 0, 1]])  # camera -> world
    want = _extrinsic(R_wc, eye)
    got = load_extrinsics(write_json(tmp_path / "a.json", {"T_world_camera": pose.tolist()}))
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose(got @ np.append(eye, 1.0), 0.0, atol=1e-12)  # the camera sits at its own origin
    for T in (want, np.vstack([want, [0, 0, 0, 1]]), np.round(want, 5)):  # 3x4, 4x4, rounded in a file
        got = load_extrinsics(write_json(tmp_path / "b.json", {"T_camera_world": T.tolist()}))
        np.testing.assert_allclose(got, want, atol=1e-4)
        np.testing.assert_allclose(got[:, :3] @ got[:, :3].T, np.eye(3), atol=1e-12)  # made exactly orthonormal


@pytest.mark.parametrize("T, reason", [
    (np.diag([2.0, 2.0, 2.0, 1.0]), "not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
    (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
    (np.eye(3), "has shape"),
])
def test_bad_extrinsics_say_why(tmp_path, T, reason):
    with pytest.raises(ConfigError, match=reason):
        load_extrinsics(write_json(tmp_path / "t.json", {"T_camera_world": T.tolist()}))
    with pytest.raises(ConfigError, match="T_world_camera.*the file has keys: pose"):
        load_extrinsics(write_json(tmp_path / "u.json", {"pose": T.tolist()}))


def test_a_frame_from_files_gives_the_same_part_and_every_problem_at_once(tmp_path):
    r = render(front_camera)
    f = r.frame
    cv2.imwrite(str(tmp_path / "rgb.png"), f.rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "depth.png"), np.round(f.depth * 1000).astype(np.uint16))  # whole millimetres
    pose = np.vstack([np.hstack([f.extrinsic[:, :3].T, (-f.extrinsic[:, :3].T @ f.extrinsic[:, 3])[:, None]]),
                      [0, 0, 0, 1]])
    k = write_json(tmp_path / "k.json", {"fx": F, "fy": F, "cx": W / 2, "cy": H / 2, "d": [0.1, 0, 0, 0, 0]})
    t = write_json(tmp_path / "t.json", {"T_world_camera": pose.tolist()})
    frame = load_frame_files(tmp_path / "rgb.png", tmp_path / "depth.png", k, t)
    assert any("distortion" in n for n in frame.notes)
    part = scene_from_rgbd(frame, {"red box": r.mask}).scene.parts[0]
    assert np.linalg.norm(part.center - scene_from_rgbd(f, {"red box": r.mask}).scene.parts[0].center) < 0.002
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint16))
    with pytest.raises(ConfigError, match="depth .*small.png is 10x10, the RGB image 320x240"):
        load_frame_files(tmp_path / "rgb.png", tmp_path / "small.png", k)
    with pytest.raises(ConfigError) as e:
        load_frame_files(tmp_path / "rgb.png", tmp_path / "none.png", write_json(tmp_path / "x.json", {}), t)
    assert "none.png: no such file" in str(e.value) and "the file has keys: none" in str(e.value)


# ------------------------------------------------------------------------------------------------ ROS bags


def frames(n: int = 3, h: int = 6, w: int = 8):
    rng = np.random.default_rng(3)
    return [(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.integers(300, 2000, (h, w)).astype(np.uint16))
            for _ in range(n)]


def _write_bag(path: Path, kind: str, data, **kw) -> Path:
    return write_realsense_bag(path, kind, data, KS, **kw)


@pytest.mark.parametrize("kind, colour, depth, mcap", [
    ("rosbag2", "rgb8", "16UC1", False), ("rosbag2", "bgr8", "32FC1", True), ("rosbag2", "png", "16UC1", False),
    ("rosbag1", "rgb8", "16UC1", False)])
def test_a_bag_frame_reads_back_the_same_arrays_and_K(tmp_path, kind, colour, depth, mcap):
    data = frames()
    path = _write_bag(tmp_path / ("b.bag" if kind == "rosbag1" else "b"), kind, data, colour=colour, depth=depth,
                     mcap=mcap)
    topic = RS_COLOR + ("/compressed" if colour == "png" else "")
    frame = read_bag_frame(path, topic, index=1)
    np.testing.assert_array_equal(frame.rgb, data[1][0])
    np.testing.assert_allclose(frame.depth, data[1][1] / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(frame.intrinsic, KS)
    assert frame.stamp_ns == T0 + 100_000_000 and frame.camera == "color_optical" and frame.world_is_camera
    assert f"{RS_DEPTH}: 3.0 ms after the colour frame" in frame.notes
    np.testing.assert_array_equal(read_bag_frame(path, topic, index=-1).rgb, data[2][0])
    np.testing.assert_array_equal(read_bag_frame(path, topic, stamp=(T0 + 190_000_000) / 1e9).rgb, data[2][0])


def test_bag_pairing_refuses_frames_too_far_apart_and_says_what_the_bag_holds(tmp_path):
    path = _write_bag(tmp_path / "late", "rosbag2", frames(2), depth_dt_ms=50.0)
    with pytest.raises(ConfigError, match="depth message .* is 50.0 ms from the colour frame, more than the 20 ms"):
        read_bag_frame(path)
    assert "50.0 ms after" in " ".join(read_bag_frame(path, max_offset_s=0.1).notes)
    path = _write_bag(tmp_path / "no_depth", "rosbag2", frames(2), skip=(RS_DEPTH,))
    with pytest.raises(ConfigError) as e:
        read_bag_frame(path)
    msg = str(e.value)
    assert f"no depth topic '{RS_DEPTH}'" in msg
    assert f"The bag holds: {RS_INFO} (sensor_msgs/CameraInfo), {RS_COLOR} (sensor_msgs/Image)" in msg
    with pytest.raises(ConfigError, match="holds sensor_msgs/Image, not sensor_msgs/CameraInfo"):
        read_bag_frame(path, depth_topic=RS_INFO, info_topic=RS_COLOR)
    with pytest.raises(ConfigError, match=r"frame index 7: .* holds 2 frames"):
        read_bag_frame(_write_bag(tmp_path / "ok", "rosbag2", frames(2)), index=7)
    with pytest.raises(ConfigError, match="no ROS bag at"):
        read_bag_frame(tmp_path / "nowhere")


def test_a_bag_depth_not_aligned_to_the_colour_is_refused(tmp_path):
    data = [(rgb, np.zeros((3, 4), np.uint16)) for rgb, _ in frames(1)]
    with pytest.raises(ConfigError, match="is 4x3, the colour image 8x6: take the depth aligned"):
        read_bag_frame(_write_bag(tmp_path / "b", "rosbag2", data))
