"""``rmdata segment train``: episodic few-shot training of the segmenter's heads on a support database.

Each step draws a batch of episodes; an episode is one part (never a held-out one: queries.json's
``held_out_parts`` plus any given), one of its pairs as the query and ``shots`` other pairs of the same part, taken
from other frames than the query's (another seed, view or hover), as the supports. The loss is cross-entropy plus a
soft Dice term on the part class: parts cover 0.1-5 % of a frame, and cross-entropy alone learns "background".

The backbone is frozen (as the few-shot segmenters the paper builds on do), so every image of the database is
encoded once, before the first step, and steps run the correlation and refiner heads only: on two CPU cores a step
of 8 episodes costs a fraction of a second instead of seconds. The price is that the only augmentation is the one
that can be encoded beforehand: every pair mirrored left-right (``flip``); otherwise what varies between episodes
is which frames meet.

Checkpoints (``rmdata.segment.checkpoint``) are written every ``save_every`` steps and at the end; ``resume``
continues from the folder's last one (heads, optimizer and step; the sampler is reseeded per step from ``seed`` and
the step, so a resumed run draws the same episodes an unbroken one would).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rmdata.errors import ConfigError
from rmdata.segment.database import SupportDatabase, load_database

if TYPE_CHECKING:
    import torch

    from rmdata.segment.network import Segm

QUERIES_NAME = "queries.json"  # as rmdata.segment.build writes it beside the database


@dataclass(frozen=True)
class TrainConfig:
    """One training run; every field but ``database`` and ``out`` has a default."""

    database: Path
    out: Path  # the checkpoint folder
    backbone: str = "efficientnet-lite0"
    pretrained: bool | None = None  # None: the backbone's shipped weights where it has them (lite0), else random
    weights: Path | None = None  # a local backbone weights file
    shots: int = 5  # supports per episode
    n_keep: int | None = None  # N' the network keeps by pruning (None: every support)
    steps: int = 2000
    batch: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    held_out_parts: tuple[str, ...] = ()  # besides queries.json's
    flip: bool = True  # also every pair mirrored left-right (the one augmentation cached features allow)
    save_every: int = 250
    resume: bool = False
    threads: int | None = None  # torch CPU threads (None: torch's default)
    progress: bool = True


@dataclass
class TrainSummary:
    out: Path
    steps: int
    seconds: float
    loss: float  # mean over the last 50 steps
    iou: float  # foreground IoU of the training episodes, the same window
    parts: tuple[str, ...]
    held_out: tuple[str, ...]
    pairs: int
    history: list[dict[str, float]] = field(default_factory=list)

    def line(self) -> str:
        return (f"{self.steps} steps in {self.seconds:.0f} s on {self.pairs} pairs of {len(self.parts)} parts "
                f"(held out: {', '.join(self.held_out) or 'none'}): loss {self.loss:.3f}, training IoU "
                f"{self.iou:.3f} -> {self.out}")


# ------------------------------------------------------------------------------------------------ the data
@dataclass(frozen=True)
class PairSet:
    """Every usable pair of the training parts, as tensors: images (P, 3, H, W) float in [0, 1], masks (P, H, W)
    bool, ``part`` (P,) index into ``parts``, ``frame`` (P,) the pair's frame key (source, camera, seed, n-th frame
    of that seed), so that an episode never takes a support from its query's own frame."""

    images: Any
    masks: Any
    part: np.ndarray
    frame: list[tuple]
    parts: tuple[str, ...]


def read_queries(database: Path | str) -> dict[str, Any]:
    """The database's queries.json (its held-out scenes and parts), checked."""
    from rmdata.segment.checkpoint import read_json_object

    path = Path(database) / QUERIES_NAME
    queries = read_json_object(path, f"{database} has no {QUERIES_NAME}: build the database with `rmdata segment "
                                     "db build`, which lists its held-out query scenes")
    if not isinstance(queries.get("queries"), list):
        raise ConfigError(f"{path} is not a queries file (no 'queries' list)")
    return queries


def _queries_field(database: Path | str, key: str, default: Any) -> Any:
    """One field of the database's queries.json; ``default`` when it lacks the field or has no queries.json."""
    if not (Path(database) / QUERIES_NAME).is_file():
        return default
    return read_queries(database).get(key, default)


def held_out_parts(database: Path | str) -> tuple[str, ...]:
    """The held-out parts queries.json names (none when the database has no queries.json)."""
    return tuple(_queries_field(database, "held_out_parts", ()))


def load_pairs(db: SupportDatabase, exclude: tuple[str, ...], min_frames: int = 2) -> PairSet:
    """The pairs of every part not in ``exclude`` that has pairs from at least ``min_frames`` frames (a query and a
    support of another frame); all images must share one size."""
    import torch

    images, masks, part, frame, parts = [], [], [], [], []
    for entry in db:
        if entry.description in exclude:
            continue
        seen: dict[tuple, int] = {}
        keys = []
        for p in entry.pairs:
            base = (p.source, p.camera, p.seed)
            seen[base] = seen.get(base, 0) + 1
            keys.append((*base, seen[base]))
        if len(set(keys)) < min_frames:
            continue
        parts.append(entry.description)
        for p, key in zip(entry.pairs, keys, strict=True):
            rgb, mask = p.load()
            images.append(rgb)
            masks.append(mask)
            part.append(len(parts) - 1)
            frame.append(key)
    if not parts:
        raise ConfigError(f"{db.root}: no part has pairs from two frames or more outside the held-out parts; "
                          "build a bigger database (`rmdata segment db build --seeds N`)")
    sizes = {im.shape for im in images}
    if len(sizes) > 1:
        raise ConfigError(f"{db.root}: support images of several sizes ({', '.join(map(str, sorted(sizes)))}); "
                          "training needs one size")
    imgs = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float().div_(255.0)
    return PairSet(imgs, torch.from_numpy(np.stack(masks)), np.array(part), frame, tuple(parts))


def with_mirror_images(pairs: PairSet) -> PairSet:
    """``pairs`` plus each pair mirrored left-right. A mirrored pair keeps its frame key, so an episode never takes a
    support from its query's frame mirrored either."""
    import torch

    return PairSet(torch.cat([pairs.images, pairs.images.flip(-1)]), torch.cat([pairs.masks, pairs.masks.flip(-1)]),
                   np.concatenate([pairs.part, pairs.part]), [*pairs.frame, *pairs.frame], pairs.parts)


def encode_all(model: Segm, images: torch.Tensor, batch: int = 16) -> list[torch.Tensor]:
    """The frozen backbone's features of every image, per layer stacked (P, C, h, w). Under no_grad rather than
    inference_mode: the heads' backward pass saves these tensors, which inference tensors refuse."""
    import torch

    out: list[list[torch.Tensor]] = []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            feats = model.encode(images[i:i + batch])
            out = [[f] for f in feats] if not out else [acc + [f] for acc, f in zip(out, feats, strict=True)]
    return [torch.cat(parts) for parts in out]


def sample_episodes(rng: np.random.Generator, pairs: PairSet, batch: int, shots: int) -> tuple[np.ndarray, np.ndarray]:
    """(query indices (B,), support indices (B, shots)): parts uniformly, then a query pair and ``shots`` pairs of
    other frames of the same part (drawn with replacement only when the part has fewer)."""
    by_part = [np.flatnonzero(pairs.part == k) for k in range(len(pairs.parts))]
    queries, supports = np.empty(batch, np.int64), np.empty((batch, shots), np.int64)
    for b in range(batch):
        members = by_part[int(rng.integers(len(by_part)))]
        q = int(rng.choice(members))
        others = np.array([i for i in members if pairs.frame[i] != pairs.frame[q]])
        queries[b] = q
        supports[b] = rng.choice(others, size=shots, replace=len(others) < shots)
    return queries, supports


def episode_loss(logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, float]:
    """Cross-entropy + soft Dice of the part class; and the batch's foreground IoU (argmax), for the log."""
    import torch
    import torch.nn.functional as F

    ce = F.cross_entropy(logits, target.long())
    prob = logits.softmax(dim=1)[:, 1]
    t = target.float()
    dice = 1 - (2 * (prob * t).sum((1, 2)) + 1) / (prob.sum((1, 2)) + t.sum((1, 2)) + 1)
    with torch.no_grad():
        pred = logits.argmax(1).bool()
        inter, union = (pred & target).sum().item(), (pred | target).sum().item()
    return ce + dice.mean(), inter / max(union, 1)


# ------------------------------------------------------------------------------------------------ the run
def database_id(db: SupportDatabase) -> str:
    """A short content id of ``db``'s index (every part's manifest): two databases built alike share it."""
    digest = hashlib.sha256()
    for e in db:
        digest.update(json.dumps(e.manifest(), sort_keys=True).encode())
    return digest.hexdigest()[:16]


def _check(cfg: TrainConfig) -> None:
    problems = [f"{name} must be at least 1, not {getattr(cfg, name)}" for name in ("shots", "steps", "batch",
                                                                                   "save_every")
                if getattr(cfg, name) < 1]
    if cfg.n_keep is not None and not 1 <= cfg.n_keep <= cfg.shots:
        problems.append(f"n_keep must lie between 1 and shots ({cfg.shots}), not {cfg.n_keep}")
    if not cfg.lr > 0:
        problems.append(f"lr must be positive, not {cfg.lr}")
    if problems:
        raise ConfigError("cannot train: " + "; ".join(problems))


def _new_or_resumed(cfg: TrainConfig) -> tuple[Segm, int, dict | None]:
    from rmdata.segment.checkpoint import CONFIG_NAME, load_checkpoint, load_optimizer_state
    from rmdata.segment.network import Segm

    out = Path(cfg.out)
    if (out / CONFIG_NAME).exists():
        if not cfg.resume:
            raise ConfigError(f"{out} holds a checkpoint already; pass --resume to continue it, or pick another "
                              "folder")
        model, meta = load_checkpoint(out, weights=cfg.weights)
        step = int(meta.get("training", {}).get("steps", 0))
        return model, step, load_optimizer_state(out, step)
    model = Segm(cfg.backbone, pretrained=cfg.pretrained, weights=cfg.weights, n_keep=cfg.n_keep,
                 freeze_backbone=True)
    return model, 0, None


def train(cfg: TrainConfig) -> TrainSummary:
    """Train (or resume) the heads on ``cfg.database``; checkpoints into ``cfg.out``. ConfigError for a bad config,
    a database with nothing to train on, or a checkpoint folder in the way."""
    import torch

    from rmdata.format.export import progress_bar
    from rmdata.segment.checkpoint import save_checkpoint

    _check(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    db = load_database(cfg.database)
    held = tuple(dict.fromkeys((*held_out_parts(cfg.database), *cfg.held_out_parts)))
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    model, step, optim_state = _new_or_resumed(cfg)
    if step >= cfg.steps:
        raise ConfigError(f"{cfg.out} has trained {step} steps already; ask for more (--steps) to continue")
    pairs = load_pairs(db, held)
    if cfg.flip:
        pairs = with_mirror_images(pairs)
    feats = encode_all(model, pairs.images)
    params = [p for p in model.parameters() if p.requires_grad]
    optim = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if optim_state is not None:
        optim.load_state_dict(optim_state)
    # Warm-up then cosine decay, as a function of the step so that a resumed run continues the same curve.
    warm = min(100, cfg.steps // 10)

    def lr_at(s: int) -> float:
        if s < warm:
            return cfg.lr * (s + 1) / warm
        # a Python float: the optimizer's numbers are stored as JSON beside its tensors
        return float(cfg.lr * 0.5 * (1 + np.cos(np.pi * (s - warm) / max(1, cfg.steps - warm))))

    out_size = tuple(pairs.masks.shape[1:])
    history: list[dict[str, float]] = []
    window: list[tuple[float, float]] = []
    info = {"database": str(cfg.database), "database_id": database_id(db), "parts": list(pairs.parts),
            "held_out_parts": list(held), "pairs": len(pairs.part), "shots": cfg.shots, "batch": cfg.batch,
            "lr": cfg.lr, "seed": cfg.seed, "flip": cfg.flip, "image_size": list(out_size),
            # the database's scenes (queries.json), so that a database removed after training can be rebuilt
            "support_seeds": _queries_field(cfg.database, "support_seeds", None)}
    model.train()
    with progress_bar(cfg.progress) as bar:
        task = bar.add_task("segment train", total=cfg.steps, completed=step, rate="")
        while step < cfg.steps:
            rng = np.random.default_rng([cfg.seed, step])
            q, s = sample_episodes(rng, pairs, cfg.batch, cfg.shots)
            qf = [f[q] for f in feats]
            sf = [f[s.reshape(-1)].reshape(*s.shape, *f.shape[1:]) for f in feats]
            sm = pairs.masks[s.reshape(-1)].reshape(*s.shape, *out_size).float()
            if cfg.n_keep is not None and cfg.n_keep < cfg.shots:
                keep = model.prune(qf, sf, cfg.n_keep)
                sf = [torch.stack([f[b, keep[b]] for b in range(len(q))]) for f in sf]
                sm = torch.stack([sm[b, keep[b]] for b in range(len(q))])
            for group in optim.param_groups:
                group["lr"] = lr_at(step)
            logits = model.forward_features(qf, sf, sm, pairs.images[q])
            loss, iou = episode_loss(logits, pairs.masks[q])
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            step += 1
            window = (window + [(loss.item(), iou)])[-50:]
            mean_loss, mean_iou = (float(np.mean(x)) for x in zip(*window, strict=True))
            bar.update(task, advance=1, rate=f"loss {mean_loss:.3f}  IoU {mean_iou:.3f}")
            if step % 10 == 0 or step == cfg.steps:  # the raw last step's, not the window's: a curve to plot
                history.append({"step": step, "loss": loss.item(), "iou": iou})
            if step % cfg.save_every == 0 or step == cfg.steps:
                save_checkpoint(cfg.out, model, {**info, "steps": step, "loss": mean_loss, "iou": mean_iou,
                                                 "config": {k: str(v) if isinstance(v, Path) else v
                                                            for k, v in asdict(cfg).items()}}, optim)
    model.eval()
    return TrainSummary(Path(cfg.out), step, time.perf_counter() - t0, mean_loss, mean_iou, pairs.parts, held,
                        len(pairs.part), history)


__all__ = ["PairSet", "TrainConfig", "TrainSummary", "database_id", "encode_all", "episode_loss", "held_out_parts",
           "load_pairs", "read_queries", "sample_episodes", "train", "with_mirror_images"]
