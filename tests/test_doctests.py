"""Every example in rmdata's docstrings runs and shows what it says. The modules are found by their source text
(no import at collection: some pull in a simulator or torch), one test each."""

from __future__ import annotations

import doctest
import importlib
import io
import re
from contextlib import redirect_stdout
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "rmdata"
PROMPT = re.compile(r"^\s*>>> ", re.M)


def _modules() -> dict[str, int]:
    """module name -> how many examples (``>>>`` lines) its source holds."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if n := len(PROMPT.findall(path.read_text(encoding="utf-8"))):
            parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = n
    return found


MODULES = _modules()


def test_the_modules_with_examples_are_found():
    # The scan itself: a regex that stopped matching would leave nothing to run, and every test below would vanish.
    assert len(MODULES) >= 11 and sum(MODULES.values()) >= 19, MODULES
    assert "rmdata.collect.collector" in MODULES


@pytest.mark.parametrize("name", sorted(MODULES))
def test_the_docstring_examples_hold(name):
    module = importlib.import_module(name)
    report = io.StringIO()
    with redirect_stdout(report):  # doctest writes each failure, with what it got, to stdout
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, report.getvalue()
    # Every example the source holds ran: none sits where doctest does not look (a comment, a nested function).
    assert result.attempted == MODULES[name], (result.attempted, MODULES[name])
