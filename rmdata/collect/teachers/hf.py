"""A teacher that runs a local Qwen2.5-VL checkpoint with transformers, in this process: no server, no hub.

The checkpoint is a folder (``save_pretrained`` output: config, weights, tokenizer, processor, chat template) and is
only ever read from disk (``local_files_only``, ``trust_remote_code=False``: a checkpoint folder is data, its Python
files are never run). Each round the whole conversation is rendered with the processor's chat template (each
``<image>`` marker becomes an image item, in order), encoded with its images and generated from; only the new text
comes back. Greedy decoding (the default) is deterministic; with ``do_sample`` the random stream is seeded per
episode and round (``begin_episode``), so an episode's samples do not depend on what ran before it.

torch and transformers are imported when a teacher is built, never at module import, so ``rmdata --help`` stays fast.
One instance serves one caller at a time (``last_call`` is per instance).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import time
from pathlib import Path
from typing import Any

from rmdata.dialogue.folding import content_parts
from rmdata.errors import ConfigError, TeacherError
from rmdata.records import IMAGE_MARKER, Conversation, Image

# Model types whose processor and chat template this teacher is tested against (Qwen2.5-VL's; a fine-tune keeps it).
SUPPORTED_MODEL_TYPES = ("qwen2_5_vl",)
DEVICES = ("auto", "cpu", "cuda")
DTYPES = ("auto", "float32", "bfloat16", "float16")
_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                 "pytorch_model.bin.index.json")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(f"hf teacher: {message}")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def inspect_checkpoint(model_path: str | Path) -> tuple[Path, dict, str]:
    """(folder, config, sha256 of config.json) of a local Qwen2.5-VL checkpoint, or a ConfigError saying what is wrong.

    Reads JSON only (no torch), so a wrong path fails in milliseconds, before any heavy import.
    """
    folder = Path(model_path).expanduser()
    where = f"{model_path}"
    if not folder.exists():
        # A hub id ("Qwen/Qwen2.5-VL-7B-Instruct") lands here too: this teacher never downloads.
        raise ConfigError(f"hf teacher: no checkpoint folder at {where} (the hf teacher loads local folders only; "
                          f"download a model first, e.g. with `hf download`, and pass its folder)")
    _check(folder.is_dir(), f"{where} is a file, not a checkpoint folder")
    config_file = folder / "config.json"
    _check(config_file.is_file(), f"{where} holds no config.json: not a transformers checkpoint folder")
    raw = config_file.read_bytes()
    try:
        config = json.loads(raw)
    except ValueError as e:
        raise ConfigError(f"hf teacher: {config_file} is not valid JSON: {e}") from None
    _check(isinstance(config, dict), f"{config_file} is not a JSON object")
    model_type = config.get("model_type")
    _check(model_type in SUPPORTED_MODEL_TYPES,
           f"{where} is a {model_type or 'untyped'!s} checkpoint; this teacher runs "
           f"{', '.join(SUPPORTED_MODEL_TYPES)} (Qwen2.5-VL) checkpoints")
    _check(any((folder / f).is_file() for f in _WEIGHT_FILES), f"{where} holds no model weights (model.safetensors)")
    _check((folder / "preprocessor_config.json").is_file() or (folder / "processor_config.json").is_file(),
           f"{where} holds no image processor config (preprocessor_config.json / processor_config.json)")
    _check((folder / "tokenizer.json").is_file() or (folder / "tokenizer_config.json").is_file(),
           f"{where} holds no tokenizer (tokenizer.json)")
    return folder, config, hashlib.sha256(raw).hexdigest()


class HFTeacher:
    """``respond(conversation) -> str`` from a local Qwen2.5-VL checkpoint folder, generated in this process.

    ``device``: "auto" (CUDA when available, else CPU), "cpu" or "cuda". ``dtype``: "auto" (bfloat16 on a GPU that
    has it, else float16 there; float32 on CPU) or a name. ``max_new_tokens`` caps one answer (a cut-off answer
    usually lacks its ACTION line: the collector feeds that back as a parse error). ``temperature`` (default 1),
    ``top_p`` (default 1: off) and ``top_k`` (default 0: off) apply only with ``do_sample=True`` and replace the
    checkpoint's own sampling defaults (Qwen's Instruct checkpoints ship near-greedy ones, such as top_k 1); its
    other generation settings (eos ids, repetition_penalty) stay, and identity() records them. ``seed`` seeds
    sampling until ``begin_episode`` gives an episode seed. ``image_max_side`` shrinks larger frames before the
    processor (which itself scales each image into its min/max pixel budget).
    """

    name = "hf"

    def __init__(self, model_path: str | Path, *, device: str = "auto", dtype: str = "auto",
                 max_new_tokens: int = 1024, temperature: float | None = None, top_p: float | None = None,
                 top_k: int | None = None, do_sample: bool = False, seed: int = 0,
                 image_max_side: int | None = None):
        _check(device in DEVICES, f"device must be one of {', '.join(DEVICES)}, not {device!r}")
        _check(dtype in DTYPES, f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
        _check(_is_int(max_new_tokens) and max_new_tokens >= 1, "max_new_tokens must be an integer >= 1")
        _check(isinstance(do_sample, bool), "do_sample must be true or false")
        # Greedy decoding ignores them; accepting them silently would record settings that did nothing.
        _check(do_sample or (temperature is None and top_p is None and top_k is None),
               "temperature, top_p and top_k apply only with do_sample=true")
        _check(temperature is None or (_is_number(temperature) and temperature > 0),
               "temperature must be > 0 (for greedy decoding leave do_sample false)")
        _check(top_p is None or (_is_number(top_p) and 0 < top_p <= 1), "top_p must be in (0, 1]")
        _check(top_k is None or (_is_int(top_k) and top_k >= 0), "top_k must be an integer >= 0 (0: off)")
        _check(_is_int(seed), "seed must be an integer")
        _check(image_max_side is None or (_is_int(image_max_side) and image_max_side >= 28),
               "image_max_side must be an integer of at least 28 pixels (one merged vision patch)")
        self.folder, self.config, config_sha = inspect_checkpoint(model_path)
        self.model_type = str(self.config["model_type"])
        # The folder's name and its config's hash: which checkpoint, without this machine's absolute path.
        self.model_id = f"{self.folder.resolve().name}@{config_sha[:12]}"
        self.max_new_tokens, self.do_sample = int(max_new_tokens), do_sample
        # Explicit neutral values, not None: generate() fills a None from the checkpoint's generation_config.
        self.temperature = 1.0 if temperature is None else float(temperature)
        self.top_p = 1.0 if top_p is None else float(top_p)
        self.top_k = 0 if top_k is None else int(top_k)
        self.seed, self.image_max_side = int(seed), image_max_side
        self._episode_seed: int | None = None
        self._round = 0
        self.calls = 0
        self.last_call: dict | None = None
        self._load(device, dtype)

    # ------------------------------------------------------------------ loading
    def _load(self, device: str, dtype: str) -> None:
        import torch
        import transformers
        from transformers import AutoModelForImageTextToText, AutoProcessor

        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        _check(device != "cuda" or torch.cuda.is_available(), "device cuda asked for, but torch sees no CUDA GPU")
        if dtype == "auto":
            if device == "cuda":
                dtype = "bfloat16" if torch.cuda.is_bf16_supported() else "float16"
            else:
                dtype = "float32"  # CPU half precision is slow and lossy; a teacher on CPU is a test or a toy
        self.device, self.dtype = ("cuda:0" if device == "cuda" else "cpu"), dtype
        self.transformers_version = transformers.__version__
        kw = dict(local_files_only=True, trust_remote_code=False)
        try:
            self.processor = AutoProcessor.from_pretrained(self.folder, **kw)
            # With accelerate (trl brings it) a device map loads the weights straight onto the GPU; without it
            # transformers refuses any device_map, so load on the CPU and move.
            place = {"device_map": self.device} if importlib.util.find_spec("accelerate") else {}
            model = AutoModelForImageTextToText.from_pretrained(self.folder, dtype=getattr(torch, dtype), **kw,
                                                                **place)
            self.model = (model if place else model.to(self.device)).eval()
        except Exception as e:
            # Corrupt weights raise SafetensorError, mismatched shapes ValueError, a broken tokenizer something else:
            # whatever the loader trips on, the folder is at fault, and the CLI shows a ConfigError in one line.
            raise ConfigError(f"hf teacher: cannot load the checkpoint in {self.folder}: "
                              f"{type(e).__name__}: {' '.join(str(e).split())[:300]}") from None
        _check(getattr(self.processor, "chat_template", None) is not None,
               f"{self.folder} has no chat template (chat_template.jinja)")
        self.tokenizer = self.processor.tokenizer
        self.generation_config = self._generation_config()

    def _generation_config(self):
        """The checkpoint's generation config with our decoding settings on top (its eos/pad ids and repetition
        penalty stay: they are part of how the model is meant to be run, and identity() records them)."""
        import copy

        # max_new_tokens bounds each answer; a checkpoint's max_length would only add a warning every round (generate
        # looks at the model's own config for it too, and this teacher owns its model).
        self.model.generation_config.max_length = None
        gc = copy.deepcopy(self.model.generation_config)
        gc.max_new_tokens = self.max_new_tokens
        gc.do_sample = self.do_sample
        if self.do_sample:
            gc.temperature, gc.top_p, gc.top_k = self.temperature, self.top_p, self.top_k
        else:
            # Greedy ignores them; the neutral values keep transformers from warning about the checkpoint's own.
            gc.temperature, gc.top_p, gc.top_k = 1.0, 1.0, 50
        if gc.pad_token_id is None:
            gc.pad_token_id = self.tokenizer.pad_token_id
        return gc

    # ------------------------------------------------------------------ the Teacher seam
    def identity(self) -> dict:
        gc = self.generation_config
        sampling: dict[str, Any] = {"do_sample": self.do_sample, "max_new_tokens": self.max_new_tokens}
        if self.do_sample:
            sampling.update(temperature=self.temperature, top_p=self.top_p, top_k=self.top_k)
            sampling["seed"] = "episode" if self._episode_seed is not None else self.seed
        if getattr(gc, "repetition_penalty", None) not in (None, 1.0):
            sampling["repetition_penalty"] = gc.repetition_penalty
        return {"name": self.name, "model": self.model_id, "model_type": self.model_type, "sampling": sampling,
                "device": self.device.split(":")[0], "dtype": self.dtype,
                "transformers": self.transformers_version, "image": {"max_side": self.image_max_side}}

    def begin_episode(self, seed: int) -> None:
        self._episode_seed = int(seed)
        self._round = 0

    def respond(self, conversation: Conversation) -> str:
        """The new text the model generates after the conversation's last user turn (special tokens removed)."""
        import torch

        if "model" not in self.__dict__:
            raise TeacherError("hf teacher: closed; build a new one to answer again")
        self.calls += 1
        t0 = time.perf_counter()
        messages, images = self.chat(conversation)
        prompt = self.processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        inputs = self.processor(text=[prompt], images=images or None, return_tensors="pt").to(self.device)
        n_prompt = int(inputs["input_ids"].shape[1])
        image_token = getattr(self.model.config, "image_token_id", None)
        n_image = int((inputs["input_ids"] == image_token).sum()) if image_token is not None else 0
        t1 = time.perf_counter()
        sample_seed = self._sample_seed()
        self._round += 1
        # fork_rng: sampling seeds torch's global generator; the caller's random stream is restored afterwards.
        devices = [torch.device(self.device).index or 0] if self.device.startswith("cuda") else []
        with torch.random.fork_rng(devices=devices, enabled=self.do_sample), torch.inference_mode():
            if self.do_sample:
                torch.manual_seed(sample_seed)
            try:
                out = self.model.generate(**inputs, generation_config=self.generation_config)
            except torch.OutOfMemoryError:
                # A long conversation outgrew the GPU: this episode ends as a recorded failure, the run goes on.
                del inputs
                torch.cuda.empty_cache()
                raise TeacherError(f"hf teacher: out of GPU memory generating after {n_prompt} prompt tokens "
                                   f"({n_image} image tokens); lower image_max_side or the round budget") from None
        t2 = time.perf_counter()
        new = out[0, n_prompt:].tolist()
        text = self.tokenizer.decode(new, skip_special_tokens=True)
        eos = self.generation_config.eos_token_id
        eos = set(eos if isinstance(eos, (list, tuple)) else [eos]) - {None}
        self.last_call = {
            "latency": time.perf_counter() - t0, "prompt_tokens": n_prompt, "image_tokens": n_image,
            "completion_tokens": len(new), "finish_reason": "stop" if new and new[-1] in eos else "length",
            "seed": sample_seed if self.do_sample else None,
            # Flat floats, ready for a round's timings (which hold numbers only).
            "metrics": {"prompt_tokens": float(n_prompt), "image_tokens": float(n_image),
                        "completion_tokens": float(len(new)), "preprocess": t1 - t0, "generate": t2 - t1},
        }
        return text

    def close(self) -> None:
        """Drops the model (and, on a GPU, its cached memory); the teacher cannot answer afterwards."""
        model = self.__dict__.pop("model", None)
        if model is not None and self.device.startswith("cuda"):
            import torch

            del model
            torch.cuda.empty_cache()

    def __enter__(self) -> HFTeacher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"HFTeacher(model={self.model_id!r}, device={self.device!r}, dtype={self.dtype!r})"

    # ------------------------------------------------------------------ building the chat
    def chat(self, conversation: Conversation) -> tuple[list[dict], list]:
        """Chat-template messages (``<image>`` markers → image items, in order) and the decoded PIL images."""
        n_markers = sum(m.n_images for m in conversation.messages)
        if n_markers != len(conversation.images):
            raise TeacherError(f"the conversation has {n_markers} {IMAGE_MARKER} marker(s) but "
                               f"{len(conversation.images)} image(s)")
        messages = [{"role": m.role, "content": content_parts(m.text, lambda: {"type": "image"})}
                    for m in conversation.messages]
        return messages, [self.decode_image(im) for im in conversation.images]

    def decode_image(self, image: Image):
        """An RGB PIL image from a round's JPEG/PNG bytes, shrunk to ``image_max_side`` when larger."""
        import cv2
        import numpy as np
        from PIL import Image as PILImage

        bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise TeacherError(f"a {image.format} round image ({image.camera}) could not be decoded")
        h, w = bgr.shape[:2]
        cap = self.image_max_side
        if cap is not None and max(h, w) > cap:
            s = cap / max(h, w)
            # INTER_AREA: the resampling that does not alias when shrinking.
            bgr = cv2.resize(bgr, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        return PILImage.fromarray(np.ascontiguousarray(bgr[..., ::-1]))

    def _sample_seed(self) -> int:
        """One seed per (episode, round): reproducible per episode, different across rounds and episodes."""
        import numpy as np

        base = self.seed if self._episode_seed is None else self._episode_seed
        key = [base & 0xFFFFFFFF, (base >> 32) & 0xFFFFFFFF, self._round]
        return int(np.random.SeedSequence(key).generate_state(1, np.uint64)[0] >> 1)


# ---------------------------------------------------------------------- construction from the collector / CLI
_CTOR_KEYS = ("device", "dtype", "max_new_tokens", "do_sample", "temperature", "top_p", "top_k", "image_max_side")


def make_hf_teacher(model: str | None = None, base_url: str | None = None, noise: float = 0.0, seed: int = 0,
                    image_format: str | None = None, **options: Any) -> HFTeacher:
    """The TEACHERS entry: ``model`` is the checkpoint folder (``--teacher-model PATH``); options as in HFTeacher.

    ``noise``, ``seed``, ``base_url`` and ``image_format`` are what the collector passes to every factory: the seed
    seeds sampling until an episode begins; the images are decoded whatever their format.
    """
    if noise:
        raise ConfigError("--teacher-noise applies to the scripted teacher only")
    if base_url:
        raise ConfigError("--teacher-url applies to the openai teacher; the hf teacher runs a local checkpoint "
                          "folder: --teacher-model PATH")
    if not model:
        raise ConfigError("the hf teacher needs a local checkpoint folder: --teacher-model PATH")
    unknown = sorted(set(options) - set(_CTOR_KEYS))
    if unknown:  # unlike a server's request body, nothing here would pass an unknown key on: a typo must not vanish
        raise ConfigError(f"hf teacher: unknown option(s) {', '.join(unknown)}; known: {', '.join(_CTOR_KEYS)}")
    try:
        return HFTeacher(model, seed=seed, **options)
    except TypeError as e:  # a wrongly typed option value
        raise ConfigError(f"hf teacher: {e}") from None
