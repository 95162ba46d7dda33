"""``rmdata train sft``: the paper's supervised fine-tuning of Qwen2.5-VL on the folded dialogues, through TRL.

The data: an episode folder (``datasets/rm65``, or a collection) is exported for TRL first (``rmdata.format.
sft_export``, one sample per episode, every assistant turn trained, into ``<output_dir>/data``; a resumed run keeps
the export its checkpoints were trained on), or a TRL export is used as it is. TRL's ``SFTTrainer`` trains it with
``assistant_only_loss``: the chat template's ``{% generation %}`` blocks, i.e. exactly the assistant turns (each
with its end token, a folded hint's first line included), never the user turns, the scene tables or the image pads.
With ``mask_mistakes`` the turns of recorded teacher mistakes stay in the context without loss
(``rmdata.format.trl_loss.honour_loss_flags``).

The loss: ``loss: paper`` (default) is the paper's ``(1/T) sum_t (1/L) sum_i`` (``rmdata.train.losses.turn_mean``
over TRL's fused per-token log-probabilities: no (batch, length, vocabulary) logits are built); ``loss: trl`` is
TRL's mean over all trained tokens. The paper's recipe (``sft_qwen2_5_vl_7b.yaml``): AdamW, learning rate 1e-5, global
batch 32 (per-device batch x gradient accumulation x devices; the accumulation is derived), 15 epochs; full
fine-tuning, or LoRA on the language model only (``lora:`` in the recipe; the vision tower and the merger stay
frozen). bf16 where the device has it (``bf16: auto``), activation checkpointing, a checkpoint every ``save_steps``
and ``--resume`` from the last one. The 7B runs need GPUs (8 in the paper: ``accelerate launch --config_file
rmdata/train/recipes/accelerate/zero2_8gpu.yaml -m rmdata train sft ...``); ``sft_tiny_cpu.yaml`` runs here, on the
tiny random checkpoint of ``rmdata.testing.tiny_qwen`` or any small local one.

What a run leaves in ``output_dir``: ``data/`` (the TRL export), ``checkpoint-<step>/`` (TRL's, for resuming),
``final/`` (the model and processor, loadable with ``AutoModelForImageTextToText``) and ``rmdata_train.json`` (the
recipe as run, the data's manifest summary, the loss per logged step, versions), written atomically at the end.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rmdata.errors import ConfigError
from rmdata.format.durable import write_text_atomic
from rmdata.format.export import ExportSelection
from rmdata.format.export_check import export_kind
from rmdata.format.sft_export import MANIFEST, SftExportConfig, export_sft
from rmdata.train.losses import turn_mean
from rmdata.train.recipe import apply_overrides, build, read_recipe
from rmdata.version import __version__

LOSSES = ("paper", "trl")
# LoRA on the language model only: a plain list of module names would also hit the vision tower's projections.
LANGUAGE_MODEL_LINEARS = r".*language_model.*\.(q_proj|k_proj|v_proj|o_proj|gate_proj|up_proj|down_proj)"
LORA_DEFAULTS = {"r": 64, "alpha": 128, "dropout": 0.05, "target": LANGUAGE_MODEL_LINEARS}
RUN_RECORD = "rmdata_train.json"
DATA_DIR, FINAL_DIR = "data", "final"


@dataclass(frozen=True)
class SftRecipe:
    """An SFT run's settings (a recipe YAML's keys; see the module docstring).

    model: a local checkpoint folder or a Hugging Face id already in the local cache (nothing is downloaded).
    data: an episode folder, or a TRL export (``rmdata export --to trl``).
    output_dir: where the run writes (see the module docstring).
    loss: "paper" (mean over turns of each turn's mean token loss) or "trl" (mean over tokens).
    global_batch: samples per optimiser step over all devices = per_device_batch x accumulation x devices.
    epochs, max_steps: how long (max_steps > 0 wins over epochs, as in transformers).
    lora: None for full fine-tuning, else {r, alpha, dropout, target} (target: a module-name regex; default the
        language model's linear layers).
    bf16: true, false or "auto" (on where the device supports it). use_cpu: train on the CPU even with a GPU.
    mask_mistakes: the assistant turns of recorded teacher mistakes carry no loss (they stay in the context).
    max_length: truncate samples to this many tokens (None: never; a truncated dialogue loses its last answers).
    """

    model: str = "Qwen/Qwen2.5-VL-7B-Instruct"
    data: str = "datasets/rm65"
    output_dir: str = "runs/sft"
    loss: str = "paper"
    learning_rate: float = 1e-5
    epochs: float = 15.0
    max_steps: int = -1
    global_batch: int = 32
    per_device_batch: int = 1
    lr_scheduler: str = "constant"
    warmup_steps: int = 0
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    bf16: bool | str = "auto"
    activation_checkpointing: bool = True
    lora: dict | None = None
    mask_mistakes: bool = False
    max_length: int | None = None
    save_steps: int = 100
    save_total_limit: int = 2
    logging_steps: int = 1
    seed: int = 0
    use_cpu: bool = False
    report_to: str = "none"

    def problems(self) -> list[str]:
        out = []
        if self.loss not in LOSSES:
            out.append(f"loss is {self.loss!r}; it is one of {', '.join(LOSSES)}")
        for name in ("global_batch", "per_device_batch", "save_steps", "logging_steps", "save_total_limit"):
            if getattr(self, name) < 1:
                out.append(f"{name} is {getattr(self, name)}; it must be at least 1")
        if not self.learning_rate > 0:
            out.append(f"learning_rate is {self.learning_rate}; it must be positive")
        if self.max_steps <= 0 and not self.epochs > 0:
            out.append("neither max_steps nor epochs is positive: the run would not train")
        if self.bf16 not in (True, False, "auto"):
            out.append(f"bf16 is {self.bf16!r}; it is true, false or auto")
        if self.lora is not None:
            unknown = sorted(set(self.lora) - set(LORA_DEFAULTS))
            if unknown:
                out.append(f"lora: unknown key(s) {', '.join(unknown)}; the keys are {', '.join(LORA_DEFAULTS)}")
        return out


@dataclass
class SftResult:
    output_dir: Path
    final: Path
    steps: int
    losses: list[float]
    seconds: float
    samples: int

    def line(self) -> str:
        first, last = (f"{self.losses[0]:.4f}", f"{self.losses[-1]:.4f}") if self.losses else ("-", "-")
        return (f"SFT: {self.steps} steps on {self.samples} samples in {self.seconds:.0f} s, loss {first} -> {last}; "
                f"model in {self.final}")


def load_sft_recipe(name: str | Path, overrides: Sequence[str] = ()) -> SftRecipe:
    """The recipe file (or shipped recipe name) with ``key=value`` overrides, checked."""
    data = apply_overrides(read_recipe(name), overrides)
    kind = data.pop("kind", "sft")
    if kind != "sft":
        raise ConfigError(f"the recipe {name} is a {kind!r} recipe, not an SFT one")
    recipe = build(SftRecipe, data, where=f"recipe {name}")
    if problems := recipe.problems():
        raise ConfigError(f"recipe {name}: " + "; ".join(problems))
    return recipe


def world_size() -> int:
    """Processes training together (accelerate / torchrun set WORLD_SIZE; 1 otherwise)."""
    try:
        return max(1, int(os.environ.get("WORLD_SIZE", "1")))
    except ValueError:
        return 1


def accumulation(recipe: SftRecipe, world: int) -> int:
    """Gradient accumulation steps that make ``global_batch``; a ConfigError when it does not divide."""
    per_step = recipe.per_device_batch * world
    if recipe.global_batch % per_step:
        raise ConfigError(f"global_batch {recipe.global_batch} is not a multiple of per_device_batch "
                          f"{recipe.per_device_batch} x {world} device(s)")
    return recipe.global_batch // per_step


def prepare_data(recipe: SftRecipe, resume: bool) -> Path:
    """The TRL export to train on (its ``dataset`` folder's parent): ``data`` itself when it is one, else an export
    of the episode folder into ``<output_dir>/data`` (kept as it is when resuming)."""
    data = Path(recipe.data)
    if export_kind(data) == "sft":  # export_kind has read the manifest as JSON already
        info = json.loads((data / MANIFEST).read_text(encoding="utf-8"))
        if info.get("target") != "trl" or info.get("samples") != "dialogue":
            raise ConfigError(f"{data} is a {info.get('target')} export of {info.get('samples')} samples; SFT here "
                              "trains a TRL export of dialogue samples (rmdata export DIR --to trl)")
        return data
    if not data.is_dir():
        raise ConfigError(f"no data at {data}: give an episode folder or a TRL export (data=DIR)")
    out = Path(recipe.output_dir) / DATA_DIR
    if resume and (out / MANIFEST).is_file():
        return out
    export_sft(SftExportConfig(ExportSelection(data), out, "trl", samples="dialogue",
                               mask_mistakes=recipe.mask_mistakes, overwrite=True, count_tokens=False))
    return out


def use_bf16(recipe: Any) -> bool:
    """``recipe.bf16`` resolved: "auto" is on where the device supports bf16 (never with ``use_cpu``)."""
    import torch

    if recipe.bf16 == "auto":
        return (not recipe.use_cpu) and torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return bool(recipe.bf16)


def load_model(recipe: SftRecipe, bf16: bool) -> tuple[Any, Any]:
    """(model, processor) of ``recipe.model``, local files only."""
    import torch
    from transformers import AutoModelForImageTextToText, AutoProcessor

    # A checkpoint folder is data: its Python files are never run (trust_remote_code=False), as for the hf teacher.
    kw = dict(local_files_only=True, trust_remote_code=False)
    try:
        processor = AutoProcessor.from_pretrained(recipe.model, **kw)
        model = AutoModelForImageTextToText.from_pretrained(
            recipe.model, dtype=torch.bfloat16 if bf16 else torch.float32, **kw)
    except OSError as e:
        raise ConfigError(f"cannot load the model {recipe.model!r} from local files ({e}); nothing is downloaded: "
                          "point model= at a checkpoint folder") from None
    return model, processor


def lora_config(recipe: SftRecipe) -> Any:
    if recipe.lora is None:
        return None
    from peft import LoraConfig

    lo = {**LORA_DEFAULTS, **recipe.lora}
    return LoraConfig(r=int(lo["r"]), lora_alpha=int(lo["alpha"]), lora_dropout=float(lo["dropout"]),
                      target_modules=str(lo["target"]), task_type="CAUSAL_LM")


def make_trainer(recipe: SftRecipe, dataset: Any, model: Any, processor: Any, *, bf16: bool, grad_acc: int,
                 masked: bool) -> Any:
    """The SFTTrainer of ``recipe`` (with the paper's loss when asked), ready to ``train()``."""
    from trl import SFTConfig, SFTTrainer

    from rmdata.format.trl_loss import honour_loss_flags

    class _Trainer(SFTTrainer):
        """SFTTrainer whose loss is the paper's turn mean (``loss: paper``)."""

        def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
            if recipe.loss != "paper":
                return super().compute_loss(model, inputs, return_outputs, num_items_in_batch)
            inputs = {**inputs, "use_cache": False}
            outputs = model(**inputs, fused_lm_head=True)
            loss = turn_mean(-outputs.log_probs, outputs.label_mask)
            return (loss, outputs) if return_outputs else loss

    args = SFTConfig(
        output_dir=recipe.output_dir, learning_rate=recipe.learning_rate, num_train_epochs=recipe.epochs,
        max_steps=recipe.max_steps, per_device_train_batch_size=recipe.per_device_batch,
        gradient_accumulation_steps=grad_acc, lr_scheduler_type=recipe.lr_scheduler, warmup_steps=recipe.warmup_steps,
        weight_decay=recipe.weight_decay, max_grad_norm=recipe.max_grad_norm, optim="adamw_torch", bf16=bf16,
        activation_checkpointing=recipe.activation_checkpointing, assistant_only_loss=True,
        max_length=recipe.max_length, save_strategy="steps", save_steps=recipe.save_steps,
        save_total_limit=recipe.save_total_limit, logging_steps=recipe.logging_steps, seed=recipe.seed,
        data_seed=recipe.seed, use_cpu=recipe.use_cpu, report_to=recipe.report_to, dataloader_num_workers=0,
        remove_unused_columns=not masked, disable_tqdm=not sys.stderr.isatty(),  # a bar on a terminal, not in logs
    )
    trainer = _Trainer(model=model, args=args, train_dataset=dataset, processing_class=processor,
                       peft_config=lora_config(recipe))
    if recipe.loss == "paper":
        # The turn mean is a mean per micro-batch: training_step divides it by the accumulation steps.
        trainer.loss_is_scaled_for_ga = False
    if masked:
        honour_loss_flags(trainer)
    return trainer


def run_sft(recipe: SftRecipe, *, resume: bool = False) -> SftResult:
    """Train ``recipe`` (module docstring); ``resume`` continues from the last checkpoint in ``output_dir``."""
    from datasets import load_from_disk
    from transformers.trainer_utils import get_last_checkpoint

    t0 = time.perf_counter()
    out = Path(recipe.output_dir)
    checkpoint = get_last_checkpoint(str(out)) if resume and out.is_dir() else None
    if resume and checkpoint is None:
        raise ConfigError(f"--resume: {out} holds no checkpoint to resume from")
    if not resume and out.is_dir() and get_last_checkpoint(str(out)) is not None:
        raise ConfigError(f"{out} holds checkpoints of an earlier run: --resume it, or pick a new output_dir")
    grad_acc = accumulation(recipe, world_size())
    export = prepare_data(recipe, resume)
    dataset = load_from_disk(str(export / "dataset"))
    masked = recipe.mask_mistakes and "rmdata_loss" in dataset.column_names
    bf16 = use_bf16(recipe)
    model, processor = load_model(recipe, bf16)
    trainer = make_trainer(recipe, dataset, model, processor, bf16=bf16, grad_acc=grad_acc, masked=masked)
    trainer.train(resume_from_checkpoint=checkpoint)
    final = out / FINAL_DIR
    trainer.save_model(str(final))
    processor.save_pretrained(str(final))
    losses = [float(x["loss"]) for x in trainer.state.log_history if "loss" in x]
    result = SftResult(out, final, int(trainer.state.global_step), losses, time.perf_counter() - t0, len(dataset))
    record = {"rmdata_version": __version__, "kind": "sft", "recipe": asdict(recipe), "data": str(export),
              "samples": len(dataset), "gradient_accumulation": grad_acc, "world_size": world_size(), "bf16": bf16,
              "resumed_from": checkpoint, "steps": result.steps, "losses": losses, "seconds": result.seconds,
              "log_history": trainer.state.log_history}
    write_text_atomic(out / RUN_RECORD, json.dumps(record, indent=2, default=str))
    return result


__all__ = ["LOSSES", "SftRecipe", "SftResult", "accumulation", "load_sft_recipe", "make_trainer", "prepare_data",
           "run_sft"]
