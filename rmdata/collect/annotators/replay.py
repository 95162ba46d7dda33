"""The replay annotator: hints from a file, round by round (and per seed if wanted)."""

from __future__ import annotations

import json
from pathlib import Path

from rmdata.collect.annotators.base import RoundContext
from rmdata.errors import ConfigError


class ReplayAnnotator:
    """Feeds scripted hints, round by round, from a file — for tests, demos and re-running a session.

    File forms: a ``.txt`` file with one hint per line (a blank line = no hint for that round), used for every
    episode; or a ``.json`` file holding either a list (per round, null = no hint) or
    ``{"default": [...], "by_seed": {"3": [...]}}`` for per-episode hints.
    """

    name = "replay"

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.default, self.by_seed = _load_hints(self.path)
        self._current = self.default

    def begin_episode(self, episode_seed: int) -> None:
        self._current = self.by_seed.get(int(episode_seed), self.default)

    def identity(self) -> dict:
        return {"name": "replay", "hints": self.path.name}

    def hint(self, ctx: RoundContext) -> str | None:
        if ctx.outcome is not None and ctx.outcome.success:
            return None
        i = ctx.round_index
        return self._current[i] if i < len(self._current) else None


def _load_hints(path: Path) -> tuple[list[str | None], dict[int, list[str | None]]]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read the hints file {path}: {e.strerror or e}") from None

    def clean(items, where: str) -> list[str | None]:
        if not isinstance(items, list) or not all(x is None or isinstance(x, str) for x in items):
            raise ConfigError(f"{path}: {where} must be a list of hints (strings or null)")
        return [x.strip() or None if isinstance(x, str) else None for x in items]

    if path.suffix.lower() != ".json":
        return [line.strip() or None for line in text.splitlines()], {}
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path} is not valid JSON: {e.msg} (line {e.lineno})") from None
    if isinstance(data, list):
        return clean(data, "the file"), {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a list of hints or an object with 'default' / 'by_seed'")
    by_seed = {}
    for k, v in (data.get("by_seed") or {}).items():
        try:
            by_seed[int(k)] = clean(v, f"by_seed[{k!r}]")
        except ValueError:
            raise ConfigError(f"{path}: by_seed keys must be episode seeds (integers), not {k!r}") from None
    return clean(data.get("default", []), "'default'"), by_seed
