"""The segmenter's defaults that the CLI shows in its help: where the bundled database and checkpoint are, and the
RealSense driver's topic names and depth unit. Constants only, so that building the CLI's parser imports nothing
of the segmenter itself (``segmenter`` and ``rgbd_io`` take them from here)."""

from __future__ import annotations

from pathlib import Path

DATASETS = Path(__file__).resolve().parents[2] / "datasets"  # the project's datasets/ folder
DEFAULT_DATABASE = DATASETS / "support_db"
DEFAULT_CHECKPOINT = DATASETS / "segmenter"

DEPTH_SCALE = 0.001  # metres per depth unit: RealSense's default, millimetres
COLOR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"

__all__ = ["COLOR_TOPIC", "DATASETS", "DEFAULT_CHECKPOINT", "DEFAULT_DATABASE", "DEPTH_SCALE", "DEPTH_TOPIC",
           "INFO_TOPIC"]
