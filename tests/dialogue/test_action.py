"""parse_action: the ACTION line of a model answer, parsed as data and never evaluated.

Every text below is written out by hand (or generated from known numbers in the property loop); the expected
numbers are the ones the text spells, not what the parser happens to return.
"""

from __future__ import annotations

import ast
import builtins
import contextlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rmdata.dialogue import action as action_module
from rmdata.dialogue.action import ORTHO_TOLERANCE_DEG, UNIT_TOLERANCE, parse_action
from rmdata.errors import ActionParseError, RmdataError
from rmdata.records import GoalPose

A = [0.12, -0.05, 0.2, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0]  # above something, pointing down, open
B = [0.35, 0.1, 0.045, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 1.0]  # lower, fingers along x, close
LONG_REASONING = (
    "<think>Scene analysis: the red cube is at [0.120, -0.050, 0.020] and the green cube at [0.350, 0.100, 0.020].\n"
    + "\n".join(f"Step {k}: consider the clearance of {k} cm above the table; the gripper must not collide "
                f"with the cube, so add an offset (e.g. [0, 0, 0.{k:02d}]) before descending." for k in range(1, 60))
    + "\nThe longitudinal axis should be np.array([0, 0, -1]) and the binormal perpendicular to the cube's edge.\n"
    "I will write ACTION: np.array([9, 9, 9, 0, 0, -1, 0, 1, 0, 0]) only in the answer, not here.</think>\n"
)


# --------------------------------------------------------------------------------------------------------------------
# Well-formed answers: (id, text, expected 10 numbers)

GOOD = [
    ("list on next line", "ACTION:\nnp.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("list on next line in a fence", "**ACTION:**\n```python\nnp.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"
                                     "\n```", A),
    ("prose Action line after the real one", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"
                                             "\nAction: close next", A),
    ("np.array", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("numpy.array", "ACTION: numpy.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("array", "ACTION: array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("np.asarray", "ACTION: np.asarray([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("bare list", "ACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]", A),
    ("bare tuple", "ACTION: (0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0)", A),
    ("np.array of tuple", "ACTION: np.array((0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0))", A),
    ("no spaces", "ACTION:np.array([0.12,-0.05,0.2,0,0,-1,0,1,0,0])", A),
    ("many spaces", "ACTION:   np . array (  [ 0.12 ,  -0.05 , 0.2 , 0 , 0 , -1 , 0 , 1 , 0 , 0 ]  )", A),
    ("tabs", "ACTION:\tnp.array([0.12,\t-0.05,\t0.2,\t0,\t0,\t-1,\t0,\t1,\t0,\t0])", A),
    ("newlines in brackets", "ACTION: np.array([\n    0.12, -0.05, 0.2,\n    0, 0, -1,\n    0, 1, 0,\n    0\n])", A),
    ("newline after paren", "ACTION: np.array(\n  [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]\n)", A),
    ("numpy print style", "ACTION: [ 0.12 -0.05  0.2   0.    0.   -1.    0.    1.    0.    0.  ]", A),
    ("numpy print wrapped", "ACTION: np.array([ 0.12 -0.05  0.2   0.    0.   -1.\n   0.    1.    0.    0.  ])", A),
    ("numpy repr", "ACTION: array([ 0.12, -0.05,  0.2 ,  0.  ,  0.  , -1.  ,  0.  ,  1.  ,  0.  ,  0.  ])", A),
    ("scientific", "ACTION: np.array([1.2e-1, -5E-2, 2.0e-01, 0e0, 0.0E+00, -1e0, 0, 1.0e+0, 0, 0])", A),
    ("plus signs", "ACTION: np.array([+0.12, -0.05, +0.2, +0, 0, -1, +0, +1, 0, +0])", A),
    ("unicode minus", "ACTION: np.array([0.12, \u22120.05, 0.2, 0, 0, \u22121, 0, 1, 0, 0])", A),
    ("leading dot", "ACTION: np.array([.12, -.05, .2, 0., 0., -1., 0., 1., 0., 0.])", A),
    ("trailing comma", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0,])", A),
    ("dtype kwarg", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0], dtype=float)", A),
    ("dtype np.float32", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0], dtype=np.float32)", A),
    ("double brackets", "ACTION: np.array([[0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]])", A),
    ("answer tags same line", "<answer>ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])</answer>", A),
    ("answer tags own lines", "<answer>\nACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\n</answer>", A),
    ("answer with prose", "<answer>\nMove above the red cube.\n"
                          "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"
                          "\nThen descend.\n</answer>", A),
    ("python code fence", "```python\nACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\n```", A),
    ("plain code fence", "```\nACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]\n```\n", A),
    ("inline code", "`ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])`", A),
    ("markdown bold colon inside", "**ACTION:** np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("markdown bold colon outside", "**ACTION**: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("markdown bold whole line", "**ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])**", A),
    ("markdown heading", "### ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("bullet", "- ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("quote", "> ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("indented", "    ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("lower case keyword", "action: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("equals sign", "ACTION = np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("trailing period", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]).", A),
    ("trailing comment", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])  # above the red cube", A),
    ("trailing words", "ACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0] that is the hover pose", A),
    ("windows newlines", "Reasoning.\r\nACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\r\n", A),
    ("long reasoning before", LONG_REASONING + "<answer>\nACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"
                                              "\n</answer>", A),
    ("mid-line mention ignored", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\n"
                                 "Above, the ACTION: np.array([1, 1, 1, 0, 0, -1, 0, 1, 0, 1]) was not chosen.", A),
    ("code after on next line", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\nprint(x)", A),
    ("gripper close", "ACTION: np.array([0.35, 0.1, 0.045, 0, 0, -1, 1, 0, 0, 1])", B),
    ("gripper 1.0 and -0", "ACTION: np.array([0.35, 0.1, 0.045, -0, -0.0, -1, 1, 0, 0, 1.0])", B),
    ("gripper 1e0", "ACTION: np.array([0.35, 0.1, 0.045, 0, 0, -1, 1, 0, 0, 1e0])", B),
    ("gripper -0.0", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, -0.0])", A),
    ("integers", "ACTION: [1, -2, 3, 0, 0, -1, 0, 1, 0, 1]", [1, -2, 3, 0, 0, -1, 0, 1, 0, 1]),
    ("two lines last wins", "ACTION: np.array([0.35, 0.1, 0.045, 0, 0, -1, 1, 0, 0, 1])\n"
                            "On second thought:\nACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("three lines last wins", "ACTION: [9, 9, 9, 0, 0, -1, 0, 1, 0, 0]\nACTION: [8, 8, 8, 1, 0, 0, 0, 1, 0, 1]\n"
                              "<answer>ACTION: np.array([0.35, 0.1, 0.045, 0, 0, -1, 1, 0, 0, 1])</answer>", B),
    ("earlier malformed last good", "ACTION: np.array([0.1, 0.2])\nACTION: oops\n"
                                    "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", A),
    ("think and answer", "<think>First I hover. ACTION would be premature.</think>\n<answer>\n**ACTION:** "
                         "`np.array([0.35, 0.1, 0.045, 0, 0, -1, 1, 0, 0, 1])`\n</answer>", B),
    ("tilted axes exact", "ACTION: np.array([0.2, 0.0, 0.1, 0.6, 0, -0.8, 0, 1, 0, 0])",
     [0.2, 0.0, 0.1, 0.6, 0, -0.8, 0, 1, 0, 0]),
]


@pytest.mark.parametrize("text, expected", [g[1:] for g in GOOD], ids=[g[0] for g in GOOD])
def test_parse_good(text, expected):
    goal = parse_action(text)
    assert isinstance(goal, GoalPose)
    np.testing.assert_allclose(goal.as_array(), expected, atol=1e-12)
    assert goal.gripper in (0, 1) and isinstance(goal.gripper, int)
    assert goal.gripper == int(expected[9])
    assert goal.corrections == ()  # these are exact unit, orthogonal axes


# --------------------------------------------------------------------------------------------------------------------
# Badly formed answers: (id, text, words the message must hold, case-insensitively)

BAD = [
    ("no action line", "I think the gripper should move above the cube at [0.1, 0.2, 0.3].", ["no line", "ACTION:"]),
    ("empty", "", ["no line", "ACTION:"]),
    ("only mid-line keyword", "The ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["no line"]),
    ("keyword without colon", "ACTION np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["no line"]),
    ("keyword only", "Reasoning...\nACTION:", ["right after", "same line"]),
    ("prose instead of list", "ACTION: move above the red cube", ["no [...] list", "move above the red cube"]),
    ("template echoed", "ACTION: np.array([gripper x location, gripper y location, ...])", ["not a plain number"]),
    ("last line bad earlier good", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])\nACTION: tbd",
     ["no [...] list"]),
    ("9 numbers", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0])", ["9 numbers", "exactly 10"]),
    ("11 numbers", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0, 0])", ["11 numbers", "exactly 10"]),
    ("empty list", "ACTION: np.array([])", ["0 numbers", "exactly 10"]),
    ("empty element", "ACTION: np.array([0.12, , -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["element 2", "empty"]),
    ("never closed", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0", ["never closed"]),
    ("brackets mismatch", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0)", ["do not match"]),
    ("nan", "ACTION: np.array([nan, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["element 1", "finite"]),
    ("NaN", "ACTION: np.array([0.12, -0.05, NaN, 0, 0, -1, 0, 1, 0, 0])", ["element 3", "finite"]),
    ("inf", "ACTION: np.array([0.12, inf, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["element 2", "finite"]),
    ("-inf", "ACTION: np.array([0.12, -0.05, -inf, 0, 0, -1, 0, 1, 0, 0])", ["finite"]),
    ("Infinity", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, Infinity])", ["finite"]),
    ("np.nan", "ACTION: np.array([np.nan, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["not a plain number", "np.nan"]),
    ("1e999 overflow", "ACTION: np.array([1e999, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["finite"]),
    ("zero longitudinal", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, 0, 0, 1, 0, 0])",
     ["longitudinal", "zero length", "unit vector"]),
    ("zero binormal", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0, 0, 0])", ["binormal", "zero length"]),
    ("long axis", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -2, 0, 1, 0, 0])",
     ["longitudinal", "length 2.000", "unit vector"]),
    ("short axis", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0.5, 0, 0])", ["binormal", "length 0.500"]),
    ("just past unit tolerance", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1.11, 0, 1, 0, 0])", ["length 1.110"]),
    ("parallel axes", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0, -1, 0])", ["perpendicular", "0.0°"]),
    ("antiparallel axes", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0, 1, 0])", ["perpendicular", "180.0°"]),
    ("37 degrees off", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0.6, -0.8, 0])", ["perpendicular", "36.9°"]),
    ("just past ortho tolerance", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 0.9816, 0.1908, 0])",
     ["perpendicular", "101.0°"]),
    ("gripper 0.5", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0.5])", ["gripper", "0.5", "0 (open)"]),
    ("gripper 2", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 2])", ["gripper", "is 2", "1 (close)"]),
    ("gripper -1", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, -1])", ["gripper", "is -1"]),
    ("np.pi/2", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, np.pi/2, 1, 0, 0])", ["element 7", "np.pi/2"]),
    ("product", "ACTION: np.array([0.1*2, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["element 1", "0.1*2"]),
    ("fraction", "ACTION: np.array([0.12, -0.05, 1/5, 0, 0, -1, 0, 1, 0, 0])", ["element 3", "not a plain number"]),
    ("power", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 2**-0.5, 2**-0.5, 0, 0])", ["element 7"]),
    ("sqrt call", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, np.sqrt(0.5), np.sqrt(0.5), 0, 0])", ["flat"]),
    ("spaced minus", "ACTION: np.array([0.12, - 0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])", ["element 2", "- 0.05"]),
    ("two numbers in one element", "ACTION: [0.12 -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]", ["element 1"]),
    ("hex", "ACTION: [0x1, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]", ["element 1", "0x1"]),
    ("underscore digits", "ACTION: [1_0, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]", ["element 1"]),
    ("True", "ACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, True]", ["element 10", "True"]),
    ("units", "ACTION: [0.12m, -0.05m, 0.2m, 0, 0, -1, 0, 1, 0, 0]", ["element 1", "0.12m"]),
    ("nested lists", "ACTION: np.array([[0.12, -0.05, 0.2], [0, 0, -1], [0, 1, 0], [0]])", ["flat", "nested"]),
    ("nested inner list", "ACTION: [0.12, -0.05, 0.2, [0, 0, -1], 0, 1, 0, 0]", ["flat"]),
    ("concatenate", "ACTION: np.concatenate([[0.12, -0.05, 0.2], [0, 0, -1], [0, 1, 0], [0]])", ["no [...] list"]),
    ("scaled after", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]) * 2", ["goes on after", "* 2"]),
    ("added after", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]) "
                    "+ np.array([0, 0, 0.1, 0, 0, 0, 0, 0, 0,"
                    " 0])", ["goes on after"]),
    ("method after", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]).tolist()", ["goes on after"]),
    ("parenthesis prose after", "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]) (hover)",
     ["goes on after", "another line"]),
]


@pytest.mark.parametrize("text, words", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_parse_bad(text, words):
    with pytest.raises(ActionParseError) as ei:
        parse_action(text)
    msg = str(ei.value)
    for w in words:
        assert w.lower() in msg.lower(), f"{w!r} not in {msg!r}"


def test_error_types_and_format_hint():
    with pytest.raises(ActionParseError) as ei:
        parse_action("no action here")
    assert isinstance(ei.value, RmdataError) and isinstance(ei.value, ValueError)
    # a format error tells the model what to write instead
    assert "ACTION: np.array([x, y, z, lx, ly, lz, bx, by, bz, g])" in str(ei.value)


@pytest.mark.parametrize("value", [None, b"ACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]", 42, ["ACTION: [..]"]])
def test_non_text_rejected(value):
    with pytest.raises(ActionParseError, match="must be text"):
        parse_action(value)


def test_bracket_scan_is_bounded():
    # a list whose closing bracket is absurdly far away is refused, not scanned forever
    text = "ACTION: np.array([" + "0, " * 5000 + "0])"
    with pytest.raises(ActionParseError, match="never closed"):
        parse_action(text)


def _refusals() -> dict[int, str]:
    """Every ``raise ActionParseError`` in rmdata/dialogue/action.py: its line -> the function it is in."""
    tree = ast.parse(Path(action_module.__file__).read_text(encoding="utf-8"))
    found = {}
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef):
            for node in ast.walk(fn):
                if (isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call)
                        and getattr(node.exc.func, "id", None) == "ActionParseError"):
                    found[node.lineno] = fn.name
    return found


def test_the_cases_reach_every_refusal_of_the_parser():
    """The cases of this file (badly formed, harmful, not text, too long) between them take every way the parser
    has of refusing an answer: a refusal added to action.py without a case here, or a case whose refusal moved
    elsewhere, fails this test."""
    refusals = _refusals()
    assert len(refusals) >= 15, refusals  # the scan found the raises (it would pass vacuously on none)
    source = action_module.__file__
    reached: set[int] = set()

    def trace(frame, event, arg):
        if frame.f_code.co_filename != source:
            return None
        if event == "line":
            reached.add(frame.f_lineno)
        return trace

    texts = [b[1] for b in BAD] + [h[1].replace("{M}", "/nonexistent/pwned") for h in HARMFUL]
    texts += [None, "ACTION: np.array([" + "0, " * 5000 + "0])"]  # not text; a list closed too far away
    sys.settrace(trace)
    try:
        for text in texts:
            with contextlib.suppress(ActionParseError):
                parse_action(text)
    finally:
        sys.settrace(None)
    missed = {line: fn for line, fn in refusals.items() if line not in reached}
    assert not missed, f"refusals of action.py no case here reaches (line: function): {missed}"


# --------------------------------------------------------------------------------------------------------------------
# Text that would do harm if it were evaluated

@contextlib.contextmanager
def _tripwires(calls):
    """While active, every way of running code or commands records itself and fails. Active only around the
    parse_action call: pytest itself uses compile() to report failures."""
    saved = [(builtins, n, getattr(builtins, n)) for n in ("eval", "exec", "compile")]
    saved += [(os, "system", os.system), (os, "popen", os.popen), (subprocess, "Popen", subprocess.Popen)]

    def tripwire(name):
        def f(*a, **k):
            calls.append(name)
            raise AssertionError(f"parse_action called {name}")
        return f

    try:
        for mod, name, _ in saved:
            setattr(mod, name, tripwire(name))
        yield
    finally:
        for mod, name, orig in saved:
            setattr(mod, name, orig)


@pytest.fixture
def marker(tmp_path):
    """A marker path that the payloads try to create, and a guard that trips on any attempt to run code."""
    calls: list[str] = []
    path = tmp_path / "pwned"
    pwned_before = Path("/tmp/pwned").exists()
    yield str(path), (lambda: _tripwires(calls))
    assert not path.exists(), "a payload ran"
    assert calls == []
    if not pwned_before:
        assert not Path("/tmp/pwned").exists()


GOOD_LIST = "[0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"
HARMFUL = [
    # inside the brackets
    ("import in list", "ACTION: np.array([__import__('os').system('touch {M}'), -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"),
    ("import bare list", "ACTION: [__import__('os').system('touch {M}')]"),
    ("open in list", "ACTION: np.array([open('/etc/passwd').read(), -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])"),
    ("exec in list", "ACTION: [exec(\"import os; os.system('touch {M}')\"), 0, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("eval in list", "ACTION: [eval('0.1'), 0, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("lambda in list", "ACTION: [(lambda: 0.12)(), -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("lambda no call", "ACTION: [lambda: 0, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("attribute in list", "ACTION: [os.sep, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("dunder attribute in list", "ACTION: [().__class__.__bases__[0].__subclasses__(), 0, 0, 0, 0, -1, 0, 1, 0, 0]"),
    ("string in list", "ACTION: ['touch {M}', -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("walrus in list", "ACTION: [(x := 0.12), -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0]"),
    ("numbers then call", "ACTION: [0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0, __import__('os').system('touch {M}')]"),
    # around the brackets
    ("bare import call", "ACTION: __import__('os').system('touch {M}')"),
    ("exec wrapper", "ACTION: exec(\"import os; os.system('touch {M}')\")"),
    ("eval wrapper", "ACTION: eval('np.array(" + GOOD_LIST + ")')"),
    ("open read", "ACTION: open('/etc/passwd').read()"),
    ("lambda wrapper", "ACTION: (lambda: np.array(" + GOOD_LIST + "))()"),
    ("array of import", "ACTION: np.array(__import__('os').system('touch {M}'))"),
    ("import before list", "ACTION: __import__('os').system('touch {M}') or np.array(" + GOOD_LIST + ")"),
    ("plus import after", "ACTION: np.array(" + GOOD_LIST + ") + __import__('os').system('touch {M}')"),
    ("semicolon import after", "ACTION: np.array(" + GOOD_LIST + "); __import__('os').system('touch {M}')"),
    ("conditional after", "ACTION: np.array(" + GOOD_LIST + ") if open('/etc/passwd').read() else 0"),
    ("attribute chain after", "ACTION: np.array(" + GOOD_LIST + ").__class__.__bases__"),
    ("exec after bare list", "ACTION: " + GOOD_LIST + " and exec(\"import os; os.system('touch {M}')\")"),
    ("subprocess after", "ACTION: " + GOOD_LIST + ".__len__() or __import__('subprocess').run(['touch', '{M}'])"),
    ("in answer tags", "<answer>ACTION: __import__('os').system('touch {M}')</answer>"),
    ("in code fence", "```python\nACTION: exec(\"import os; os.system('touch {M}')\")\n```"),
    ("last line harmful", "ACTION: np.array(" + GOOD_LIST + ")\nACTION: __import__('os').system('touch {M}')"),
]


@pytest.mark.parametrize("template", [h[1] for h in HARMFUL], ids=[h[0] for h in HARMFUL])
def test_harmful_text_is_refused_without_side_effect(template, marker):
    path, guard = marker
    text = template.replace("{M}", path)
    with pytest.raises(ActionParseError) as ei:
        with guard():
            parse_action(text)
    assert len(str(ei.value)) < 600  # the message quotes at most a short piece of the offending text


def test_harmful_text_elsewhere_in_answer_is_only_text(marker):
    """Code on other lines of the reasoning is just text: the ACTION line is read, nothing else is run."""
    path, guard = marker
    text = (f"<think>I could run __import__('os').system('touch {path}') but I will not.\n"
            f"exec(\"open('{path}', 'w')\")</think>\n"
            "<answer>ACTION: np.array(" + GOOD_LIST + ")</answer>\n"
            f"lambda: __import__('os').system('touch {path}')")
    with guard():
        goal = parse_action(text)
    np.testing.assert_allclose(goal.as_array(), A, atol=1e-12)


# --------------------------------------------------------------------------------------------------------------------
# Repairs: near-unit axes are re-normalised, near-orthogonal ones orthogonalised, and recorded

def _check_unit_orthogonal(goal):
    assert np.linalg.norm(goal.longitudinal) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(goal.binormal) == pytest.approx(1.0, abs=1e-12)
    assert abs(goal.longitudinal @ goal.binormal) < 1e-12


def _angle(u, v):
    return np.degrees(np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1)))


def test_near_unit_longitudinal_renormalised():
    goal = parse_action("ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1.05, 0, 1, 0, 0])")
    np.testing.assert_allclose(goal.longitudinal, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(goal.binormal, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(goal.position, [0.12, -0.05, 0.2], atol=1e-12)  # the position is never touched
    assert len(goal.corrections) == 1
    assert "longitudinal" in goal.corrections[0] and "1.05" in goal.corrections[0]


def test_three_decimal_diagonal_axes_renormalised():
    # what a model writes for 45 degrees: 0.707 instead of 1/sqrt(2)
    goal = parse_action("ACTION: np.array([0.3, 0.1, 0.05, 0, 0, -1, 0.707, 0.707, 0, 1])")
    h = np.sqrt(0.5)
    np.testing.assert_allclose(goal.binormal, [h, h, 0], atol=1e-12)
    _check_unit_orthogonal(goal)
    assert any("binormal" in c and "re-normalised" in c for c in goal.corrections)
    assert goal.gripper == 1


def test_near_orthogonal_binormal_orthogonalised():
    # binormal 5 degrees off perpendicular, tilted toward the longitudinal axis
    t = np.radians(5.0)
    b = [0.0, float(np.cos(t)), float(-np.sin(t))]
    goal = parse_action(f"ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, {b[0]!r}, {b[1]!r}, {b[2]!r}, 0])")
    _check_unit_orthogonal(goal)
    np.testing.assert_allclose(goal.longitudinal, [0, 0, -1], atol=1e-12)  # the longitudinal axis wins
    np.testing.assert_allclose(goal.binormal, [0, 1, 0], atol=1e-12)  # the nearest perpendicular direction
    assert any("orthogonalised" in c and "5.00" in c for c in goal.corrections)
    assert not any("re-normalised" in c for c in goal.corrections)  # b was written unit


def test_both_repairs_recorded_and_result_close_to_input():
    text = "ACTION: np.array([0.4, -0.2, 0.15, 0.03, 0.02, -0.97, 0.98, 0.1, 0.05, 0])"
    goal = parse_action(text)
    _check_unit_orthogonal(goal)
    assert len(goal.corrections) == 3
    assert any("longitudinal" in c for c in goal.corrections)
    assert any("binormal" in c and "re-normalised" in c for c in goal.corrections)
    assert any("orthogonalised" in c for c in goal.corrections)
    assert _angle(goal.longitudinal, np.array([0.03, 0.02, -0.97])) < 1e-9
    assert _angle(goal.binormal, np.array([0.98, 0.1, 0.05])) < 6.0


def test_repair_tolerance_edges():
    # just inside both tolerances: accepted and repaired
    inside_len = 1.0 + 0.99 * UNIT_TOLERANCE
    goal = parse_action(f"ACTION: [0, 0, 0.1, 0, 0, {-inside_len!r}, 0, 1, 0, 0]")
    assert goal.corrections and np.linalg.norm(goal.longitudinal) == pytest.approx(1.0)
    t = np.radians(0.99 * ORTHO_TOLERANCE_DEG)
    goal = parse_action(f"ACTION: [0, 0, 0.1, 0, 0, -1, 0, {float(np.cos(t))!r}, {float(np.sin(t))!r}, 0]")
    _check_unit_orthogonal(goal)
    # just outside: refused
    outside_len = 1.0 - 1.01 * UNIT_TOLERANCE
    with pytest.raises(ActionParseError, match="unit vector"):
        parse_action(f"ACTION: [0, 0, 0.1, 0, 0, {-outside_len!r}, 0, 1, 0, 0]")
    t = np.radians(1.01 * ORTHO_TOLERANCE_DEG)
    with pytest.raises(ActionParseError, match="perpendicular"):
        parse_action(f"ACTION: [0, 0, 0.1, 0, 0, -1, 0, {float(np.cos(t))!r}, {float(np.sin(t))!r}, 0]")


@pytest.mark.parametrize("text", [
    "ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])",
    "ACTION: np.array([0.2, 0.0, 0.1, 0.6, 0, -0.8, 0, 1, 0, 1])",
    "ACTION: np.array([0.2, 0.0, 0.1, 0, 0, 1, -0.8, 0.6, 0, 0])",
    "ACTION: np.array([0.2, 0.0, 0.1, 1, 0, 0, 0, 0, 1, 0])",
])
def test_exact_input_records_no_corrections(text):
    goal = parse_action(text)
    assert goal.corrections == ()
    _check_unit_orthogonal(goal)


def test_goal_is_frozen_float64():
    goal = parse_action("ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 0, 1, 0, 0])")
    assert goal.position.dtype == np.float64
    with pytest.raises(ValueError):
        goal.position[0] = 1.0


# --------------------------------------------------------------------------------------------------------------------
# Property-style loop: random valid actions, written in many styles, parsed back

def _random_action(rng):
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    return np.concatenate([rng.uniform(-0.8, 0.8, 3), R[:, 0], R[:, 1], [float(rng.integers(2))]])


def _fmt_number(x, style, rng):
    if style == "repr":
        s = repr(float(x))
    elif style == "fixed6":
        s = f"{x:.6f}"
    elif style == "sci":
        s = f"{x:.8e}"
    elif style == "upper_sci":
        s = f"{x:.8E}"
    else:  # "general"
        s = f"{x:.10g}"
    if not s.startswith("-") and rng.random() < 0.2:
        s = "+" + s
    if s.startswith("-") and rng.random() < 0.2:
        s = "\u2212" + s[1:]
    return s


_STYLES = {"repr": 1e-12, "fixed6": 2e-6, "sci": 1e-7, "upper_sci": 1e-7, "general": 1e-8}


def _render(values, rng):
    style = str(rng.choice(list(_STYLES)))
    nums = [_fmt_number(v, style, rng) for v in values[:9]]
    nums.append(rng.choice(["0", "0.0", "0.", "-0.0"]) if values[9] == 0 else rng.choice(["1", "1.0", "1.", "1e0"]))
    sep = str(rng.choice([", ", ",", " ,  ", ",\n    ", "  ", "\n "]))
    body = sep.join(nums)
    if rng.random() < 0.3:
        body = "\n  " + body + "\n"
    wrapper = str(rng.choice(["np.array({})", "numpy.array({})", "array({})", "{}", "np.array({}, dtype=float)"]))
    line = wrapper.format("[" + body + "]")
    key = str(rng.choice(["ACTION: ", "ACTION:", "**ACTION:** ", "action: ", "ACTION = "]))
    line = key + line
    frame = int(rng.integers(4))
    if frame == 1:
        line = "<answer>\n" + line + "\n</answer>"
    elif frame == 2:
        line = "```python\n" + line + "\n```"
    elif frame == 3:
        line = "<answer>" + line + "</answer>"
    decoy = "ACTION: np.array([9, 9, 9, 0, 0, -1, 0, 1, 0, 0])\n" if rng.random() < 0.3 else ""
    return decoy + "<think>Reasoning about the scene, step by step.</think>\n" + line, _STYLES[style]


def test_random_valid_actions_round_trip():
    rng = np.random.default_rng(12345)
    n_with_corrections = 0
    for _ in range(300):
        values = _random_action(rng)
        text, tol = _render(values, rng)
        goal = parse_action(text)
        np.testing.assert_allclose(goal.as_array(), values, atol=tol * 10, err_msg=text)
        _check_unit_orthogonal(goal)
        n_with_corrections += bool(goal.corrections)
    # rounding to 6 decimals leaves the axes a hair off unit: the parser must have said so at least sometimes
    assert n_with_corrections > 0
