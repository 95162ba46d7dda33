"""The seven procedural ManiSkill3 tasks (rmdata.sim.maniskill.tasks) in the real simulator: reproducible resets, every
part in the scene table, and a goal-pose solve computed from the scene table alone, as an oracle would.

One env per task (module-scoped: the first render in a process costs seconds). Run as a script to measure solve
rates over many seeds:  python tests/sim/test_ms_suite.py [--seeds 20] [task ...]
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rmdata.collect.teachers.geometry import grasp_binormal
from rmdata.records import GoalPose, Part, SceneInfo

DOWN = np.array([0.0, 0.0, -1.0])
ABOVE = 0.08  # m over a part's top before descending onto it / while carrying
PALM = 0.03  # m: the Panda's palm is 3.4 cm above its TCP, so a tall part is grasped at most this far below its top
DRAWER_TILT = np.radians(60)  # the drawer scenes start with the hand pointing 60 degrees down at the cabinet
DRAWER_PULL = 0.20  # m: the open task asks for 0.15; the bar slips 1-2 cm in the fingers while pulling


# ------------------------------------------------------------------------------------------- scene-only recipes
def box_corners(p: Part) -> np.ndarray:
    signs = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    return p.center + (signs * p.size) @ np.stack([p.longitudinal, p.binormal, p.normal])


def top(p: Part) -> float:
    return float(box_corners(p)[:, 2].max())


def grasp_height(p: Part) -> float:
    """TCP height for a top-down grasp of a part resting on the table: half its top's height (not the centre of
    the visible points, which a camera sees from above: for a fruit that is above its equator, and closing fingers
    there squeeze it out), but no lower than 1.5 cm (the fingertips are 1.1 cm below the TCP) and no deeper than
    PALM under its top."""
    return max(0.015, top(p) / 2, top(p) - PALM)


def pick(scene: SceneInfo, name: str) -> tuple[list[GoalPose], np.ndarray, float]:
    """Above the part, down to grasp height, close, lift: the goals, the grasp binormal and the grasp height."""
    p = scene.part(name)
    b, _ = grasp_binormal(p, scene.gripper.binormal)
    z = grasp_height(p)
    above = top(p) + ABOVE
    goals = [GoalPose([*p.center[:2], above], DOWN, b, 0), GoalPose([*p.center[:2], z], DOWN, b, 0),
             GoalPose([*p.center[:2], z], DOWN, b, 1), GoalPose([*p.center[:2], above], DOWN, b, 1)]
    return goals, b, z


def place(xy, b, support_top: float, held_below: float) -> list[GoalPose]:
    """Carry over ``xy``, lower until the held part's bottom is 1 cm over ``support_top``, open, move up."""
    carry = support_top + held_below + ABOVE
    release = support_top + held_below + 0.01
    return [GoalPose([*xy, carry], DOWN, b, 1), GoalPose([*xy, release], DOWN, b, 1),
            GoalPose([*xy, release], DOWN, b, 0), GoalPose([*xy, carry], DOWN, b, 0)]


def lift_recipe(scene: SceneInfo) -> list[GoalPose]:
    goals, b, z = pick(scene, "can body")
    return goals[:3] + [GoalPose([*goals[2].position[:2], z + 0.15], DOWN, b, 1)]


def put_on_recipe(scene: SceneInfo, obj: str, support: str) -> list[GoalPose]:
    goals, b, z = pick(scene, obj)
    s = scene.part(support)
    return goals + place(s.center[:2], b, top(s), z)


def move_near_recipe(scene: SceneInfo, instruction: str) -> list[GoalPose]:
    words = instruction.split()  # "move the {object} near the {target}"
    obj, target = words[2], words[-1]
    goals, b, z = pick(scene, obj)
    # Set it down 5.2 cm from the target (inside the 7 cm of "near", clear of the ~4.5 cm at which they touch) on the
    # side where the fingers open sideways to the target, not into it; of the two, the side toward the robot.
    d = np.array([-b[1], b[0]])
    d = d if d[0] <= 0 else -d
    return goals + place(scene.part(target).center[:2] + 0.052 * d, b, 0.0, z)


def thinnest_axis(p: Part) -> tuple[np.ndarray, float]:
    k = int(np.argmin(p.size))
    return (p.longitudinal, p.binormal, p.normal)[k], float(p.size[k])


def drawer_recipe(scene: SceneInfo, opening: bool) -> list[GoalPose]:
    """Pre-grasp 10 cm back along the pointing axis, move in, close on the bar, pull out (open) or push in until the
    drawer front meets the cabinet front (close), release, back off 10 cm.

    The drawer's axis is the drawer front's thinnest axis (which of l/b/n that is depends on the box fit), signed to
    point out of the cabinet; the gripper points along it, DRAWER_TILT down, fingers closing sideways across the
    vertical bar.
    """
    h, front, cab = scene.part("drawer handle"), scene.part("drawer front"), scene.part("cabinet")
    out, thickness = thinnest_axis(front)
    out = out * [1.0, 1.0, 0.0] / np.linalg.norm(out[:2])
    if (h.center - cab.center) @ out < 0:
        out = -out
    l = -out * np.cos(DRAWER_TILT) + DOWN * np.sin(DRAWER_TILT)
    b = np.cross(out, [0.0, 0.0, 1.0])
    b = b if b @ scene.gripper.binormal >= 0 else -b
    if opening:
        move = DRAWER_PULL
    else:  # out by the gap between the back of the drawer front and the cabinet's front plane
        cab_front = max(v @ out for v in box_corners(cab))
        move = -float(front.center @ out - thickness / 2 - cab_front)
    grasp = h.center
    end = grasp + out * move
    return [GoalPose(grasp - 0.10 * l, l, b, 0), GoalPose(grasp, l, b, 0), GoalPose(grasp, l, b, 1),
            GoalPose(end, l, b, 1), GoalPose(end, l, b, 0), GoalPose(end - 0.10 * l, l, b, 0)]


def recipe(task: str, scene: SceneInfo, instruction: str) -> list[GoalPose]:
    """The goal poses that solve ``task`` from its first scene table (and, for move_near, the instruction)."""
    if task == "lift_can":
        return lift_recipe(scene)
    if task == "move_near":
        return move_near_recipe(scene, instruction)
    if task in ("open_drawer", "close_drawer"):
        return drawer_recipe(scene, opening=task == "open_drawer")
    obj, support = {"stack_cube": ("green cube", "yellow cube"), "put_carrot_on_plate": ("carrot", "plate"),
                    "put_spoon_on_towel": ("spoon handle", "towel")}[task]
    return put_on_recipe(scene, obj, support)


def solve(sim, seed: int) -> tuple[bool, list]:
    """Reset, plan every goal from the first scene table, execute them in order; success at the end."""
    scene = sim.scene(sim.reset(seed))
    outcomes = [sim.execute(g) for g in recipe(sim.task.name, scene, sim.task.instruction)]
    return sim.success(), outcomes


# ------------------------------------------------------------------------------------------------------ tests
TASK_NAMES = ["lift_can", "move_near", "stack_cube", "put_carrot_on_plate", "put_spoon_on_towel", "open_drawer",
              "close_drawer"]


@pytest.mark.proc
def test_the_suite_imports_no_simulator():
    # The task registry imports the suite at startup; `rmdata --help` must stay fast.
    code = (f"import sys, rmdata.sim.maniskill.tasks as m; assert sorted(m.SUITE_TASKS) == sorted({TASK_NAMES!r}); "
            "print([k for k in ('mani_skill', 'sapien', 'torch') if k in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_an_outline_counts_as_occluded_only_where_the_occluder_is_in_front():
    from rmdata.sim.maniskill.adapter import occluded_outline

    seg = np.zeros((40, 40), dtype=np.int32)
    depth = np.full((40, 40), 1.0)
    seg[10:20, 10:20], depth[10:20, 10:20] = 5, 0.8  # the part, 0.8 m away
    mask = seg == 5
    assert occluded_outline(mask, depth, seg, [7]) == 0.0  # only table around it
    seg[8:22, 20:24], depth[8:22, 20:24] = 7, 0.5  # an arm along its right side, in front of it
    assert 0.2 < occluded_outline(mask, depth, seg, [7]) < 0.35
    depth[8:22, 20:24] = 0.9  # the same arm behind it
    assert occluded_outline(mask, depth, seg, [7]) == 0.0


@pytest.fixture(scope="module", params=TASK_NAMES)
def sim(request):
    from rmdata.sim.maniskill.tasks import SUITE_TASKS

    s = SUITE_TASKS[request.param].make()
    yield s
    s.close()


def _positions(sim) -> dict:
    return {k: v["position"] for k, v in sim.state().items() if isinstance(v, dict) and "position" in v}


@pytest.mark.sim
def test_reset_is_reproducible_by_seed(sim):
    o1 = sim.reset(11)
    s1, i1 = _positions(sim), sim.task.instruction
    o2 = sim.reset(11)
    assert _positions(sim) == s1 and sim.task.instruction == i1
    assert np.array_equal(o1.rgb, o2.rgb) and np.array_equal(o1.depth, o2.depth)
    sim.reset(12)
    assert _positions(sim) != s1


@pytest.mark.sim
def test_every_part_is_seen_and_success_is_false_at_reset(sim):
    from rmdata.sim.maniskill.tasks import SUITE_TASKS

    entry = SUITE_TASKS[sim.task.name]
    for seed in (0, 1):
        obs = sim.reset(seed)
        scene = sim.scene(obs)
        assert [p.name for p in scene.parts] == list(entry.parts)
        for p in scene.parts:
            # seen by the camera (not the occlusion fallback), with a real box
            assert p.source in ("points", "points-occluded") and p.n_points >= 20, (p.name, p.n_points)
            assert np.all(p.size > 0.002), (p.name, p.size)
        assert not sim.success()
        state = sim.state()
        assert state["main_part"] in entry.parts and "success" in state["flags"]
        if "{" in entry.instruction:  # chosen per episode: "move the apple near the sponge"
            words = sim.task.instruction.split()
            assert words[2] == state["main_part"] and words[-1] in entry.parts and words[-1] != words[2]


@pytest.mark.sim
def test_exact_boxes_agree_with_the_camera(sim):
    # The collision-mesh boxes (scene_source="mesh", and the occlusion fallback) of actors and links alike.
    obs = sim.reset(0)
    seen = sim.scene(obs)
    sim.scene_source = "mesh"
    try:
        exact = sim.scene(obs)
    finally:
        sim.scene_source = "points"
    for a, b in zip(seen.parts, exact.parts, strict=True):
        assert b.source == "mesh" and np.linalg.norm(a.center - b.center) < 0.025, (a.name, a.center, b.center)
        assert abs(np.sort(a.size)[-1] - np.sort(b.size)[-1]) < 0.02, (a.name, a.size, b.size)
    if sim.task.name == "lift_can":  # SAPIEN cylinders lie along x: the box must still stand upright
        can = exact.part("can body")
        assert np.allclose(can.size, [0.12, 0.064, 0.064], atol=1e-3) and abs(can.longitudinal[2]) > 0.999


@pytest.mark.sim
def test_the_part_under_the_gripper_keeps_its_place_in_the_scene_table(sim):
    # Lowered onto a part (or, in the drawer tasks, moved onto the handle from the front), the gripper hides some of
    # it; the table must not drift by centimetres (an oracle would think it is no longer at the part). Hidden or cut
    # off by the arm, the part's exact box stands in.
    scene = sim.scene(sim.reset(5))
    if "drawer" in sim.task.name:
        name, goals = "drawer handle", drawer_recipe(scene, opening=sim.task.name == "open_drawer")[:2]
    else:
        name = sim.state()["main_part"]
        goals = pick(scene, name)[0][:2]  # above it, then down to grasp height
    for goal in goals:
        sim.execute(goal)
    assert np.linalg.norm(sim.gripper_pose().position - goals[-1].position) < 0.02  # really at the part
    seen = sim.scene(sim.observe()).part(name)
    assert np.linalg.norm(seen.center[:2] - sim.state()[name]["position"][:2]) < 0.015, seen


@pytest.mark.sim
def test_a_goal_pose_sequence_from_the_scene_table_solves_it(sim):
    ok, outcomes = solve(sim, 3)
    assert ok, [o.to_dict() for o in outcomes]


@pytest.mark.sim
def test_fresh_physics_makes_an_episode_depend_on_its_seed_only():
    from rmdata.sim.maniskill.tasks import SUITE_TASKS

    def end_state(sim, seed):
        solve(sim, seed)
        return _positions(sim)

    sim = SUITE_TASKS["move_near"].make(fresh_physics=True)
    try:
        first = end_state(sim, 9)
        end_state(sim, 0)  # an episode in between leaves PhysX contact state behind, unless rebuilt
        assert end_state(sim, 9) == first
        assert sim.reset(9).rgb.max() > 0 and sim.scene(sim.observe()).parts[0].source.startswith("points")
    finally:
        sim.close()


def main(argv=None) -> int:
    import argparse
    import time

    from rmdata.sim.maniskill.tasks import SUITE_TASKS

    ap = argparse.ArgumentParser(description="solve rate of the scene-table recipes over seeds")
    ap.add_argument("tasks", nargs="*", default=TASK_NAMES)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--scene-source", default="points", choices=("points", "mesh"))
    args = ap.parse_args(argv)
    for name in args.tasks:
        sim = SUITE_TASKS[name].make(scene_source=args.scene_source)
        t = time.perf_counter()
        failed = []
        for seed in range(args.first, args.first + args.seeds):
            ok, outcomes = solve(sim, seed)
            if not ok:
                failed.append(seed)
                print(f"  {name} seed {seed} failed: {[(o.status, round(o.position_error, 3)) for o in outcomes]} "
                      f"{sim.state().get('flags')}")
        n = args.seeds
        print(f"{name}: {n - len(failed)}/{n} solved ({(time.perf_counter() - t) / n:.1f} s/episode); failed {failed}",
              flush=True)
        sim.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
