"""An optimizer's state on disk as safetensors, for a training run's ``--resume``: the per-parameter tensors under
"<param index>.<name>", everything else (the step it belongs to, the parameter groups, per-parameter numbers) as
JSON in the file's metadata. safetensors holds tensors and strings only, so loading a state runs nothing: no pickle
(``torch.save``'s format) is read. Written under a temporary name, fsynced and renamed (``durable.write_atomic``).
The segmenter's checkpoints and GRPO's use it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rmdata.errors import ConfigError
from rmdata.format.durable import write_atomic


def save_optimizer_state(path: Path | str, state: dict, step: int) -> None:
    """Write ``state`` (an ``optimizer.state_dict()``) of training step ``step`` to ``path``."""
    import torch
    from safetensors.torch import save_file

    tensors: dict[str, torch.Tensor] = {}
    numbers: dict[str, dict[str, Any]] = {}
    for index, per_param in state["state"].items():
        for name, value in per_param.items():
            if isinstance(value, torch.Tensor):
                tensors[f"{index}.{name}"] = value.detach().contiguous().cpu()
            else:
                numbers.setdefault(str(index), {})[name] = value
    meta = json.dumps({"step": step, "param_groups": state["param_groups"], "numbers": numbers})
    write_atomic(path, lambda p: save_file(tensors, str(p), metadata={"rmdata": meta}))


def load_optimizer_state(path: Path | str, step: int) -> dict | None:
    """The optimizer state saved at ``path`` for ``step`` (for ``optimizer.load_state_dict``), or None when there is
    none or it belongs to another step. A file that does not read as one is a ConfigError."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        return None
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads((f.metadata() or {}).get("rmdata", "null"))
            tensors = {key: f.get_tensor(key) for key in f.keys()}
    except (OSError, SafetensorError, ValueError) as e:
        raise ConfigError(f"{path} does not load as an optimizer state: {e}") from None
    if not isinstance(meta, dict) or meta.get("step") != step:
        return None
    per_param: dict[int, dict[str, Any]] = {int(i): dict(v) for i, v in meta.get("numbers", {}).items()}
    for key, value in tensors.items():
        index, name = key.split(".", 1)
        per_param.setdefault(int(index), {})[name] = value
    return {"state": per_param, "param_groups": meta["param_groups"]}


__all__ = ["load_optimizer_state", "save_optimizer_state"]
