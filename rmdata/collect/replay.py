"""Exact replay of a recorded episode: reset the recorded task with its recorded seed, variant, view, image size and
scene source, execute the recorded goals round by round, and optionally compare every round's scene table with the
recorded one (``check``) or re-render the frames into a new episode file (``render``).

Replay drives the simulator through exactly the calls the collection loop (``rmdata.collect.episode``) made, in the
same order, because the scene table has memory (the adapters' part trackers keep each part's axes from flipping
between rounds): ``reset``, ``state``, then per round ``scene`` → ``execute`` + ``observe`` (only when the round had
a parsed action; a round whose answer did not parse executed nothing, and the next round's table is read from the
same frame again) → ``state``, plus the ``scene`` of the frame after the move that an interactive annotator was
shown. The teacher and the annotator are not run: the recorded actions stand in for the teacher's answers.

A round's scene is observed *before* its action runs, so a changed action in round k first shows in round k + 1's
table (or, for the last round, only in the final success).

What replay compares is what the prompt shows: each part's centre and size (mm) and its three axes (degrees, signs
included: a flipped axis changes the table), and the gripper's position and finger opening (mm), its two axes
(degrees) and its open/closed state. On the same machine with the same versions the difference is exactly 0; the
default tolerances (``DEFAULT_TOLERANCE_MM``, ``DEFAULT_TOLERANCE_DEG``) absorb what another renderer or another
CPU's floating point moves, while a real divergence (a goal moved, an object dropped) shows up as centimetres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from rmdata.errors import ActionParseError, ConfigError, RmdataError
from rmdata.records import Episode, EpisodeMeta, Image, Outcome, Round, SceneInfo
from rmdata.sim.simulator import Simulator, encode_image
from rmdata.version import __version__

# The scene table prints metres to 3 decimals: below 1 mm a difference changes at most the last printed digit.
DEFAULT_TOLERANCE_MM = 1.0
# Axes from a points estimate (PCA of the visible depth cloud) wobble by a fraction of a degree when a few pixels
# change (another renderer); a turned part or gripper is many degrees.
DEFAULT_TOLERANCE_DEG = 1.0
# Keys of the recorded reset_kwargs that replay chooses itself (camera, resolution) or that replay writes
# ("rendered": how a re-rendered episode's frames were made), so they are not compared with the installed adapter's.
_CHOSEN_KEYS = ("image_size", "view", "camera", "rendered")


@dataclass
class ReplayConfig:
    """Options of ``rmdata replay``; each field maps 1:1 onto a command-line flag."""

    episode: Path  # the episode file (.mcap) to replay; it is only read
    check: bool = False  # compare every round's scene table and the final success with the recorded ones
    render: bool = False  # re-render the frames into a new episode file in `out` (same dialogue and rounds)
    image_size: int | None = None  # render: camera resolution in pixels (square); None = the recorded one
    view: str | None = None  # render: camera view of the task (see `rmdata tasks`); None = the recorded one
    out: Path | None = None  # render: folder of the new file, <out>/<episode id>.mcap; not the source's folder
    tolerance_mm: float = DEFAULT_TOLERANCE_MM  # check: a position, size or finger-gap difference above this diverges
    tolerance_deg: float = DEFAULT_TOLERANCE_DEG  # check: an axis difference above this (degrees) diverges


@dataclass(frozen=True)
class SceneDiff:
    """The largest differences between two scene tables: parts (centre, size; axes) and the gripper (position,
    finger opening; axes), and what cannot be measured as a number (a part missing, the gripper's state)."""

    scene_mm: float
    scene_deg: float
    gripper_mm: float
    gripper_deg: float
    mismatches: tuple[str, ...] = ()


@dataclass(frozen=True)
class RoundCheck:
    """One replayed round against its recording. ``diverged``: a difference above the tolerances or a mismatch.
    ``image_matches``: the re-rendered frame's bytes equal the recorded frame's (None when not compared).
    ``notes``: what differs without counting as divergence (the outcome of the move, the frame's notes)."""

    index: int
    executed: bool  # the round had a parsed action, and replay executed it
    scene_mm: float
    scene_deg: float
    gripper_mm: float
    gripper_deg: float
    diverged: bool
    image_matches: bool | None = None
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"index": self.index, "executed": self.executed, "scene_mm": self.scene_mm,
                "scene_deg": self.scene_deg, "gripper_mm": self.gripper_mm, "gripper_deg": self.gripper_deg,
                "diverged": self.diverged, "image_matches": self.image_matches, "notes": list(self.notes)}


@dataclass(frozen=True)
class ReplayReport:
    """What a replay found. ``rounds`` is empty unless the replay was a check."""

    episode: str
    episode_id: str
    task: str
    seed: int
    checked: bool
    recorded_success: bool  # the simulator's success flag as recorded (not a person's verdict)
    replayed_success: bool
    tolerance_mm: float
    tolerance_deg: float
    rounds: tuple[RoundCheck, ...] = ()
    warnings: tuple[str, ...] = ()
    rendered: str | None = None  # the new episode file, when rendered

    @property
    def first_diverging_round(self) -> int | None:
        return next((r.index for r in self.rounds if r.diverged), None)

    @property
    def success_matches(self) -> bool:
        return self.recorded_success == self.replayed_success

    @property
    def ok(self) -> bool:
        """The replay reproduced the recording: no round diverged and the success flag is the recorded one."""
        return self.success_matches and self.first_diverging_round is None

    @property
    def max_mm(self) -> float:
        return max((max(r.scene_mm, r.gripper_mm) for r in self.rounds), default=0.0)

    @property
    def max_deg(self) -> float:
        return max((max(r.scene_deg, r.gripper_deg) for r in self.rounds), default=0.0)

    def to_dict(self) -> dict:
        return {"episode": self.episode, "episode_id": self.episode_id, "task": self.task, "seed": self.seed,
                "checked": self.checked, "ok": self.ok, "first_diverging_round": self.first_diverging_round,
                "recorded_success": self.recorded_success, "replayed_success": self.replayed_success,
                "max_mm": self.max_mm, "max_deg": self.max_deg, "tolerance_mm": self.tolerance_mm,
                "tolerance_deg": self.tolerance_deg, "rounds": [r.to_dict() for r in self.rounds],
                "warnings": list(self.warnings), "rendered": self.rendered}

    def format(self) -> str:
        lines = [f"replay of {self.episode_id} ({self.task}, seed {self.seed}) from {self.episode}"]
        if self.checked:
            lines.append(f"  round  executed  scene mm  scene deg  gripper mm  gripper deg   (tolerance "
                         f"{self.tolerance_mm:g} mm, {self.tolerance_deg:g} deg)")
            for r in self.rounds:
                mark = "  DIVERGED" if r.diverged else ""
                lines.append(f"  {r.index:5d}  {'yes' if r.executed else 'no':>8}  {r.scene_mm:8.3f}  "
                             f"{r.scene_deg:9.3f}  {r.gripper_mm:10.3f}  {r.gripper_deg:11.3f}{mark}")
                lines.extend(f"         {n}" for n in r.notes)
            first = self.first_diverging_round
            lines.append(f"  largest difference: {self.max_mm:.3f} mm, {self.max_deg:.3f} deg; first diverging "
                         f"round: {'none' if first is None else first}")
        yes = {True: "success", False: "failure"}
        lines.append(f"  recorded {yes[self.recorded_success]}, replayed {yes[self.replayed_success]}"
                     + ("" if self.success_matches else "  MISMATCH"))
        lines.extend(f"  warning: {w}" for w in self.warnings)
        if self.rendered:
            lines.append(f"  rendered: {self.rendered}")
        if self.checked:
            lines.append("  reproduced" if self.ok else "  NOT reproduced")
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ comparing
def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    # atan2 of |a x b| and a . b: exactly 0 for equal vectors, and accurate near 0 (arccos of a dot product is not).
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b))))


def _mm(a: np.ndarray, b: np.ndarray) -> float:
    return 1000.0 * float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


def compare_scenes(recorded: SceneInfo, replayed: SceneInfo) -> SceneDiff:
    """The largest differences between two scene tables, matched part by part by name. Sizes count per extent
    (the largest of |dl|, |dw|, |dh|), centres and positions as distances."""
    mm = deg = 0.0
    mismatches = []
    mine = {p.name: p for p in replayed.parts}
    for p in recorded.parts:
        q = mine.pop(p.name, None)
        if q is None:
            mismatches.append(f"part {p.name!r} is missing from the replayed table")
            continue
        mm = max(mm, _mm(p.center, q.center), 1000.0 * float(np.max(np.abs(p.size - q.size))))
        deg = max(deg, *(_angle_deg(getattr(p, a), getattr(q, a)) for a in ("longitudinal", "normal", "binormal")))
    mismatches.extend(f"part {n!r} is not in the recorded table" for n in mine)
    g, h = recorded.gripper, replayed.gripper
    g_mm = max(_mm(g.position, h.position), 1000.0 * abs(g.opening - h.opening))
    g_deg = max(_angle_deg(g.longitudinal, h.longitudinal), _angle_deg(g.binormal, h.binormal))
    if g.closed != h.closed:
        mismatches.append(f"the gripper is {'closed' if h.closed else 'open'}, recorded "
                          f"{'closed' if g.closed else 'open'}")
    return SceneDiff(mm, deg, g_mm, g_deg, tuple(mismatches))


def _outcome_notes(recorded: Outcome | None, replayed: Outcome | None) -> list[str]:
    if recorded is None or replayed is None:
        return []
    diffs = [f"{k} {a} -> {b}" for k, a, b in (
        ("status", recorded.status, replayed.status), ("steps", recorded.steps, replayed.steps),
        ("gripper closed", recorded.gripper_closed, replayed.gripper_closed),
        ("success", recorded.success, replayed.success)) if a != b]
    if abs(recorded.position_error - replayed.position_error) > 1e-4:  # 0.1 mm
        diffs.append(f"position error {1000 * recorded.position_error:.1f} -> {1000 * replayed.position_error:.1f} mm")
    return [f"the move's outcome differs: {', '.join(diffs)}"] if diffs else []


# ------------------------------------------------------------------------------------------------ one pass
@dataclass
class _Pass:
    """What one run through the recorded rounds gave: per round the scene diff, the outcome notes and the frame."""

    diffs: list[SceneDiff] = field(default_factory=list)
    notes: list[list[str]] = field(default_factory=list)
    images: list[Image | None] = field(default_factory=list)
    success: bool = False


def _run_rounds(sim: Simulator, episode: Episode, interactive: bool) -> _Pass:
    """Drive ``sim`` through the recorded rounds with the collection loop's calls, in its order (see the module's
    docstring for why every call matters)."""
    out = _Pass()
    obs = sim.reset(episode.meta.seed)
    sim.state()  # the loop reads it after the reset (for the annotator); mirrored in case an adapter caches in it
    for r in episode.rounds:
        scene = sim.scene(obs)
        fmt = r.image.format if r.image is not None else "jpeg"
        out.images.append(encode_image(obs.rgb, fmt, camera=obs.camera, intrinsic=obs.intrinsic,
                                       extrinsic=obs.extrinsic) if r.image is not None else None)
        diff = compare_scenes(r.scene, scene)
        notes = []
        if r.scene.seen != scene.seen:
            notes.append(f"the frame's notes differ: {list(scene.seen)}, recorded {list(r.scene.seen)}")
        if r.action is not None:
            outcome = sim.execute(r.action)
            obs = sim.observe()
            notes.extend(_outcome_notes(r.outcome, outcome))
        sim.state()
        if interactive:
            sim.scene(obs)  # the table of the frame after the move, which the loop built for the person watching
        out.diffs.append(diff)
        out.notes.append(notes)
    out.success = bool(sim.success())
    return out


# ------------------------------------------------------------------------------------------------ settings
def _recorded_settings(meta: EpisodeMeta, episode: Episode, warnings: list[str]) -> tuple[int, str, str | None]:
    """(image size, scene source, view) the episode was collected with, from its reset_kwargs."""
    rk = meta.reset_kwargs
    size = rk.get("image_size")
    if size is None:
        first = next((r.image for r in episode.rounds if r.image is not None), None)
        size = first.width if first is not None else 256
        warnings.append(f"the episode records no image size; replaying at {size} px (its frames' width)")
    source = rk.get("scene_source")
    if source is None:
        source = "points"
        warnings.append("the episode records no scene source; replaying with 'points'")
    view = rk.get("view")
    return int(size), str(source), None if view is None else str(view)


def _first_view(task: str) -> str | None:
    from rmdata.sim.tasks import TASKS

    entry = TASKS.get(task)
    return entry.views[0] if entry is not None else None


def _open_recorded(meta: EpisodeMeta, name: str, size: int, source: str, view: str | None) -> tuple[Simulator, str]:
    """Build the recorded task's simulator and the variant it is: episodes record the env they ran, not the variant
    name, so the variants are tried in order until one runs the recorded env (the first one, almost always)."""
    from rmdata.sim.tasks import get_task

    entry = get_task(meta.task)
    tried = []
    for i, variant in enumerate(entry.variants):
        try:
            sim = entry.make(image_size=size, scene_source=source, view=view, variant=variant)
        except RmdataError as e:
            if i == 0:
                raise
            tried.append(f"{variant}: {e}")  # e.g. SIMPLER's assets are not installed here
            continue
        if sim.task.env_id == meta.env_id:
            return sim, variant
        tried.append(f"{variant}: {sim.task.env_id}")
        sim.close()
    raise ConfigError(f"{name}: task {meta.task!r} was recorded on {meta.env_id}, which no variant of it runs here "
                      f"({'; '.join(tried)})")


def _version_warnings(meta: EpisodeMeta, sim: Simulator) -> list[str]:
    out = []
    if meta.env_version != sim.task.env_version:
        out.append(f"recorded with {meta.env_version}, replayed with {sim.task.env_version}: physics and rendering "
                   "may differ, so the replay is exact only within the tolerances")
    if meta.rmdata_version != __version__:
        out.append(f"recorded with rmdata {meta.rmdata_version}, replayed with rmdata {__version__}: the adapters "
                   "may move or measure differently")
    if meta.env_id != sim.task.env_id:
        out.append(f"recorded on {meta.env_id}, replayed on {sim.task.env_id}")
    recorded = {k: v for k, v in meta.reset_kwargs.items() if k not in _CHOSEN_KEYS}
    installed = {k: v for k, v in sim.task.reset_kwargs.items() if k not in _CHOSEN_KEYS}
    differ = sorted(k for k in recorded.keys() | installed.keys() if recorded.get(k) != installed.get(k))
    if differ:
        out.append("the simulator's settings differ from the recorded ones: " + ", ".join(
            f"{k} {recorded.get(k)!r} -> {installed.get(k)!r}" for k in differ))
    return out


def _action_warnings(episode: Episode) -> list[str]:
    """Rounds whose recorded action is not what their text's ACTION line parses to today (a parser change, or an
    edited file): replay executes the recorded action, as the collector did. The text is read in the episode's own
    representation (an Euler episode's ACTIONs hold angles)."""
    from rmdata.dialogue.representation import get_representation

    parse = get_representation(episode.meta.representation).parse_action
    out = []
    for r in episode.rounds:
        try:
            parsed = parse(r.assistant_text)
        except ActionParseError:
            parsed = None
        if (parsed is None) != (r.action is None) or (
                parsed is not None and not np.array_equal(parsed.as_array(), r.action.as_array())):
            out.append(f"round {r.index}: the recorded action is not the one its answer's ACTION line parses to; "
                       "replay executes the recorded one")
    return out


def _check_config(cfg: ReplayConfig) -> Path:
    path = Path(cfg.episode)
    if not cfg.render and (cfg.image_size is not None or cfg.view is not None or cfg.out is not None):
        raise ConfigError("--image-size, --view and --out choose how an episode is re-rendered: they need --render")
    if cfg.render and cfg.out is None:
        raise ConfigError("--render writes a new episode file: give its folder with --out")
    if cfg.image_size is not None and not 32 <= cfg.image_size <= 2048:
        raise ConfigError("--image-size must be between 32 and 2048")
    if not (cfg.tolerance_mm >= 0 and cfg.tolerance_deg >= 0):
        raise ConfigError("--tolerance-mm and --tolerance-deg must be at least 0")
    if cfg.out is not None and Path(cfg.out).resolve() == path.resolve().parent:
        raise ConfigError(f"--out {cfg.out} is the source episode's folder: the new file would take the source's "
                          "episode id there; choose another folder")
    return path


# ------------------------------------------------------------------------------------------------ the entry point
def replay_episode(cfg: ReplayConfig, *, sim: Simulator | None = None) -> ReplayReport:
    """Replay ``cfg.episode`` and report what the replay reproduced; with ``cfg.render``, write the re-rendered
    episode to ``<cfg.out>/<episode id>.mcap`` (crash-safely, through the store; never over an existing file).

    ``sim`` stands in for the simulator replay would build at the recorded settings (tests, a warm simulator); the
    caller keeps it open. A re-rendering at another image size or view always builds its own simulator, as a
    separate pass: with a points scene source the table depends on the camera, so a check is run at the recorded
    camera, and the re-rendering pass checks only what no camera changes (the gripper), warning when it strays.

    Raises EpisodeFormatError for a file that is not a valid episode, ConfigError for bad options or a task this
    rmdata does not know, SimulatorError when the simulator fails. A version mismatch is a warning in the report.
    """
    from rmdata.format import store

    path = _check_config(cfg)
    episode = store.load_episode(path)
    meta = episode.meta
    warnings: list[str] = []
    guessed: list[str] = []  # settings the episode does not record: worth a warning only where a simulator is built
    size, source, view = _recorded_settings(meta, episode, guessed)
    new_size = cfg.image_size if cfg.image_size is not None else size
    if view is None and cfg.view is not None and cfg.view == _first_view(meta.task):
        view = cfg.view  # an episode of a task that records no view ran its first one: the same camera
    new_view = cfg.view if cfg.view is not None else view
    same_camera = new_size == size and new_view == view
    interactive = "verdict" in meta.annotator  # the terminal annotator: the loop built one more table per round
    if meta.annotator.get("rounds_undone"):
        warnings.append(f"{meta.annotator['rounds_undone']} rounds were undone or redone while collecting: the "
                        "simulator was restored from snapshots then, which do not hold PhysX/MuJoCo contact state, "
                        "so later rounds may differ slightly")
    warnings.extend(_action_warnings(episode))
    # The simulator's own flag: a person's verdict (interactive annotator) may differ from it.
    recorded_success = bool(meta.annotator.get("sim_success", meta.success)) if interactive else meta.success
    variant = None
    checked: _Pass | None = None
    images: list[Image | None] | None = None
    replayed_success = False
    if sim is None or (cfg.render and not same_camera):
        warnings.extend(guessed)
    if cfg.check or not cfg.render or same_camera:
        own = sim is None
        if own:
            sim, variant = _open_recorded(meta, path.name, size, source, view)
        try:
            warnings.extend(_version_warnings(meta, sim))
            checked = _run_rounds(sim, episode, interactive)
        finally:
            if own:
                sim.close()
        replayed_success = checked.success
        images = checked.images if cfg.render and same_camera else None
    if cfg.render and images is None:
        images, success, strays = _render_pass(meta, episode, path.name, source, new_size, new_view, variant,
                                               interactive, cfg, warnings, need_versions=checked is None)
        warnings.extend(strays)
        if checked is None:
            replayed_success = success
    rounds = ()
    if cfg.check and checked is not None:
        rounds = tuple(_round_check(r, d, n, img, cfg) for r, d, n, img in
                       zip(episode.rounds, checked.diffs, checked.notes, checked.images, strict=True))
    rendered = None
    if cfg.render:
        rendered = str(_write_rendered(episode, images, Path(cfg.out), path, new_size, new_view))
    return ReplayReport(episode=str(path), episode_id=meta.episode_id, task=meta.task, seed=meta.seed,
                        checked=cfg.check, recorded_success=recorded_success, replayed_success=replayed_success,
                        tolerance_mm=cfg.tolerance_mm, tolerance_deg=cfg.tolerance_deg, rounds=rounds,
                        warnings=tuple(warnings), rendered=rendered)


def _round_check(r: Round, d: SceneDiff, notes: list[str], image: Image | None, cfg: ReplayConfig) -> RoundCheck:
    diverged = bool(d.mismatches) or max(d.scene_mm, d.gripper_mm) > cfg.tolerance_mm or \
        max(d.scene_deg, d.gripper_deg) > cfg.tolerance_deg
    same_image = None if r.image is None or image is None else image.data == r.image.data
    return RoundCheck(index=r.index, executed=r.action is not None, scene_mm=d.scene_mm, scene_deg=d.scene_deg,
                      gripper_mm=d.gripper_mm, gripper_deg=d.gripper_deg, diverged=diverged,
                      image_matches=same_image, notes=(*d.mismatches, *notes))


def _render_pass(meta: EpisodeMeta, episode: Episode, name: str, source: str, size: int, view: str | None,
                 variant: str | None, interactive: bool, cfg: ReplayConfig, warnings: list[str],
                 need_versions: bool) -> tuple[list[Image | None], bool, list[str]]:
    """The frames at another camera, from a simulator of their own; and where the gripper strays from the recorded
    one (a scene table of points depends on the camera, the gripper's pose does not)."""
    if variant is None:
        rsim, _ = _open_recorded(meta, name, size, source, view)
    else:
        from rmdata.sim.tasks import get_task

        rsim = get_task(meta.task).make(image_size=size, scene_source=source, view=view, variant=variant)
    try:
        if need_versions:
            warnings.extend(_version_warnings(meta, rsim))
        run = _run_rounds(rsim, episode, interactive)
    finally:
        rsim.close()
    strays = [f"re-rendering: round {r.index}'s gripper is {d.gripper_mm:.1f} mm, {d.gripper_deg:.1f} deg from the "
              "recorded one: the new frames may not show the recorded episode" for r, d in
              zip(episode.rounds, run.diffs, strict=True)
              if d.gripper_mm > cfg.tolerance_mm or d.gripper_deg > cfg.tolerance_deg]
    return run.images, run.success, strays[:1]  # the first one says it; every later round follows from it


def _write_rendered(episode: Episode, images: list[Image | None], out: Path, source: Path, size: int,
                    view: str | None) -> Path:
    """The same episode (dialogue, rounds, scene tables, meta) with the new frames, written through the store: a
    partial file, fsync, read back and compared with what was written, then the final name, never over an existing
    file. The recorded reset_kwargs stay as they were (they say how the dialogue was made, and a check of the new
    file needs them); ``reset_kwargs["rendered"]`` says how its frames were made."""
    from rmdata.format import store

    rounds = tuple(replace(r, image=img) for r, img in zip(episode.rounds, images, strict=True))
    camera = next((img.camera for img in images if img is not None), None)
    rendered = {"image_size": size, "view": view, "camera": camera, "source": source.name,
                "rmdata_version": __version__, "created": datetime.now(UTC).isoformat(timespec="seconds")}
    meta = replace(episode.meta, reset_kwargs={**episode.meta.reset_kwargs, "rendered": rendered})
    return store.write_episode(out, replace(episode, meta=meta, rounds=rounds))
