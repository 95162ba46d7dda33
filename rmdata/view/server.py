"""``rmdata view DIR``: a local web page of the episodes under DIR, served on 127.0.0.1 by the standard library's
threading HTTP server (a handful of routes, no framework needed).

Routes (GET only): ``/`` the list, ``/episode?f=KEY`` an episode, ``/static/NAME`` the page assets (a fixed set
shipped in the package: nothing from a CDN, so it works offline), ``/api/episodes`` the index as JSON (refreshed on
every call: new and changed files are read, the rest comes from memory), ``/api/episode?f=KEY`` one episode as JSON
(rounds, both dialogues, its neighbours in the list), ``/frame?f=KEY&r=N`` round N's frame with the scene drawn on it
(JPEG). KEY is a path relative to DIR as the index lists it; a request is answered only for a key the index holds,
so ``..``, encoded dots, absolute paths and symlinks pointing out of DIR all end in 404 (the index never lists
them). An episode file that fails to load answers 422 with why; the list shows it as an error row.
"""

from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from rmdata.errors import ConfigError, EpisodeFormatError
from rmdata.format import store
from rmdata.records import Episode, Round
from rmdata.view.index import EpisodeIndex
from rmdata.view.overlay import draw_jpeg

STATIC = {"list.html": "text/html", "episode.html": "text/html", "view.js": "text/javascript",
          "view.css": "text/css"}
SOCKET_TIMEOUT = 30.0
EPISODE_CACHE = 8  # decoded episodes kept for their frames (a page asks for one frame per round)


def _round_json(r: Round) -> dict[str, Any]:
    return {"index": r.index, "user_text": r.user_text, "hint": r.hint, "feedback": r.feedback,
            "assistant_text": r.assistant_text, "parse_error": r.parse_error,
            "action": None if r.action is None else r.action.to_dict(),
            "outcome": None if r.outcome is None else r.outcome.to_dict(),
            "scene": r.scene.to_dict(), "teacher_mistake": r.teacher_mistake,
            "image": None if r.image is None else {"width": r.image.width, "height": r.image.height,
                                                   "camera": r.image.camera,
                                                   "calibrated": r.image.intrinsic is not None}}


def episode_json(ep: Episode, key: str, prev: str | None, next_: str | None) -> dict[str, Any]:
    return {"key": key, "prev": prev, "next": next_, "meta": ep.meta.to_dict(),
            "rounds": [_round_json(r) for r in ep.rounds],
            "dialogue": [m.to_dict() for m in ep.dialogue], "folded": [m.to_dict() for m in ep.folded]}


class Viewer:
    """The index and the decoded-episode cache behind the server."""

    def __init__(self, root: Path | str):
        root = Path(root)
        if not root.is_dir():
            raise ConfigError(f"{root} is not a folder of episodes")
        self.index = EpisodeIndex(root)
        self._episodes: dict[str, tuple[tuple[int, int], Episode]] = {}
        self._lock = threading.Lock()

    def episode(self, key: str) -> Episode | None:
        """The episode of an index key (None: no such key); raises EpisodeFormatError for a bad file."""
        path = self.index.path(key)
        if path is None:
            return None
        st = path.stat()
        stamp = (st.st_size, st.st_mtime_ns)
        with self._lock:
            hit = self._episodes.get(key)
            if hit and hit[0] == stamp:
                return hit[1]
        ep = store.load_episode(path)
        with self._lock:
            if len(self._episodes) >= EPISODE_CACHE:
                self._episodes.pop(next(iter(self._episodes)))
            self._episodes[key] = (stamp, ep)
        return ep

    def listing(self) -> dict[str, Any]:
        rows = self.index.refresh()
        ok = [r for r in rows if not r.error]
        return {"root": str(self.index.root), "total": len(rows), "errors": len(rows) - len(ok),
                "successes": sum(r.success for r in ok), "rows": [r.to_dict() for r in rows]}


def make_server(root: Path | str, port: int = 0, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """The viewer's HTTP server over ``root`` (not started: call ``serve_forever``)."""
    viewer = Viewer(root)
    viewer.index.refresh()  # the first build, before the first request

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"
        timeout = SOCKET_TIMEOUT

        def log_message(self, *args) -> None:
            pass

        def _send(self, status: int, body: bytes, ctype: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, obj: Any, status: int = 200) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _missing(self) -> None:
            self._send(404, b"not found", "text/plain; charset=utf-8")

        def do_GET(self) -> None:
            url = urlsplit(self.path)
            q = {k: v[0] for k, v in parse_qs(url.query).items()}
            try:
                self._route(url.path, q)
            except BrokenPipeError:
                pass

        def _route(self, path: str, q: dict[str, str]) -> None:
            if path in ("/", "/index.html"):
                return self._static("list.html")
            if path == "/episode":
                return self._static("episode.html") if viewer.index.path(q.get("f", "")) else self._missing()
            if path.startswith("/static/"):
                return self._static(path[len("/static/"):])
            if path == "/api/episodes":
                return self._json(viewer.listing())
            if path in ("/api/episode", "/frame"):
                key = q.get("f", "")
                try:
                    ep = viewer.episode(key)
                except EpisodeFormatError as e:
                    return self._json({"error": str(e)}, 422)
                if ep is None:
                    return self._missing()
                if path == "/api/episode":
                    return self._json(episode_json(ep, key, *viewer.index.neighbours(key)))
                try:
                    r = ep.rounds[int(q.get("r", ""))]
                except (ValueError, IndexError):
                    return self._missing()
                if r.image is None:
                    return self._missing()
                return self._send(200, draw_jpeg(r.image, r.scene, r.action), "image/jpeg")
            return self._missing()

        def _static(self, name: str) -> None:
            if name not in STATIC:  # a fixed set of package files: no path is built from the request
                return self._missing()
            body = resources.files("rmdata.view").joinpath("static", name).read_bytes()
            self._send(200, body, f"{STATIC[name]}; charset=utf-8")

    server = ThreadingHTTPServer((host, port), Handler)
    server.daemon_threads = True
    server.viewer = viewer  # type: ignore[attr-defined]
    return server


def serve(root: Path | str, port: int = 8000, open_browser: bool = False) -> None:
    """Serve until Ctrl-C, printing the address."""
    server = make_server(root, port)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    rows = server.viewer.index.refresh()  # type: ignore[attr-defined]
    print(f"rmdata view: {len(rows)} episode file(s) under {root} at {url} (Ctrl-C stops)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


__all__ = ["Viewer", "episode_json", "make_server", "serve"]
