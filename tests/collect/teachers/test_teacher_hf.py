"""The local transformers teacher on a tiny random Qwen2.5-VL built offline: the chat it renders, what it returns,
determinism, identity, bad folders and options, and whole episodes on the fake simulator.

The model is random: it never solves anything, so the tests check plumbing, not answers.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from itertools import pairwise

import numpy as np
import pytest

from rmdata.collect.annotators.base import NoAnnotator
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.episode import run_episode
from rmdata.collect.teachers.hf import HFTeacher, make_hf_teacher
from rmdata.errors import ConfigError, TeacherError
from rmdata.format import store
from rmdata.records import Conversation, Message
from rmdata.sim.simulator import encode_image
from rmdata.testing import build_tiny_qwen25vl
from rmdata.testing.fake_sim import FakeStackSim

pytestmark = pytest.mark.timeout(120)

NEW_TOKENS = 16  # enough to see text come back; a random model would ramble for all 1024 of the default


@pytest.fixture(autouse=True)
def _offline(monkeypatch):
    # Belt and braces: if a regression ever let a hub lookup through, it fails here instead of reaching out.
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "1")


@pytest.fixture(scope="module")
def tiny(tiny_qwen):
    """The session's tiny checkpoint (tests/conftest.py: a build costs seconds, mostly the transformers import)."""
    return tiny_qwen


@pytest.fixture(scope="module")
def teacher(tiny):
    return HFTeacher(tiny, device="cpu", max_new_tokens=NEW_TOKENS)


def _image(seed: int, h: int = 96, w: int = 128, fmt: str = "jpeg"):
    return encode_image(np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8), fmt)


def two_rounds() -> Conversation:
    """Round 1: user (one image), assistant; round 2: user with two images (a second camera)."""
    return Conversation(
        (Message("user", "Scene information: <image>\nThe task: stack the red cube on the green cube."),
         Message("assistant", "<think>\nlower\n</think>\nACTION: np.array([0.1, 0.2, 0.3, 0, 0, -1, 1, 0, 0, 0])"),
         Message("user", "Front: <image> wrist: <image>\nThe gripper is open.")),
        (_image(0), _image(1, fmt="png"), _image(2, 40, 40)))


# ---------------------------------------------------------------------- the tiny checkpoint
@pytest.mark.model
def test_tiny_checkpoint_is_small_deterministic_and_reloads(tiny, tmp_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    def digest(folder):
        return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(folder.iterdir())}

    again = build_tiny_qwen25vl(tmp_path / "again")
    assert digest(again) == digest(tiny)  # same seed: byte-identical weights, tokenizer, configs
    other = build_tiny_qwen25vl(tmp_path / "other", seed=1)
    assert digest(other)["model.safetensors"] != digest(tiny)["model.safetensors"]
    assert digest(other)["tokenizer.json"] == digest(tiny)["tokenizer.json"]  # the tokenizer does not depend on it
    assert sum(f.stat().st_size for f in tiny.iterdir()) < 1_500_000
    with pytest.raises(FileExistsError):
        build_tiny_qwen25vl(tiny)

    processor = AutoProcessor.from_pretrained(tiny, local_files_only=True)
    model = AutoModelForImageTextToText.from_pretrained(tiny, local_files_only=True)
    assert model.config.model_type == "qwen2_5_vl"
    tok = processor.tokenizer
    for t in ("<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|image_pad|>", "<|vision_end|>", "<|endoftext|>"):
        assert tok.convert_tokens_to_ids(t) != tok.unk_token_id and len(tok.tokenize(t)) == 1, t
    assert model.config.image_token_id == tok.convert_tokens_to_ids("<|image_pad|>")
    assert tok.decode(tok("ACTION: np.array([0.5, -1])")["input_ids"]) == "ACTION: np.array([0.5, -1])"
    # The template's {% generation %} markers give TRL's assistant-only loss its mask: exactly the assistant turn.
    chat = [{"role": "user", "content": "hi"}, {"role": "assistant", "content": "ACTION: done"}]
    enc = tok.apply_chat_template(chat, tokenize=True, return_dict=True, return_assistant_tokens_mask=True)
    kept = [i for i, m in zip(enc["input_ids"], enc["assistant_masks"], strict=True) if m]
    assert tok.decode(kept) == "ACTION: done<|im_end|>"


# ---------------------------------------------------------------------- the chat and the answer
@pytest.mark.model
def test_images_become_image_items_in_marker_order(teacher):
    conv = two_rounds()
    messages, images = teacher.chat(conv)
    assert [m["role"] for m in messages] == ["user", "assistant", "user"]
    assert [item["type"] for item in messages[2]["content"]] == ["text", "image", "text", "image", "text"]
    assert messages[0]["content"][0] == {"type": "text", "text": "Scene information: "}
    assert [im.size for im in images] == [(128, 96), (128, 96), (40, 40)]  # PIL sizes are (w, h)
    # Decoded as RGB: the JPEG/PNG of an RGB frame comes back in RGB order, not OpenCV's BGR.
    rgb = np.zeros((32, 32, 3), np.uint8)
    rgb[..., 0] = 255
    assert np.asarray(teacher.decode_image(encode_image(rgb, "png")))[0, 0].tolist() == [255, 0, 0]
    prompt = teacher.processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    assert prompt.count("<|vision_start|><|image_pad|><|vision_end|>") == 3
    assert prompt.index("Front: ") < prompt.index("wrist: ") and prompt.endswith("<|im_start|>assistant\n")


@pytest.mark.model
def test_two_round_conversation_answers_deterministically(teacher):
    conv = two_rounds()
    first = teacher.respond(conv)
    call = dict(teacher.last_call)
    second = teacher.respond(conv)
    assert isinstance(first, str) and first and first == second
    assert "<|im_end|>" not in first and "Scene information" not in first  # only the new text, no special tokens
    assert 1 <= call["completion_tokens"] <= NEW_TOKENS and call["finish_reason"] in ("stop", "length")
    # Sides round to multiples of 28 within the 112*112 pixel budget: 128x96 → 140x84 = 10x6 patches, 2x2 merged
    # → 15 tokens; 40x40 → 56x56 (the minimum) → 4 tokens.
    assert call["image_tokens"] == 15 + 15 + 4
    assert call["prompt_tokens"] > call["image_tokens"] and call["latency"] > 0
    assert set(call["metrics"]) == {"prompt_tokens", "image_tokens", "completion_tokens", "preprocess", "generate"}
    assert all(isinstance(v, float) for v in call["metrics"].values())


@pytest.mark.model
def test_marker_image_mismatch_is_a_teacher_error(teacher):
    with pytest.raises(TeacherError, match="2 <image> marker"):
        teacher.respond(Conversation((Message("user", "<image> and <image>"),), (_image(0),)))
    broken = _image(0)
    broken = type(broken)(b"not a jpeg", "jpeg", 8, 8)
    with pytest.raises(TeacherError, match="could not be decoded"):
        teacher.respond(Conversation((Message("user", "<image>"),), (broken,)))


@pytest.mark.model
def test_sampling_is_reproducible_per_episode_and_leaves_torch_rng_alone(tiny):
    import torch

    t = HFTeacher(tiny, device="cpu", max_new_tokens=NEW_TOKENS, do_sample=True, temperature=1.0, top_p=0.95)
    conv = two_rounds()
    state = torch.random.get_rng_state()
    t.begin_episode(7)
    a = [t.respond(conv) for _ in range(2)]
    t.begin_episode(7)
    b = [t.respond(conv) for _ in range(2)]
    assert a == b  # the same episode seed replays the same samples, round by round
    assert a[0] != a[1]  # rounds draw from different streams (for a random model over ~570 tokens, surely)
    assert torch.equal(state, torch.random.get_rng_state())
    assert t.identity()["sampling"] == {"do_sample": True, "max_new_tokens": NEW_TOKENS, "temperature": 1.0,
                                        "top_p": 0.95, "top_k": 0, "seed": "episode"}


@pytest.mark.model
def test_checkpoint_sampling_defaults_do_not_leak_into_ours(tiny, tmp_path):
    import shutil

    # Qwen's Instruct checkpoints ship near-greedy sampling defaults and a repetition penalty in generation_config.
    qwenlike = tmp_path / "qwenlike"
    shutil.copytree(tiny, qwenlike)
    gen = json.loads((qwenlike / "generation_config.json").read_text())
    gen.update(do_sample=True, temperature=0.1, top_p=0.001, top_k=1, repetition_penalty=1.05, max_length=32768)
    (qwenlike / "generation_config.json").write_text(json.dumps(gen))
    greedy = HFTeacher(qwenlike, device="cpu", max_new_tokens=4)
    assert greedy.identity()["sampling"] == {"do_sample": False, "max_new_tokens": 4, "repetition_penalty": 1.05}
    sampler = HFTeacher(qwenlike, device="cpu", max_new_tokens=NEW_TOKENS, do_sample=True)
    assert sampler.identity()["sampling"]["top_k"] == 0 and sampler.identity()["sampling"]["top_p"] == 1.0
    sampler.begin_episode(0)
    conv = two_rounds()
    # With the checkpoint's top_k 1 every round would be the greedy answer; ours samples the whole distribution.
    assert len({sampler.respond(conv) for _ in range(3)}) > 1


@pytest.mark.model
def test_image_max_side_shrinks_frames(tiny):
    t = HFTeacher(tiny, device="cpu", max_new_tokens=1, image_max_side=64)
    assert t.decode_image(_image(0, 96, 128)).size == (64, 48)
    assert t.decode_image(_image(0, 40, 40)).size == (40, 40)  # never enlarged
    with t:
        assert t.respond(Conversation((Message("user", "<image>"),), (_image(0),))) is not None
    with pytest.raises(TeacherError, match="closed"):  # close() let the model go
        t.respond(Conversation((Message("user", "<image>"),), (_image(0),)))


# ---------------------------------------------------------------------- identity
@pytest.mark.model
def test_identity_names_the_checkpoint_without_machine_paths(teacher, tiny):
    ident = teacher.identity()
    text = json.dumps(ident)  # what goes into every episode's metadata
    assert str(tiny) not in text and str(tiny.parent) not in text and "/" not in ident["model"]
    config_sha = hashlib.sha256((tiny / "config.json").read_bytes()).hexdigest()
    assert ident["model"] == f"tiny-qwen25vl@{config_sha[:12]}"
    assert ident["name"] == "hf" and ident["model_type"] == "qwen2_5_vl"
    assert ident["device"] == "cpu" and ident["dtype"] == "float32"
    assert ident["sampling"] == {"do_sample": False, "max_new_tokens": NEW_TOKENS}
    assert str(tiny) not in repr(teacher) and "tiny-qwen25vl@" in repr(teacher)


# ---------------------------------------------------------------------- wrong folders and options
def _fake_checkpoint(folder, config):
    folder.mkdir()
    (folder / "config.json").write_text(config if isinstance(config, str) else json.dumps(config))
    return folder


@pytest.mark.parametrize("case, message", [
    ("missing", "no checkpoint folder"),
    ("hub_id", "local folders only"),
    ("file", "is a file"),
    ("no_config", "no config.json"),
    ("bad_json", "not valid JSON"),
    ("text_model", "is a qwen2 checkpoint"),
    ("no_weights", "no model weights"),
])
def test_missing_or_wrong_folder_is_a_config_error(tmp_path, case, message):
    path = {
        "missing": lambda: tmp_path / "nowhere",
        "hub_id": lambda: "Qwen/Qwen2.5-VL-3B-Instruct",
        "file": lambda: (tmp_path / "f.bin", (tmp_path / "f.bin").write_bytes(b"x"))[0],
        "no_config": lambda: (tmp_path / "empty", (tmp_path / "empty").mkdir())[0],
        "bad_json": lambda: _fake_checkpoint(tmp_path / "j", "{not json"),
        "text_model": lambda: _fake_checkpoint(tmp_path / "t", {"model_type": "qwen2"}),
        "no_weights": lambda: _fake_checkpoint(tmp_path / "w", {"model_type": "qwen2_5_vl"}),
    }[case]()
    with pytest.raises(ConfigError, match=message):
        HFTeacher(path, device="cpu")


@pytest.mark.model
def test_corrupt_weights_are_a_config_error(tiny, tmp_path):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(tiny, broken)
    (broken / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(ConfigError, match="cannot load the checkpoint"):
        HFTeacher(broken, device="cpu")


@pytest.mark.parametrize("options, message", [
    ({}, "needs a local checkpoint folder"),
    ({"model": "M", "base_url": "http://127.0.0.1:8000/v1"}, "--teacher-url applies to the openai teacher"),
    ({"model": "M", "noise": 0.2}, "scripted teacher only"),
    ({"model": "M", "repetition_penalty": 1.1}, "unknown option"),
    ({"model": "M", "temperature": 0.7}, "only with do_sample"),
    ({"model": "M", "top_k": 20}, "only with do_sample"),
    ({"model": "M", "do_sample": True, "top_k": -1}, "top_k must be"),
    ({"model": "M", "do_sample": True, "temperature": 0}, "temperature must be > 0"),
    ({"model": "M", "max_new_tokens": 0}, "max_new_tokens"),
    ({"model": "M", "device": "tpu"}, "device must be"),
    ({"model": "M", "dtype": "int8"}, "dtype must be"),
    ({"model": "M", "image_max_side": 8}, "image_max_side"),
])
@pytest.mark.model
def test_bad_options_are_config_errors_before_loading(tiny, options, message):
    if options.get("model") == "M":
        options = {**options, "model": str(tiny)}
    with pytest.raises(ConfigError, match=message):
        make_hf_teacher(**options)


@pytest.mark.model
def test_factory_takes_the_collectors_arguments(tiny):
    # What run_collect passes to every factory: seed, base_url=None, image_format, plus the parsed --teacher-option.
    t = make_hf_teacher(model=str(tiny), base_url=None, noise=0.0, seed=4, image_format="png",
                        device="cpu", max_new_tokens=2)
    assert t.seed == 4 and t.identity()["sampling"]["max_new_tokens"] == 2


@pytest.mark.proc
def test_importing_the_teacher_is_light():
    # `rmdata --help` must stay fast: torch and transformers only when a teacher is built.
    code = ("import sys, rmdata.cli.main, rmdata.collect.teachers.hf, rmdata.testing; "
            "print(sorted(m for m in ('torch', 'transformers', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------------- in the collector
@pytest.mark.model
def test_episode_runs_its_rounds_and_feeds_parse_failures_back(teacher):
    sim = FakeStackSim()
    ep = run_episode(sim, teacher, NoAnnotator(), seed=0, max_rounds=3, episode_id="ep_hf")
    assert not ep.meta.success and ep.meta.n_rounds == 3 and len(ep.rounds) == 3
    assert ep.meta.failure == "no success within 3 rounds"
    assert ep.meta.teacher == teacher.identity()
    # A random model writes no ACTION line: every round is a parse failure, and each next turn says so first.
    assert all(r.parse_error and r.action is None and r.outcome is None for r in ep.rounds)
    for prev, r in pairwise(ep.rounds):
        assert r.user_text.startswith("Your last answer could not be executed")
        assert r.feedback == f"Your last answer could not be executed: {prev.parse_error}"
    # One frame per round, and each round the teacher sees all of them: the fake's 16x16 frames are scaled up to
    # the 56x56 minimum, 4 tokens each.
    assert [m.role for m in ep.dialogue] == ["user", "assistant"] * 3
    assert teacher.last_call["image_tokens"] == 3 * 4
    for r in ep.rounds:
        assert r.timings["teacher_completion_tokens"] >= 1 and r.timings["teacher_generate"] > 0


@pytest.mark.model
def test_failed_episodes_are_stored_with_the_teacher_identity(teacher, tmp_path):
    cfg = CollectConfig(episodes=1, out=tmp_path / "ds", max_rounds=2, keep_failed=True, progress=False)
    summary = run_collect(cfg, sim=FakeStackSim(), teacher=teacher, annotator=NoAnnotator())
    assert summary.attempted == 1 and summary.kept == 0 and summary.failed_kept == 1
    ep = store.load_episode(summary.paths[0])
    assert ep.meta.teacher == json.loads(json.dumps(teacher.identity()))
    assert len(ep.rounds) == 2 and ep.rounds[1].user_text.startswith("Your last answer could not be executed")


@pytest.mark.model
def test_registry_and_cli_know_the_hf_teacher(tiny, tmp_path, capsys):
    from rmdata.cli.main import main
    from rmdata.collect.teachers.registry import make_teacher

    t = make_teacher("hf", model=str(tiny), seed=0, base_url=None, image_format="jpeg", device="cpu",
                     max_new_tokens=1)
    assert t.identity()["name"] == "hf"
    code = main(["collect", "--teacher", "hf", "--teacher-model", str(tmp_path / "nowhere"), "--out",
                 str(tmp_path / "ds"), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no checkpoint folder" in err and "Traceback" not in err
