"""A teacher behind any OpenAI-compatible chat-completions server: vLLM, SGLang, LMDeploy, hosted APIs.

Plain httpx rather than the openai SDK: we need only one endpoint, the retry loop is ours anyway (each failed attempt
must be recorded, Retry-After honoured, 4xx not retried), and server-specific options go into the request body as they
are, so the SDK's typed models and its own retries would only sit in the way (and add pydantic, jiter, distro).

The API key is read from the environment once and lives only in the HTTP client's headers and a redacting holder:
identity(), repr(), fault records and TeacherError messages never carry it (server replies that echo it are scrubbed).
One instance serves one caller at a time (``last_call`` is per instance); run one teacher per worker.
"""

from __future__ import annotations

import base64
import json
import os
import random
import time
from collections import OrderedDict
from collections.abc import Mapping
from email.utils import parsedate_to_datetime
from typing import Any
from urllib.parse import urlsplit

import httpx

from rmdata.errors import ConfigError, TeacherError
from rmdata.records import IMAGE_MARKER, Conversation, Image
from rmdata.version import __version__

DEFAULT_KEY_ENV = "RMDATA_API_KEY"
FALLBACK_KEY_ENV = "OPENAI_API_KEY"
IMAGE_FORMATS = ("jpeg", "png")
# Body keys the teacher owns: a caller's extra option may not replace them.
RESERVED_BODY_KEYS = ("model", "messages", "stream", "n")
_CACHE_SIZE = 32  # encoded images kept: one episode's worth, since every round re-sends the earlier frames


class _Secret:
    """Holds the key so that no repr, log line or traceback local dump can show it."""

    def __init__(self, value: str | None):
        self.value = value or None

    def __repr__(self) -> str:
        return "<redacted>" if self.value else "<none>"

    def scrub(self, text: str) -> str:
        return text.replace(self.value, "<redacted>") if self.value else text


class _Fault(Exception):
    """One failed attempt: HTTP status (None for transport errors), what went wrong, and whether to retry."""

    def __init__(self, status: int | None, error: str, retryable: bool, retry_after: float | None = None):
        super().__init__(error)
        self.status, self.error, self.retryable, self.retry_after = status, error, retryable, retry_after


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _retry_after(response: httpx.Response) -> float | None:
    """Retry-After in seconds, as delta-seconds or an HTTP date; None when absent or unreadable."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        return max(0.0, parsedate_to_datetime(value).timestamp() - time.time())
    except (TypeError, ValueError):
        return None


def _error_text(response: httpx.Response) -> str:
    # OpenAI-style servers answer {"error": {"message": ...}}; vLLM sometimes {"message": ...} or a bare string.
    try:
        data = response.json()
    except ValueError:
        return _one_line(response.text or response.reason_phrase)
    if isinstance(data, dict):
        err = data.get("error", data)
        if isinstance(err, dict):
            err = err.get("message") or err.get("detail") or err
        return _one_line(err if isinstance(err, str) else json.dumps(err))
    return _one_line(json.dumps(data))


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(f"openai teacher: {message}")


class OpenAITeacher:
    """``respond(conversation) -> str`` over POST {base_url}/chat/completions, with bounded, recorded retries.

    ``base_url`` includes the API prefix, as the openai SDK's does (``http://host:8000/v1``). ``timeout`` bounds
    connecting and each read (a non-streaming reply sends nothing until it is done, so it bounds the answer's wait).
    Attempts are ``1 + max_retries``; waits grow as ``backoff * 2**k`` with jitter, capped at ``backoff_max``, or
    follow the server's Retry-After (up to ``retry_after_max``). ``extra_body`` goes into the request as it is
    (top_k, repetition_penalty, stop, chat_template_kwargs...). With ``send_seed`` each request carries the episode
    seed given to ``begin_episode`` (servers that honour it then sample an episode reproducibly).
    """

    name = "openai"

    def __init__(self, base_url: str, model: str, *, api_key_env: str = DEFAULT_KEY_ENV,
                 temperature: float | None = None, top_p: float | None = None, max_tokens: int | None = None,
                 extra_body: Mapping[str, Any] | None = None, send_seed: bool = False, timeout: float = 120.0,
                 max_retries: int = 3, backoff: float = 0.5, backoff_max: float = 8.0, retry_after_max: float = 60.0,
                 image_format: str = "jpeg", image_max_side: int | None = None, jpeg_quality: int = 90,
                 include_reasoning: bool = True):
        _check(isinstance(base_url, str) and base_url.startswith(("http://", "https://")),
               f"base_url must be an http(s) URL, not {base_url!r}")
        # Credentials in the URL would end up in identity() and thus in every episode file.
        _check("@" not in urlsplit(base_url).netloc,
               "put credentials in the API key's environment variable, not in base_url")
        _check(isinstance(model, str) and bool(model), "model must be a non-empty string")
        _check(temperature is None or temperature >= 0, "temperature must be >= 0")
        _check(top_p is None or 0 < top_p <= 1, "top_p must be in (0, 1]")
        _check(max_tokens is None or (isinstance(max_tokens, int) and max_tokens >= 1), "max_tokens must be >= 1")
        _check(timeout > 0, "timeout must be > 0 seconds")
        _check(isinstance(max_retries, int) and max_retries >= 0, "max_retries must be an integer >= 0")
        _check(0 <= backoff <= backoff_max and retry_after_max >= 0, "need 0 <= backoff <= backoff_max")
        _check(image_format in IMAGE_FORMATS, f"image_format must be one of {', '.join(IMAGE_FORMATS)}")
        _check(image_max_side is None or image_max_side >= 16, "image_max_side must be at least 16 pixels")
        self.base_url, self.model = base_url.rstrip("/"), model
        self.sampling = {k: v for k, v in (("temperature", temperature), ("top_p", top_p),
                                           ("max_tokens", max_tokens)) if v is not None}
        extra = dict(extra_body or {})
        clash = sorted(set(extra) & (set(RESERVED_BODY_KEYS) | set(self.sampling)))
        _check(not clash, f"extra options may not set {', '.join(clash)}")
        try:
            json.dumps(extra)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"openai teacher: extra options must be JSON values: {e}") from None
        self.extra_body, self.send_seed = extra, bool(send_seed)
        self.timeout, self.max_retries = float(timeout), max_retries
        self.backoff, self.backoff_max, self.retry_after_max = (float(backoff), float(backoff_max),
                                                                float(retry_after_max))
        self.image_format, self.image_max_side, self.jpeg_quality = image_format, image_max_side, int(jpeg_quality)
        self.include_reasoning = include_reasoning
        # Fall back to OPENAI_API_KEY only from the default variable: a custom one that is unset must not send the
        # OpenAI key to some other provider.
        names = (api_key_env, FALLBACK_KEY_ENV) if api_key_env == DEFAULT_KEY_ENV else (api_key_env,)
        self._key = _Secret(next((os.environ[n] for n in names if os.environ.get(n)), None))
        headers = {"User-Agent": f"rmdata/{__version__}", "Content-Type": "application/json"}
        if self._key.value:  # local servers run without a key; sending none is what they expect
            headers["Authorization"] = f"Bearer {self._key.value}"
        # The SDK-like pool, but no transport-level retries: every attempt goes through our loop and its record.
        self._client = httpx.Client(headers=headers, timeout=httpx.Timeout(self.timeout))
        self._url = f"{self.base_url}/chat/completions"
        self._episode_seed: int | None = None
        self._images: OrderedDict[bytes, str] = OrderedDict()
        self._rng = random.Random()  # jitter only: decorrelates workers, needs no reproducibility
        self.calls = 0
        self.last_call: dict | None = None

    # ------------------------------------------------------------------ the Teacher seam
    def identity(self) -> dict:
        sampling = {**self.sampling, **self.extra_body}
        if self.send_seed:
            sampling["seed"] = "episode"
        return {"name": self.name, "model": self.model, "base_url": self.base_url, "sampling": sampling,
                "timeout": self.timeout, "max_retries": self.max_retries,
                "image": {"format": self.image_format, "max_side": self.image_max_side}}

    def begin_episode(self, seed: int) -> None:
        self._episode_seed = int(seed)
        self._images.clear()

    def respond(self, conversation: Conversation) -> str:
        """The assistant text of one chat completion, passed through unparsed (the collector parses it)."""
        self.calls += 1
        payload = json.dumps(self.request_body(conversation)).encode()
        record: dict[str, Any] = {"attempts": 0, "faults": [], "latency": 0.0, "retry_wait": 0.0, "status": None,
                                  "usage": None, "finish_reason": None, "model": None, "metrics": {}}
        self.last_call = record
        t0 = time.perf_counter()
        try:
            return self._call(payload, record)
        finally:
            record["latency"] = time.perf_counter() - t0
            usage = record["usage"] if isinstance(record["usage"], dict) else {}
            # Flat floats, ready for a round's timings (which hold numbers only).
            record["metrics"] = {"attempts": float(record["attempts"]), "faults": float(len(record["faults"])),
                                 "retry_wait": record["retry_wait"],
                                 **{k: float(usage[k]) for k in ("prompt_tokens", "completion_tokens")
                                    if isinstance(usage.get(k), (int, float))}}

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> OpenAITeacher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"OpenAITeacher(model={self.model!r}, base_url={self.base_url!r})"

    # ------------------------------------------------------------------ request
    def request_body(self, conversation: Conversation) -> dict:
        body: dict[str, Any] = {"model": self.model, "messages": self.messages(conversation), "stream": False,
                                **self.sampling, **self.extra_body}
        if self.send_seed and self._episode_seed is not None:
            body["seed"] = self._episode_seed
        return body

    def messages(self, conversation: Conversation) -> list[dict]:
        """OpenAI chat messages: each ``<image>`` marker splits its text into text / image_url parts,
        images in order."""
        n_markers = sum(m.n_images for m in conversation.messages)
        if n_markers != len(conversation.images):
            raise TeacherError(f"the conversation has {n_markers} {IMAGE_MARKER} marker(s) but "
                               f"{len(conversation.images)} image(s)")
        images = iter(conversation.images)
        out = []
        for m in conversation.messages:
            pieces = m.text.split(IMAGE_MARKER)
            if len(pieces) == 1:  # plain string content: what every server accepts, assistant turns included
                out.append({"role": m.role, "content": m.text})
                continue
            parts: list[dict] = []
            for i, piece in enumerate(pieces):
                if piece:
                    parts.append({"type": "text", "text": piece})
                if i < len(pieces) - 1:
                    parts.append({"type": "image_url", "image_url": {"url": self.data_url(next(images))}})
            out.append({"role": m.role, "content": parts})
        return out

    def data_url(self, image: Image) -> str:
        cached = self._images.get(image.data)
        if cached is None:
            data, fmt = self._encode(image)
            cached = f"data:image/{fmt};base64,{base64.b64encode(data).decode('ascii')}"
            self._images[image.data] = cached
            if len(self._images) > _CACHE_SIZE:
                self._images.popitem(last=False)
        return cached

    def _encode(self, image: Image) -> tuple[bytes, str]:
        cap = self.image_max_side
        too_big = cap is not None and max(image.width, image.height) > cap
        if image.format == self.image_format and not too_big:
            return image.data, image.format  # already what the server should get: no re-encoding loss
        import cv2
        import numpy as np

        arr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        if arr is None:
            raise TeacherError(f"a {image.format} round image could not be decoded")
        h, w = arr.shape[:2]
        if cap is not None and max(h, w) > cap:
            s = cap / max(h, w)
            # INTER_AREA: the resampling that does not alias when shrinking.
            arr = cv2.resize(arr, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality] if self.image_format == "jpeg" else []
        ok, buf = cv2.imencode(".jpg" if self.image_format == "jpeg" else ".png", arr, params)
        if not ok:
            raise TeacherError(f"re-encoding a round image as {self.image_format} failed")
        return bytes(buf), self.image_format

    # ------------------------------------------------------------------ the retry loop
    def _call(self, payload: bytes, record: dict) -> str:
        attempts = 1 + self.max_retries
        for attempt in range(1, attempts + 1):
            record["attempts"] = attempt
            t = time.perf_counter()
            try:
                data = self._post(payload)
                record["status"] = 200
                return self._answer(data, record)
            except _Fault as f:
                record["status"] = f.status
                error = self._key.scrub(f.error)
                fault = {"attempt": attempt, "status": f.status, "error": error,
                         "latency": time.perf_counter() - t, "wait": 0.0}
                record["faults"].append(fault)
                if not f.retryable or attempt == attempts:
                    what = f"HTTP {f.status}: {error}" if f.status is not None else error
                    why = "" if f.retryable else ", not retryable"
                    raise TeacherError(f"openai teacher: no answer from {self.base_url} (model {self.model!r}) "
                                       f"after {attempt} attempt(s){why}; last: {what}") from None
                fault["wait"] = self._wait(attempt, f.retry_after)
                record["retry_wait"] += fault["wait"]
                time.sleep(fault["wait"])
        raise AssertionError("unreachable")  # the loop returns or raises

    def _wait(self, attempt: int, retry_after: float | None) -> float:
        if retry_after is not None:  # the server knows when it will have room; earlier only wastes an attempt
            return min(retry_after, self.retry_after_max)
        ceiling = min(self.backoff_max, self.backoff * 2 ** (attempt - 1))
        return ceiling * (0.5 + 0.5 * self._rng.random())  # "equal jitter": never near zero, never above the cap

    def _post(self, payload: bytes) -> Any:
        try:
            r = self._client.post(self._url, content=payload)
        except httpx.TimeoutException as e:
            raise _Fault(None, f"timed out after {self.timeout:g} s ({type(e).__name__})", True) from None
        except httpx.TransportError as e:  # refused, reset, closed without an answer, broken protocol
            raise _Fault(None, f"{type(e).__name__}: {_one_line(e) or 'connection failed'}", True) from None
        if not 200 <= r.status_code < 300:
            retryable = r.status_code in (408, 429) or r.status_code >= 500
            raise _Fault(r.status_code, _error_text(r), retryable, _retry_after(r) if retryable else None)
        try:
            return r.json()
        except ValueError:
            # A 200 that is not JSON is a wrong URL or a proxy page: retrying would get the same page.
            raise _Fault(r.status_code, f"the reply is not JSON: {_one_line(r.text, 120)!r}", False) from None

    def _answer(self, data: Any, record: dict) -> str:
        try:
            choice = data["choices"][0]
            message = choice["message"]
            content = message.get("content")
        except (KeyError, IndexError, TypeError, AttributeError):
            raise _Fault(200, f"the reply holds no choices[0].message: {_one_line(json.dumps(data), 160)}",
                         False) from None
        record["finish_reason"] = choice.get("finish_reason")
        record["usage"] = data.get("usage") if isinstance(data.get("usage"), dict) else None
        record["model"] = data.get("model")
        if isinstance(content, list):  # some servers answer content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        text = content if isinstance(content, str) else ""
        # Servers with a reasoning parser (vLLM, SGLang) split the thinking off; the dialogue keeps it, as the
        # paper's <think> block, unless the content already has one.
        reasoning = message.get("reasoning_content") or message.get("reasoning")
        if self.include_reasoning and isinstance(reasoning, str) and reasoning.strip() and "<think>" not in text:
            text = f"<think>\n{reasoning.strip()}\n</think>\n{text.lstrip()}"
        return text


# ---------------------------------------------------------------------- construction from the collector / CLI
_CTOR_KEYS = ("api_key_env", "temperature", "top_p", "max_tokens", "send_seed", "timeout", "max_retries", "backoff",
              "backoff_max", "retry_after_max", "image_format", "image_max_side", "jpeg_quality", "include_reasoning")


def make_openai_teacher(base_url: str | None = None, model: str | None = None, noise: float = 0.0, seed: int = 0,
                        **options: Any) -> OpenAITeacher:
    """The TEACHERS entry: known options go to the constructor, any other one into the request body (top_k...).

    ``noise`` and ``seed`` are the scripted teacher's; the collector passes them to every factory.
    """
    if noise:
        raise ConfigError("--teacher-noise applies to the scripted teacher only")
    if not base_url or not model:
        raise ConfigError("the openai teacher needs a server and a model: --teacher-url URL --teacher-model NAME")
    extra = dict(options.pop("extra_body", None) or {})
    known = {k: v for k, v in options.items() if k in _CTOR_KEYS}
    extra.update({k: v for k, v in options.items() if k not in _CTOR_KEYS})
    try:
        return OpenAITeacher(base_url, model, extra_body=extra, **known)
    except TypeError as e:  # a wrongly typed option value
        raise ConfigError(f"openai teacher: {e}") from None
