"""``rmdata train sft`` on CPU: the paper's turn-mean loss against hand computations, the assistant mask of the TRL
export (a folded hint included, no user turn, no image pad), training that lowers the loss and moves the weights,
LoRA on the language model only, resume from a checkpoint, and the recipes. The model is the tiny random Qwen2.5-VL
built offline (``rmdata.testing.tiny_qwen``); the data are real episodes of the bundled rm65 set (collected in the
simulators, with annotator hints folded into the assistant turns)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from rmdata.cli.main import main
from rmdata.errors import ConfigError
from rmdata.format.store import load_episode
from rmdata.format.trl_loss import IGNORE, label_spans
from rmdata.train.losses import turn_ids, turn_mean
from rmdata.train.recipe import apply_overrides, read_recipe, shipped_recipes
from rmdata.train.sft import (
    RUN_RECORD,
    SftRecipe,
    accumulation,
    load_model,
    load_sft_recipe,
    make_trainer,
    prepare_data,
    run_sft,
)

RM65 = Path(__file__).resolve().parents[2] / "datasets" / "rm65"
EPISODES = ("ep_000001.mcap", "ep_000002.mcap", "ep_000006.mcap")  # 4 rounds each; 1, 0 and 2 hints


@pytest.fixture(scope="module")
def tiny(tiny_qwen) -> Path:
    return tiny_qwen  # built once for the session (tests/conftest.py)


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("episodes")
    for name in EPISODES:
        shutil.copy2(RM65 / name, folder / name)
    return folder


def recipe(tiny: Path, episodes: Path, out: Path, **kw) -> SftRecipe:
    base = load_sft_recipe("sft_tiny_cpu", [f"model={tiny}", f"data={episodes}", f"output_dir={out}"])
    return replace(base, **kw)


# ------------------------------------------------------------------------------------------------ the loss
def test_turn_mean_is_the_papers_average_on_a_constructed_batch():
    values = torch.tensor([[9.0, 1.0, 2.0, 3.0, 9.0, 10.0, 9.0],
                           [9.0, 4.0, 6.0, 9.0, 9.0, 9.0, 9.0],
                           [9.0, 9.0, 9.0, 9.0, 9.0, 9.0, 9.0]], requires_grad=True)
    mask = torch.tensor([[0, 1, 1, 1, 0, 1, 0], [0, 1, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0]], dtype=torch.bool)
    assert turn_ids(mask).tolist()[0] == [0, 1, 1, 1, 0, 2, 0]
    loss = turn_mean(values, mask)
    # sample 0: turns (1+2+3)/3 = 2 and 10, mean 6; sample 1: (4+6)/2 = 5; sample 2 has no turn and does not count.
    assert loss.item() == pytest.approx((6 + 5) / 2)
    assert loss.item() != pytest.approx(values[mask].mean().item())  # TRL's token mean, 26/6, differs
    loss.backward()
    want = torch.zeros_like(values)
    want[0, 1:4] = 1 / (3 * 2 * 2)  # a token's weight: 1 / (its turn's tokens x its sample's turns x samples)
    want[0, 5] = 1 / (1 * 2 * 2)
    want[1, 1:3] = 1 / (2 * 1 * 2)
    assert torch.allclose(values.grad, want)
    nothing = turn_mean(values, torch.zeros_like(mask))
    assert nothing.item() == 0.0 and nothing.requires_grad


# ------------------------------------------------------------------------------------------------ the trainer's batch
@pytest.fixture(scope="module")
def trainer(tiny, episodes, tmp_path_factory):
    from datasets import load_from_disk

    rec = recipe(tiny, episodes, tmp_path_factory.mktemp("run") / "sft")
    export = prepare_data(rec, resume=False)
    dataset = load_from_disk(str(export / "dataset"))
    model, processor = load_model(rec, bf16=False)
    return make_trainer(rec, dataset, model, processor, bf16=False, grad_acc=1, masked=False), dataset


def _assistant_texts(row: dict) -> list[str]:
    return ["".join(p["text"] for p in m["content"] if p["type"] == "text")
            for m in row["messages"] if m["role"] == "assistant"]


@pytest.mark.model
def test_the_loss_mask_is_exactly_the_assistant_turns_with_their_folded_hints(trainer):
    trainer, dataset = trainer
    tok = trainer.processing_class.tokenizer
    pads = {tok.convert_tokens_to_ids(t) for t in ("<|image_pad|>", "<|vision_start|>", "<|vision_end|>")}
    hinted = 0
    for row, name in zip(dataset, EPISODES, strict=True):
        batch = trainer.data_collator([row])
        labels = batch["labels"][0]
        spans = label_spans(labels.tolist())
        answers = _assistant_texts(row)
        assert len(spans) == len(answers) == len(load_episode(RM65 / name).rounds)
        for (a, b), answer in zip(spans, answers, strict=True):
            assert tok.decode(labels[a:b]) == answer + "<|im_end|>"
        kept = labels[labels != IGNORE]
        assert not set(kept.tolist()) & pads  # no image token carries loss
        for m in row["messages"]:
            if m["role"] == "user":
                text = "".join(p["text"] for p in m["content"] if p["type"] == "text")
                assert text.strip() and text.strip() not in tok.decode(kept)
        for r, answer in zip(load_episode(RM65 / name).rounds, answers, strict=True):
            if r.hint:  # folded: the hint (its self-talk form) opens the round's reasoning, and so carries loss
                assert (r.hint_self_talk or r.hint) in answer
                hinted += 1
    assert hinted >= 2  # the episodes chosen hold hinted rounds (every rm65 dialogue has one)


@pytest.mark.model
def test_the_trainers_paper_loss_equals_a_hand_computation(trainer):
    trainer, dataset = trainer
    model = trainer.model
    batch = trainer.data_collator([dataset[0], dataset[2]])  # two dialogues, padded to one length
    model.eval()
    with torch.no_grad():
        got = trainer.compute_loss(model, dict(batch)).item()
        logits = model(**{k: v for k, v in batch.items() if k != "labels"}).logits.float()
    logp = torch.log_softmax(logits[:, :-1], dim=-1)
    labels = batch["labels"][:, 1:]
    per_sample = []
    for i in range(labels.shape[0]):
        turns = []
        for a, b in label_spans(labels[i].tolist()):
            nll = [-logp[i, t, labels[i, t]].item() for t in range(a, b)]
            turns.append(sum(nll) / len(nll))
        per_sample.append(sum(turns) / len(turns))
    assert got == pytest.approx(sum(per_sample) / len(per_sample), rel=1e-4)
    token_mean = -logp.gather(-1, labels.clamp(min=0)[..., None])[..., 0][labels != IGNORE].mean().item()
    assert got != pytest.approx(token_mean, rel=1e-4)  # the dialogues' turns differ in length: the means differ


# ------------------------------------------------------------------------------------------------ training
def _params(folder: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    out = {}
    for f in sorted(folder.glob("*.safetensors")):
        out.update(load_file(f))
    return out


@pytest.mark.model
def test_sft_lowers_the_loss_and_moves_the_weights_then_resumes(tiny, episodes, tmp_path):
    out = tmp_path / "sft"
    rec = recipe(tiny, episodes, out, max_steps=6, save_steps=3, global_batch=3, per_device_batch=1)
    result = run_sft(rec)
    assert result.steps == 6 and len(result.losses) == 6
    assert result.losses[-1] < result.losses[0]
    before, after = _params(tiny), _params(result.final)
    moved = [k for k in before if k in after and not torch.equal(before[k], after[k])]
    assert len(moved) > 0.5 * len(before)
    record = json.loads((out / RUN_RECORD).read_text())
    assert record["recipe"]["loss"] == "paper" and record["gradient_accumulation"] == 3 and record["samples"] == 3
    assert (out / "data" / "dataset").is_dir() and (out / "checkpoint-6").is_dir()
    with pytest.raises(ConfigError, match="--resume it"):
        run_sft(rec)
    # Killed after checkpoint 3 (its later checkpoint removed): --resume continues from step 3 to the end.
    shutil.rmtree(out / "checkpoint-6")
    resumed = run_sft(replace(rec, max_steps=6), resume=True)
    record = json.loads((out / RUN_RECORD).read_text())
    assert resumed.steps == 6 and record["resumed_from"].endswith("checkpoint-3")
    assert len(resumed.losses) == 6  # the log history of steps 1-3 comes back with the checkpoint


@pytest.mark.model
def test_lora_trains_adapters_on_the_language_model_only(tiny, episodes, tmp_path):
    rec = recipe(tiny, episodes, tmp_path / "lora", max_steps=2, lora={"r": 4, "alpha": 8, "dropout": 0.0})
    result = run_sft(rec)
    adapter = _params(result.final)
    assert adapter and all("lora_" in k for k in adapter)
    assert all("language_model" in k for k in adapter) and not any("visual" in k for k in adapter)


# ------------------------------------------------------------------------------------------------ recipes and CLI
def test_the_shipped_recipes_hold_the_papers_settings():
    assert {"sft_qwen2_5_vl_7b", "sft_tiny_cpu"} <= set(shipped_recipes())
    paper = load_sft_recipe("sft_qwen2_5_vl_7b")
    assert (paper.learning_rate, paper.global_batch, paper.epochs, paper.loss) == (1e-5, 32, 15, "paper")
    assert accumulation(paper, 8) == 4 and accumulation(paper, 1) == 32
    with pytest.raises(ConfigError, match="not a multiple"):
        accumulation(paper, 3)
    assert apply_overrides(read_recipe("sft_tiny_cpu"), ["lora.r=8", "epochs=2"])["lora"] == {"r": 8}
    with pytest.raises(ConfigError, match="unknown setting.*learnig_rate.*the settings are"):
        load_sft_recipe("sft_tiny_cpu", ["learnig_rate=1e-4"])
    with pytest.raises(ConfigError, match="epochs: 'many' is not a float"):
        load_sft_recipe("sft_tiny_cpu", ["epochs=many"])
    with pytest.raises(ConfigError, match="loss is 'mean'"):
        load_sft_recipe("sft_tiny_cpu", ["loss=mean"])
    with pytest.raises(ConfigError, match="no recipe 'nope'.*sft_tiny_cpu"):
        load_sft_recipe("nope")


@pytest.mark.model
def test_the_cli_trains_and_says_what_it_did(tiny, episodes, tmp_path, capsys):
    code = main(["train", "sft", "--recipe", "sft_tiny_cpu", "--model", str(tiny), "--data", str(episodes),
                 "--output-dir", str(tmp_path / "cli"), "max_steps=2", "loss=trl"])
    assert code == 0
    assert "SFT: 2 steps on 3 samples" in capsys.readouterr().out
    assert json.loads((tmp_path / "cli" / RUN_RECORD).read_text())["recipe"]["loss"] == "trl"
    code = main(["train", "sft", "--recipe", "sft_tiny_cpu", "--model", str(tmp_path / "missing"),
                 "--data", str(episodes), "--output-dir", str(tmp_path / "cli2")])
    assert code != 0 and "nothing is downloaded" in capsys.readouterr().err
