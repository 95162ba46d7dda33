"""The policy being trained, served on 127.0.0.1 as an OpenAI-compatible chat-completions endpoint, so that GRPO's
rollouts run through the collector's own workers and its ``openai`` teacher, exactly as a collection or an
evaluation does (the same prompts, image encoding, parsing, simulators and episode files).

Requests that arrive together are generated together: a batcher thread takes the first waiting request, gathers
more for up to ``batch_wait_s`` (or until ``max_batch``), and runs one left-padded ``generate`` over all of them, so
the K rollouts of a group (and the groups beside it) share the model's forward passes. Sampling follows each
request's ``temperature`` / ``top_p`` / ``max_tokens`` (requests of one batch that differ are generated apart).

Only what a chat needs is accepted: text parts and ``data:`` image URLs (never a remote URL: the server fetches
nothing). Images are decoded with OpenCV into RGB PIL images, as the hf teacher does. ``/v1/models`` lists the one
model. The model is shared with the trainer: ``generating`` is held while a batch is generated, and the trainer
takes it around each update, so that no request ever sees half-updated weights.
"""

from __future__ import annotations

import base64
import json
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

SOCKET_TIMEOUT = 30.0
REQUEST_TIMEOUT = 600.0  # s a request may wait for its answer (a batch of long answers on a CPU takes minutes)
MAX_BODY = 64 << 20  # bytes: a long dialogue's images, base64


class BadRequest(ValueError):
    pass


@dataclass
class _Request:
    messages: list[dict]
    images: list[Any]
    max_tokens: int
    temperature: float
    top_p: float
    done: threading.Event = field(default_factory=threading.Event)
    text: str = ""
    finish_reason: str = "stop"
    prompt_tokens: int = 0
    completion_tokens: int = 0
    error: str | None = None

    def sampling(self) -> tuple[int, float, float]:
        return self.max_tokens, self.temperature, self.top_p


def _image(url: str):
    import cv2
    import numpy as np
    from PIL import Image

    if not url.startswith("data:") or ";base64," not in url:
        raise BadRequest("only data: image URLs (base64) are accepted")
    try:
        data = base64.b64decode(url.split(";base64,", 1)[1], validate=True)
    except ValueError:
        raise BadRequest("an image URL's base64 does not decode") from None
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise BadRequest("an image does not decode")
    return Image.fromarray(np.ascontiguousarray(bgr[..., ::-1]))


def chat_messages(body: Any) -> tuple[list[dict], list]:
    """The chat template's messages (image parts as ``{"type": "image"}``) and the PIL images, in order."""
    if not isinstance(body, dict) or not isinstance(body.get("messages"), list) or not body["messages"]:
        raise BadRequest("the body needs a non-empty messages list")
    messages, images = [], []
    for m in body["messages"]:
        if not isinstance(m, dict) or m.get("role") not in ("system", "user", "assistant"):
            raise BadRequest("each message needs a role: system, user or assistant")
        content = m.get("content")
        if isinstance(content, str):
            parts = [{"type": "text", "text": content}]
        elif isinstance(content, list):
            parts = []
            for p in content:
                kind = p.get("type") if isinstance(p, dict) else None
                if kind == "text" and isinstance(p.get("text"), str):
                    parts.append({"type": "text", "text": p["text"]})
                elif kind == "image_url" and isinstance(p.get("image_url"), dict):
                    images.append(_image(str(p["image_url"].get("url", ""))))
                    parts.append({"type": "image"})
                else:
                    raise BadRequest(f"unsupported content part {kind!r}")
        else:
            raise BadRequest("a message's content is a string or a list of parts")
        messages.append({"role": m["role"], "content": parts})
    return messages, images


def _number(body: dict, key: str, default: float, lo: float, hi: float) -> float:
    v = body.get(key, default)
    if v is None:
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise BadRequest(f"{key} must be a number in [{lo}, {hi}]")
    return float(v)


class PolicyServer:
    """Serves ``model`` (with its ``processor``) at ``url`` until ``close``. ``max_new_tokens`` caps a request's
    ``max_tokens``; ``temperature`` / ``top_p`` are the defaults of requests that do not say."""

    def __init__(self, model: Any, processor: Any, *, name: str = "policy", max_new_tokens: int = 512,
                 temperature: float = 1.0, top_p: float = 1.0, max_batch: int = 16, batch_wait_s: float = 0.05,
                 port: int = 0):
        self.model, self.processor, self.name = model, processor, name
        self.max_new_tokens, self.temperature, self.top_p = int(max_new_tokens), float(temperature), float(top_p)
        self.max_batch, self.batch_wait_s = max(1, int(max_batch)), float(batch_wait_s)
        self.generating = threading.Lock()
        self.requests = 0
        self.batches: list[int] = []  # sizes of the batches generated
        self._queue: queue.Queue[_Request] = queue.Queue()
        self._stop = threading.Event()
        self._httpd = ThreadingHTTPServer(("127.0.0.1", port), self._handler())
        self._httpd.daemon_threads = True
        self.port = int(self._httpd.server_address[1])
        self.url = f"http://127.0.0.1:{self.port}/v1"
        self._threads = [threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                          name="rmdata-policy-http", daemon=True),
                         threading.Thread(target=self._batcher, name="rmdata-policy-batcher", daemon=True)]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._stop.set()
        self._httpd.shutdown()
        self._httpd.server_close()
        for t in self._threads:
            t.join(timeout=30)
        while True:  # anything still queued gets an answer rather than a hung client
            try:
                r = self._queue.get_nowait()
            except queue.Empty:
                break
            r.error = "the policy server is shutting down"
            r.done.set()

    def __enter__(self) -> PolicyServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def take_batch_sizes(self) -> list[int]:
        """The sizes of the batches generated since the last call (for the metrics log)."""
        sizes, self.batches = self.batches, []
        return sizes

    # ------------------------------------------------------------------ generation
    def submit(self, body: Any) -> _Request:
        """Queue one chat-completions body and wait for its answer (what the HTTP handler does)."""
        if not isinstance(body, dict):
            raise BadRequest("the body is a JSON object")
        messages, images = chat_messages(body)
        max_tokens = int(_number(body, "max_tokens", self.max_new_tokens, 1, 1 << 20))
        req = _Request(messages, images, min(max_tokens, self.max_new_tokens),
                       _number(body, "temperature", self.temperature, 0.0, 10.0),
                       _number(body, "top_p", self.top_p, 1e-6, 1.0))
        self._queue.put(req)
        if not req.done.wait(REQUEST_TIMEOUT):
            req.error = f"no answer within {REQUEST_TIMEOUT:g} s"
        return req

    def _batcher(self) -> None:
        while not self._stop.is_set():
            try:
                first = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            batch = [first]
            deadline = time.monotonic() + self.batch_wait_s
            while len(batch) < self.max_batch:
                try:
                    batch.append(self._queue.get(timeout=max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    break
            groups: dict[tuple, list[_Request]] = {}
            for r in batch:
                groups.setdefault(r.sampling(), []).append(r)
            for same in groups.values():
                try:
                    self._generate(same)
                except Exception as e:  # one bad batch must not take the server down: its requests get a 500
                    for r in same:
                        r.error = f"{type(e).__name__}: {e}"
                finally:
                    for r in same:
                        r.done.set()

    def _generate(self, batch: list[_Request]) -> None:
        import torch

        proc = self.processor
        tok = getattr(proc, "tokenizer", proc)
        prompts = [proc.apply_chat_template(r.messages, tokenize=False, add_generation_prompt=True) for r in batch]
        images = [im for r in batch for im in r.images]
        side = tok.padding_side
        tok.padding_side = "left"  # generation continues every row from its last token
        try:
            inputs = proc(text=prompts, images=images or None, padding=True, return_tensors="pt")
        finally:
            tok.padding_side = side
        device = next(self.model.parameters()).device
        inputs = inputs.to(device)
        max_tokens, temperature, top_p = batch[0].sampling()
        sample = temperature > 0
        kw: dict[str, Any] = {"max_new_tokens": max_tokens, "do_sample": sample,
                              "pad_token_id": tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id}
        if sample:
            # Only temperature and top-p shape the sampling: a checkpoint's own generation settings (Qwen2.5-VL ships
            # top_k 1 and repetition_penalty 1.05) would otherwise sample from another distribution than the
            # policy's, which GRPO's log-probabilities assume.
            kw.update(temperature=temperature, top_p=top_p, top_k=0, repetition_penalty=1.0)
        with self.generating, torch.inference_mode():
            was_training = self.model.training
            self.model.eval()
            try:
                out = self.model.generate(**inputs, **kw)
            finally:
                self.model.train(was_training)
        n_prompt = int(inputs["input_ids"].shape[1])
        eos = self.model.generation_config.eos_token_id
        eos = set(eos if isinstance(eos, (list, tuple)) else [eos]) - {None}
        special = set(tok.all_special_ids)
        for i, r in enumerate(batch):
            new = out[i, n_prompt:].tolist()
            ended = next((j for j, t in enumerate(new) if t in eos), None)
            r.finish_reason = "stop" if ended is not None else "length"
            new = new[:ended] if ended is not None else new
            r.text = tok.decode([t for t in new if t not in special], skip_special_tokens=True)
            r.prompt_tokens = int(inputs["attention_mask"][i].sum())
            r.completion_tokens = len(new) + (ended is not None)
        self.requests += len(batch)
        self.batches.append(len(batch))

    # ------------------------------------------------------------------ HTTP
    def _handler(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            timeout = SOCKET_TIMEOUT

            def log_message(self, *args) -> None:  # quiet: the trainer's log is the record
                pass

            def _send(self, status: int, payload: dict) -> None:
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def _error(self, status: int, message: str) -> None:
                self._send(status, {"error": {"message": message, "type": "invalid_request_error"
                                              if status < 500 else "server_error"}})

            def do_GET(self) -> None:
                if self.path.rstrip("/").endswith("/models"):
                    self._send(200, {"object": "list", "data": [{"id": server.name, "object": "model"}]})
                else:
                    self._error(404, f"no route {self.path}")

            def do_POST(self) -> None:
                if not self.path.rstrip("/").endswith("/chat/completions"):
                    self._error(404, f"no route {self.path}")
                    return
                length = int(self.headers.get("Content-Length") or 0)
                if not 0 < length <= MAX_BODY:
                    self._error(413 if length else 400, "a body of 1 byte to 64 MiB is expected")
                    return
                try:
                    body = json.loads(self.rfile.read(length))
                    req = server.submit(body)
                except (BadRequest, ValueError) as e:
                    self._error(400, str(e))
                    return
                if req.error:
                    self._error(503, req.error)
                    return
                self._send(200, {
                    "id": f"chatcmpl-{uuid.uuid4().hex[:16]}", "object": "chat.completion",
                    "created": int(time.time()), "model": server.name,
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": req.text},
                                 "finish_reason": req.finish_reason}],
                    "usage": {"prompt_tokens": req.prompt_tokens, "completion_tokens": req.completion_tokens,
                              "total_tokens": req.prompt_tokens + req.completion_tokens}})

        return Handler


__all__ = ["BadRequest", "PolicyServer", "chat_messages"]
