"""``rmdata export``: one entry point over the export targets, each in its own module and imported only when used
(LeRobot's import alone costs ~10 s), and the dataset card written beside every export.

    LeRobot v3            lerobot_export.export_lerobot   (LeRobot's own create/add_frame/save_episode/finalize)
    ROS 2 / ROS 1 bags    rosbag_export.export_rosbag     (rosbags' writers: MCAP + zstd / LZ4)
    SFT datasets          sft_export.export_sft           (TRL datasets, LLaMA-Factory and Qwen2.5-VL JSON)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rmdata.errors import ConfigError
from rmdata.format.card import card_stats, render_card
from rmdata.format.durable import write_text_atomic
from rmdata.format.export import ExportSelection, ExportSummary, iter_selected

TARGETS = ("lerobot", "rosbag2", "rosbag1", "trl", "llamafactory", "qwen-vl")
SFT_TARGETS = ("trl", "llamafactory", "qwen-vl")


@dataclass(frozen=True)
class ExportRequest:
    """An export as the CLI asks for it; the options a target does not use are ignored by it."""

    target: str
    selection: ExportSelection
    out: Path
    image_mode: str = "video"  # lerobot: "video" or "images"
    writers: int | None = None  # lerobot: writer processes of a new export (None: one per core, for enough files)
    repo_id: str = "rmdata/episodes"  # lerobot
    samples: str = "dialogue"  # sft: "dialogue" or "round"
    max_images: int | None = None  # sft
    mask_mistakes: bool = False  # sft
    representation: str = "axis"  # sft: the texts in the axis (the paper's) or the Euler representation
    overwrite: bool = False  # sft, bags
    progress: bool = False
    card: bool = True  # write README.md (the dataset card) into the export


def run_export(req: ExportRequest) -> ExportSummary:
    if req.target not in TARGETS:
        raise ConfigError(f"unknown export target {req.target!r}; known: {', '.join(TARGETS)}")
    if req.representation != "axis" and req.target not in SFT_TARGETS:
        raise ConfigError(f"--representation {req.representation} reformats the dialogue texts of the SFT exports "
                          f"({', '.join(SFT_TARGETS)}); {req.target} keeps the episodes' own")
    out = Path(req.out)
    if req.target == "lerobot":
        from rmdata.format.lerobot_export import LeRobotExportConfig, export_lerobot

        summary = export_lerobot(LeRobotExportConfig(selection=req.selection, out=out, repo_id=req.repo_id,
                                                     image_mode=req.image_mode, progress=req.progress,
                                                     writers=req.writers))
    elif req.target in ("rosbag2", "rosbag1"):
        from rmdata.format.rosbag_export import RosbagExportConfig, export_rosbag

        summary = export_rosbag(RosbagExportConfig(selection=req.selection, out=out, kind=req.target,
                                                   overwrite=req.overwrite, progress=req.progress))
    else:
        from rmdata.format.sft_export import SftExportConfig, export_sft

        summary = export_sft(SftExportConfig(selection=req.selection, out=out, target=req.target,
                                             samples=req.samples, max_images=req.max_images,
                                             mask_mistakes=req.mask_mistakes, overwrite=req.overwrite,
                                             progress=req.progress, representation=req.representation))
    if req.card:
        write_card(req, out)
    return summary


def write_card(req: ExportRequest, out: Path) -> Path:
    """README.md in ``out``, counted from the episodes the export took (atomically: a card is never half there)."""
    from rmdata.format.audit import AuditConfig, run_audit

    sel = req.selection
    stats = card_stats(s.episode for s in iter_selected(sel))
    audit = run_audit(AuditConfig(path=sel.source, include_failed=not sel.success_only, tasks=tuple(sel.tasks)))
    text = render_card(stats, req.target, path=str(out), repo_id=req.repo_id,
                       title=f"rmdata dialogues ({req.target} export)", audit=audit)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "README.md", text)
    return out / "README.md"


__all__ = ["SFT_TARGETS", "TARGETS", "ExportRequest", "run_export", "write_card"]
