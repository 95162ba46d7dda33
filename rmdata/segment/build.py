"""The support database built from the simulators: every named part of every task, cut out of rendered frames by the
simulator's own segmentation (``Simulator.part_masks``), plus a held-out split to evaluate a segmenter on.

``build_database(BuildConfig(out=...))`` runs, for every task, view and seed: ``sim.reset(seed)``, and with ``hover``
one more frame after a move of the open gripper to ``HOVER_CLEARANCE`` above the part the episode manipulates (as the
scene table estimates it: the pre-grasp a teacher's first move heads for), so that some supports show the gripper
beside, or partly over, the part, as queries taken during manipulation do. Each frame gives one support pair per
named part whose mask covers at least ``min_pixels`` pixels (description = the part name, source = the task, camera
= the view, seed = the seed) through ``database.add_pair_arrays``, with ``synonyms(name)``. The simulators vary only
what a reset seed varies (placements, and the episode's choices such as move_near's objects): the adapters expose
neither camera poses nor lighting, so neither is varied here.

The held-out split goes beside the database, in ``ROOT/queries.json`` (``load_database`` ignores files the index
does not name)::

    {"schema_version": 1, "kind": "rmdata.support_queries", "image_size": 256, "held_out_parts": ["orange"],
     "support_seeds": {"first": 0, "count": 4},
     "queries": [{"task": "open_drawer", "view": "default", "seed": 10000,
                  "parts": ["drawer handle", "drawer front", "cabinet"]}, ...]}

Query seeds (``query_first_seed`` on, by default ``first_seed + QUERY_SEED_OFFSET``) are never support seeds. Parts in
``held_out_parts`` get their supports like any other (a few-shot segmenter is handed supports of a part it never
trained on: that is the test) and are listed in queries.json, which training reads to leave them out, so that an
evaluation measures how the segmenter does on parts it has never learnt from. Nothing is rendered for the queries:
an evaluation resets the same tasks with those seeds.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from rmdata.errors import ConfigError
from rmdata.format.durable import write_text_atomic
from rmdata.records import GoalPose, Part, SceneInfo
from rmdata.segment.database import IMAGE_FORMATS, INDEX_NAME, SCHEMA_VERSION, add_pair_arrays, load_database
from rmdata.segment.text import match_key
from rmdata.sim.tasks import TASKS, get_task

QUERIES_NAME = "queries.json"
QUERIES_KIND = "rmdata.support_queries"
QUERY_SEED_OFFSET = 10_000  # default first query seed: first_seed + this, far past any support seed
HOVER_CLEARANCE = 0.05  # m between the top of the manipulated part's box and the gripper's target
# Why a part of a frame gave no pair (BuildSummary.skipped counts them).
NOT_IN_VIEW = "not in view"
TOO_SMALL = "under min_pixels"
# The last word of an "<object> <part>" name (the task registry's convention); other two-word names are
# "<colour/kind> <object>" ("green cube", "soccer ball") and get no synonyms.
PART_WORDS = frozenset({"handle", "body", "bowl", "front", "lid", "knob", "door", "base", "top", "leg", "cap", "rim"})


@dataclass
class BuildConfig:
    """What ``build_database`` builds; every field has a default but ``out``."""

    out: Path  # the database folder (created if missing); queries.json is written into it
    tasks: tuple[str, ...] = ()  # task names (see rmdata.sim.tasks.TASKS); empty = every task, in the registry's order
    seeds: int = 4  # reset seeds per task and view: first_seed, first_seed + 1, ...
    first_seed: int = 0  # the first support seed
    # camera resolution (square); at 128 px most parts cover fewer than 64 pixels (a drawer handle ~25): lower
    # min_pixels with it
    image_size: int = 256
    # camera views; empty = each task's every view (MetaWorld: "1" and "2"); else each task's views among these,
    # and every chosen task must have one ("default" is ManiSkill's only view)
    views: tuple[str, ...] = ()
    min_pixels: int = 64  # a part whose mask is smaller in a frame gets no pair from it: a support must show it
    hover: bool = True  # per seed, also the frame after a move to HOVER_CLEARANCE above the manipulated part
    query_seeds: int = 4  # held-out seeds per task and view listed in queries.json (0: none)
    query_first_seed: int | None = None  # None = first_seed + QUERY_SEED_OFFSET
    held_out_parts: tuple[str, ...] = ()  # part names training leaves out (queries.json lists them); supports kept
    image_format: str = "jpeg"  # the support images ("png" lossless; masks are PNG either way)
    append: bool = False  # add to a database already in ``out`` (refused otherwise: a rerun would double it)
    progress: bool = True  # one line per task and view on stderr


@dataclass(frozen=True)
class BuildSummary:
    """What one build wrote: pairs per part description, the parts of frames left out and why (reason -> frames), the
    frames read, the wall time, and where the queries went."""

    out: Path
    pairs: dict[str, int]
    skipped: dict[str, dict[str, int]]
    frames: int
    seconds: float
    queries: Path
    n_queries: int = 0
    tasks: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_pairs(self) -> int:
        return sum(self.pairs.values())

    def lines(self) -> list[str]:
        out = [f"{self.n_pairs} support pairs of {len(self.pairs)} parts from {self.frames} frames of "
               f"{len(self.tasks)} tasks in {self.seconds:.1f} s -> {self.out}"]
        for name in sorted(set(self.pairs) | set(self.skipped)):
            why = ", ".join(f"{n} {reason}" for reason, n in sorted(self.skipped.get(name, {}).items()))
            out.append(f"  {name}: {self.pairs.get(name, 0)} pairs" + (f" (skipped: {why})" if why else ""))
        out.append(f"{self.n_queries} held-out queries -> {self.queries}")
        return out


def synonyms(name: str, taken: frozenset[tuple[str, ...]] = frozenset()) -> tuple[str, ...]:
    """Other names of a part, by rule. For "<object> <part>" (two words or more, the last one in ``PART_WORDS``):
    "<part> of the <object>" and "<object>'s <part>"; for "<object> body" also "<object>" (the body is the object
    itself). A name of another form gets none. Names whose ``match_key`` is in ``taken`` (other parts' names) are
    dropped: a synonym may name one part only.

    The phrase forms read the same to the token retrieval as the description (stop words and the possessive go);
    they are there for readers and matchers that compare phrases. "<object>" is a new key.

    >>> synonyms("drawer handle")
    ('handle of the drawer', "drawer's handle")
    >>> synonyms("can body")
    ('body of the can', "can's body", 'can')
    >>> synonyms("green cube")
    ()
    """
    words = name.split()
    if len(words) < 2 or words[-1] not in PART_WORDS:
        return ()
    obj, part = " ".join(words[:-1]), words[-1]
    out = [f"{part} of the {obj}", f"{obj}'s {part}"] + ([obj] if part == "body" else [])
    return tuple(s for s in out if s != name and match_key(s) not in taken)


def _registry_keys() -> dict[str, tuple[str, ...]]:
    """Every part name the task registry knows (all tasks, all variants) -> its match key."""
    names = {p for e in TASKS.values() for p in (*e.parts, *(q for ps in e.variant_parts.values() for q in ps))}
    return {n: match_key(n) for n in names}


def synonyms_of(name: str) -> tuple[str, ...]:
    """``synonyms(name)`` less any that reads like another part of the task registry (the build's rule)."""
    keys = _registry_keys()
    return synonyms(name, frozenset(k for n, k in keys.items() if n != name))


# -- the plan ----------------------------------------------------------------------------------------------------


def _plan(cfg: BuildConfig) -> list[tuple[str, str]]:
    """(task, view) in build order; raises ConfigError for everything wrong with ``cfg`` at once."""
    problems = []
    names = tuple(cfg.tasks) or tuple(TASKS)
    unknown = [t for t in names if t not in TASKS]
    if unknown:
        problems.append(f"unknown task{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; known: "
                        f"{', '.join(TASKS)}")
    names = tuple(dict.fromkeys(t for t in names if t in TASKS))
    for fld, least in (("seeds", 1), ("min_pixels", 1), ("query_seeds", 0)):
        if getattr(cfg, fld) < least:
            problems.append(f"{fld} must be at least {least}, not {getattr(cfg, fld)}")
    if cfg.image_format not in IMAGE_FORMATS:
        problems.append(f"image_format must be one of {', '.join(IMAGE_FORMATS)}, not {cfg.image_format!r}")
    if not 32 <= cfg.image_size <= 2048:
        problems.append(f"image_size must be between 32 and 2048, not {cfg.image_size}")
    plan = []
    for t in names:
        views = get_task(t).views
        chosen = [v for v in views if not cfg.views or v in cfg.views]
        if not chosen:
            problems.append(f"task {t!r} has none of the views {', '.join(cfg.views)} (its views: {', '.join(views)})")
        plan += [(t, v) for v in chosen]
    every_view = {v for t in names for v in get_task(t).views}
    if cfg.views and (missing := [v for v in cfg.views if v not in every_view]):
        problems.append(f"no chosen task has the view{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    all_parts = {p for t in names for p in get_task(t).parts}
    if stray := [p for p in cfg.held_out_parts if p not in all_parts]:
        problems.append(f"held_out_parts {', '.join(map(repr, stray))} are parts of none of the chosen tasks")
    q0 = _query_first(cfg)
    if cfg.query_seeds and q0 < cfg.first_seed + cfg.seeds and cfg.first_seed < q0 + cfg.query_seeds:
        problems.append(f"query seeds {q0}..{q0 + cfg.query_seeds - 1} overlap the support seeds "
                        f"{cfg.first_seed}..{cfg.first_seed + cfg.seeds - 1}")
    if problems:
        raise ConfigError("cannot build the support database: " + "; ".join(problems))
    return plan


def _query_first(cfg: BuildConfig) -> int:
    return cfg.first_seed + QUERY_SEED_OFFSET if cfg.query_first_seed is None else cfg.query_first_seed


def _check_out(cfg: BuildConfig, plan: list[tuple[str, str]]) -> None:
    """Refuse a database already in ``out`` unless appending; when appending, refuse one whose supports would break
    the split (a query seed already a support's)."""
    out = Path(cfg.out)
    if not (out / INDEX_NAME).exists():
        return
    if not cfg.append:
        raise ConfigError(f"{out} holds a support database already; choose another folder, or append=True to add "
                          f"this build's pairs to it")
    db = load_database(out)
    problems = []
    used = {(pair.source, pair.camera, pair.seed) for e in db for pair in e.pairs}
    q0 = _query_first(cfg)
    clash = sorted({(t, v, s) for t, v in plan for s in range(q0, q0 + cfg.query_seeds) if (t, v, s) in used})
    if clash:
        problems.append(f"{len(clash)} query seeds are support seeds in it already, e.g. task {clash[0][0]} view "
                        f"{clash[0][1]} seed {clash[0][2]}")
    if problems:
        raise ConfigError(f"cannot append to {out} and keep the held-out split: " + "; ".join(problems))


# -- the frames --------------------------------------------------------------------------------------------------


def _top(part: Part) -> float:
    """The highest z of a part's box."""
    axes = (part.longitudinal, part.binormal, part.normal)  # size is (l, w, h) along these
    return float(part.center[2] + 0.5 * sum(s * abs(a[2]) for s, a in zip(part.size, axes, strict=True)))


def hover_goal(scene: SceneInfo, part_name: str) -> GoalPose:
    """The open gripper, as it is oriented now, ``HOVER_CLEARANCE`` above the top of ``part_name``'s box (of the
    first part of the table if it has none of that name)."""
    part = next((p for p in scene.parts if p.name == part_name), scene.parts[0])
    target = np.array([part.center[0], part.center[1], _top(part) + HOVER_CLEARANCE])
    return GoalPose(target, scene.gripper.longitudinal, scene.gripper.binormal, 0)


def _frames(sim, entry, seed: int, hover: bool):
    """The observations of one seed: the reset frame, then (``hover``) the frame after the hover move."""
    obs = sim.reset(seed)
    yield obs
    if hover:
        main = sim.state().get("main_part") or entry.parts[0]
        sim.execute(hover_goal(sim.scene(obs), main))  # unreachable or not, the frame it ends on is a real one
        yield sim.observe()


def _build_view(cfg: BuildConfig, task: str, view: str, synonyms_by_part: dict[str, tuple[str, ...]],
                pairs: Counter, skipped: dict[str, Counter]) -> int:
    entry = get_task(task)
    sim = entry.make(image_size=cfg.image_size, scene_source="points", view=view)
    frames = 0
    try:
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.seeds):
            for obs in _frames(sim, entry, seed, cfg.hover):
                frames += 1
                for name, mask in sim.part_masks(obs).items():
                    n = int(np.count_nonzero(mask))
                    reason = NOT_IN_VIEW if n == 0 else TOO_SMALL if n < cfg.min_pixels else None
                    if reason:
                        skipped[name][reason] += 1
                        continue
                    add_pair_arrays(cfg.out, name, obs.rgb, mask, synonyms=synonyms_by_part[name], source=task,
                                    camera=view, seed=seed, image_format=cfg.image_format)
                    pairs[name] += 1
    finally:
        sim.close()
    return frames


def _queries(cfg: BuildConfig, plan: list[tuple[str, str]]) -> dict:
    q0 = _query_first(cfg)
    return {"schema_version": SCHEMA_VERSION, "kind": QUERIES_KIND, "image_size": cfg.image_size,
            "held_out_parts": list(cfg.held_out_parts),
            "support_seeds": {"first": cfg.first_seed, "count": cfg.seeds},
            "queries": [{"task": t, "view": v, "seed": s, "parts": list(get_task(t).parts)}
                        for t, v in plan for s in range(q0, q0 + cfg.query_seeds)]}


def build_database(cfg: BuildConfig) -> BuildSummary:
    """Build (or, with ``append``, extend) the support database in ``cfg.out`` and write its queries.json (module
    doc). Raises ConfigError for a bad config, before any simulator starts; DatabaseError if the database refuses a
    pair (a synonym another part of an appended database already answers to)."""
    t0 = time.perf_counter()
    cfg = replace(cfg, out=Path(cfg.out))
    plan = _plan(cfg)
    _check_out(cfg, plan)
    synonyms_by_part = {n: synonyms_of(n) for n in _registry_keys()}
    pairs: Counter = Counter()
    skipped: dict[str, Counter] = defaultdict(Counter)
    frames = 0
    for task, view in plan:
        t = time.perf_counter()
        before = pairs.total()
        frames += _build_view(cfg, task, view, synonyms_by_part, pairs, skipped)
        if cfg.progress:
            print(f"{task} view {view}: {pairs.total() - before} pairs ({time.perf_counter() - t:.1f} s)",
                  file=sys.stderr, flush=True)
    cfg.out.mkdir(parents=True, exist_ok=True)  # a build that wrote no pair still writes its queries
    queries = _queries(cfg, plan)
    path = cfg.out / QUERIES_NAME
    write_text_atomic(path, json.dumps(queries, indent=2, ensure_ascii=False) + "\n")
    tasks = tuple(dict.fromkeys(t for t, _ in plan))
    return BuildSummary(cfg.out, dict(pairs), {n: dict(c) for n, c in skipped.items()}, frames,
                        time.perf_counter() - t0, path, len(queries["queries"]), tasks)


__all__ = ["HOVER_CLEARANCE", "PART_WORDS", "QUERIES_NAME", "QUERY_SEED_OFFSET", "BuildConfig", "BuildSummary",
           "build_database", "hover_goal", "synonyms", "synonyms_of"]
