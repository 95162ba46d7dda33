"""The base prompt (the paper's text) and the scene-information text: render, fill, parse back."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import rmdata
from rmdata.dialogue.prompt import (
    BASE_PROMPT,
    first_prompt,
    parse_scene_text,
    render_gripper,
    render_part,
    render_scene,
    round_prompt,
)
from rmdata.records import IMAGE_MARKER, GripperPose, Part, SceneInfo

PROMPT_FILE = Path(rmdata.__file__).parent / "dialogue" / "base_prompt.txt"

# Sentences of the ReasonManip base prompt (paper appendix). "moving left: +y coordinate", "start this line strictly
# with `ACTION:`" and "gripper opening/closing should be a standalone step." are the paper's wording as quoted in the
# project brief; the rest pin the other distinctive instructions of the file, so that an edit of it is noticed.
PAPER_SENTENCES = [
    "moving forward: +x direction",
    "moving up: +z direction",
    "moving left: +y coordinate",
    "start this line strictly with `ACTION:`",
    "gripper opening/closing should be a standalone step.",
    "For grasping table-top objects, the gripper longitudinal should be np.array([0, 0, -1]) (pointing downwards).",
    "To grasp something, the gripper's lateral axis should be perpendicular to the object's longitudinal axis.",
    "Notice that once grasped, the robot gripper is rigidly attached to the object",
    "You should pay attention to potential collision between the gripper and objects. Add proper offset if "
    "appropriate.",
    "gripper opening/close (0 for opening, 1 for closing)",
    "<think>Your thinking process here</think>",
    "<answer>Your answer here</answer>",
]


@pytest.mark.parametrize("sentence", PAPER_SENTENCES)
def test_base_prompt_holds_paper_sentence(sentence):
    assert sentence in BASE_PROMPT
    assert sentence in PROMPT_FILE.read_text(encoding="utf-8")


def test_base_prompt_is_the_packaged_file_with_three_slots_in_order():
    assert BASE_PROMPT == resources.files("rmdata.dialogue").joinpath("base_prompt.txt").read_text(encoding="utf-8")
    assert BASE_PROMPT.count("{}") == 3
    a = BASE_PROMPT.index("Scene information:{}")
    b = BASE_PROMPT.index("Scene observation:{}")
    c = BASE_PROMPT.index("The task: {}.")
    assert a < b < BASE_PROMPT.index("moving forward") < c
    assert "\r" not in BASE_PROMPT and "\t" not in BASE_PROMPT


def _scene():
    red = Part("red cube", [0.1234, -0.0456, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0], n_points=321)
    green = Part("green cube", [0.3, 0.2, 0.0199996], [0.0401, 0.04, 0.0399], [0.6, 0.8, 0.0], [0, 0, 1],
                 [0.8, -0.6, 0.0])
    grip = GripperPose([0.0, 0.0, 0.3], [0, 0, -1], [0, 1, 0], closed=False, opening=0.08)
    return SceneInfo((red, green), grip)


def test_render_scene_exact_text():
    # the documented line format, written out by hand
    assert render_scene(_scene()) == (
        "gripper: position [0.000, 0.000, 0.300]; longitudinal axis [0.000, 0.000, -1.000]; "
        "binormal axis [0.000, 1.000, 0.000]; state open\n"
        "red cube: center [0.123, -0.046, 0.020]; size (l, w, h) [0.040, 0.040, 0.040]; "
        "longitudinal axis [1.000, 0.000, 0.000]; normal axis [0.000, 0.000, 1.000]; "
        "binormal axis [0.000, -1.000, 0.000]\n"
        "green cube: center [0.300, 0.200, 0.020]; size (l, w, h) [0.040, 0.040, 0.040]; "
        "longitudinal axis [0.600, 0.800, 0.000]; normal axis [0.000, 0.000, 1.000]; "
        "binormal axis [0.800, -0.600, 0.000]"
    )


def test_render_closed_gripper():
    g = GripperPose([0.1, 0.2, 0.05], [0, 0, -1], [1, 0, 0], closed=True)
    assert render_gripper(g).endswith("; state closed")


def test_first_prompt_fills_three_slots():
    scene = _scene()
    task = "stack the red cube on top of the green cube"
    text = first_prompt(scene, task)
    assert "{}" not in text
    assert "Scene information:\n" + render_scene(scene) + "\n\nScene observation: " + IMAGE_MARKER in text
    assert f"The task: {task}." in text
    assert text.count(IMAGE_MARKER) == 1
    assert text.index("Scene information:") < text.index("Scene observation:") < text.index("The task:")
    # everything else is the base prompt, untouched
    pieces = BASE_PROMPT.split("{}")
    pos = 0
    for piece in pieces:
        k = text.index(piece, pos)
        pos = k + len(piece)
    assert text.endswith(pieces[-1])
    assert len(text) == len("".join(pieces)) + len("\n" + render_scene(scene)) + len(" " + IMAGE_MARKER) + len(task)


def test_first_prompt_with_braces_in_values():
    scene = _scene()
    weird = SceneInfo((Part("box {}", [0, 0, 0], [0.1, 0.1, 0.1], [1, 0, 0], [0, 0, 1], [0, -1, 0]),), scene.gripper)
    task = "put {} the {x} cube {}"
    text = first_prompt(weird, task)
    assert "box {}: center" in text  # the part name is kept as written
    assert "Scene observation: " + IMAGE_MARKER in text  # the image went to its slot, not into the part name
    assert f"The task: {task}." in text
    assert text.count(IMAGE_MARKER) == 1
    assert parse_scene_text(text).parts[0].name == "box {}"


def test_round_prompt_order_and_parse():
    scene = _scene()
    hint = "Move over the red cube first."
    text = round_prompt(scene, feedback="The target was unreachable.", hint=hint)
    assert text.startswith("The target was unreachable.\n\n")
    assert text.endswith("\n\n" + hint)  # the hint is the trailing text, as fold_hints needs
    assert text.count(IMAGE_MARKER) == 1 and "{}" not in text
    assert "moving forward" not in text and "The task:" not in text
    assert render_scene(parse_scene_text(text)) == render_scene(scene)
    plain = round_prompt(scene)
    assert plain.startswith("Scene information:\n") and plain.endswith("Scene observation: " + IMAGE_MARKER)


def _random_scene(rng, n_parts):
    names = ["red cube", "green cube", "blue mug handle", "drawer front", "peg", "table top"]

    def unit():
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    parts = []
    for k in range(n_parts):
        parts.append(Part(names[k], rng.uniform(-1, 1, 3), rng.uniform(0, 0.5, 3), unit(), unit(), unit()))
    grip = GripperPose(rng.uniform(-1, 1, 3), unit(), unit(), closed=bool(rng.integers(2)))
    return SceneInfo(tuple(parts), grip)


@pytest.mark.parametrize("seed", range(10))
def test_render_parse_round_trip(seed):
    rng = np.random.default_rng(seed)
    scene = _random_scene(rng, 1 + seed % 6)
    back = parse_scene_text(render_scene(scene))
    assert back is not None
    assert back.gripper.closed == scene.gripper.closed
    for f in ("position", "longitudinal", "binormal"):
        np.testing.assert_allclose(getattr(back.gripper, f), np.round(getattr(scene.gripper, f), 3), atol=1e-12)
    assert [p.name for p in back.parts] == [p.name for p in scene.parts]
    for p, q in zip(scene.parts, back.parts, strict=True):
        for f in ("center", "size", "longitudinal", "normal", "binormal"):
            np.testing.assert_allclose(getattr(q, f), np.round(getattr(p, f), 3), atol=1e-12)
            assert np.abs(getattr(q, f) - getattr(p, f)).max() <= 0.0005 + 1e-12
    # rendering what was parsed gives the same text: the format is stable
    assert render_scene(back) == render_scene(scene)


def test_parse_reads_the_last_block_and_returns_none_without_one():
    rng = np.random.default_rng(99)
    s1, s2 = _random_scene(rng, 2), _random_scene(rng, 3)
    text = first_prompt(s1, "lift the peg") + "\n\nassistant answer\n\n" + round_prompt(s2, hint="Go.")
    back = parse_scene_text(text)
    assert len(back.parts) == 3
    np.testing.assert_allclose(back.gripper.position, np.round(s2.gripper.position, 3), atol=1e-12)
    assert parse_scene_text("no scene here") is None
    assert parse_scene_text(BASE_PROMPT) is None


@pytest.mark.parametrize("value", [-0.0, -1e-9, -0.0004, -0.0004999, -1e-300])
def test_no_negative_zero_in_text(value):
    part = Part("peg", [value, value, 0.1], [0.1, 0.02, 0.02], [value, 0, 1], [1, value, 0], [0, 1, value])
    grip = GripperPose([value, 0, 0.2], [0, value, -1], [value, 1, 0])
    text = render_scene(SceneInfo((part,), grip))
    assert "-0.000" not in text
    assert "0.000" in text
    back = parse_scene_text(text)
    assert back.parts[0].center[0] == 0.0 and not np.signbit(back.parts[0].center[0])


def test_small_negative_that_rounds_away_from_zero_keeps_sign():
    part = Part("peg", [-0.0006, -0.25, 0.1], [0.1, 0.02, 0.02], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    line = render_part(part)
    assert "center [-0.001, -0.250, 0.100]" in line
