"""The Representation seam: the axis representation (the paper's, unchanged) and its Table-4 ablation, Euler angles.

Expected values come from constructions independent of the code under test: scipy's extrinsic "xyz" Euler angles,
elementary rotations written out by hand, texts spelled out by hand, and the axis representation's own renderers and
parsers (rmdata.dialogue.prompt, rmdata.dialogue.action), which the Euler text must agree with on every pose.
"""

from __future__ import annotations

import doctest
import math
from importlib import resources

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import rmdata.dialogue.representation as rep_module
from rmdata.dialogue.action import action_lists, parse_action
from rmdata.dialogue.prompt import (
    BASE_PROMPT,
    first_prompt,
    parse_scene_text,
    render_scene,
    round_prompt,
    scene_line_spans,
)
from rmdata.dialogue.representation import (
    AXIS,
    BASE_PROMPT_EULER,
    EULER,
    EULER_FORMAT_HINT,
    REPRESENTATIONS,
    convert_text,
    get_representation,
    gripper_axes,
    gripper_matrix,
    matrix_to_rpy,
    part_axes,
    part_matrix,
    rpy_to_matrix,
    to_euler_text,
)
from rmdata.errors import ActionParseError, ConfigError, RepresentationError
from rmdata.records import GoalPose, GripperPose, Part, SceneInfo
from rmdata.scene.pose import angle_between_deg, direction_angle_deg, frame_from_axes

# Each of the three printed angles is off by at most 0.05°, and a rotation composed of three factors is off by at most
# the sum of its factors' errors (the angle between rotations is bi-invariant): 0.15° for any axis of the pose.
EULER_TEXT_TOL_DEG = 0.15 + 1e-9


def _rot(seed):
    return Rotation.random(random_state=seed).as_matrix()


def _random_scene(rng, n_parts):
    parts = []
    for k in range(n_parts):
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        l, n = R[:, 0], R[:, 2]
        parts.append(Part(f"part {k}", rng.uniform(-0.5, 0.5, 3), rng.uniform(0.01, 0.3, 3), l, n, np.cross(l, n)))
    l, b = gripper_axes(Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix())
    return SceneInfo(tuple(parts), GripperPose(rng.uniform(-0.5, 0.5, 3), l, b, closed=bool(rng.integers(2))))


def _scene():
    # Axes exact in 3 decimals (0.6/0.8), so that an axis table converts to exactly the Euler table of the records.
    red = Part("red cube", [0.1234, -0.0456, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    can = Part("coke can", [0.3, 0.2, 0.06], [0.12, 0.066, 0.066], [0, 0, 1], [0.6, 0.8, 0], [-0.8, 0.6, 0])
    return SceneInfo((red, can), GripperPose([0.0, 0.0, 0.3], [0, 0, -1], [0, 1, 0]))


# --------------------------------------------------------------------------------------------------------------------
# The conversions: rotation matrix <-> roll, pitch, yaw

def test_rpy_is_extrinsic_xyz():
    rng = np.random.default_rng(0)
    for r, p, y in rng.uniform([-180, -90, -180], [180, 90, 180], (50, 3)):
        want = Rotation.from_euler("xyz", [r, p, y], degrees=True).as_matrix()  # lower case: extrinsic
        np.testing.assert_allclose(rpy_to_matrix([r, p, y]), want, atol=1e-14)
    a = math.radians(30)
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_to_matrix([0, 0, 30]), rz, atol=1e-15)  # yaw turns +x toward +y


def test_matrix_rpy_matrix_round_trip_on_1000_rotations():
    Rs = Rotation.random(1000, random_state=7).as_matrix()
    err = max(np.abs(rpy_to_matrix(matrix_to_rpy(R)) - R).max() for R in Rs)
    assert err < 1e-9
    for R in Rs[:200]:
        r, p, y = matrix_to_rpy(R)
        assert -180 < r <= 180 and -90 <= p <= 90 and -180 < y <= 180
        np.testing.assert_allclose(Rotation.from_matrix(R).as_euler("xyz", degrees=True), [r, p, y], atol=1e-9)


@pytest.mark.parametrize("pitch", [90.0, -90.0])
def test_gimbal_lock_roll_is_zero_and_yaw_takes_the_rest(pitch):
    rng = np.random.default_rng(1)
    for roll, yaw in rng.uniform(-180, 180, (200, 2)):
        R = rpy_to_matrix([roll, pitch, yaw])
        r, p, y = matrix_to_rpy(R)
        assert r == 0.0 and p == pitch
        rest = yaw - roll if pitch > 0 else yaw + roll  # what the locked matrix still determines
        assert abs((y - rest + 180) % 360 - 180) < 1e-9
        assert np.abs(rpy_to_matrix([r, p, y]) - R).max() < 1e-9


@pytest.mark.parametrize("off_deg", [1e-3, 1e-6, 1e-8, 1e-10, 1e-12])
def test_near_the_lock_still_round_trips(off_deg):
    rng = np.random.default_rng(2)
    for sign in (1, -1):
        for roll, yaw in rng.uniform(-180, 180, (50, 2)):
            R = rpy_to_matrix([roll, sign * (90 - off_deg), yaw])
            assert np.abs(rpy_to_matrix(matrix_to_rpy(R)) - R).max() < 1e-9


def test_half_turns_read_180_never_minus_180():
    assert matrix_to_rpy(np.diag([1.0, -1.0, -1.0])).tolist() == [180.0, 0.0, 0.0]
    assert matrix_to_rpy(np.diag([-1.0, -1.0, 1.0])).tolist() == [0.0, 0.0, 180.0]


@pytest.mark.parametrize("bad", [np.eye(3) * 2, np.diag([1.0, 1.0, -1.0]), np.full((3, 3), np.nan), np.eye(2)])
def test_matrix_to_rpy_refuses_what_is_no_rotation(bad):
    with pytest.raises(RepresentationError, match="not a rotation"):
        matrix_to_rpy(bad)


def test_gripper_frame_is_frame_from_axes():
    for seed in range(20):
        R = _rot(seed)
        l, b = R[:, 2], R[:, 1]
        np.testing.assert_allclose(gripper_matrix(l, b), frame_from_axes(l, b), atol=1e-15)
        np.testing.assert_allclose(gripper_matrix(l, b), R, atol=1e-12)
        gl, gb = gripper_axes(R)
        np.testing.assert_allclose(gl, l)
        np.testing.assert_allclose(gb, b)
    # a Panda pointing down with its fingers opening along world y, and pointing forward (the lock)
    np.testing.assert_allclose(matrix_to_rpy(gripper_matrix([0, 0, -1], [0, 1, 0])), [180, 0, 180], atol=1e-12)
    np.testing.assert_allclose(matrix_to_rpy(gripper_matrix([1, 0, 0], [0, 1, 0])), [0, 90, 0], atol=1e-12)


def test_part_frame_is_right_handed_and_resting_parts_read_yaw_only():
    for seed in range(20):
        R = _rot(100 + seed)
        l, n = R[:, 0], R[:, 2]
        P = part_matrix(l, n, np.cross(l, n))
        assert abs(np.linalg.det(P) - 1) < 1e-12
        back = part_axes(P)
        for got, want in zip(back, (l, n, np.cross(l, n)), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-12)
    for yaw in (0.0, 30.0, -135.0, 180.0):
        l = [math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0]
        np.testing.assert_allclose(matrix_to_rpy(part_matrix(l, [0, 0, 1])), [0, 0, yaw], atol=1e-12)
    # a part standing on end (a standing can) is at the lock
    assert matrix_to_rpy(part_matrix([0, 0, 1], [1, 0, 0]))[:2].tolist() == [0.0, -90.0]


@pytest.mark.parametrize("l, n, b, match", [
    ([0, 0, 0], [0, 0, 1], None, "zero length"),
    ([1, 0, 0], [1, 0.01, 0], None, "not perpendicular"),
    ([1, 0, 0], [0, 0, 1], [0, 1, 0], "not longitudinal x normal"),  # a left-handed frame
])
def test_part_matrix_refuses_axes_that_make_no_rotation(l, n, b, match):
    with pytest.raises(RepresentationError, match=match):
        part_matrix(l, n, b)


def test_the_euler_prompt_grasp_rule_is_the_axis_rule():
    # "roll 180, pitch 0" points down; "the gripper's yaw matches the object's yaw" puts the fingers across a resting
    # part's longitudinal axis: the axis prompt's rule, for every yaw.
    for yaw in np.linspace(-180, 180, 25):
        l, b = gripper_axes(rpy_to_matrix([180, 0, yaw]))
        np.testing.assert_allclose(l, [0, 0, -1], atol=1e-12)
        for part_yaw in (yaw, yaw + 180):
            part_l, _, _ = part_axes(rpy_to_matrix([0, 0, part_yaw]))
            assert abs(float(b @ part_l)) < 1e-12


# --------------------------------------------------------------------------------------------------------------------
# The registry and the axis member: today's text, byte for byte

def test_registry():
    assert REPRESENTATIONS == {"axis": AXIS, "euler": EULER}
    assert get_representation("axis") is AXIS and get_representation("euler") is EULER
    with pytest.raises(ConfigError, match=r"unknown representation 'quaternion'; known representations: axis, euler"):
        get_representation("quaternion")


@pytest.mark.parametrize("seed", range(5))
def test_axis_member_is_todays_text(seed):
    scene = _random_scene(np.random.default_rng(seed), 1 + seed)
    assert AXIS.base_prompt is BASE_PROMPT
    assert AXIS.render_scene(scene) == render_scene(scene)
    assert AXIS.first_prompt(scene, "lift the peg") == first_prompt(scene, "lift the peg")
    assert AXIS.round_prompt(scene, "It missed.", "Go lower.") == round_prompt(scene, "It missed.", "Go lower.")
    assert AXIS.round_prompt(scene) == round_prompt(scene)
    assert AXIS.parse_scene_text is parse_scene_text and AXIS.parse_action is parse_action


def test_axis_format_action_is_the_oracles_action_line():
    from rmdata.collect.teachers.geometry import action_line

    for seed in range(20):
        R = _rot(200 + seed)
        goal = GoalPose([0.1234, -0.0456, 0.3], R[:, 2], R[:, 1], seed % 2)
        assert AXIS.format_action(goal) == action_line(goal.position, goal.longitudinal, goal.binormal, goal.gripper)
        back = parse_action(AXIS.format_action(goal))
        assert direction_angle_deg(back.longitudinal, goal.longitudinal) < 0.1


# --------------------------------------------------------------------------------------------------------------------
# The Euler member: its prompt, its scene table, its ACTION

def test_euler_prompt_changes_only_the_axis_sentences():
    packaged = resources.files("rmdata.dialogue").joinpath("base_prompt_euler.txt").read_text(encoding="utf-8")
    assert BASE_PROMPT_EULER == packaged
    assert EULER.base_prompt is BASE_PROMPT_EULER and "reconstruction" in EULER.prompt_source
    assert BASE_PROMPT_EULER.count("{}") == 3 and "\r" not in BASE_PROMPT_EULER
    a, e = BASE_PROMPT.split("\n"), BASE_PROMPT_EULER.split("\n")
    assert len(a) == len(e)
    changed = [(x, y) for x, y in zip(a, e, strict=True) if x != y]
    assert len(changed) == 3
    for x, y in changed:
        assert "longitudinal" in x and not any(w in y for w in ("longitudinal", "binormal", "lateral"))
        # within a changed line, only its axis sentences changed: the rest of the line is the paper's
        kept = [s for s in x.split(". ") if not any(w in s for w in ("longitudinal", "binormal", "lateral"))]
        assert all(s in y for s in kept)
    assert "It is in the shape of 7: np.array([gripper x location, gripper y location, gripper z location, gripper " \
           "roll, gripper pitch, gripper yaw" in BASE_PROMPT_EULER
    assert "the gripper roll should be 180 and its pitch 0 (pointing downwards)." in BASE_PROMPT_EULER


def test_euler_scene_exact_text():
    assert EULER.render_scene(_scene()) == (
        "gripper: position [0.000, 0.000, 0.300]; orientation (roll, pitch, yaw) [180.0, 0.0, 180.0] deg; state open\n"
        "red cube: center [0.123, -0.046, 0.020]; size (l, w, h) [0.040, 0.040, 0.040]; "
        "orientation (roll, pitch, yaw) [0.0, 0.0, 0.0] deg\n"
        "coke can: center [0.300, 0.200, 0.060]; size (l, w, h) [0.120, 0.066, 0.066]; "
        "orientation (roll, pitch, yaw) [0.0, -90.0, -126.9] deg"  # standing: the lock, yaw = atan2(-0.6, -0.8)
    )
    closed = GripperPose([0.1, 0.2, 0.05], [0, 0, -1], [1, 0, 0], closed=True)
    assert EULER.render_gripper(closed).endswith("[180.0, 0.0, 90.0] deg; state closed")


def _assert_pose_close(got, want, tol_deg):
    for f in ("longitudinal", "normal", "binormal"):
        if hasattr(want, f):
            assert direction_angle_deg(getattr(got, f), getattr(want, f)) <= tol_deg, f


@pytest.mark.parametrize("seed", range(10))
def test_euler_scene_round_trip(seed):
    scene = _random_scene(np.random.default_rng(seed), 1 + seed % 5)
    text = EULER.render_scene(scene)
    back = EULER.parse_scene_text(text)
    assert back.gripper.closed == scene.gripper.closed
    np.testing.assert_allclose(back.gripper.position, np.round(scene.gripper.position, 3), atol=1e-12)
    _assert_pose_close(back.gripper, scene.gripper, EULER_TEXT_TOL_DEG)
    assert [p.name for p in back.parts] == [p.name for p in scene.parts]
    for p, q in zip(scene.parts, back.parts, strict=True):
        np.testing.assert_allclose(q.center, np.round(p.center, 3), atol=1e-12)
        np.testing.assert_allclose(q.size, np.round(p.size, 3), atol=1e-12)
        _assert_pose_close(q, p, EULER_TEXT_TOL_DEG)
        np.testing.assert_allclose(q.binormal, np.cross(q.longitudinal, q.normal), atol=1e-12)
    assert EULER.render_scene(back) == text  # stable: what was read back is written the same way
    # the prompts carry it, and the last block is the one read back
    later = _random_scene(np.random.default_rng(100 + seed), 2)
    dialogue = EULER.first_prompt(scene, "lift it") + "\n\nanswer\n\n" + EULER.round_prompt(later, hint="Go.")
    assert EULER.render_scene(EULER.parse_scene_text(dialogue)) == EULER.render_scene(later)
    assert EULER.parse_scene_text(BASE_PROMPT_EULER) is None and parse_scene_text(text) is None


def test_text_at_the_lock_is_written_the_locks_way():
    # pitch 89.97° prints as 90.0: the roll is then 0 as the lock's rule has it, so the text is stable
    R = rpy_to_matrix([30.0, 89.97, 50.0])
    g = GripperPose([0, 0, 0.2], R[:, 2], R[:, 1])
    line = EULER.render_gripper(g)
    assert "(roll, pitch, yaw) [0.0, 90.0, 20.0] deg" in line
    back = EULER.parse_scene_text(line).gripper
    assert angle_between_deg(gripper_matrix(back.longitudinal, back.binormal), R) < 0.1
    assert EULER.render_gripper(back) == line


GOOD_EULER = [
    ("plain", "ACTION: np.array([0.12, -0.05, 0.2, 180, 0, 90, 1])"),
    ("bare list in answer", "<answer>ACTION: [0.12, -0.05, 0.2, 180.0, 0.0, 90.0, 1]</answer>"),
    ("numpy print style", "ACTION: np.array([0.12 -0.05 0.2 180. 0. 90. 1.])"),
    ("fenced on the next line", "**ACTION:**\n```python\nnp.array([0.12, -0.05, 0.2, -180, 0, 90, 1])\n```"),
    ("restated: the last wins", "ACTION: np.array([9, 9, 9, 0, 0, 0, 0])\nACTION: np.array([0.12, -0.05, 0.2, "
                                "180, 0, 90, 1])"),
]


@pytest.mark.parametrize("name, text", GOOD_EULER, ids=[g[0] for g in GOOD_EULER])
def test_euler_action_parses_to_the_same_goal_pose(name, text):
    goal = EULER.parse_action(text)
    np.testing.assert_allclose(goal.position, [0.12, -0.05, 0.2], atol=0)
    np.testing.assert_allclose(goal.longitudinal, [0, 0, -1], atol=1e-12)  # roll 180: pointing down
    np.testing.assert_allclose(goal.binormal, [1, 0, 0], atol=1e-12)  # yaw 90: fingers open along x
    assert goal.gripper == 1 and goal.corrections == ()
    axis = parse_action("ACTION: np.array([0.12, -0.05, 0.2, 0, 0, -1, 1, 0, 0, 1])")
    np.testing.assert_allclose(goal.as_array(), axis.as_array(), atol=1e-12)


BAD_EULER = [
    ("ten numbers", "ACTION: np.array([0.1, 0, 0.2, 0, 0, -1, 0, 1, 0, 0])", "has 10 numbers; it needs exactly 7"),
    ("no ACTION", "I would move down.", "no line starting with 'ACTION:'"),
    ("word in list", "ACTION: np.array([0.1, 0, 0.2, 180, 0, yaw, 0])", "element 6 is not a plain number: 'yaw'"),
    ("gripper half", "ACTION: np.array([0.1, 0, 0.2, 180, 0, 90, 0.5])", "gripper\\) is 0.5"),
    ("angle beyond a turn", "ACTION: np.array([0.1, 0, 0.2, 180, 0, 720, 0])", "the gripper yaw is 720"),
    ("nan", "ACTION: np.array([0.1, 0, 0.2, nan, 0, 90, 0])", "element 4 is nan"),
    ("code after", "ACTION: np.array([0.1, 0, 0.2, 180, 0, 90, 0]) + f()", "goes on after the list"),
    ("nested", "ACTION: np.array([0.1, 0, 0.2, [180, 0, 90], 0])", "flat: 7 numbers"),
]


@pytest.mark.parametrize("name, text, match", BAD_EULER, ids=[b[0] for b in BAD_EULER])
def test_euler_action_errors_say_what_is_wrong(name, text, match):
    with pytest.raises(ActionParseError, match=match) as e:
        EULER.parse_action(text)
    if "ACTION: np.array([x, y, z" in str(e.value):
        assert EULER_FORMAT_HINT in str(e.value) and "lx, ly, lz" not in str(e.value)


def test_out_of_range_angles_are_still_the_rotation_they_name():
    a = EULER.parse_action("ACTION: np.array([0, 0, 0.2, 180, 0, 270, 0])")
    b = EULER.parse_action("ACTION: np.array([0, 0, 0.2, -180, 0, -90, 0])")
    np.testing.assert_allclose(a.as_array(), b.as_array(), atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_euler_format_action_round_trip(seed):
    R = _rot(300 + seed)
    goal = GoalPose([0.1234, -0.0456, 0.3], R[:, 2], R[:, 1], seed % 2)
    line = EULER.format_action(goal)
    assert line.startswith("ACTION: np.array([0.123, -0.046, 0.300, ") and line.endswith(f", {seed % 2}])")
    assert len(action_lists(line, count=7)[0].values) == 7
    back = EULER.parse_action(line)
    assert angle_between_deg(gripper_matrix(back.longitudinal, back.binormal), R) <= EULER_TEXT_TOL_DEG


# --------------------------------------------------------------------------------------------------------------------
# Dataset conversion: to_euler_text

def _answer(goal_line, prose="The cube is at [0.123, -0.046, 0.020]; longitudinal axis [1, 0, 0]."):
    return f"<think>{prose}</think>\n<answer>\n{goal_line}\n</answer>"


def test_a_first_prompt_converts_to_the_euler_first_prompt():
    scene, task = _scene(), "lift the coke can"
    assert to_euler_text(first_prompt(scene, task)) == EULER.first_prompt(scene, task)
    later = round_prompt(scene, "It missed.", "Lower.")
    assert to_euler_text(later) == EULER.round_prompt(scene, "It missed.", "Lower.")
    assert to_euler_text(BASE_PROMPT) == BASE_PROMPT_EULER


@pytest.mark.parametrize("seed", range(20))
def test_an_euler_rewrite_parses_back_to_the_same_goal_pose(seed):
    rng = np.random.default_rng(seed)
    R = _rot(400 + seed) if seed % 4 else gripper_matrix([1, 0, 0], [0, 1, 0])  # every 4th: the lock
    l, b = np.round(R[:, 2], 3), np.round(R[:, 1], 3)  # as a model or the oracle writes them
    pos = np.round(rng.uniform(-0.5, 0.5, 3), 3)
    g = int(rng.integers(2))
    line = "ACTION: np.array([" + ", ".join(f"{x:g}" for x in [*pos, *l, *b]) + f", {g}])"
    text = _answer(line)
    want = parse_action(text)
    out = to_euler_text(text)
    got = EULER.parse_action(out)
    np.testing.assert_array_equal(got.position, want.position)  # written as they were: exact
    assert got.gripper == want.gripper
    assert angle_between_deg(gripper_matrix(got.longitudinal, got.binormal),
                             gripper_matrix(want.longitudinal, want.binormal)) <= EULER_TEXT_TOL_DEG
    # nothing but the list changed: the reasoning's numbers (axes included) are the prose's business
    head = "ACTION: np.array(["
    assert out.split(head)[0] == text.split(head)[0] and out.endswith("])\n</answer>")
    assert to_euler_text(out) == out  # idempotent


@pytest.mark.parametrize("seed", range(10))
def test_converted_scene_tables_parse_back_to_the_same_poses(seed):
    scene = _random_scene(np.random.default_rng(50 + seed), 1 + seed % 4)
    text = first_prompt(scene, "stack them") + "\n\n" + _answer(AXIS.format_action(GoalPose([0, 0, 0.2], [0, 0, -1],
                                                                                              [0, 1, 0], 0)))
    axis_scene = parse_scene_text(text)
    euler_scene = EULER.parse_scene_text(to_euler_text(text))
    # The axis table's 3-decimal axes are themselves up to ~0.1° from perpendicular: the Euler line holds the
    # orthonormal frame nearest to them, then rounds its angles.
    tol = EULER_TEXT_TOL_DEG + 0.1
    assert euler_scene.gripper.closed == axis_scene.gripper.closed
    np.testing.assert_array_equal(euler_scene.gripper.position, axis_scene.gripper.position)
    _assert_pose_close(euler_scene.gripper, axis_scene.gripper, tol)
    for p, q in zip(axis_scene.parts, euler_scene.parts, strict=True):
        assert p.name == q.name
        np.testing.assert_array_equal(q.center, p.center)
        np.testing.assert_array_equal(q.size, p.size)
        _assert_pose_close(q, p, tol)


def test_a_whole_dialogue_converts_and_back():
    scene = _scene()
    goal = GoalPose([0.3, 0.2, 0.15], [0, 0, -1], [0.8, -0.6, 0], 0)
    text = "\n\n".join([first_prompt(scene, "lift the coke can"), _answer(AXIS.format_action(goal), "Over it."),
                        round_prompt(scene, "The last move did not reach its target.", "Go higher."),
                        _answer(AXIS.format_action(goal), "Higher.")])
    out = to_euler_text(text)
    assert "longitudinal axis [" not in out and "lx, ly, lz" not in out
    assert out.count("orientation (roll, pitch, yaw) [") == 6 and out.count("ACTION: np.array([") == 2
    assert [len(a.values) for a in action_lists(out, count=7)] == [7, 7]
    got = EULER.parse_action(out)
    assert got.gripper == 0 and got.position.tolist() == [0.3, 0.2, 0.15]
    assert direction_angle_deg(got.binormal, goal.binormal) <= EULER_TEXT_TOL_DEG  # yaw 53.1: atan2(0.8, 0.6) rounded
    back = convert_text(out, EULER, AXIS)
    assert [s[2].name if isinstance(s[2], Part) else "gripper" for s in scene_line_spans(back)] == \
           ["gripper", "red cube", "coke can"] * 2
    np.testing.assert_allclose(parse_action(back).as_array(), goal.as_array(), atol=1e-3)
    assert BASE_PROMPT.split("{}")[-1] in back


def test_unreadable_actions_are_left_as_written_or_refused_when_strict():
    text = _answer("ACTION: np.array([0.1, 0, 0.2, 0, 0, -1])") + "\n" + _answer("ACTION: [0.1, 0, 0.2, 0, 0, -1, "
                                                                               "0, 1, 0, 0]")
    out = to_euler_text(text)
    assert "ACTION: np.array([0.1, 0, 0.2, 0, 0, -1])" in out  # six numbers: a malformed answer stays malformed
    assert "ACTION: [0.1, 0, 0.2, 180.0, 0.0, 180.0, 0]" in out
    with pytest.raises(ActionParseError, match="has 6 numbers; it needs exactly 10"):
        to_euler_text(text, strict=True)
    bad_line = ("red cube: center [0.100, 0.000, 0.020]; size (l, w, h) [0.040, 0.040, 0.040]; longitudinal axis "
                "[1.000, 0.000, 0.000]; normal axis [1.000, 0.000, 0.000]; binormal axis [0.000, 0.000, 0.000]")
    assert to_euler_text(bad_line) == bad_line
    with pytest.raises(RepresentationError, match="in the scene line 'red cube"):
        to_euler_text(bad_line, strict=True)


def test_the_format_hint_of_feedback_is_converted():
    from rmdata.dialogue.action import FORMAT_HINT

    assert to_euler_text(f"Your answer could not be used. {FORMAT_HINT}") == \
           f"Your answer could not be used. {EULER_FORMAT_HINT}"


def test_module_doctests():
    assert doctest.testmod(rep_module, raise_on_error=False).failed == 0
