"""The dataset card: a README.md with the Hugging Face hub's YAML header and a body computed from the episodes
themselves (tasks, success, rounds, teacher and sampling, annotator, hints, the scene-information and action
formats, and how to load the data), so that what a card says is what the data holds.

``card_stats`` reads a dataset folder (or any iterable of episodes) once; ``render_card`` writes the Markdown for a
target (the MCAP folder itself, or one of the exports, each with its own loading snippet). ``rmdata card DIR``
prints the card of an MCAP folder; the exports write theirs beside the data.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rmdata.dialogue.reasoning import hint_kind
from rmdata.records import Episode

if TYPE_CHECKING:
    from rmdata.format.audit import AuditReport

SCENE_FORMAT = (
    "Each user turn holds the camera image and a table of the object parts: per part its centre, bounding-box size "
    "(l, w, h) and three unit axes from PCA of its point cloud (longitudinal: the longest extent; normal; binormal), "
    "then the gripper's position, its longitudinal (pointing) and binormal (finger-opening) axes and whether it is "
    "open. Units: metres, the robot's world frame."
)
ACTION_FORMAT = (
    "Every assistant turn is `<think>…</think><answer>…</answer>` and its answer ends with "
    "`ACTION: np.array([x, y, z, lx, ly, lz, bx, by, bz, g])`: the gripper's goal position, its longitudinal and "
    "binormal unit axes, and g = 1 to close / 0 to open. Annotator hints are folded into the assistant turn that "
    "answers them, as the first lines inside `<think>`."
)

# How each target is loaded, as written into its card (the snippets are exercised by the tests).
LOADERS = {
    "mcap": ("rmdata episodes (MCAP, one file per episode)",
             "from rmdata.format.store import iter_episodes\n\n"
             "for ep in iter_episodes(\"{path}\"):\n"
             "    print(ep.meta.task, ep.meta.success, len(ep.rounds))\n"
             "    messages = ep.folded  # the dialogue with the hints folded in"),
    "lerobot": ("a LeRobot v3 dataset",
                "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n\n"
                "ds = LeRobotDataset(\"{repo_id}\", root=\"{path}\")\n"
                "frame = ds[0]  # observation.state, action, the round's texts, task"),
    "trl": ("a Hugging Face dataset for TRL's SFTTrainer",
            "from datasets import load_from_disk\n\n"
            "ds = load_from_disk(\"{path}/dataset\")\n"
            "print(ds[0][\"messages\"][0])"),
    "llamafactory": ("LLaMA-Factory sharegpt JSON",
                     "# copy dataset_info.json's entry into LLaMA-Factory's data/dataset_info.json, then\n"
                     "# dataset: rmdata  (in the training YAML)\n"
                     "import json\n\n"
                     "samples = json.load(open(\"{path}/data.json\"))"),
    "qwen-vl": ("Qwen2.5-VL fine-tuning JSON",
                "import json\n\n"
                "samples = json.load(open(\"{path}/data.json\"))  # {{\"image\": [...], \"conversations\": [...]}}"),
    "rosbag2": ("ROS 2 bags (MCAP storage), one per episode",
                "from pathlib import Path\n"
                "from rosbags.highlevel import AnyReader\n\n"
                "bags = sorted(p for p in Path(\"{path}\").iterdir() if p.is_dir())\n"
                "with AnyReader(bags[:1]) as reader:\n"
                "    print([c.topic for c in reader.connections])"),
    "rosbag1": ("ROS 1 bags, one per episode",
                "from pathlib import Path\n"
                "from rosbags.highlevel import AnyReader\n\n"
                "bags = sorted(Path(\"{path}\").glob(\"*.bag\"))\n"
                "with AnyReader(bags[:1]) as reader:\n"
                "    print([c.topic for c in reader.connections])"),
}


@dataclass
class CardStats:
    """What a card says about the data, counted from the episodes."""

    episodes: int = 0
    rounds: int = 0
    tasks: dict[str, dict[str, int]] = field(default_factory=dict)  # task -> episodes, successes, rounds
    teachers: Counter = field(default_factory=Counter)  # "name (model, sampling)" -> episodes
    annotators: Counter = field(default_factory=Counter)
    hints: Counter = field(default_factory=Counter)  # hint kind -> count
    mistakes: Counter = field(default_factory=Counter)  # teacher mistake kind -> rounds
    simulators: Counter = field(default_factory=Counter)

    @property
    def successes(self) -> int:
        return sum(t["successes"] for t in self.tasks.values())


def _teacher(meta_teacher: dict) -> str:
    name = str(meta_teacher.get("name") or meta_teacher.get("kind") or "unknown")
    details = [str(meta_teacher[k]) for k in ("model",) if meta_teacher.get(k)]
    sampling = {k: meta_teacher[k] for k in ("temperature", "top_p", "max_tokens", "noise") if k in meta_teacher}
    if sampling:
        details.append(", ".join(f"{k} {v}" for k, v in sampling.items()))
    return f"{name} ({'; '.join(details)})" if details else name


def card_stats(episodes: Iterable[Episode]) -> CardStats:
    s = CardStats()
    for ep in episodes:
        m = ep.meta
        s.episodes += 1
        s.rounds += len(ep.rounds)
        t = s.tasks.setdefault(m.task, {"episodes": 0, "successes": 0, "rounds": 0})
        t["episodes"] += 1
        t["successes"] += int(m.success)
        t["rounds"] += len(ep.rounds)
        s.teachers[_teacher(m.teacher)] += 1
        s.annotators[str(m.annotator.get("name") or "none")] += 1
        s.simulators[m.env_version] += 1
        for r in ep.rounds:
            if r.hint:
                s.hints[hint_kind(r.hint) or "other"] += 1
            if r.teacher_mistake:
                s.mistakes[r.teacher_mistake] += 1
    s.tasks = dict(sorted(s.tasks.items()))
    return s


def _counts(c: Counter) -> str:
    return ", ".join(f"{k}: {v}" for k, v in c.most_common()) or "none"


def audit_table(report: AuditReport) -> str:
    """The audit's rows as a Markdown table, with its verdict: what a reader of the card can check for themselves
    with ``rmdata audit``."""
    cell = lambda text: str(text).replace("|", "\\|").replace("\n", " ")  # noqa: E731 - one table cell
    lines = [f"`rmdata audit` over the {report.episodes} episodes: **{report.verdict}**.", "",
             "| check | measured | threshold | verdict |", "|---|---|---|---|"]
    lines += [f"| {cell(c.key)}: {cell(c.title)} | {cell(c.value)} | {cell(c.threshold)} | {c.verdict} |"
              for c in report.checks]
    return "\n".join(lines)


def render_card(stats: CardStats, target: str = "mcap", *, path: str = ".", repo_id: str = "rmdata/episodes",
                title: str = "rmdata dialogues", license: str = "apache-2.0", extra: str = "",
                audit: AuditReport | None = None) -> str:
    """The card's Markdown: the hub's YAML header, then the body. ``path`` is where the loading snippet looks;
    ``audit``, the audit of the episodes it describes, goes in as a table."""
    if target not in LOADERS:
        raise ValueError(f"no card layout for {target!r}; known: {', '.join(LOADERS)}")
    what, loader = LOADERS[target]
    size = ("n<1K" if stats.episodes < 1000 else "1K<n<10K" if stats.episodes < 10000 else "10K<n<100K")
    header = ["---", f"license: {license}", "task_categories:", "- robotics", "- visual-question-answering",
              "tags:", "- rmdata", "- reasonmanip", "- manipulation", "- multi-turn", f"- {target}",
              f"size_categories:\n- {size}"]
    if target in ("trl", "lerobot"):
        files = "data.parquet" if target == "trl" else "data/*/*.parquet"
        header += ["configs:", "- config_name: default", f"  data_files: \"{files}\""]
    header.append("---")
    rate = 100.0 * stats.successes / stats.episodes if stats.episodes else 0.0
    lines = [*header, "", f"# {title}", "",
             f"{stats.episodes} episodes ({stats.successes} successful, {rate:.0f} %) with {stats.rounds} rounds "
             f"({stats.rounds / max(1, stats.episodes):.1f} per episode), stored as {what}. Each episode is a "
             "multi-round dialogue in which a teacher reasons, round after round, to the next gripper goal pose in "
             "simulation, with an annotator's hints folded in.", "",
             "## Tasks", "", "| task | episodes | successful | rounds per episode |", "|---|---:|---:|---:|"]
    for name, t in stats.tasks.items():
        lines.append(f"| {name} | {t['episodes']} | {t['successes']} | {t['rounds'] / max(1, t['episodes']):.1f} |")
    lines += ["", "## How it was made", "",
              f"- Teacher: {_counts(stats.teachers)}",
              f"- Annotator: {_counts(stats.annotators)}",
              f"- Hints by kind: {_counts(stats.hints)} ({sum(stats.hints.values())} in all)",
              f"- Rounds with a recorded teacher mistake: {_counts(stats.mistakes)}",
              f"- Simulators: {_counts(stats.simulators)}", "",
              "## Scene information", "", SCENE_FORMAT, "", "## Action format", "", ACTION_FORMAT, ""]
    if audit is not None:
        lines += ["## Audit", "", audit_table(audit), ""]
    if extra:
        lines += [extra.rstrip(), ""]
    lines += ["## How to load", "", "```python", loader.format(path=path, repo_id=repo_id), "```", ""]
    return "\n".join(lines)


def card_json(stats: CardStats) -> str:
    """The numbers of a card as JSON (for checks against ``rmdata info``)."""
    return json.dumps({"episodes": stats.episodes, "successes": stats.successes, "rounds": stats.rounds,
                       "tasks": stats.tasks, "hints": dict(stats.hints), "mistakes": dict(stats.mistakes)},
                      indent=2, sort_keys=True)


__all__ = ["ACTION_FORMAT", "LOADERS", "SCENE_FORMAT", "CardStats", "audit_table", "card_json", "card_stats",
           "render_card"]
