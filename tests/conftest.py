"""Test-session set-up shared by every test module: the tiers (markers), the SAPIEN renderer kept alive, and the
tiny Qwen2.5-VL checkpoint built once."""

from __future__ import annotations

import gc
import hashlib
import signal
from pathlib import Path

import pytest

# A test run started in the background by a non-interactive shell (as CI runners may) inherits SIGINT as ignored,
# and Python then leaves it ignored; the Ctrl-C tests need it delivered, here and in the processes they start
# (an exec'd child keeps an ignored signal ignored, but not a handled one).
signal.signal(signal.SIGINT, signal.default_int_handler)

# What makes a test slow, each declared in pyproject.toml; `pytest -m "not slow"` is the fast tier.
SLOW_KINDS = ("sim", "model", "proc", "browser")


def pytest_collection_modifyitems(config, items):
    # Derived, never written by hand: a new sim/model/proc/browser test cannot forget to leave the fast tier.
    for item in items:
        if any(item.get_closest_marker(kind) for kind in SLOW_KINDS):
            item.add_marker(pytest.mark.slow)


_renderer_keeper: list = []  # [the kept env] once made, [None] if it could not be
_last_module: list = [None]


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    # A full garbage collection walks every tracked object: with torch, the simulators, transformers and the rest
    # loaded that is 0.3-0.4 s, and ManiSkill runs one at every env's creation and close (gc.collect in its
    # _clear), on top of Python's own: 221 full collections, 77 s of a 347 s run. So at each new test module, once
    # the previous module's fixtures are gone (and before this module's are made), collect what is garbage and
    # freeze what is left: later collections walk only the objects made since. Frozen objects are still freed by
    # their reference counts; only a cycle among them that dies later is never collected (memory, not behaviour).
    module = getattr(item, "module", None)
    if module is not _last_module[0]:
        _last_module[0] = module
        gc.collect()
        gc.freeze()
    _keep_a_renderer(item)


def _keep_a_renderer(item):
    # When no ManiSkill env object is referenced any more, SAPIEN's renderer is torn down, and the next env starts it
    # from nothing: 3.5 s for its first picture instead of 0.5 s (measured in a plain script, with or without
    # MuJoCo before it; about 40 envs a run). So before the first simulator test one small env is made, closed, and
    # kept referenced for the session. It costs what the first ManiSkill env of the run would have cost anyway.
    if not _renderer_keeper and item.get_closest_marker("sim"):
        from rmdata.sim.tasks import get_task

        try:
            sim = get_task("stack_cube").make(image_size=32)
        except Exception:  # no renderer here: the simulator tests themselves say so, each with its own error
            _renderer_keeper.append(None)
            return
        sim.close()
        _renderer_keeper.append(sim)


def _digest(folder: Path) -> dict[str, str]:
    return {str(f.relative_to(folder)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(folder.rglob("*")) if f.is_file()}


@pytest.fixture(scope="session")
def tiny_qwen(tmp_path_factory) -> Path:
    """The tiny random Qwen2.5-VL checkpoint (rmdata.testing.tiny_qwen), built once for the session: the teacher,
    the SFT export, SFT and GRPO all read it. Read-only by contract: at the end it must be byte for byte as built,
    so a test that wrote into it (and so changed what later tests see) fails the run."""
    from rmdata.testing.tiny_qwen import build_tiny_qwen25vl

    folder = build_tiny_qwen25vl(tmp_path_factory.mktemp("models") / "tiny-qwen25vl")
    built = _digest(folder)
    yield folder
    assert _digest(folder) == built, "a test changed the shared tiny checkpoint: copy it first"
