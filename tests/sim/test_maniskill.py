"""The ManiSkill3 adapter in the real simulator (CPU, software Vulkan). Slow-ish; part of every test run."""

from __future__ import annotations

import numpy as np
import pytest

from rmdata.collect.annotators.scripted import ScriptedAnnotator
from rmdata.collect.episode import run_episode
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.records import GoalPose
from rmdata.sim.tasks import get_task

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def sim():
    s = get_task("ms3_stack_cube").make()
    yield s
    s.close()


def test_reset_is_reproducible_by_seed(sim):
    o1 = sim.reset(5)
    s1 = sim.state()
    o2 = sim.reset(5)
    s2 = sim.state()
    assert s1["red cube"]["position"] == s2["red cube"]["position"]
    assert np.array_equal(o1.rgb, o2.rgb) and np.array_equal(o1.depth, o2.depth)
    sim.reset(6)
    assert sim.state()["red cube"]["position"] != s1["red cube"]["position"]


def test_observation_is_a_real_rgbd_frame(sim):
    obs = sim.reset(0)
    assert obs.rgb.shape == (256, 256, 3) and obs.rgb.dtype == np.uint8 and obs.rgb.max() > 0
    assert obs.depth.shape == (256, 256) and 0.2 < float(np.median(obs.depth[obs.depth > 0])) < 3.0
    ids = set(np.unique(obs.segmentation).tolist())
    for attr in sim.spec.parts.values():
        assert int(getattr(sim._u, attr).per_scene_id[0]) in ids


def test_scene_parts_from_the_depth_cloud_match_the_true_cubes(sim):
    for seed in (0, 1, 2):
        obs = sim.reset(seed)
        scene = sim.scene(obs)
        truth = sim.state()
        assert [p.name for p in scene.parts] == ["red cube", "green cube"]
        for p in scene.parts:
            assert p.source in ("points", "points-occluded") and p.n_points >= 50
            assert np.linalg.norm(p.center - np.array(truth[p.name]["position"])) < 0.01
            assert np.allclose(p.size, 0.04, atol=0.01)  # visible faces only: within a centimetre
            if p.source == "points":
                assert p.normal @ [0, 0, 1] > 0.99  # a cube resting on the table
            else:  # partly hidden by the other cube: a side may read shorter than the height, and be the normal
                assert max(abs(v[2]) for v in (p.longitudinal, p.normal, p.binormal)) > 0.99
            for v in (p.longitudinal, p.normal, p.binormal):
                assert abs(np.linalg.norm(v) - 1) < 1e-9
            # the in-plane axes follow the cube's faces (mod 90 degrees)
            yaw_true = np.degrees(np.arctan2(*truth[p.name]["longitudinal"][1::-1]))
            yaw = np.degrees(np.arctan2(p.longitudinal[1], p.longitudinal[0]))
            assert abs(((yaw - yaw_true) + 45) % 90 - 45) < 8


def test_mesh_source_gives_exact_boxes(sim):
    obs = sim.reset(0)
    sim.scene_source = "mesh"
    try:
        scene = sim.scene(obs)
    finally:
        sim.scene_source = "points"
    truth = sim.state()
    for p in scene.parts:
        assert p.source == "mesh"
        assert np.allclose(p.center, truth[p.name]["position"], atol=1e-6)
        assert np.allclose(p.size, 0.04, atol=1e-6)
        assert np.allclose(p.normal, [0, 0, 1], atol=1e-6)


def test_execute_reaches_a_pose_and_the_binormal_is_the_finger_direction(sim):
    sim.reset(0)
    b = np.array([np.cos(0.5), np.sin(0.5), 0.0])
    goal = GoalPose([0.0, 0.05, 0.15], [0, 0, -1], b, 0)
    out = sim.execute(goal)
    assert out.status == "reached" and out.position_error < 0.005 and out.angle_error_deg < 2
    g = sim.gripper_pose()
    assert np.allclose(g.position, goal.position, atol=0.005)
    assert np.allclose(g.longitudinal, [0, 0, -1], atol=0.02) and np.allclose(g.binormal, b, atol=0.03)
    u = sim._u
    d = (u.agent.finger1_link.pose.p - u.agent.finger2_link.pose.p)[0].numpy()
    assert abs(d / np.linalg.norm(d) @ b) > 0.99
    closed = sim.execute(GoalPose(goal.position, [0, 0, -1], b, 1))
    assert closed.gripper_closed and sim.gripper_pose().opening < 0.01
    # after moving without rendering, the next observation and reset still render
    assert sim.observe().rgb.max() > 0
    assert sim.reset(1).rgb.max() > 0


@pytest.mark.parametrize("target", [[2.0, 0.0, 0.1], [0.0, 0.0, -0.1]], ids=["out of reach", "under the table"])
def test_unreachable_targets_are_detected(sim, target):
    sim.reset(0)
    out = sim.execute(GoalPose(target, [0, 0, -1], [0, 1, 0], 0))
    assert out.status == "unreachable"
    assert out.position_error > 0.02
    assert "out of reach" in out.message


def test_success_is_false_at_reset_and_true_after_a_scripted_solve(sim):
    sim.reset(3)
    assert not sim.success()
    ep = run_episode(sim, ScriptedTeacher(), ScriptedAnnotator(), seed=3, max_rounds=15, episode_id="ep_t",
                     main_part="red cube")
    assert ep.meta.success and sim.success()
    assert ep.meta.env_id == "StackCube-v1" and "mani_skill" in ep.meta.env_version
    flags = sim.state()["flags"]
    assert flags["is_cubeA_on_cubeB"] and not flags["is_cubeA_grasped"]


def test_lift_cube_is_solved_by_the_oracle():
    s = get_task("lift_cube").make(image_size=128)
    try:
        s.reset(0)
        assert not s.success()
        ep = run_episode(s, ScriptedTeacher(), ScriptedAnnotator(), seed=0, max_rounds=10, episode_id="ep_t",
                         main_part="red cube")
        assert ep.meta.success
        assert s.state()["red cube"]["position"][2] >= 0.10
    finally:
        s.close()


def test_held_parts_skip_only_parts_the_robot_does_not_touch(sim, monkeypatch):
    """_held_parts tests is_grasping only on parts in contact with the robot: each round of a scripted solve it names
    exactly the parts ManiSkill's is_grasping names when asked of every part, and the cube is held in some."""
    from rmdata.sim.maniskill import adapter

    def every_part():
        return {name for name, attr in sim.spec.parts.items()
                if bool(adapter._as_np(sim._u.agent.is_grasping(sim._part_object(attr))).reshape(-1)[0])}

    rounds = []
    scene = type(sim).scene

    def checked(self, obs):
        if self._gripper_cmd <= 0:  # closed: the case _held_parts tests at all
            rounds.append((self._held_parts(), every_part(), self._touching_robot()))
        return scene(self, obs)

    monkeypatch.setattr(type(sim), "scene", checked)
    ep = run_episode(sim, ScriptedTeacher(), ScriptedAnnotator(), seed=3, max_rounds=15, episode_id="ep_t",
                     main_part="red cube")
    assert ep.meta.success and rounds
    assert all(fast == full for fast, full, _ in rounds), rounds
    assert any("red cube" in fast for fast, _, _ in rounds)  # the carried cube
    assert all(touching is not None for _, _, touching in rounds)  # CPU physics lists its contacts
