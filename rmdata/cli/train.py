"""``rmdata train``: the training recipes on the CLI (thin: the work is in ``rmdata.train``)."""

from __future__ import annotations

import argparse

from rmdata.errors import EXIT_OK

SFT_EPILOG = """\
The recipe is a YAML file, or the name of one rmdata ships (rmdata train recipes). Any setting can be overridden as
key=value after the options (values read as YAML):

  rmdata train sft --recipe sft_tiny_cpu model=runs/tiny_qwen25vl max_steps=4
  rmdata train sft --recipe sft_qwen2_5_vl_7b lora='{r: 64, alpha: 128}' epochs=3
  accelerate launch --config_file rmdata/train/recipes/accelerate/zero2_8gpu.yaml -m rmdata train sft \\
      --recipe sft_qwen2_5_vl_7b

The 7B recipe needs GPUs (8 in the paper); sft_tiny_cpu runs on a CPU with a small local checkpoint. Nothing is
downloaded: model= is a local folder or a copy in the local Hugging Face cache. The run writes OUTPUT_DIR/data (the
TRL export of the episodes), checkpoint-N/ (resume with --resume), final/ (load with
AutoModelForImageTextToText.from_pretrained) and rmdata_train.json (the recipe as run and the loss per step).
"""


def _overrides(args: argparse.Namespace, flags: tuple[str, ...]) -> list[str]:
    """The KEY=VALUE overrides, then the flags that name a recipe key (a flag given wins over the same override)."""
    return list(args.overrides) + [f"{key}={getattr(args, key)}" for key in flags if getattr(args, key)]


def _train_sft(args: argparse.Namespace) -> int:
    from rmdata.train.sft import load_sft_recipe, run_sft

    recipe = load_sft_recipe(args.recipe, _overrides(args, ("data", "model", "output_dir")))
    print(run_sft(recipe, resume=args.resume).line())
    return EXIT_OK


GRPO_EPILOG = """\
The recipe is a YAML file, or the name of one rmdata ships (rmdata train recipes); key=value overrides as for sft:

  python -m rmdata.testing.tiny_qwen runs/tiny_qwen25vl && rmdata train grpo --recipe grpo_tiny_cpu
  rmdata train grpo --recipe grpo_qwen2_5_vl_7b --model runs/sft/final --tasks stack_cube

Each step plays seeds_per_step initial states per task, group_size rollouts of each, in the simulator (worker
processes; the policy answers through a server on 127.0.0.1), then takes one optimisation step. The 7B recipe needs
a GPU; grpo_tiny_cpu runs on a CPU (its reward is the verifiable format one: a random model never succeeds). The run
writes OUTPUT_DIR/rollouts (every episode played), metrics.jsonl (one line per step), tensorboard/ (when
tensorboard is installed), checkpoint-N/ (continue with --resume) and final/.
"""


def _train_grpo(args: argparse.Namespace) -> int:
    from rmdata.train.grpo import load_grpo_recipe, run_grpo

    recipe = load_grpo_recipe(args.recipe, _overrides(args, ("model", "output_dir", "tasks")))
    print(run_grpo(recipe, resume=args.resume).line())
    return EXIT_OK


def _train_recipes(args: argparse.Namespace) -> int:
    from rmdata.train.recipe import RECIPES_DIR, read_recipe, shipped_recipes

    for name in shipped_recipes():
        data = read_recipe(name)
        where = f"data {data.get('data')}" if data.get("kind") == "sft" else f"tasks {data.get('tasks')}"
        print(f"{name:24s} {data.get('kind', '?'):5s} model {data.get('model')}  {where}")
    print(f"(files in {RECIPES_DIR}; accelerate / DeepSpeed configs in {RECIPES_DIR / 'accelerate'})")
    return EXIT_OK


def add_train_parsers(sub) -> None:
    """``train`` and its subcommands on the CLI's subparsers."""
    tr = sub.add_parser("train", help="fine-tune a model on the dialogues: the paper's SFT and GRPO recipes")
    trs = tr.add_subparsers(dest="train_command", metavar="WHAT", required=True)
    sft = trs.add_parser("sft", help="supervised fine-tuning on the folded dialogues (TRL SFTTrainer)",
                         epilog=SFT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sft.add_argument("--recipe", required=True, help="a recipe YAML file, or a shipped recipe's name")
    sft.add_argument("--data", default="", help="an episode folder or a TRL export (overrides the recipe's data)")
    sft.add_argument("--model", default="", help="the checkpoint to fine-tune (overrides the recipe's model)")
    sft.add_argument("--output-dir", dest="output_dir", default="", help="where the run writes")
    sft.add_argument("--resume", action="store_true", help="continue from the last checkpoint in the output folder")
    sft.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="recipe settings to override")
    sft.set_defaults(func=_train_sft)
    grpo = trs.add_parser("grpo", help="multi-turn GRPO with the simulator in the loop (the paper's second stage)",
                          epilog=GRPO_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    grpo.add_argument("--recipe", required=True, help="a recipe YAML file, or a shipped recipe's name")
    grpo.add_argument("--model", default="", help="the checkpoint to train (overrides the recipe's model)")
    grpo.add_argument("--tasks", default="", help="comma-separated task names (overrides the recipe's tasks)")
    grpo.add_argument("--output-dir", dest="output_dir", default="", help="where the run writes")
    grpo.add_argument("--resume", action="store_true", help="continue from the last checkpoint in the output folder")
    grpo.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="recipe settings to override")
    grpo.set_defaults(func=_train_grpo)
    rec = trs.add_parser("recipes", help="list the recipes rmdata ships")
    rec.set_defaults(func=_train_recipes)


__all__ = ["add_train_parsers"]
