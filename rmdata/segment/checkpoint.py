"""A trained segmenter on disk: the network's configuration and its trained heads, never its frozen backbone (that
comes from the backbone's own weights: for the CPU default the ImageNet file of the efficientnet-lite0 package).

    DIR/segm.json            {"schema_version": 1, "kind": "rmdata.segm_checkpoint", "config": {...Segm.config()},
                              "training": {"steps": 3000, "database": "...", "held_out_parts": [...], ...}}
    DIR/heads.safetensors    the trainable parameters (``Segm.head_state_dict``)
    DIR/optimizer.safetensors  the optimizer's state, for ``rmdata segment train --resume``: its tensors, and its
                             numbers (step, hyperparameters) as JSON in the file's metadata (format.optimizer_state)

safetensors holds tensors (and string metadata) only, so no checkpoint file can run code when loaded: nothing here
is pickled. Each file is written under a
temporary name, fsynced and renamed; segm.json goes last and names the step the heads belong to, so a checkpoint
killed half-way is the previous one or the new one, never a mixture (a stale optimizer state is detected by its step).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rmdata.errors import ConfigError
from rmdata.format.durable import write_atomic, write_text_atomic
from rmdata.format.optimizer_state import load_optimizer_state as read_optimizer_state
from rmdata.format.optimizer_state import save_optimizer_state

if TYPE_CHECKING:
    import torch

    from rmdata.segment.network import Segm

SCHEMA_VERSION = 1
KIND = "rmdata.segm_checkpoint"
CONFIG_NAME, HEADS_NAME, OPTIMIZER_NAME = "segm.json", "heads.safetensors", "optimizer.safetensors"


def save_checkpoint(folder: Path | str, model: Segm, training: dict[str, Any],
                    optimizer: torch.optim.Optimizer | None = None) -> Path:
    """Write ``model``'s heads and configuration (and ``optimizer``'s state) into ``folder``; returns segm.json."""
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    heads = {k: v.detach().contiguous().cpu() for k, v in model.head_state_dict().items()}
    write_atomic(folder / HEADS_NAME, lambda p: save_file(heads, str(p)))
    if optimizer is not None:
        save_optimizer_state(folder / OPTIMIZER_NAME, optimizer.state_dict(), int(training.get("steps", 0)))
    meta = {"schema_version": SCHEMA_VERSION, "kind": KIND, "config": model.config(), "training": training}
    write_text_atomic(folder / CONFIG_NAME, json.dumps(meta, indent=2, ensure_ascii=False) + "\n")
    return folder / CONFIG_NAME


def read_json_object(path: Path, missing: str) -> dict[str, Any]:
    """A JSON object file; ConfigError ``missing`` when there is no file, or saying why it does not read."""
    if not path.is_file():
        raise ConfigError(missing)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path} is not readable JSON: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds no JSON object")
    return data


def read_meta(folder: Path | str) -> dict[str, Any]:
    """segm.json of a checkpoint folder, checked; ConfigError with the reason otherwise."""
    path = Path(folder) / CONFIG_NAME
    meta = read_json_object(path, f"{folder} is not a segmenter checkpoint (it has no {CONFIG_NAME}); train one "
                                  "with `rmdata segment train`")
    if meta.get("kind") != KIND or not isinstance(meta.get("config"), dict):
        raise ConfigError(f"{path} is not an rmdata segmenter checkpoint (kind {KIND!r} with a config)")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{path} has schema version {meta.get('schema_version')!r}; this rmdata reads "
                          f"{SCHEMA_VERSION}")
    return meta


def load_checkpoint(folder: Path | str, *, weights: Path | None = None) -> tuple[Segm, dict[str, Any]]:
    """The network of a checkpoint folder (eval mode) and its segm.json. ``weights``: the backbone's weights file
    for a backbone that has no shipped weights (the checkpoint holds only the heads)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from rmdata.segment.network import Segm

    meta = read_meta(folder)
    config = dict(meta["config"])
    if weights is not None:
        config["weights"] = str(weights)
    try:
        model = Segm(**config)
    except TypeError as e:
        raise ConfigError(f"{folder}: its config does not fit this rmdata's network ({e})") from None
    path = Path(folder) / HEADS_NAME
    try:
        heads = load_file(str(path))
    except (OSError, SafetensorError) as e:
        raise ConfigError(f"{path} does not load as safetensors: {e}") from None
    model.load_head_state_dict(heads)
    model.eval()
    return model, meta


def load_optimizer_state(folder: Path | str, step: int) -> dict | None:
    """The optimizer state saved with the heads of ``step``, or None (none saved, or one of another step)."""
    return read_optimizer_state(Path(folder) / OPTIMIZER_NAME, step)


__all__ = ["CONFIG_NAME", "HEADS_NAME", "KIND", "load_checkpoint", "load_optimizer_state", "read_json_object",
           "read_meta", "save_checkpoint"]
