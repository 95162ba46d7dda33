"""What a collection run is asked to do (``CollectConfig``, one field per ``rmdata collect`` flag), its checks, and
the seams it describes: the teacher, the annotator and the simulator, built the same way by every executor."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from rmdata.collect.annotators.base import Annotator
from rmdata.collect.annotators.registry import make_annotator
from rmdata.collect.teachers.base import Teacher
from rmdata.collect.teachers.registry import make_teacher
from rmdata.dialogue.representation import get_representation
from rmdata.errors import ConfigError
from rmdata.sim.simulator import Simulator
from rmdata.sim.tasks import DEFAULT_TASK, get_task


@dataclass
class CollectConfig:
    """Options of ``rmdata collect``; each field maps 1:1 onto a command-line flag."""

    task: str = DEFAULT_TASK  # task name, see `rmdata tasks`
    episodes: int = 1  # episodes to attempt in this run
    out: Path = Path("episodes")  # dataset folder; a rerun into it resumes with new ids
    # who answers: scripted (the geometric oracle) | openai (an OpenAI-compatible server) | hf (a local checkpoint)
    teacher: str = "scripted"
    teacher_url: str | None = None  # openai: the server's base URL with its /v1, e.g. http://127.0.0.1:8000/v1
    teacher_model: str | None = None  # openai: the model the server serves; hf: the local checkpoint folder
    # openai: temperature, top_p, max_tokens, timeout, max_retries, image_max_side, send_seed, api_key_env...;
    # any other key goes into the request body as it is (top_k, repetition_penalty). The key itself comes from
    # $RMDATA_API_KEY (else $OPENAI_API_KEY), never from here. hf: device, dtype, max_new_tokens, do_sample,
    # temperature, top_p, top_k, image_max_side (unknown keys are refused).
    teacher_options: dict = field(default_factory=dict)
    annotator: str = "scripted"  # who hints: scripted | replay (hints from a file) | terminal (a person) | none
    hints: Path | None = None  # replay: the hints file (.txt one per line, or .json per round / per seed)
    seed: int = 0  # first reset seed; episode i uses seed + i, seeds already in `out` for this task are skipped
    max_rounds: int = 15  # rounds per episode before it counts as failed
    keep_failed: bool = False  # also keep failed episodes, under out/failed/
    teacher_noise: float = 0.0  # probability per round that the scripted teacher makes a realistic mistake
    scene_source: str = "points"  # points: PCA of the segmented depth cloud (as a real camera); mesh: exact boxes
    view: str | None = None  # camera view of the task (see `rmdata tasks`); None = the task's first
    variant: str | None = None  # scene variant (procedural, or simpler when its assets are installed)
    image_size: int = 256  # camera resolution in pixels (square)
    image_format: str = "jpeg"  # jpeg | png, for the stored frames and the teacher's images
    progress: bool = True  # show a progress bar
    workers: int = 1  # episodes collected at once, each in its own process with its own simulator
    live_view: int | None = None  # terminal annotator: serve a live Foxglove view on 127.0.0.1:PORT (None = off)
    # how orientations appear in the prompts and ACTIONs: axis (the paper's) | euler (its Table-4 ablation)
    representation: str = "axis"
    end_on_parse_error: bool = False  # an ACTION that does not parse ends the episode as failed (GRPO's rollouts)
    # where the workers run: local (processes on this machine) | ray (Ray actors: a cluster, or a local Ray instance)
    executor: str = "local"
    ray_address: str | None = None  # ray: the cluster to join (default $RAY_ADDRESS, else a local instance)
    ray_num_cpus: float = 1.0  # ray: CPUs Ray reserves per actor
    transfer: bool = False  # ray: actors send finished episodes back to the driver (no shared filesystem)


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


def validate_config(cfg: CollectConfig) -> None:
    get_task(cfg.task)
    if cfg.episodes < 1:
        raise ConfigError("--episodes must be at least 1")
    if cfg.max_rounds < 1:
        raise ConfigError("--max-rounds must be at least 1")
    if not 0.0 <= cfg.teacher_noise <= 1.0:
        raise ConfigError("--teacher-noise must be between 0 and 1")
    if cfg.image_format not in ("jpeg", "png"):
        raise ConfigError("--image-format must be jpeg or png")
    if cfg.scene_source not in ("points", "mesh"):
        raise ConfigError("--scene-source must be points or mesh")
    if not 1 <= cfg.workers <= 64:
        raise ConfigError("--workers must be between 1 and 64")
    if not 32 <= cfg.image_size <= 2048:
        raise ConfigError("--image-size must be between 32 and 2048")
    if cfg.executor not in ("local", "ray"):
        raise ConfigError(f"--executor {cfg.executor}: it is local or ray")
    if cfg.executor != "ray" and (cfg.transfer or cfg.ray_address):
        raise ConfigError("--transfer and --ray-address are for --executor ray")
    if not cfg.ray_num_cpus > 0:
        raise ConfigError("--ray-cpus-per-actor must be positive")
    get_representation(cfg.representation)
    if cfg.representation != "axis" and cfg.teacher_noise:
        raise ConfigError("--teacher-noise makes the mistakes of the axis representation (read back from its "
                          f"sentences); it cannot be used with --representation {cfg.representation}")


# The seams as cfg describes them: an executor builds them once per process (the in-process one once per run).
def build_teacher(cfg: CollectConfig) -> Teacher:
    # Remote teachers get the frames in the stored format unless their options say otherwise.
    # The scripted oracle writes its answers in the representation; a model is told it by the prompt alone.
    own = {"representation": cfg.representation} if cfg.teacher == "scripted" else {}
    return make_teacher(cfg.teacher, noise=cfg.teacher_noise, seed=cfg.seed, base_url=cfg.teacher_url,
                        model=cfg.teacher_model, **own, **{"image_format": cfg.image_format, **cfg.teacher_options})


def build_annotator(cfg: CollectConfig) -> Annotator:
    return make_annotator(cfg.annotator, seed=cfg.seed, hints=cfg.hints, out=Path(cfg.out), live_view=cfg.live_view)


def build_simulator(cfg: CollectConfig) -> Simulator:
    return get_task(cfg.task).make(image_size=cfg.image_size, scene_source=cfg.scene_source, view=cfg.view,
                                   variant=cfg.variant)
