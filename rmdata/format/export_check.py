"""``rmdata validate OUT`` on an export: what a trainer or publisher would trip over, checked without the
exporters' code (plain JSON, parquet and file reads).

- SFT exports (``rmdata_export.json`` of kind "sft"): the sample count the manifest states; per sample, every
  ``<image>`` placeholder (or ``{"type": "image"}`` part) matched by one image that exists; every assistant turn's
  ACTION parses, its axes unit and orthogonal as written (the parser's corrections count as problems).
- ROS bag exports: one finished bag per exported episode (no half bags under a final name).
- LeRobot exports (``meta/info.json`` + ``meta/rmdata_episodes.jsonl``): the side file's episodes and frames equal
  LeRobot's totals; every ``action`` row is finite with unit, orthogonal axes.

With ``source`` (the dataset folder exported), the exported episodes must be episodes of that folder (by source id),
and the counts must be those of its successful episodes (the default selection).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rmdata.dialogue.action import parse_action
from rmdata.errors import ActionParseError
from rmdata.records import IMAGE_MARKER

# |axis| - 1 and l . b beyond this are not unit / orthogonal: 3 printed decimals leave up to ~1e-3 of each.
AXIS_TOL = 2e-3
_ACTION_NUMBERS = re.compile(r"ACTION:\s*np\.array\(\[([^\]]*)\]\)")


@dataclass
class ExportCheck:
    kind: str = ""
    items: int = 0  # samples, bags or frames checked
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def export_kind(path: Path) -> str | None:
    """"sft", "rosbag" or "lerobot" for an export folder, None for anything else (an rmdata dataset folder)."""
    path = Path(path)
    marker = path / "rmdata_export.json"
    if marker.is_file():
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
        except ValueError:
            return None
        return "sft" if info.get("kind") == "sft" else "rosbag" if "ROS bags" in str(info.get("export")) else None
    if (path / "meta" / "info.json").is_file() and (path / "meta" / "rmdata_episodes.jsonl").is_file():
        return "lerobot"
    return None


def _action_problem(text: str) -> str | None:
    try:
        a = parse_action(text)
    except ActionParseError as e:
        return f"ACTION does not parse: {e}"
    if not a.corrections:
        return None
    # The parser corrects any deviation; judge the numbers as written, within what 3 printed decimals allow.
    m = _ACTION_NUMBERS.findall(text)
    v = np.array([float(x) for x in m[-1].split(",")]) if m else np.zeros(10)
    l, b = v[3:6], v[6:9]
    off = max(abs(np.linalg.norm(l) - 1), abs(np.linalg.norm(b) - 1), abs(float(l @ b)))
    return None if off <= AXIS_TOL else f"ACTION axes not unit/orthogonal as written ({', '.join(a.corrections)})"


def _sft_samples(out: Path, target: str) -> list[tuple[list[tuple[str, str]], int, list[bool]]]:
    """Per sample: (role, text) of its messages with images as IMAGE_MARKER, its image count, whether each exists."""
    if target == "trl":
        import pyarrow.parquet as pq

        samples = []
        for row in pq.read_table(out / "data.parquet").to_pylist():
            msgs = [(m["role"], "".join(IMAGE_MARKER if p.get("type") == "image" else (p.get("text") or "")
                                        for p in m["content"])) for m in row["messages"]]
            imgs = row.get("images") or []
            samples.append((msgs, len(imgs), [bool(i and (i.get("bytes") or i.get("path"))) for i in imgs]))
        return samples
    data = json.loads((out / "data.json").read_text(encoding="utf-8"))
    samples = []
    for s in data:
        if target == "qwen-vl":
            msgs = [("user" if m["from"] == "human" else "assistant", m["value"]) for m in s["conversations"]]
            imgs = s.get("image") or []
        else:
            msgs = [(m["role"], m["content"]) for m in s["messages"]]
            imgs = s.get("images") or []
        imgs = [imgs] if isinstance(imgs, str) else imgs
        samples.append((msgs, len(imgs), [(out / i).is_file() for i in imgs]))
    return samples


def _check_sft(out: Path, info: dict, check: ExportCheck) -> list[str]:
    samples = _sft_samples(out, info["target"])
    check.items = len(samples)
    if len(samples) != info.get("n_samples"):
        check.problems.append(f"{len(samples)} samples, the manifest says {info.get('n_samples')}")
    for k, (msgs, n_images, exist) in enumerate(samples):
        markers = sum(t.count(IMAGE_MARKER) for _, t in msgs)
        if markers != n_images:
            check.problems.append(f"sample {k}: {markers} image placeholders, {n_images} images")
        if not all(exist):
            check.problems.append(f"sample {k}: {exist.count(False)} image file(s) missing")
        for j, (role, text) in enumerate(msgs):
            problem = _action_problem(text) if role == "assistant" else None
            if problem:
                check.problems.append(f"sample {k} message {j}: {problem}")
    return [e["source_id"] for e in info.get("episodes", [])]


def _check_rosbag(out: Path, check: ExportCheck) -> list[str]:
    bags = [p for p in out.iterdir() if not p.name.startswith(".") and (p.is_dir() or p.suffix == ".bag")]
    check.items = len(bags)
    for b in bags:
        if b.is_dir() and not (b / "metadata.yaml").is_file():
            check.problems.append(f"{b.name}: a bag folder without metadata.yaml (unfinished)")
    # Bag names end in the first 8 hex digits of the episode's source id.
    return [b.stem.rsplit("-", 1)[-1] for b in bags]


def _check_lerobot(out: Path, check: ExportCheck) -> list[str]:
    import pyarrow.parquet as pq

    info = json.loads((out / "meta" / "info.json").read_text(encoding="utf-8"))
    side = [json.loads(line) for line in (out / "meta" / "rmdata_episodes.jsonl").read_text().splitlines() if line]
    if len(side) != info.get("total_episodes"):
        check.problems.append(f"side file lists {len(side)} episodes, LeRobot {info.get('total_episodes')}")
    frames = sum(int(e.get("frames", 0)) for e in side)
    if frames != info.get("total_frames"):
        check.problems.append(f"side file counts {frames} frames, LeRobot {info.get('total_frames')}")
    rows = 0
    for f in sorted((out / "data").rglob("*.parquet")):
        actions = np.asarray(pq.read_table(f, columns=["action"]).column("action").to_pylist(), dtype=float)
        rows += len(actions)
        if len(actions) and not np.isfinite(actions).all():
            check.problems.append(f"{f.relative_to(out)}: non-finite actions")
            continue
        for name, axis in (("longitudinal", actions[:, 3:6]), ("binormal", actions[:, 6:9])):
            bad = np.abs(np.linalg.norm(axis, axis=1) - 1) > AXIS_TOL
            if bad.any():
                check.problems.append(f"{f.relative_to(out)}: {int(bad.sum())} actions with a non-unit {name} axis")
        dots = np.abs(np.einsum("ij,ij->i", actions[:, 3:6], actions[:, 6:9])) if len(actions) else np.zeros(0)
        if (dots > AXIS_TOL).any():
            check.problems.append(f"{f.relative_to(out)}: {int((dots > AXIS_TOL).sum())} actions with axes not "
                                  "orthogonal")
    check.items = rows
    if rows != info.get("total_frames"):
        check.problems.append(f"{rows} rows in data/, LeRobot's info says {info.get('total_frames')}")
    return [e["source_id"] for e in side]


def check_export(out: Path | str, source: Path | str | None = None) -> ExportCheck:
    """Check the export in ``out`` (see the module docstring); ``source``: the dataset folder it was made from."""
    from rmdata.format.export import file_id
    from rmdata.format.store import episode_files, read_meta

    out = Path(out)
    check = ExportCheck(kind=export_kind(out) or "")
    if not check.kind:
        check.problems.append(f"{out} is not an rmdata export")
        return check
    if check.kind == "sft":
        ids = _check_sft(out, json.loads((out / "rmdata_export.json").read_text(encoding="utf-8")), check)
    elif check.kind == "rosbag":
        ids = _check_rosbag(out, check)
    else:
        ids = _check_lerobot(out, check)
    if len(set(ids)) != len(ids):
        check.problems.append(f"{len(ids) - len(set(ids))} episode(s) exported twice")
    if source is not None:
        kept = {file_id(f): f for f in episode_files(Path(source), include_failed=True)}
        unknown = [i for i in ids if not any(k.startswith(i) for k in kept)]
        if unknown:
            check.problems.append(f"{len(unknown)} exported episode(s) are not in {source}")
        successful = sum(read_meta(f).success for f in episode_files(Path(source)))
        if len(set(ids)) != successful:
            check.problems.append(f"{len(set(ids))} episodes exported, {source} holds {successful} successful ones")
    return check


__all__ = ["ExportCheck", "check_export", "export_kind"]
