"""The Simulator seam: what the collector needs from any simulator, and nothing of how it gets it.

Adapters own every simulator quirk (ManiSkill3's private observation mode, MetaWorld's upside-down cameras...);
nothing above them knows one simulator from another.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from rmdata.records import GoalPose, Image, Outcome, SceneInfo


@dataclass(frozen=True)
class Observation:
    """One rendered camera frame: RGB (H, W, 3) uint8, depth (H, W) float metres (0 = no return), segmentation
    (H, W) int ids, the camera intrinsics K (3x3) and its world-to-camera extrinsic (3x4, OpenCV convention)."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    camera: str = "base_camera"
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class TaskInfo:
    """What the collector records about the task an adapter runs."""

    name: str
    instruction: str
    env_id: str
    env_version: str
    reset_kwargs: dict


class Simulator(Protocol):
    task: TaskInfo

    def reset(self, seed: int) -> Observation: ...

    def observe(self) -> Observation: ...

    def scene(self, obs: Observation) -> SceneInfo: ...

    def part_masks(self, obs: Observation) -> dict[str, np.ndarray]:
        """Every named part's ground-truth pixels in ``obs`` (an observation of the current episode): part name ->
        (H, W) bool mask, one entry per part the task names (in its order), empty where the part is out of view or
        hidden. The simulator's own segmentation, the pixels ``scene`` reads the parts from; for building and
        measuring part segmenters (the support database), never for teachers."""
        ...

    def execute(self, goal: GoalPose) -> Outcome: ...

    def success(self) -> bool: ...

    def state(self) -> dict:
        """Privileged simulator state for the scripted annotator (a person watching sees as much);
        never for teachers."""
        ...

    def close(self) -> None: ...


class Rewindable(Protocol):
    """Optional, beside Simulator: a simulator that can go back to an earlier moment (the terminal annotator's
    /redo and /undo). ``snapshot()`` returns an opaque object holding everything ``execute`` changes (physics state
    and the adapter's own, such as its gripper command); ``restore(s)`` puts it all back, so that ``state()`` and
    ``scene()`` read as they did at the snapshot. A snapshot belongs to the episode it was taken in (a reset may
    rebuild the scene) and may be restored any number of times."""

    def snapshot(self) -> object: ...

    def restore(self, snapshot: object) -> None: ...


def can_rewind(sim: object) -> bool:
    return callable(getattr(sim, "snapshot", None)) and callable(getattr(sim, "restore", None))


def encode_image(rgb: np.ndarray, fmt: str = "jpeg", quality: int = 90, camera: str = "base_camera",
                 intrinsic: np.ndarray | None = None, extrinsic: np.ndarray | None = None) -> Image:
    """The frame encoded as ``fmt``, with the camera's calibration when given (Observation.intrinsic/extrinsic)."""
    import cv2

    # cvtColor, not rgb[..., ::-1] made contiguous: the same bytes, ~20 times faster (the copy through a negative
    # stride cost more than the JPEG encoding itself).
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        raise ValueError(f"unknown image format {fmt!r}")
    if not ok:
        raise RuntimeError("image encoding failed")
    return Image(bytes(buf), fmt, int(rgb.shape[1]), int(rgb.shape[0]), camera,
                 None if intrinsic is None else tuple(np.asarray(intrinsic, float).reshape(-1)),
                 None if extrinsic is None else tuple(np.asarray(extrinsic, float).reshape(-1)))


def deproject(depth: np.ndarray, mask: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray,
              bounds: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """World-frame points of the masked pixels with a depth return — the path a real RGB-D camera takes; row by row.
    ``bounds``: rows and columns (first, end) that hold every masked pixel, where the caller knows them (a part's
    ``Outline``): only that window is read. Pixel centres sit at +0.5 in the OpenCV convention."""
    y0, y1, x0, x1 = bounds if bounds is not None else (0, mask.shape[0], 0, mask.shape[1])
    d = np.asarray(depth)[y0:y1, x0:x1]
    v, u = np.nonzero(np.asarray(mask)[y0:y1, x0:x1] & (d > 0))
    z = d[v, u]
    fx, fy, cx, cy = intrinsic[0, 0], intrinsic[1, 1], intrinsic[0, 2], intrinsic[1, 2]
    cam = np.stack([(u + (x0 + 0.5 - cx)) * z / fx, (v + (y0 + 0.5 - cy)) * z / fy, z], axis=1)
    return (cam - extrinsic[:3, 3]) @ extrinsic[:3, :3]
