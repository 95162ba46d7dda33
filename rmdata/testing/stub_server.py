"""A small, real OpenAI-compatible HTTP server that answers from a script: the far side of remote-teacher tests and
benchmarks. Bound to 127.0.0.1 only; every socket has a timeout and every wait ends at shutdown, so it cannot hang.

Script entries (a JSON list, given as a list or a JSON file):
  {"text": "..."}                       200 with that assistant text (optional "finish_reason", "reasoning")
  {"oracle": true}                      200 with what rmdata's ScriptedTeacher answers to the request's conversation
  {"status": 500}                       an OpenAI-style error (optional "message";
                                        "echo_auth": true copies the request's
                                        Authorization header into the message, as careless servers do)
  {"status": 429, "retry_after": 0.1}   the same with a Retry-After header
  {"drop": true}                        close the connection without answering
  any of them + "delay": S              wait S seconds first
After the last entry: the first again with ``cycle``; the oracle with ``oracle``; else a 410 "script exhausted" (never
retried, so a test that asks once too often fails at once instead of waiting).

Run as a process: ``python -m rmdata.testing.stub_server --script FILE --port 0 --ready-file F [--record F.jsonl]
[--latency S] [--oracle] [--cycle] [--lifetime S]``; it writes its port to F once listening and stops on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import signal
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from rmdata.records import IMAGE_MARKER, Conversation, Image, Message

ENTRY_KINDS = ("text", "oracle", "status", "drop")
ENTRY_KEYS = set(ENTRY_KINDS) | {"delay", "retry_after", "message", "echo_auth", "finish_reason", "reasoning"}
SOCKET_TIMEOUT = 30.0  # s a connection may sit idle or half-sent; longer than httpx's 5 s keep-alive expiry


def load_script(source: str | os.PathLike | list | None) -> list[dict]:
    """A validated script from a list or a JSON file; every problem is reported at once."""
    if source is None:
        return []
    entries = json.loads(Path(source).read_text()) if isinstance(source, (str, os.PathLike)) else source
    if not isinstance(entries, list):
        raise ValueError("a stub script is a JSON list of reply entries")
    problems = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            problems.append(f"entry {i}: not an object")
            continue
        kinds = [k for k in ENTRY_KINDS if k in e]
        if len(kinds) != 1 and not (set(kinds) == {"status", "text"} and e["status"] == 200):
            problems.append(f"entry {i}: needs exactly one of {', '.join(ENTRY_KINDS)}, has {kinds or 'none'}")
        if set(e) - ENTRY_KEYS:
            problems.append(f"entry {i}: unknown keys {sorted(set(e) - ENTRY_KEYS)}")
    if problems:
        raise ValueError("bad stub script: " + "; ".join(problems))
    return list(entries)


def conversation_from_request(body: dict) -> Conversation:
    """The rmdata Conversation an OpenAI request carries: text parts joined, each image part an ``<image>`` marker.

    Hints do not travel over the wire (they are text in the user turn), so Message.hint stays None.
    """
    messages, images = [], []
    for m in body.get("messages", []):
        if m.get("role") not in ("user", "assistant"):
            continue  # a system prompt is not part of rmdata's dialogue
        content = m.get("content") or ""
        pieces = []
        for part in [{"type": "text", "text": content}] if isinstance(content, str) else content:
            if part.get("type") == "text":
                pieces.append(part.get("text", ""))
            elif part.get("type") == "image_url":
                pieces.append(IMAGE_MARKER)
                images.append(_image_from_url(part["image_url"]["url"]))
        messages.append(Message(m["role"], "".join(pieces)))
    return Conversation(tuple(messages), tuple(images))


def _image_from_url(url: str) -> Image:
    # "data:image/jpeg;base64,...": the bytes are kept; the size is not needed by the oracle (it reads the text).
    head, _, data = url.partition(",")
    fmt = head.removeprefix("data:image/").split(";")[0] or "jpeg"
    return Image(base64.b64decode(data) if head.endswith(";base64") else b"", fmt, 0, 0)


def oracle_answer(body: dict) -> str:
    from rmdata.collect.teachers.oracle import ScriptedTeacher

    # A fresh noise-free oracle per request: it is stateless then, so concurrent requests cannot interfere.
    return ScriptedTeacher().respond(conversation_from_request(body))


def completion(text: str, model: str, n: int, prompt_bytes: int, finish_reason: str = "stop",
               reasoning: str | None = None) -> dict:
    message: dict[str, Any] = {"role": "assistant", "content": text}
    if reasoning is not None:
        message["reasoning_content"] = reasoning
    # Rough token counts (4 bytes a token, a word a token): enough for usage plumbing to be tested.
    prompt_tokens, completion_tokens = prompt_bytes // 4, len(text.split())
    return {"id": f"chatcmpl-stub-{n}", "object": "chat.completion", "created": int(time.time()), "model": model,
            "choices": [{"index": 0, "message": message, "finish_reason": finish_reason}],
            "usage": {"prompt_tokens": prompt_tokens, "completion_tokens": completion_tokens,
                      "total_tokens": prompt_tokens + completion_tokens}}


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive, as real servers: a pooled client reuses its connections
    timeout = SOCKET_TIMEOUT
    server: StubServer

    def log_message(self, *args) -> None:  # quiet: tests read the request record instead
        pass

    def do_GET(self) -> None:
        if self.path.rstrip("/") == "/v1/models":
            self._json(200, {"object": "list", "data": [{"id": self.server.model, "object": "model",
                                                         "owned_by": "rmdata-stub"}]})
        else:
            self._error(404, f"no route {self.path}")

    def do_POST(self) -> None:
        raw = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        if self.path.rstrip("/") != "/v1/chat/completions":
            return self._error(404, f"no route {self.path}")
        try:
            body = json.loads(raw)
            if not isinstance(body, dict) or not isinstance(body.get("messages"), list):
                raise ValueError("the body needs a messages list")
        except ValueError as e:
            self.server.record({"path": self.path, "headers": dict(self.headers), "body": None, "entry": None})
            return self._error(400, f"bad request: {e}")
        n, entry = self.server.next_entry()
        self.server.record({"n": n, "path": self.path, "headers": dict(self.headers), "body": body, "entry": entry})
        wait = float(entry.get("delay", 0.0)) + self.server.latency
        if wait and self.server.stopping.wait(wait):
            self.close_connection = True  # shutting down: the client sees a dropped connection
            return
        if entry.get("drop"):
            self.close_connection = True  # no status line at all: the client reads EOF
            return
        status = int(entry.get("status", 200))
        if status != 200:
            message = entry.get("message", f"stub error {status}")
            if entry.get("echo_auth"):
                message += f" (received Authorization: {self.headers.get('Authorization')})"
            headers = {"Retry-After": str(entry["retry_after"])} if "retry_after" in entry else {}
            return self._error(status, message, headers)
        try:
            text = oracle_answer(body) if entry.get("oracle") else str(entry["text"])
        except ValueError as e:  # the oracle cannot read this conversation: a client error, as a server would say
            return self._error(400, f"oracle: {e}")
        self._json(200, completion(text, str(body.get("model", self.server.model)), n, len(raw),
                                   entry.get("finish_reason", "stop"), entry.get("reasoning")))

    def _error(self, status: int, message: str, headers: dict | None = None) -> None:
        kind = "rate_limit_error" if status == 429 else "server_error" if status >= 500 else "invalid_request_error"
        self._json(status, {"error": {"message": message, "type": kind, "code": status}}, headers)

    def _json(self, status: int, obj: dict, headers: dict | None = None) -> None:
        data = json.dumps(obj).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(data)


class StubServer(ThreadingHTTPServer):
    """The server, usable in-process too: ``with StubServer(script) as s: ... s.url ... s.requests``."""

    daemon_threads = True  # a handler still sleeping out a delay never blocks shutdown

    def __init__(self, script: list | str | os.PathLike | None = None, *, port: int = 0, cycle: bool = False,
                 oracle: bool = False, latency: float = 0.0, record: str | os.PathLike | None = None,
                 model: str = "stub-model"):
        self.script = load_script(script)
        if not self.script and not oracle:
            raise ValueError("the stub has nothing to answer with: give a script or oracle=True")
        self.cycle, self.oracle, self.latency, self.model = cycle, oracle, float(latency), model
        self.requests: list[dict] = []
        self.stopping = threading.Event()
        self._lock = threading.Lock()
        self._n = 0
        self._record = open(record, "a", encoding="utf-8") if record else None
        self._thread: threading.Thread | None = None
        super().__init__(("127.0.0.1", port), _Handler)

    @property
    def port(self) -> int:
        return self.server_address[1]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def next_entry(self) -> tuple[int, dict]:
        with self._lock:
            n = self._n
            self._n += 1
        if n < len(self.script) or (self.cycle and self.script):
            return n, self.script[n % len(self.script)]
        if self.oracle:
            return n, {"oracle": True}
        return n, {"status": 410, "message": f"stub script exhausted after {len(self.script)} replies"}

    def record(self, rec: dict) -> None:
        rec = {"t": time.time(), **rec}
        with self._lock:
            self.requests.append(rec)
            if self._record:
                self._record.write(json.dumps(rec) + "\n")
                self._record.flush()  # a test reads it while the server runs

    def handle_error(self, request, client_address) -> None:
        # A client that timed out and left makes our late reply fail: expected here, not worth a traceback.
        if not isinstance(sys.exc_info()[1], (ConnectionError, TimeoutError)):
            super().handle_error(request, client_address)

    def start(self) -> StubServer:
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        if self._thread is not None:
            self.shutdown()
            self._thread.join(timeout=5)
        self.server_close()
        if self._record:
            self._record.close()
            self._record = None

    def __enter__(self) -> StubServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# ---------------------------------------------------------------------- as a separate process
class StubProcess:
    """A stub running as a child process (what tests and benchmarks use: a real socket between two processes)."""

    def __init__(self, proc: subprocess.Popen, port: int, record: Path, log: Path):
        self.proc, self.port, self.record_path, self.log_path = proc, port, record, log

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def requests(self) -> list[dict]:
        """Every request it received so far, in order of arrival."""
        if not self.record_path.exists():
            return []
        return [json.loads(line) for line in self.record_path.read_text().splitlines() if line.strip()]

    def stop(self, timeout: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        return self.proc.returncode

    def __enter__(self) -> StubProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def launch(script: list | None, workdir: str | os.PathLike, *, cycle: bool = False, oracle: bool = False,
           latency: float = 0.0, lifetime: float = 300.0, ready_timeout: float = 20.0) -> StubProcess:
    """Start ``python -m rmdata.testing.stub_server`` in ``workdir`` and wait until it listens.

    ``lifetime`` ends it even if whoever launched it dies without stopping it.
    """
    d = Path(workdir)
    d.mkdir(parents=True, exist_ok=True)
    ready, record, log = d / "stub.port", d / "stub-requests.jsonl", d / "stub.log"
    ready.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "rmdata.testing.stub_server", "--port", "0", "--ready-file", str(ready),
           "--record", str(record), "--latency", str(latency), "--lifetime", str(lifetime)]
    if script is not None:
        (d / "stub-script.json").write_text(json.dumps(load_script(script)))
        cmd += ["--script", str(d / "stub-script.json")]
    cmd += ["--cycle"] * cycle + ["--oracle"] * oracle
    with open(log, "wb") as err:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + ready_timeout
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            if proc.poll() is None:
                proc.kill()
            proc.wait(5)
            raise RuntimeError(f"the stub server did not start: {log.read_text(errors='replace')[-2000:]}")
        time.sleep(0.02)
    return StubProcess(proc, int(ready.read_text()), record, log)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rmdata.testing.stub_server", description=__doc__.split("\n\n")[0])
    ap.add_argument("--script", help="JSON file: a list of reply entries")
    ap.add_argument("--port", type=int, default=0, help="0 (default) picks a free port")
    ap.add_argument("--ready-file", help="write the port here once listening")
    ap.add_argument("--record", help="append every request received to this JSON-lines file")
    ap.add_argument("--cycle", action="store_true", help="start the script again after its last entry")
    ap.add_argument("--oracle", action="store_true", help="answer as rmdata's ScriptedTeacher once the script is done")
    ap.add_argument("--latency", type=float, default=0.0, help="seconds added before every reply")
    ap.add_argument("--model", default="stub-model", help="the model /v1/models lists")
    ap.add_argument("--lifetime", type=float, default=None, help="exit after this many seconds (a safety net)")
    args = ap.parse_args(argv)
    try:
        server = StubServer(args.script, port=args.port, cycle=args.cycle, oracle=args.oracle,
                            latency=args.latency, record=args.record, model=args.model)
    except (OSError, ValueError) as e:
        print(f"stub_server: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    server.start()
    if args.ready_file:  # written whole, then renamed: a reader never sees a half-written port
        tmp = Path(f"{args.ready_file}.tmp")
        tmp.write_text(f"{server.port}\n")
        os.replace(tmp, args.ready_file)
    deadline = None if args.lifetime is None else time.monotonic() + args.lifetime
    while not stop.wait(0.2):  # short waits: signals and the lifetime are noticed promptly
        if deadline is not None and time.monotonic() > deadline:
            break
    server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
