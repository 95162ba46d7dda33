"""A round's frame with its scene table drawn on it, through the camera calibration the episode recorded.

Per part: its box (centre, size along its longitudinal / binormal / normal axes) as 12 projected edges and its three
axes from the centre (longitudinal red, binormal green, normal blue, as in rmdata's Foxglove scene; a fixed 6 cm,
so that a thin part's axes stay visible), with its name. The gripper (white) and the round's goal pose, when its
ACTION parsed (magenta): the TCP point, the longitudinal (pointing) axis and the binormal (finger-opening) axis.
What lies behind the camera is not drawn. A frame without calibration (episodes written before it was recorded) is
returned as it is, with a note. The output is upscaled (nearest pixel) to at least ``min_side`` so that lines stay
legible on small frames.
"""

from __future__ import annotations

import numpy as np

from rmdata.records import GoalPose, Image, SceneInfo

AXIS_M = 0.06
# The axes' colours of rmdata's Foxglove scene (foxglove_msgs.AXIS_COLOURS), so that both views read alike.
COLOURS_BGR = {"longitudinal": (40, 40, 230), "binormal": (50, 190, 40), "normal": (240, 90, 50)}
BOX_BGR, GRIPPER_BGR, GOAL_BGR = (0, 220, 255), (255, 255, 255), (220, 60, 220)


def project(image: Image, points: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 2) pixels of ``image``'s camera (NaN where a point is behind it)."""
    K = np.asarray(image.intrinsic, dtype=float).reshape(3, 3)
    E = np.asarray(image.extrinsic, dtype=float).reshape(3, 4)
    cam = points @ E[:, :3].T + E[:, 3]
    uvw = cam @ K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    uv[cam[:, 2] <= 1e-6] = np.nan
    return uv


def box_corners(center: np.ndarray, size: np.ndarray, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    half = signs * (np.asarray(size, dtype=float) / 2)
    return center + half @ np.stack(axes)


# Edges of box_corners' 8 corners: pairs that differ in one sign.
EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def decode(image: Image) -> np.ndarray:
    import cv2

    bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"the {image.format} frame does not decode")
    return bgr


def draw(image: Image, scene: SceneInfo, goal: GoalPose | None = None, min_side: int = 512) -> np.ndarray:
    """The frame (BGR uint8) with the overlay, upscaled to ``min_side``."""
    import cv2

    frame = decode(image)
    h, w = frame.shape[:2]
    s = max(1, int(np.ceil(min_side / max(1, min(h, w)))))
    out = cv2.resize(frame, (w * s, h * s), interpolation=cv2.INTER_NEAREST) if s > 1 else frame.copy()
    if image.intrinsic is None or image.extrinsic is None:
        cv2.putText(out, "no camera calibration recorded", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 255), 1,
                    cv2.LINE_AA)
        return out

    def pt(uv: np.ndarray) -> tuple[int, int] | None:
        if not np.all(np.isfinite(uv)) or np.any(np.abs(uv) > 1e5):
            return None
        return int(round(uv[0] * s)), int(round(uv[1] * s))

    def line(a: np.ndarray, b: np.ndarray, colour, thick: int = 1) -> None:
        pa, pb = pt(a), pt(b)
        if pa and pb:
            cv2.line(out, pa, pb, colour, thick, cv2.LINE_AA)

    for part in scene.parts:
        axes = (part.longitudinal, part.binormal, part.normal)
        corners = project(image, box_corners(part.center, part.size, axes))
        for a, b in EDGES:
            line(corners[a], corners[b], BOX_BGR, 1)
        ends = project(image, np.stack([part.center] + [part.center + AXIS_M * getattr(part, n)
                                                       for n in COLOURS_BGR]))
        for k, name in enumerate(COLOURS_BGR):
            line(ends[0], ends[k + 1], COLOURS_BGR[name], 2)
        label = pt(ends[0])
        if label:
            cv2.putText(out, part.name, (label[0] + 4, label[1] - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, BOX_BGR, 1,
                        cv2.LINE_AA)
    poses = [(scene.gripper.position, scene.gripper.longitudinal, scene.gripper.binormal, GRIPPER_BGR, "gripper")]
    if goal is not None:
        poses.append((goal.position, goal.longitudinal, goal.binormal, GOAL_BGR, "goal"))
    for pos, lon, bin_, colour, name in poses:
        p = project(image, np.stack([pos, pos + AXIS_M * lon, pos - 0.5 * AXIS_M * bin_, pos + 0.5 * AXIS_M * bin_]))
        line(p[0], p[1], colour, 2)
        line(p[2], p[3], colour, 2)
        c = pt(p[0])
        if c:
            cv2.circle(out, c, 4, colour, -1, cv2.LINE_AA)
            cv2.putText(out, name, (c[0] + 6, c[1] + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return out


def draw_jpeg(image: Image, scene: SceneInfo, goal: GoalPose | None = None, min_side: int = 512) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", draw(image, scene, goal, min_side), [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf)


__all__ = ["box_corners", "draw", "draw_jpeg", "project"]
