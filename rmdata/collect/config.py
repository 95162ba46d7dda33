"""What a collection run is asked to do (``CollectConfig``: its fields are the ``rmdata collect`` flags, each with its
help text, from which ``rmdata.cli.flags`` builds the parser), every problem of it at once (``problems``), and the
checked run the executors take (``CollectPlan``): the task resolved and the output folder checked once, and the seams
it describes (the teacher, the annotator, ``--fold-rewrite``'s hint rewriter and the simulator), built the same way
by every executor."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args, get_origin, get_type_hints

from rmdata.collect.annotators.base import Annotator
from rmdata.collect.annotators.registry import make_annotator
from rmdata.collect.teachers.base import Teacher
from rmdata.collect.teachers.registry import make_teacher
from rmdata.dialogue.representation import Representation, get_representation
from rmdata.errors import ConfigError
from rmdata.sim.entry import TaskEntry, check_choice
from rmdata.sim.simulator import Simulator
from rmdata.sim.tasks import DEFAULT_TASK, TASKS, get_task

if TYPE_CHECKING:  # the rewriter's module brings httpx: imported where one is built
    from rmdata.collect.rewrite import ServerRewriter

# The modes, as types: the CLI offers their values as choices and ``problems`` refuses others. The teachers and
# annotators are the keys of their registries (teachers/registry.py, annotators/registry.py), a test holds them equal.
TeacherName = Literal["scripted", "openai", "hf"]
AnnotatorName = Literal["scripted", "replay", "terminal", "none"]
SceneSource = Literal["points", "mesh"]
ImageFormat = Literal["jpeg", "png"]
RepresentationName = Literal["axis", "euler"]  # the keys of rmdata.dialogue.representation.REPRESENTATIONS
ExecutorName = Literal["local", "ray"]
# Teacher factory arguments that have flags of their own: an option setting one would be passed twice.
OWN_FLAG_OPTIONS = ("noise", "seed", "base_url", "model")


def opt(default: Any = MISSING, *, help: str, flag: str | None = None, metavar: str | None = None,
        const: Any = None, unset: bool = False, factory: Callable[[], Any] | None = None) -> Any:
    """A config field with its flag's ``help`` (``%(default)s`` is the field's default) and, where needed, the
    ``flag`` the CLI spells otherwise, ``metavar``, ``const`` and ``unset`` (read by ``rmdata.cli.flags``)."""
    meta = {k: v for k, v in dict(help=help, flag=flag, metavar=metavar, const=const, unset=unset).items()
            if v is not None and v is not False}
    return field(default_factory=factory, metadata=meta) if factory else field(default=default, metadata=meta)


@dataclass
class CollectConfig:
    """Options of ``rmdata collect``; each field is one command-line flag."""

    task: str = opt(DEFAULT_TASK, help="task name (see `rmdata tasks`; default %(default)s)")
    episodes: int = opt(1, help="episodes to attempt (default %(default)s)")
    out: Path = opt(Path("episodes"), help="dataset folder; a rerun into it resumes with new ids (default %(default)s)")
    teacher: TeacherName = opt("scripted", help="who answers (default %(default)s): scripted (the geometric oracle), "
        "openai (an OpenAI-compatible server: vLLM, SGLang, LMDeploy, hosted APIs; the API key is read from "
        "$RMDATA_API_KEY, else $OPENAI_API_KEY) or hf (a local Qwen2.5-VL checkpoint folder run with transformers; "
        "needs the `hf` extra)")
    teacher_url: str | None = opt(None, help="openai: server base URL with /v1, e.g. http://127.0.0.1:8000/v1")
    teacher_model: str | None = opt(None, help="openai: the model name the server serves; hf: the checkpoint folder "
        "(PATH, never downloaded)")
    teacher_options: dict[str, Any] = opt(factory=dict, flag="--teacher-option", help="openai, repeatable: "
        "temperature, top_p, max_tokens, timeout, max_retries, image_max_side, send_seed, api_key_env...; other keys "
        "go into the request body (top_k=20); the key itself comes from the environment, never from here; hf: device "
        "(auto|cpu|cuda), dtype, max_new_tokens, do_sample, temperature, top_p, top_k, image_max_side; values are "
        "JSON, else text")
    annotator: AnnotatorName = opt("scripted", help="who hints (default %(default)s): scripted, replay (hints from "
        "--hints FILE), terminal (you: each round is shown here and you type a hint or a /command; /help lists them) "
        "or none")
    hints: Path | None = opt(None, metavar="FILE", help="replay: hints per round, a .txt (one per line, blank = none) "
        'or .json (list, or {"default": [...], "by_seed": {"3": [...]}})')
    seed: int = opt(0, help="first reset seed; episode i uses seed+i, seeds already collected for the task are "
        "skipped (default %(default)s)")
    max_rounds: int = opt(15, help="round budget per episode (default %(default)s)")
    keep_failed: bool = opt(False, help="keep failed episodes too, under OUT/failed/")
    min_hints: int = opt(0, help="keep a successful episode only if at least this many hints opened its rounds (1: "
        "every dialogue user-guided, as the paper's set); the others are not kept (default %(default)s)")
    teacher_noise: float = opt(0.0, help="probability per round that the scripted teacher errs in its reasoning "
        "(a misread centre or height, a wrong axis, an early close)")
    scene_source: SceneSource = opt("points", help="points: PCA of the segmented depth cloud, as a real camera; mesh: "
        "exact boxes")
    view: str | None = opt(None, help="camera view (see `rmdata tasks`; default: the task's first)")
    variant: str | None = opt(None, help="scene variant: procedural (default, offline) or simpler (needs the SIMPLER "
        "assets)")
    image_size: int = opt(256, help="camera resolution in pixels, square (default %(default)s)")
    image_format: ImageFormat = opt("jpeg", help="stored frame format, also the teacher's images")
    progress: bool = opt(True, help="no progress bar")
    workers: int = opt(1, help="episodes collected at once, each in its own process (default %(default)s); with a "
        "remote teacher its latency overlaps across them; more workers than cores take turns at the CPU work, one "
        "per core, while the others wait for their replies")
    live_view: int | None = opt(None, const=8765, metavar="PORT", help="terminal annotator: also show each round live "
        "in Foxglove (image, parts, gripper) over a WebSocket on 127.0.0.1:PORT (default 8765)")
    representation: RepresentationName = opt("axis", help="how orientations appear in the prompts and ACTIONs: axis "
        "(the paper's) or euler (roll, pitch, yaw in degrees: its Table-4 ablation; the scripted teacher reasons in "
        "angles)")
    end_on_parse_error: bool = opt(False, help="an answer whose ACTION does not parse ends the episode as failed "
        "(default: the next round tells the teacher why)")
    executor: ExecutorName = opt("local", help="where the --workers run: local processes, or Ray actors on the "
        "cluster at --ray-address / $RAY_ADDRESS (without one, a local Ray instance for the run)")
    ray_address: str | None = opt(None, help="ray: the cluster to join (e.g. ray://head:10001 or auto)")
    ray_num_cpus: float = opt(1.0, flag="--ray-cpus-per-actor", help="ray: CPUs reserved per actor (default "
        "%(default)s: one simulator per core)")
    transfer: bool = opt(False, help="ray: actors send each finished episode back and this machine writes it (no "
        "shared filesystem); default: actors write into OUT, which every node must see")
    fold_rewrite: bool = opt(False, help="a typed hint (a person's, a replay file's) is also rewritten into the "
        "model's own first-person self-talk by an OpenAI-compatible server, stored beside it and folded in its place; "
        "a rewrite that fails its checks (you, a hint, a lost number) or a server that fails keeps the typed form, "
        "counted in the episode's annotator record (default: typed hints fold as typed, the paper's way)")
    rewrite_url: str | None = opt(None, metavar="URL", help="--fold-rewrite: the rewriting server's base URL with "
        "/v1 (default with --teacher openai: --teacher-url; needed with the other teachers)")
    rewrite_model: str | None = opt(None, metavar="NAME", help="--fold-rewrite: the model name that server serves "
        "(default with --teacher openai: --teacher-model; needed with the other teachers)")

    def problems(self, *, interactive: bool = False, pool: bool = False) -> list[str]:
        """Every problem of this config, each a sentence naming its flag; [] when it can run. ``interactive``: the
        annotator is a person (a passed-in one may be); ``pool``: it runs in worker processes even for one worker."""
        found = field_problems(self)
        entry = TASKS.get(self.task)  # its views and variants are checked when the task is known
        found += [p for p in ([refusal(get_task, self.task)] if entry is None else
                              [refusal(check_choice, self.view, entry.views, "view", self.task),
                               refusal(check_choice, self.variant, entry.variants, "variant", self.task)]) if p]
        if not 0.0 <= self.teacher_noise <= 1.0:
            found.append("--teacher-noise must be between 0 and 1")
        if self.min_hints < 0:
            found.append("--min-hints must be 0 or more")
        if self.representation != "axis" and self.teacher_noise:
            found.append("--teacher-noise makes the mistakes of the axis representation (read back from its "
                         f"sentences); it cannot be used with --representation {self.representation}")
        found += [f"--teacher-option cannot set {k!r}: it has its own flag" for k in self.teacher_options
                  if k in OWN_FLAG_OPTIONS]
        if self.annotator == "replay" and not self.hints:
            found.append("the replay annotator needs a hints file: --hints FILE")
        found += self.rewrite_problems()
        if self.executor != "ray" and (self.transfer or self.ray_address):
            found.append("--transfer and --ray-address are for --executor ray")
        if not self.ray_num_cpus > 0:
            found.append("--ray-cpus-per-actor must be positive")
        interactive = interactive or self.annotator == "terminal"
        if self.live_view is not None and not interactive:
            found.append("--live-view shows the rounds to a person: it needs --annotator terminal")
        if self.live_view is not None and not 0 <= self.live_view <= 65535:
            found.append(f"--live-view {self.live_view}: a port is between 0 and 65535")
        if interactive and (self.workers > 1 or pool):
            many = f"--workers {self.workers}" if self.workers > 1 else "several workers"
            found.append("the terminal annotator is one person answering one round at a time: it cannot run with "
                         f"{many}; use --workers 1")
        if interactive and self.executor == "ray":
            found.append("the terminal annotator answers at this terminal: it cannot run on Ray actors")
        return found

    def rewrite_problems(self) -> list[str]:
        """``--fold-rewrite``'s: a server to ask (the openai teacher's by default), and no server flag without it."""
        if not self.fold_rewrite:
            if self.rewrite_url or self.rewrite_model:
                return ["--rewrite-url and --rewrite-model name the server of --fold-rewrite: add --fold-rewrite, "
                        "or leave them out"]
            return []
        url, model = self.rewrite_server()
        if self.teacher != "openai" and not (url and model):
            missing = " ".join(f for f, v in (("--rewrite-url URL", url), ("--rewrite-model NAME", model)) if not v)
            return [f"--fold-rewrite with the {self.teacher} teacher needs a server to rewrite the hints: {missing} "
                    "(with --teacher openai they default to the teacher's)"]
        if url and not url.startswith(("http://", "https://")):
            return [f"--rewrite-url must be an http(s) URL, not {url!r}"]
        return []  # the openai teacher's own URL and model are checked where it is built, before any episode

    def rewrite_server(self) -> tuple[str | None, str | None]:
        """(URL, model) that ``--fold-rewrite`` asks: the flags, else the openai teacher's own server."""
        own = self.teacher == "openai"
        return (self.rewrite_url or (self.teacher_url if own else None),
                self.rewrite_model or (self.teacher_model if own else None))


# ------------------------------------------------------------------------------------------------ shared checks
def choice_problems(cfg: Any) -> list[str]:
    """The ``Literal`` fields of a config dataclass whose value is none of their choices (a config built in code;
    the CLI offers the choices alone), in the registries' wording: ``unknown teacher 'x'; known teachers: ...``."""
    found, hints = [], get_type_hints(type(cfg))
    for f in fields(cfg):
        choices, value, what = get_args(hints[f.name]), getattr(cfg, f.name), f.name.replace("_", " ")
        if get_origin(hints[f.name]) is Literal and value not in choices:
            whats = what[:-1] + "ies" if what.endswith("y") else what + "s"
            found.append(f"unknown {what} {value!r}; known {whats}: {', '.join(choices)}")
    return found


# The numeric bounds that collect and eval share (an eval runs collections): (least, most), None = no bound.
BOUNDS: dict[str, tuple[int, int | None]] = {"episodes": (1, None), "max_rounds": (1, None), "workers": (1, 64),
                                             "image_size": (32, 2048)}


def field_problems(cfg: Any) -> list[str]:
    """A config's modes outside their choices (``choice_problems``) and its numbers outside ``BOUNDS``."""
    found = choice_problems(cfg)
    for name, (low, high) in BOUNDS.items():
        value, flag = getattr(cfg, name), "--" + name.replace("_", "-")
        if value < low or (high is not None and value > high):
            found.append(f"{flag} must be " + (f"at least {low}" if high is None else f"between {low} and {high}"))
    return found


def refusal(check: Callable[..., object], *args: Any) -> str | None:
    """The message of the ConfigError ``check(*args)`` raises (the registries word their own), None if it passes."""
    try:
        check(*args)
    except ConfigError as e:
        return str(e)
    return None


def raise_problems(found: list[str]) -> None:
    """One ConfigError for all the problems, in one line (the CLI prints it as its one error line)."""
    if found:
        raise ConfigError(found[0] if len(found) == 1 else f"{len(found)} problems: " + "; ".join(found))


def validate_config(cfg: CollectConfig, *, interactive: bool = False, pool: bool = False) -> None:
    """Raise one ConfigError listing every problem of ``cfg`` (``CollectConfig.problems``)."""
    raise_problems(cfg.problems(interactive=interactive, pool=pool))


def check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        # One probe name per process: collectors writing into one folder at once (workers) must not delete
        # each other's probe.
        probe = out / f".rmdata-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"cannot write to {out}: {e.strerror or e}") from None


# ------------------------------------------------------------------------------------------------ the checked run
@dataclass(frozen=True)
class CollectPlan:
    """A run checked once: a copy of its config (the caller may change its own for the next run), its task and its
    output folder, writable. ``run_collect`` makes it and hands it to the executors, which check nothing again."""

    cfg: CollectConfig
    entry: TaskEntry
    out: Path
    interactive: bool = False  # a person annotates: no progress bar, no parallel workers

    @classmethod
    def make(cls, cfg: CollectConfig, *, interactive: bool = False, pool: bool = False) -> CollectPlan:
        validate_config(cfg, interactive=interactive, pool=pool)
        out = Path(cfg.out)
        check_writable(out)
        return cls(replace(cfg, out=out), TASKS[cfg.task], out, interactive or cfg.annotator == "terminal")

    def __reduce__(self) -> tuple:
        # A task's factory is a closure (no pickle): a worker process gets the plan with its entry looked up by name.
        return _unpickle_plan, (self.cfg, self.out, self.interactive)

    def derive(self, **changes: Any) -> CollectPlan:
        """The run with fields changed that need no new check (a pool's worker count, a Ray actor's own folder)."""
        cfg = replace(self.cfg, **changes)
        return replace(self, cfg=cfg, out=Path(cfg.out))

    @property
    def main_part(self) -> str:
        return self.entry.parts_for(self.cfg.variant)[0]

    @property
    def representation(self) -> Representation:
        return get_representation(self.cfg.representation)

    # The seams: an executor builds them once per process (the in-process one once per run).
    def teacher(self) -> Teacher:
        cfg = self.cfg
        # Remote teachers get the frames in the stored format unless their options say otherwise.
        # The scripted oracle writes its answers in the representation; a model is told it by the prompt alone.
        own = {"representation": cfg.representation} if cfg.teacher == "scripted" else {}
        return make_teacher(cfg.teacher, noise=cfg.teacher_noise, seed=cfg.seed, base_url=cfg.teacher_url,
                            model=cfg.teacher_model, **own, **{"image_format": cfg.image_format, **cfg.teacher_options})

    def annotator(self) -> Annotator:
        cfg = self.cfg
        return make_annotator(cfg.annotator, seed=cfg.seed, hints=cfg.hints, out=self.out, live_view=cfg.live_view)

    def rewriter(self) -> ServerRewriter | None:
        """``--fold-rewrite``'s rewriter (None without it): the server of ``rewrite_server``. On the openai teacher's
        own server it reads the API key from the teacher's ``api_key_env``; elsewhere from the default variable."""
        cfg = self.cfg
        if not cfg.fold_rewrite:
            return None
        from rmdata.collect.rewrite import DEFAULT_KEY_ENV, ServerRewriter

        url, model = cfg.rewrite_server()
        if not url or not model:
            raise ConfigError("--fold-rewrite needs a server: --rewrite-url URL --rewrite-model NAME")
        same = cfg.teacher == "openai" and url == cfg.teacher_url
        key_env = cfg.teacher_options.get("api_key_env", DEFAULT_KEY_ENV) if same else DEFAULT_KEY_ENV
        return ServerRewriter(url, model, api_key_env=str(key_env))

    def simulator(self) -> Simulator:
        cfg = self.cfg
        return self.entry.make(image_size=cfg.image_size, scene_source=cfg.scene_source, view=cfg.view,
                               variant=cfg.variant)


def _unpickle_plan(cfg: CollectConfig, out: Path, interactive: bool) -> CollectPlan:
    return CollectPlan(cfg, TASKS[cfg.task], out, interactive)


def as_plan(run: CollectConfig | CollectPlan) -> CollectPlan:
    """An executor's argument: the plan ``run_collect`` made, or a config (older callers), planned here."""
    return run if isinstance(run, CollectPlan) else CollectPlan.make(run)
