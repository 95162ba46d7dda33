"""GRPO's rollouts: K episodes per initial state, played by the policy in the collector's own worker processes, and
their rewards.

Layout under ``<output_dir>/rollouts``: one dataset folder per task and group member, ``<task>/k<k>/`` (failures
under its ``failed/``, as ``--keep-failed`` keeps them), each fed by a persistent process pool of the collector
(``ProcessPoolExecutor(persistent=True)``: its simulators stay warm from one optimisation step to the next). Step
``s`` plays the seeds ``seed + s * seeds_per_step`` .. ``+ seeds_per_step - 1`` in every folder, so the K folders
hold the K rollouts of each initial state, and a step killed half-way replays only the seeds it lacks (the
collector's resume). The policy answers through the trainer's OpenAI-compatible server
(``rmdata.train.policy_server``) with ``annotator none`` (no hints: the policy alone, as in the paper's GRPO), and an
answer whose ACTION does not parse ends its episode (``end_on_parse_error``, the default: reward 0; without it the
next round tells the policy why, as a collection does).

Rewards (``REWARDS``): ``success``, the paper's (1 if the simulator says the task succeeded, else 0); ``format``, a
verifiable reward for learning checks on tiny models: per assistant turn 1/3 for writing ``ACTION``, 1/3 for an
ACTION that parses, 1/3 for a goal above the table top (z > 0 in rmdata's scenes), averaged over the turns.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.pool import ProcessPoolExecutor
from rmdata.errors import ConfigError, EpisodeFormatError, RmdataError
from rmdata.format import store
from rmdata.records import Episode

ROLLOUTS_DIR = "rollouts"
REWARDS = ("success", "format")
TABLE_TOP_Z = 0.0  # the table surface in rmdata's ManiSkill and MetaWorld scenes


@dataclass(frozen=True)
class RolloutPlan:
    """What every step plays: ``seeds_per_step`` initial states of each task, ``group_size`` rollouts of each."""

    tasks: tuple[str, ...]
    seeds_per_step: int
    group_size: int
    max_rounds: int
    seed: int = 0
    workers: int = 1  # simulator processes per task and group member
    image_size: int = 256
    scene_source: str = "points"
    representation: str = "axis"
    temperature: float = 1.0
    top_p: float = 1.0
    max_new_tokens: int = 512
    end_on_parse_error: bool = True

    def seeds(self, step: int) -> range:
        first = self.seed + step * self.seeds_per_step
        return range(first, first + self.seeds_per_step)


@dataclass(frozen=True)
class Rollout:
    task: str
    seed: int
    member: int  # k of the group
    episode: Episode
    path: Path

    @property
    def group(self) -> tuple[str, int]:
        return self.task, self.seed


def turn_format_score(text: str, action) -> float:
    """The ``format`` reward of one assistant turn (see the module docstring)."""
    score = 1.0 if "ACTION" in text else 0.0
    if action is not None:
        score += 1.0 + (1.0 if float(action.position[2]) > TABLE_TOP_Z else 0.0)
    return score / 3.0


def reward(episode: Episode, kind: str) -> float:
    if kind == "success":
        return 1.0 if episode.meta.success else 0.0
    if kind == "format":
        scores = [turn_format_score(r.assistant_text, r.action) for r in episode.rounds]
        return sum(scores) / len(scores) if scores else 0.0
    raise ConfigError(f"unknown reward {kind!r}; the rewards are {', '.join(REWARDS)}")


def ended_by_parse_error(episode: Episode) -> bool:
    return bool(episode.rounds) and episode.rounds[-1].parse_error is not None and not episode.meta.success


class Rollouts:
    """The persistent pools of one GRPO run; ``play(step)`` returns that step's rollouts, grouped by initial state."""

    def __init__(self, plan: RolloutPlan, out: Path, policy_url: str, policy_name: str = "policy"):
        self.plan, self.root = plan, Path(out) / ROLLOUTS_DIR
        self.configs: dict[tuple[str, int], CollectConfig] = {}
        self.pools: dict[tuple[str, int], ProcessPoolExecutor] = {}
        options = {"temperature": plan.temperature, "top_p": plan.top_p, "max_tokens": plan.max_new_tokens,
                   "timeout": 900.0, "max_retries": 1}
        for task in plan.tasks:
            for k in range(plan.group_size):
                cfg = CollectConfig(task=task, episodes=plan.seeds_per_step, out=self.folder(task, k),
                                    teacher="openai", teacher_url=policy_url, teacher_model=policy_name,
                                    teacher_options=dict(options), annotator="none", seed=plan.seed,
                                    max_rounds=plan.max_rounds, keep_failed=True, scene_source=plan.scene_source,
                                    image_size=plan.image_size, progress=False, workers=plan.workers,
                                    representation=plan.representation,
                                    end_on_parse_error=plan.end_on_parse_error)
                self.configs[task, k] = cfg
                self.pools[task, k] = ProcessPoolExecutor(cfg, persistent=True)

    def folder(self, task: str, k: int) -> Path:
        return self.root / task / f"k{k}"

    def play(self, step: int) -> list[list[Rollout]]:
        """Play (or complete) step ``step``'s rollouts, all (task, member) runs at once so that the server batches
        their requests; the groups in (task, seed) order, each with its K members in order."""
        seeds = self.plan.seeds(step)
        errors: list[BaseException] = []

        def run(key: tuple[str, int]) -> None:
            cfg = self.configs[key]
            try:
                held = {s for (task, s) in store.existing_seeds(cfg.out) if task == key[0]}
                missing = [s for s in seeds if s not in held]
                if not missing:
                    return
                # The collector runs the first ``episodes`` seeds from ``seed`` up that the folder lacks: exactly
                # the step's missing ones (a step killed half-way), never a seed of the next step.
                cfg.seed, cfg.episodes = seeds.start, len(missing)
                summary = run_collect(cfg, executor=self.pools[key])
                # A failed rollout is a rollout (reward 0); a lost one (the episode raised, a worker died) is not.
                failures = {f"seed {s}: " for s in summary.lost_seeds}
                lost = [e for e in summary.errors if not e.startswith("seed ") or e.startswith(tuple(failures))]
                if summary.lost_seeds or (lost and not summary.attempted):
                    errors.append(RmdataError(f"{key[0]} k{key[1]}: rollouts lost: " + "; ".join(lost)))
            except BaseException as e:  # handed to the caller's thread
                errors.append(e)

        threads = [threading.Thread(target=run, args=(key,), name=f"rollouts-{key[0]}-k{key[1]}")
                   for key in self.configs]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]
        return self.load(step)

    def load(self, step: int) -> list[list[Rollout]]:
        seeds = set(self.plan.seeds(step))
        groups: dict[tuple[str, int], dict[int, Rollout]] = {}
        for (task, k), cfg in self.configs.items():
            for f in store.episode_files(cfg.out, include_failed=True):
                try:
                    meta = store.read_meta(f)
                except EpisodeFormatError:
                    continue
                if meta.task == task and int(meta.seed) in seeds:
                    groups.setdefault((task, int(meta.seed)), {})[k] = Rollout(task, int(meta.seed), k,
                                                                               store.load_episode(f), f)
        missing = [(t, s) for t in self.plan.tasks for s in sorted(seeds)
                   if len(groups.get((t, s), {})) < self.plan.group_size]
        if missing:
            raise ConfigError(f"step {step}: rollouts missing for {missing} (a simulator worker failed; see above)")
        return [[groups[t, s][k] for k in range(self.plan.group_size)] for t in self.plan.tasks
                for s in sorted(seeds)]

    def forget_after(self, step: int) -> int:
        """Remove the rollouts of steps after ``step`` (a resumed run replays them with the policy it resumed:
        they were played by weights no checkpoint kept). The number of files removed."""
        last = self.plan.seeds(step).stop  # first seed of step + 1
        removed = 0
        for cfg in self.configs.values():
            for f in store.episode_files(cfg.out, include_failed=True):
                try:
                    seed = int(store.read_meta(f).seed)
                except EpisodeFormatError:
                    continue
                if seed >= last:
                    f.unlink()
                    removed += 1
        return removed

    def close(self) -> None:
        for pool in self.pools.values():
            pool.close()


def group_rewards(groups: Sequence[Sequence[Rollout]], kind: str) -> list[float]:
    return [reward(r.episode, kind) for g in groups for r in g]


__all__ = ["REWARDS", "ROLLOUTS_DIR", "Rollout", "RolloutPlan", "Rollouts", "ended_by_parse_error",
           "group_rewards", "reward", "turn_format_score"]
