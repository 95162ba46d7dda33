"""The MetaWorld adapter in the real simulator (MuJoCo on CPU, EGL/OSMesa on llvmpipe): four tasks, two views.

The scripted solves below plan only from ``sim.scene(obs)`` (the scene table a teacher sees), never from state.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from rmdata.errors import ConfigError
from rmdata.records import GoalPose
from rmdata.sim.metaworld.spec import VIEWS
from rmdata.sim.metaworld.tasks import MW_TASKS

pytestmark = pytest.mark.sim

DOWN, FINGERS_Y = [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]
INSTRUCTIONS = {
    "mw_grasp_basketball": "grasp the basketball and lift it",
    "mw_soccer": "move the soccer ball into the gate",
    "mw_stack": "stack the green cube on top of the blue cube",
    "mw_close_drawer": "close the drawer",
}
COMBOS = [(task, view) for task in MW_TASKS for view in VIEWS]


# ---------------------------------------------------------------------------------------------------- scripted solves
class Script:
    """Runs goal poses one at a time, re-observing after each, as the collector does."""

    def __init__(self, sim, obs):
        self.sim, self.obs = sim, obs

    def scene(self):
        return self.sim.scene(self.obs)

    def go(self, position, gripper: int):
        out = self.sim.execute(GoalPose(np.asarray(position, float), DOWN, FINGERS_Y, gripper))
        self.obs = self.sim.observe()
        return out

    def here(self, gripper: int):
        return self.go(self.scene().gripper.position, gripper)


def ball_grasp_z(p) -> float:
    # The pads reach down only to the TCP: hold a ball below its equator. The camera sees a cap of the ball, whose
    # width is about its diameter (its PCA height and centre are biased toward the camera).
    return max(0.008, 0.5 * max(p.size[0], p.size[1]) / 2)


def cube_grasp_z(p) -> float:
    return max(0.008, p.center[2] - p.size[2] / 4)


def pick(s: Script, name: str, grasp_z) -> None:
    p = s.scene().part(name)
    s.go([p.center[0], p.center[1], 0.12], 0)  # above it, fingers open
    p = s.scene().part(name)
    s.go([p.center[0], p.center[1], grasp_z(p)], 0)  # straight down
    s.here(1)


def solve_basketball(s: Script):
    pick(s, "basketball", ball_grasp_z)
    g = s.scene().gripper.position
    return s.go([g[0], g[1], 0.20], 1)


def solve_soccer(s: Script):
    pick(s, "soccer ball", ball_grasp_z)
    scene = s.scene()
    gate, z = scene.part("gate"), scene.gripper.position[2]
    # Drag the held ball along the table: at this height the hand passes under the gate's crossbar (z ~0.15).
    s.go([gate.center[0], gate.center[1] - 0.12, z], 1)
    s.go([gate.center[0], gate.center[1] - 0.04, z], 1)  # 4 cm short of the centre: the back net is 6 cm behind it
    return s.here(0)


def solve_stack(s: Script):
    pick(s, "green cube", cube_grasp_z)
    g = s.scene().gripper.position
    s.go([g[0], g[1], 0.12], 1)
    # Align the held cube, not the TCP, over the blue one: a grasp may hold the cube a centimetre off centre.
    scene = s.scene()
    blue, green, g = scene.part("blue cube"), scene.part("green cube"), scene.gripper.position
    offset = green.center[:2] - g[:2]
    s.go([*(blue.center[:2] - offset), 0.12], 1)
    scene = s.scene()
    blue, green, g = scene.part("blue cube"), scene.part("green cube"), scene.gripper.position
    below = g[2] - (green.center[2] - green.size[2] / 2)  # the held cube's bottom under the TCP
    s.go([*(g[:2] + blue.center[:2] - green.center[:2]), blue.center[2] + blue.size[2] / 2 + below + 0.005], 1)
    s.here(0)
    g = s.scene().gripper.position
    return s.go([g[0], g[1], g[2] + 0.08], 0)


def solve_drawer(s: Script):
    scene = s.scene()
    h = scene.part("drawer handle")
    along_y = h.size[1] if abs(h.longitudinal[0]) > 0.7 else h.size[0]
    front = h.center[1] - along_y / 2
    s.here(1)  # closed fingers make a compact pusher
    s.go([h.center[0], front - 0.04, h.center[2] + 0.10], 1)
    s.go([h.center[0], front - 0.04, h.center[2]], 1)
    return s.go([h.center[0], front + 0.16, h.center[2]], 1)  # the drawer travels 15 cm


SOLVERS = {"mw_grasp_basketball": solve_basketball, "mw_soccer": solve_soccer, "mw_stack": solve_stack,
           "mw_close_drawer": solve_drawer}


def scripted_success(sim, seed: int) -> bool:
    s = Script(sim, sim.reset(seed))
    assert not sim.success()
    out = SOLVERS[sim.spec.name](s)
    return bool(out.success and sim.success())


# ---------------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module", params=COMBOS, ids=[f"{t}-view{v}" for t, v in COMBOS])
def sim(request):
    # Module scope with params: pytest groups the tests by combination, so one simulator lives at a time.
    task, view = request.param
    s = MW_TASKS[task].make(view=view)
    yield s
    s.close()


# ---------------------------------------------------------------------------------------------------- registry
@pytest.mark.proc
def test_importing_the_registry_imports_no_simulator():
    code = ("import sys; from rmdata.sim.tasks import TASKS; "
            "assert not {'mujoco', 'metaworld', 'gymnasium'} & set(sys.modules), sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registry_entries():
    assert set(MW_TASKS) == set(INSTRUCTIONS)
    for name, entry in MW_TASKS.items():
        assert entry.name == name and entry.simulator == "metaworld"
        assert entry.instruction == INSTRUCTIONS[name]
        assert entry.views == ("1", "2")
    assert MW_TASKS["mw_stack"].parts == ("green cube", "blue cube")
    assert MW_TASKS["mw_soccer"].parts == ("soccer ball", "gate")
    assert MW_TASKS["mw_close_drawer"].parts[0] == "drawer handle"
    assert MW_TASKS["mw_grasp_basketball"].parts[0] == "basketball"
    with pytest.raises(ConfigError, match="no view '3'"):
        MW_TASKS["mw_stack"].make(view="3")


# ---------------------------------------------------------------------------------------------------- per task and view
def test_reset_is_reproducible_by_seed(sim):
    o1 = sim.reset(5)
    s1 = sim.state()
    sim.execute(GoalPose([0.05, 0.6, 0.15], DOWN, FINGERS_Y, 1))  # leave some state behind
    o2 = sim.reset(5)
    s2 = sim.state()
    main = sim.spec.main_part
    assert s1[main]["position"] == s2[main]["position"]
    assert np.array_equal(o1.rgb, o2.rgb) and np.array_equal(o1.depth, o2.depth)
    sim.reset(6)
    assert sim.state()[main]["position"] != s1[main]["position"]


def test_observation_and_task_info(sim):
    obs = sim.reset(0)
    assert obs.rgb.shape == (256, 256, 3) and obs.rgb.dtype == np.uint8 and obs.rgb.max() > 0
    assert obs.depth.shape == (256, 256) and 0.5 < float(np.median(obs.depth[obs.depth > 0])) < 3.0
    assert obs.camera == VIEWS[sim.task.reset_kwargs["view"]]
    assert sim.task.env_id in ("basketball-v3", "soccer-v3", "drawer-close-v3", "rm-stack-v3")
    assert sim.task.env_version.startswith("metaworld 3.1.1, mujoco ")
    assert sim.task.instruction == INSTRUCTIONS[sim.spec.name]



def test_one_pass_depth_and_ids_equal_mujocos_two_passes(sim):
    """The adapter reads depth from its segmentation pass; it must be what Renderer's own depth mode gives."""
    import mujoco

    from rmdata.sim.metaworld.adapter import _depth_and_geom_ids

    sim.reset(3)
    r = sim._renderer
    r.update_scene(sim._data, camera=sim._cam_id, scene_option=sim._scene_option)
    depth, ids = _depth_and_geom_ids(r)
    r.enable_depth_rendering()
    ref_depth = r.render().astype(np.float64)
    r.disable_depth_rendering()
    r.enable_segmentation_rendering()
    seg = r.render()
    r.disable_segmentation_rendering()
    ref_ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    assert np.array_equal(ids, ref_ids)
    assert np.array_equal(depth, ref_depth)
    assert (ids >= 0).mean() > 0.5 and len(np.unique(ids)) > 5  # a real picture, not two empty ones

def test_every_part_is_seen_and_non_degenerate(sim):
    for seed in (0, 1):
        scene = sim.scene(sim.reset(seed))
        assert [p.name for p in scene.parts] == list(MW_TASKS[sim.spec.name].parts)
        for p in scene.parts:
            assert p.source in ("points", "points-occluded") and p.n_points >= 20, (p.name, p.n_points)
            assert np.all(p.size > 0.005) and np.all(p.size < 0.5)
            for v in (p.longitudinal, p.normal, p.binormal):
                assert abs(np.linalg.norm(v) - 1) < 1e-9
            assert abs(p.longitudinal @ p.normal) < 1e-9
        g = scene.gripper
        assert np.allclose(g.longitudinal, DOWN) and np.allclose(g.binormal, FINGERS_Y) and not g.closed


def test_depth_deprojects_onto_the_true_parts(sim):
    from rmdata.sim.simulator import deproject

    obs = sim.reset(2)
    for name in sim.spec.parts:
        pts = deproject(obs.depth, sim.part_mask(obs, name), obs.intrinsic, obs.extrinsic)
        true = sim.exact_part(name)
        frame = np.stack([true.longitudinal, true.binormal, true.normal], axis=1)
        local = np.abs((pts - true.center) @ frame)
        # every point on (or within a centimetre of) the part's true box
        assert np.all(local <= true.size / 2 + 0.01), (name, float((local - true.size / 2).max()))
        if name in ("green cube", "blue cube"):
            assert np.linalg.norm(sim.scene(obs).part(name).center - true.center) < 0.01


def test_part_masks_are_the_parts_geoms_once_per_frame(sim):
    obs = sim.reset(3)
    masks = sim.part_masks(obs)
    for name, geoms in sim._part_geoms.items():
        assert np.array_equal(masks[name], np.isin(obs.segmentation, geoms)) and masks[name].any()
        masks[name][:] = False  # the caller's copy: the frame's own masks are not touched
        shared = sim.part_mask(obs, name)
        assert np.array_equal(shared, np.isin(obs.segmentation, geoms)) and not shared.flags.writeable
        assert sim.part_mask(obs, name) is shared  # computed once for the frame
    later = sim.observe()
    assert sim.part_mask(later, sim.spec.main_part) is not sim.part_mask(obs, sim.spec.main_part)


def test_success_is_false_at_reset_and_true_after_a_scripted_solve(sim):
    assert scripted_success(sim, seed=7)
    flags = sim.state()["flags"]
    assert flags["success"]
    if sim.spec.name == "mw_grasp_basketball":
        assert flags["grasped"] and sim.state()["basketball"]["position"][2] > 0.11
    if sim.spec.name == "mw_stack":
        assert not flags["grasped"]


# ---------------------------------------------------------------------------------------------------- execution
@pytest.fixture(scope="module")
def stack():
    s = MW_TASKS["mw_stack"].make(image_size=96)
    yield s
    s.close()


@pytest.mark.parametrize("target, why", [([0.0, 0.6, -0.1], "below the lowest z"),
                                         ([0.9, 0.6, 0.2], "more than the gripper's reach")],
                         ids=["below the floor", "beside the table"])
def test_unreachable_targets_are_reported(stack, target, why):
    stack.reset(0)
    out = stack.execute(GoalPose(target, DOWN, FINGERS_Y, 0))
    assert out.status == "unreachable" and "out of reach" in out.message and why in out.message
    assert out.position_error > 0.02
    assert stack.gripper_pose().position[2] > -0.005  # it went as far as it could, not through the table


def test_orientation_is_recorded_not_executed(stack):
    stack.reset(0)
    b = [np.cos(0.6), np.sin(0.6), 0.0]
    out = stack.execute(GoalPose([0.0, 0.65, 0.15], DOWN, b, 0))
    assert out.status == "reached" and out.position_error < 0.005
    assert abs(out.angle_error_deg - np.degrees(np.pi / 2 - 0.6)) < 0.5  # nearer of the two finger directions
    assert "cannot turn" in out.message
    flipped = stack.execute(GoalPose([0.0, 0.65, 0.15], DOWN, [0.0, -1.0, 0.0], 1))
    assert flipped.angle_error_deg < 1e-6 and flipped.message == ""  # the two fingers are alike
    assert flipped.gripper_closed and stack.gripper_pose().closed and stack.gripper_pose().opening < 0.03


def test_many_rounds_stay_under_metaworlds_step_cap(stack):
    stack.reset(0)
    steps = 0
    for k in range(16):  # more than a 15-round episode, each move ~40-60 steps: far past 500 in all
        out = stack.execute(GoalPose([0.15 * (-1) ** k, 0.55 + 0.1 * (k % 2), 0.2], DOWN, FINGERS_Y, k % 2))
        assert out.status == "reached"
        steps += out.steps
    assert steps > 500


def test_state_holds_what_the_annotator_reads(stack):
    stack.reset(0)
    st = stack.state()
    assert st["main_part"] == "green cube"
    assert any("grasp" in k for k in st["flags"]) and st["flags"]["grasped"] is False
    for name in ("green cube", "blue cube"):
        part = st[name]
        assert abs(np.linalg.norm(part["quat_wxyz"]) - 1) < 1e-6 and np.allclose(part["size"], 0.04, atol=1e-6)
        assert abs(part["position"][2] - 0.02) < 1e-3 and part["round"] is False
    assert set(st["gripper"]) >= {"position", "longitudinal", "binormal", "closed", "opening"}


def test_mesh_source_gives_exact_boxes(stack):
    obs = stack.reset(0)
    stack.scene_source = "mesh"
    try:
        scene = stack.scene(obs)
    finally:
        stack.scene_source = "points"
    st = stack.state()
    for p in scene.parts:
        assert p.source == "mesh"
        assert np.allclose(p.center, st[p.name]["position"], atol=1e-9)
        assert np.allclose(p.size, 0.04, atol=1e-6) and np.allclose(p.normal, [0, 0, 1], atol=1e-6)


def test_hidden_parts_fall_back_to_their_exact_boxes(stack):
    from dataclasses import replace

    obs = stack.reset(0)
    hidden = replace(obs, segmentation=np.full_like(obs.segmentation, -1))  # as if the arm covered everything
    scene = stack.scene(hidden)
    assert [p.source for p in scene.parts] == ["mesh", "mesh"]
    assert np.allclose(scene.part("green cube").center, stack.state()["green cube"]["position"])


def test_the_oracle_stacks_in_the_collector(stack):
    from rmdata.collect.annotators.scripted import ScriptedAnnotator
    from rmdata.collect.episode import run_episode
    from rmdata.collect.teachers.oracle import ScriptedTeacher

    ep = run_episode(stack, ScriptedTeacher(), ScriptedAnnotator(), seed=3, max_rounds=15, episode_id="ep_t")
    assert ep.meta.success and ep.meta.env_id == "rm-stack-v3" and "metaworld" in ep.meta.env_version


@pytest.mark.proc
def test_osmesa_is_the_fallback_when_egl_fails():
    code = ("import rmdata.sim.rendering as r; r._egl_works = lambda: False; "
            "from rmdata.sim.metaworld.tasks import MW_TASKS; "
            "s = MW_TASKS['mw_close_drawer'].make(image_size=64); import os; "
            "assert os.environ['MUJOCO_GL'] == 'osmesa'; assert s.reset(0).rgb.max() > 0; s.close()")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
