"""``rmdata info DIR --plot OUT.png``: one figure of a dataset folder (matplotlib, Agg: a file, no display).

Four panels: episodes and successes per task (kept and failed-kept episodes alike); rounds per episode; hints per
episode; and the mean seconds per round split by stage (``rmdata.collect.episode.TIMING_KEYS``: the simulator, the
render, the scene table, the prompt, the teacher, waiting for a CPU slot, parsing, the annotator), per task.
Unreadable files are left out and counted in the title.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

from rmdata.errors import EpisodeFormatError
from rmdata.format import store

STAGES = ("sim", "render", "scene", "prompt", "teacher", "cpu_wait", "parse", "annotate")


def collect_stats(folder: Path) -> dict:
    tasks: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    rounds, hints = [], []
    stage_sum: dict[str, Counter] = defaultdict(Counter)
    stage_rounds: Counter = Counter()
    unreadable = 0
    for f in store.episode_files(folder, include_failed=True):
        try:
            ep = store.load_episode(f)
        except EpisodeFormatError:
            unreadable += 1
            continue
        t = ep.meta.task
        tasks[t][0] += 1
        tasks[t][1] += int(ep.meta.success)
        rounds.append(len(ep.rounds))
        hints.append(sum(r.hint is not None for r in ep.rounds))
        for r in ep.rounds:
            stage_rounds[t] += 1
            for k in STAGES:
                stage_sum[t][k] += float(r.timings.get(k, 0.0))
    stages = {t: {k: stage_sum[t][k] / stage_rounds[t] for k in STAGES} for t in stage_rounds}
    return {"tasks": dict(tasks), "rounds": rounds, "hints": hints, "stages": stages, "unreadable": unreadable}


def plot_dataset(folder: Path | str, out: Path | str) -> dict:
    """Draw the figure of ``folder`` into ``out`` (PNG); returns the numbers drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder, out = Path(folder), Path(out)
    s = collect_stats(folder)
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    names = sorted(s["tasks"])
    x = range(len(names))
    ax[0, 0].bar(x, [s["tasks"][n][0] for n in names], label="episodes", color="#bbbbbb")
    ax[0, 0].bar(x, [s["tasks"][n][1] for n in names], label="successes", color="#3a923a")
    ax[0, 0].set_xticks(list(x), names, rotation=30, ha="right")
    ax[0, 0].set(title="episodes and successes per task")
    ax[0, 0].legend()
    for a, key, title in ((ax[0, 1], "rounds", "rounds per episode"), (ax[1, 0], "hints", "hints per episode")):
        values = s[key]
        top = max(values, default=0)
        a.hist(values, bins=range(0, top + 2), align="left", rwidth=0.85, color="#4a74c9")
        a.set(title=title, xlabel=key, ylabel="episodes")
        if top <= 30:
            a.set_xticks(range(0, top + 1))
    bottom = [0.0] * len(s["stages"])
    stage_tasks = sorted(s["stages"])
    for k in STAGES:
        vals = [s["stages"][t][k] for t in stage_tasks]
        ax[1, 1].bar(range(len(stage_tasks)), vals, bottom=bottom, label=k)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    ax[1, 1].set_xticks(range(len(stage_tasks)), stage_tasks, rotation=30, ha="right")
    ax[1, 1].set(title="seconds per round, by stage", ylabel="s")
    ax[1, 1].legend(fontsize=7, ncol=2)
    n = sum(v[0] for v in s["tasks"].values())
    fig.suptitle(f"{folder}: {n} episodes" + (f", {s['unreadable']} unreadable" if s["unreadable"] else ""))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return s


__all__ = ["STAGES", "collect_stats", "plot_dataset"]
