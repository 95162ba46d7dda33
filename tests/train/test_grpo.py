"""``rmdata train grpo``: the policy server, the training sequences of rollouts, and the loop end to end in the real
ManiSkill3 simulator (2 seeds x K = 2 x 2 rounds) with a kill and a resume, on the tiny random Qwen2.5-VL built
offline (``rmdata.testing.tiny_qwen``)."""

from __future__ import annotations

import json
import os
import select
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import torch

from rmdata.collect.teachers.openai import OpenAITeacher
from rmdata.errors import ConfigError
from rmdata.records import Conversation
from rmdata.testing.episodes import make_test_episode
from rmdata.train.grpo import TEST_PAUSE_ENV, GrpoRecipe, load_grpo_recipe, render, token_logprobs, update
from rmdata.train.grpo_loss import EPS
from rmdata.train.policy_server import PolicyServer
from rmdata.train.rollouts import Rollout, reward, turn_format_score


@pytest.fixture(scope="module")
def tiny(tiny_qwen) -> Path:
    return tiny_qwen  # built once for the session (tests/conftest.py)


@pytest.fixture(scope="module")
def loaded(tiny):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    torch.manual_seed(0)
    return AutoModelForImageTextToText.from_pretrained(tiny), AutoProcessor.from_pretrained(tiny)


def _episode(rounds: int = 2, tag: str = "g"):
    return make_test_episode(rounds, episode_id=f"ep_{tag}", tag=tag, image_format="jpeg", image_size=(64, 48))


# ------------------------------------------------------------------------------------------------ the server
@pytest.mark.model
@pytest.mark.proc
def test_the_policy_server_batches_concurrent_requests_and_answers_like_openai(loaded):
    model, processor = loaded
    ep = _episode(1)
    conv = Conversation(ep.dialogue[:1], tuple(r.image for r in ep.rounds[:1]))
    with PolicyServer(model, processor, max_new_tokens=12, batch_wait_s=0.5) as server:
        answers: dict[int, str] = {}
        usage: dict[int, dict] = {}

        def ask(i: int) -> None:
            teacher = OpenAITeacher(server.url, "policy", temperature=1.0, max_tokens=12)
            answers[i] = teacher.respond(conv)
            usage[i] = teacher.last_call["usage"]

        threads = [threading.Thread(target=ask, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert server.take_batch_sizes() == [3]  # one generate for the three
        assert sorted(answers) == [0, 1, 2] and all(isinstance(a, str) for a in answers.values())
        assert all(0 < u["completion_tokens"] <= 12 and u["prompt_tokens"] > 20 for u in usage.values())
        assert httpx.get(f"{server.url}/models").json()["data"][0]["id"] == "policy"
        remote = {"messages": [{"role": "user", "content": [
            {"type": "image_url", "image_url": {"url": "http://example.com/a.jpg"}}]}]}
        r = httpx.post(f"{server.url}/chat/completions", json=remote)
        assert r.status_code == 400 and "data: image URLs" in r.json()["error"]["message"]
        assert httpx.post(f"{server.url}/chat/completions", json={"messages": []}).status_code == 400


# ------------------------------------------------------------------------------------------------ sequences
@pytest.mark.model
def test_the_training_mask_is_exactly_the_policys_turns(loaded):
    _, processor = loaded
    ep = _episode(2)
    enc = render(processor, ep)
    ids, mask = enc["input_ids"][0], enc["assistant_masks"][0].bool()
    tok = processor.tokenizer
    want = "".join(m.text + "<|im_end|>" for m in ep.dialogue if m.role == "assistant")
    assert tok.decode(ids[mask]) == want
    pad = tok.convert_tokens_to_ids("<|image_pad|>")
    assert (ids == pad).sum() > 0 and not (mask & (ids == pad)).any()  # images are context, never trained
    user = "".join(m.text for m in ep.dialogue if m.role == "user").replace("<image>", "")
    assert not any(piece in tok.decode(ids[mask]) for piece in user.split("\n") if len(piece) > 30)


@pytest.mark.model
def test_the_update_is_the_papers_objective_over_the_assistant_tokens(loaded):
    """update()'s gradient (logits kept at the assistant positions only) equals a hand computation from the full
    logits: minus the mean over rollouts of A times the mean over turns of each turn's mean token log-prob."""
    model, processor = loaded
    eps = [_episode(2, "a"), _episode(1, "b"), _episode(2, "c"), _episode(2, "d")]
    groups = [[Rollout("t", 0, k, eps[k], Path(".")) for k in range(2)],
              [Rollout("t", 1, k, eps[2 + k], Path(".")) for k in range(2)]]
    rewards = [1.0, 0.0, 0.5, 0.5]  # the second group is flat: it adds nothing
    recipe = GrpoRecipe(group_size=2)
    params = [p for p in model.parameters() if p.requires_grad]
    model.zero_grad(set_to_none=True)
    stats = update(model, processor, groups, rewards, recipe)
    got = [p.grad.clone() for p in params]
    a = 0.5 / (statistics.stdev([1.0, 0.0]) + EPS)
    assert stats["advantages"] == pytest.approx([a, -a, 0.0, 0.0])
    assert (stats["groups"], stats["flat_groups"], stats["trained_rollouts"]) == (2, 1, 2)

    model.zero_grad(set_to_none=True)
    total = 0.0
    for ep, adv in ((eps[0], a), (eps[1], -a)):
        enc = render(processor, ep)
        mask = enc["assistant_masks"][0].bool()
        inputs = {k: v for k, v in enc.items() if k != "assistant_masks"}
        logp_all = torch.log_softmax(model(**inputs, use_cache=False).logits[0].float(), -1)
        ids = inputs["input_ids"][0]
        positions = mask.nonzero().squeeze(1)
        token_lp = {int(t): logp_all[t - 1, ids[t]] for t in positions}
        turns, run = [], []
        for t in range(len(ids)):  # runs of consecutive assistant positions, written out plainly
            if mask[t]:
                run.append(token_lp[t])
            elif run:
                turns.append(run)
                run = []
        if run:
            turns.append(run)
        assert len(turns) == len(ep.rounds)
        total = total + (-adv * sum(sum(r) / len(r) for r in turns) / len(turns))
    (total / 4).backward()  # the mean over the step's 4 rollouts, flat ones included
    for g, p in zip(got, params, strict=True):
        torch.testing.assert_close(g, p.grad, atol=1e-6, rtol=1e-4)
    logp, mask = token_logprobs(model, render(processor, eps[0]))
    assert (logp[~mask] == 0).all() and (logp[mask] < 0).all()
    before = [p.detach().clone() for p in params]
    for g, p in zip(got, params, strict=True):
        p.grad = g
    torch.optim.AdamW(params, lr=1e-3).step()
    assert any(not torch.equal(b, p) for b, p in zip(before, params, strict=True))
    with torch.no_grad():  # the module-scoped model back as it was, for the other tests
        for b, p in zip(before, params, strict=True):
            p.copy_(b)


def test_rewards():
    ep = _episode(2)
    assert reward(ep, "success") == float(ep.meta.success)
    assert turn_format_score("no action here", None) == 0.0
    assert turn_format_score("ACTION: garbage", None) == pytest.approx(1 / 3)
    parsed = next(r for r in ep.rounds if r.action is not None)
    z_up = float(parsed.action.position[2]) > 0
    assert turn_format_score(parsed.assistant_text, parsed.action) == pytest.approx((3 if z_up else 2) / 3)
    with pytest.raises(ConfigError):
        reward(ep, "nope")


def test_recipes_hold_the_papers_settings_and_refuse_nonsense():
    paper = load_grpo_recipe("grpo_qwen2_5_vl_7b")
    assert (paper.learning_rate, paper.lr_scheduler, paper.reward, paper.clip) == (5e-6, "cosine", "success", 0.2)
    assert paper.group_size >= 2 and paper.end_on_parse_error
    tiny = load_grpo_recipe("grpo_tiny_cpu")
    assert tiny.use_cpu and tiny.reward == "format"
    with pytest.raises(ConfigError, match="group_size"):
        load_grpo_recipe("grpo_tiny_cpu", ["group_size=1"])
    with pytest.raises(ConfigError, match="not a GRPO one"):
        load_grpo_recipe("sft_tiny_cpu")
    with pytest.raises(ConfigError, match="unknown task|no task"):
        load_grpo_recipe("grpo_tiny_cpu", ["tasks=no_such_task"])


# ------------------------------------------------------------------------------------------------ end to end
def _state_dict(folder: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    out: dict[str, torch.Tensor] = {}
    for f in sorted(folder.glob("*.safetensors")):
        out.update(load_file(str(f)))
    return out


def _grpo_cmd(tiny: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "rmdata", "train", "grpo", "--recipe", "grpo_tiny_cpu", "--model", str(tiny),
            "--output-dir", str(out), "steps=2", "save_steps=1", "seeds_per_step=2", "group_size=2", "max_rounds=2",
            "end_on_parse_error=false", "max_new_tokens=48", *extra]


@pytest.mark.timeout(900)
@pytest.mark.model
@pytest.mark.proc
@pytest.mark.sim
def test_grpo_in_maniskill_runs_is_killed_and_resumes(tiny, tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, TEST_PAUSE_ENV: "2", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_grpo_cmd(tiny, out), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    seen = []
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            ready, _, _ = select.select([proc.stdout], [], [], 5)
            line = proc.stdout.readline() if ready else ""
            if line:
                seen.append(line)
            if "paused at step 2" in line:
                break
            assert proc.poll() is None, "".join(seen)
        else:
            pytest.fail("the run never reached step 2:\n" + "".join(seen))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its simulator workers
        proc.wait()
    log = "".join(seen)
    assert "step 1/2: reward" in log
    assert [int(json.loads(x)["step"]) for x in (out / "metrics.jsonl").read_text().splitlines()] == [1]
    assert (out / "checkpoint-1" / "rmdata_grpo_state.json").is_file() and not (out / "checkpoint-2").exists()
    step2 = sorted(p for p in (out / "rollouts").rglob("*.mcap"))
    assert len(step2) == 8  # step 1's and step 2's rollouts: 2 seeds x 2 members each
    stamps = {p: p.stat().st_mtime_ns for p in step2}

    with pytest.raises(subprocess.CalledProcessError):  # a second run into the same folder must say --resume
        subprocess.run(_grpo_cmd(tiny, out), check=True, capture_output=True, timeout=300)
    done = subprocess.run(_grpo_cmd(tiny, out, "--resume"), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "step 2/2" in done.stdout and "step 1/2" not in done.stdout
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    # Step 2's rollouts were played by checkpoint-1's weights, which the resume continues from: kept, not replayed.
    assert {p: p.stat().st_mtime_ns for p in sorted((out / "rollouts").rglob("*.mcap"))} == stamps

    from rmdata.format import store

    episodes = {p: store.load_episode(p) for p in stamps}
    assert all(len(e.rounds) == 2 and e.meta.task == "stack_cube" for e in episodes.values())
    for row, first in zip(rows, (100000, 100002), strict=True):
        # The logged advantages are the hand formula over the rewards recomputed from the episode files.
        by = {(e.meta.seed, p.parent.name if p.parent.name != "failed" else p.parent.parent.name): e
              for p, e in episodes.items()}
        rs = [reward(by[first + s, f"k{k}"], "format") for s in range(2) for k in range(2)]
        assert row["rewards"] == pytest.approx(rs)
        want = []
        for s in range(2):
            g = rs[2 * s:2 * s + 2]
            want += [0.0, 0.0] if g[0] == g[1] else [(x - statistics.fmean(g)) / (statistics.stdev(g) + EPS)
                                                   for x in g]
        assert row["advantages"] == pytest.approx(want)
        assert row["rollouts"] == 4 and row["rounds_mean"] == 2.0
    initial, final = _state_dict(tiny), _state_dict(out / "final")
    assert set(initial) == set(final)
    changed = any(not torch.equal(initial[k], final[k]) for k in initial)
    # A random policy's groups are sometimes all flat (every rollout the same reward): then no gradient at all.
    assert changed == any(a != 0 for r in rows for a in r["advantages"]), (changed, rows)
    assert (out / "checkpoint-2").is_dir()
    from rmdata.collect.teachers.hf import inspect_checkpoint

    inspect_checkpoint(out / "final")  # what `rmdata eval --policy hf --policy-model OUT/final` loads


@pytest.mark.model
def test_lora_with_a_kl_to_the_base_policy(tiny):
    """LoRA trains adapters on the language model only; the KL's reference is the same model with its adapters
    off (0 at the start, where the adapters add nothing)."""
    from rmdata.train.grpo import _load_policy

    recipe = GrpoRecipe(model=str(tiny), group_size=2, beta=0.1, lora={"r": 4, "alpha": 8}, use_cpu=True, bf16=False)
    model, processor = _load_policy(recipe, None, False)
    eps = [_episode(2, "a"), _episode(2, "b")]
    groups = [[Rollout("t", 0, k, eps[k], Path(".")) for k in range(2)]]
    stats = update(model, processor, groups, [1.0, 0.0], recipe)
    assert stats["kl"] == pytest.approx(0.0, abs=1e-6) and stats["trained_rollouts"] == 2
    named = [(n, p) for n, p in model.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0]
    assert named and all("lora_" in n and "language_model" in n for n, _ in named)
    assert not any(p.requires_grad for n, p in model.named_parameters() if "visual" in n)
