"""A tiny random Qwen2.5-VL checkpoint folder, built offline in a few seconds: for tests of teachers and trainers.

No hub, no download: the config comes from ``Qwen2_5_VLConfig``, the weights from a seeded random init, the tokenizer
is a byte-level BPE trained here on a fixed corpus with Qwen's pre-tokenizer regex and Qwen's special tokens (appended
after the BPE vocabulary, as in the real one), the image processor is ``Qwen2VLImageProcessor`` capped at 112x112
pixels (at most 16 image tokens per image), and the chat template renders image items the way Qwen2.5-VL's does and
carries ``{% generation %}`` markers, which TRL's ``assistant_only_loss`` needs. Everything is written with
``save_pretrained``, so ``AutoProcessor`` / ``AutoModelForImageTextToText`` reload it like a real checkpoint.

Same ``seed`` → byte-identical weights and tokenizer. About 1 MB on disk. The model answers noise: tests check
plumbing (shapes, tokens, templates, determinism), never content.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

# Qwen2-VL / Qwen2.5-VL's added tokens, in the real tokenizer's order (ids follow the BPE vocabulary there too).
SPECIAL_TOKENS = (
    "<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|object_ref_start|>", "<|object_ref_end|>", "<|box_start|>",
    "<|box_end|>", "<|quad_start|>", "<|quad_end|>", "<|vision_start|>", "<|vision_end|>", "<|vision_pad|>",
    "<|image_pad|>", "<|video_pad|>",
)
# Qwen2's pre-tokenizer split (from its tokenizer.json): single digits, letter runs, punctuation runs, whitespace.
QWEN_SPLIT_REGEX = (r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*"
                    r"|\s*[\r\n]+|\s+(?!\S)|\s+")
MIN_PIXELS = 56 * 56
MAX_PIXELS = 112 * 112
BPE_VOCAB_SIZE = 1024  # an upper bound: the fixed corpus below yields fewer merges

# Qwen2.5-VL's template, restructured so that an assistant turn sits in one {% generation %} block (Jinja cannot open
# that block inside an {% if %}). transformers renders with trim_blocks, so every newline is an explicit '\n'.
CHAT_TEMPLATE = (
    "{%- macro render(content) -%}"
    "{%- if content is string -%}{{ content }}"
    "{%- else -%}{%- for item in content -%}"
    "{%- if item['type'] == 'image' or 'image' in item or 'image_url' in item -%}"
    "<|vision_start|><|image_pad|><|vision_end|>"
    "{%- elif item['type'] == 'video' or 'video' in item -%}<|vision_start|><|video_pad|><|vision_end|>"
    "{%- elif 'text' in item -%}{{ item['text'] }}"
    "{%- endif -%}{%- endfor -%}{%- endif -%}"
    "{%- endmacro -%}"
    "{%- for message in messages -%}"
    "{%- if loop.first and message['role'] != 'system' -%}"
    "{{- '<|im_start|>system\\nYou are a helpful assistant.<|im_end|>\\n' -}}"
    "{%- endif -%}"
    "{{- '<|im_start|>' + message['role'] + '\\n' -}}"
    "{%- if message['role'] == 'assistant' -%}"
    "{%- generation -%}{{- render(message['content']) + '<|im_end|>' -}}{%- endgeneration -%}"
    "{%- else -%}{{- render(message['content']) + '<|im_end|>' -}}"
    "{%- endif -%}"
    "{{- '\\n' -}}"
    "{%- endfor -%}"
    "{%- if add_generation_prompt -%}{{- '<|im_start|>assistant\\n' -}}{%- endif -%}"
)

# The tokenizer's training text: the vocabulary of ReasonManip dialogues, so prompts tokenize to realistic lengths.
# Fixed here (not read from the package's prompt files) so the tokenizer does not change when a prompt does.
_CORPUS = """\
Scene information: the parts of every object on the table, with the gripper's pose. Each part has a center, a size
(l, w, h) and three unit axes: longitudinal, normal and binormal, in metres in the world frame of the task.
The task: stack the red cube on top of the green cube. Pick up the can and put it on the plate. Open the drawer.
Put the spoon on the towel. Put the carrot on the plate. Move the gripper above the handle, then close it.
<think>
The red cube is at x = 0.05, y = -0.12. I move the gripper above it with the fingers open, then lower it, close the
gripper and lift the cube. The green cube's top face is at z = 0.04, so I release the red cube just above it.
</think>
<answer>
ACTION: np.array([0.052, -0.118, 0.120, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0])
</answer>
Your last answer could not be executed: no ACTION line. The last move did not reach its target: out of reach.
The gripper is closed. The gripper is open. Hint: lower the gripper a little before closing it. Try again.
position, orientation, rotate, grasp, release, lift, lower, approach, align, above, below, left, right, front, behind
"""


def _tokenizer(vocab_size: int):
    """A byte-level BPE with Qwen's split regex and special tokens, as a transformers tokenizer object."""
    from tokenizers import AddedToken, Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.normalizer = normalizers.NFC()
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Split(Regex(QWEN_SPLIT_REGEX), behavior="isolated", invert=False),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
    ])
    tok.decoder = decoders.ByteLevel()
    # The full byte alphabet, so any text (model noise included) round-trips without unknown tokens.
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=1, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(_CORPUS.splitlines(), trainer)
    tok.add_special_tokens([AddedToken(t, special=True, normalized=False) for t in SPECIAL_TOKENS])
    # Qwen2.5-VL-Instruct: eos is <|im_end|> (a chat turn's end), padding is <|endoftext|>, no bos.
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>",
                                   chat_template=CHAT_TEMPLATE, model_max_length=32768)


def _config(tokenizer):
    from transformers import Qwen2_5_VLConfig

    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    vocab = -(-len(tokenizer) // 64) * 64  # padded like the real embedding matrices (152064 for 151665 tokens)
    text = dict(
        vocab_size=vocab, hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=4,
        num_key_value_heads=2, max_position_embeddings=32768, tie_word_embeddings=True,
        # mrope_section splits head_dim/2 = 8 rotary pairs into temporal, height and width parts (real: [16, 24, 24]).
        rope_parameters={"rope_type": "default", "mrope_section": [2, 3, 3], "rope_theta": 1_000_000.0},
        bos_token_id=ids["<|endoftext|>"], eos_token_id=ids["<|im_end|>"], pad_token_id=ids["<|endoftext|>"],
    )
    # Vision: patch 14, merge 2 (as the real one: the image processor depends on both); window 112 px = 4x4 merged
    # patches; the last of the two blocks attends fully, as every 8th does in the real tower.
    vision = dict(depth=2, hidden_size=32, intermediate_size=64, num_heads=2, out_hidden_size=64, window_size=112,
                  fullatt_block_indexes=[1], patch_size=14, spatial_merge_size=2, temporal_patch_size=2)
    return Qwen2_5_VLConfig(
        text_config=text, vision_config=vision, tie_word_embeddings=True,
        image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"],
    ), ids


def build_tiny_qwen25vl(folder: str | os.PathLike, *, seed: int = 0) -> Path:
    """Write a tiny random Qwen2.5-VL checkpoint (model, tokenizer, processor, chat template) into ``folder``.

    ``folder`` must not exist or be empty (a half-built folder never appears: it is built beside and renamed).
    Returns the folder. Deterministic in ``seed``; the global torch RNG is left as it was.
    """
    import torch
    from transformers import (
        Qwen2_5_VLForConditionalGeneration,
        Qwen2_5_VLProcessor,
        Qwen2VLImageProcessor,
        Qwen2VLVideoProcessor,
    )

    folder = Path(folder)
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise FileExistsError(f"{folder} exists and is not an empty folder")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tokenizer = _tokenizer(BPE_VOCAB_SIZE)
    config, ids = _config(tokenizer)
    with torch.random.fork_rng(devices=[]):  # seeded init without disturbing the caller's random stream
        torch.manual_seed(seed)
        model = Qwen2_5_VLForConditionalGeneration(config).eval()
    # Stop at the end of the turn (or of the text), pad with <|endoftext|>: what the real generation_config says.
    model.generation_config.eos_token_id = [ids["<|im_end|>"], ids["<|endoftext|>"]]
    model.generation_config.pad_token_id = ids["<|endoftext|>"]
    model.generation_config.bos_token_id = ids["<|endoftext|>"]
    pixels = dict(min_pixels=MIN_PIXELS, max_pixels=MAX_PIXELS)
    # The video processor is unused by rmdata, but Qwen2_5_VLProcessor (and AutoProcessor's reload) expects one.
    processor = Qwen2_5_VLProcessor(image_processor=Qwen2VLImageProcessor(**pixels), tokenizer=tokenizer,
                                    video_processor=Qwen2VLVideoProcessor(**pixels), chat_template=CHAT_TEMPLATE)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        tmp.chmod(0o755)  # mkdtemp's 0700 would hide the checkpoint from other users of a shared folder
        model.save_pretrained(tmp)
        processor.save_pretrained(tmp)
        if folder.exists():
            folder.rmdir()  # empty, checked above
        tmp.rename(folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


if __name__ == "__main__":  # python -m rmdata.testing.tiny_qwen FOLDER: the checkpoint sft_tiny_cpu.yaml points at
    import sys

    if len(sys.argv) != 2:
        sys.exit("usage: python -m rmdata.testing.tiny_qwen FOLDER")
    print(build_tiny_qwen25vl(sys.argv[1]))
