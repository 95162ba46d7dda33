"""A deterministic kinematic stand-in for a simulator, behind the Simulator seam, for fast unit tests of the loop.

Cubes on a table; the gripper teleports to the goal; closing near a cube grasps it, opening drops it onto whatever
is below. Never used for collection: the real adapters are.
"""

from __future__ import annotations

import numpy as np

from rmdata.records import GoalPose, GripperPose, Outcome, Part, SceneInfo
from rmdata.sim.simulator import Observation, TaskInfo

HALF = 0.02
# Where observe() paints each cube (its 16x16 frame is fixed: the cubes' positions do not move them), and its colour.
PAINTED = {"red cube": ((slice(4, 8), slice(4, 8)), 0), "green cube": ((slice(8, 12), slice(8, 12)), 1)}


class FakeStackSim:
    def __init__(self, instruction: str = "stack the red cube on top of the green cube", reach: float = 0.8):
        self.task = TaskInfo("fake_stack", instruction, "FakeStack-v0", "fake 1", {"reach": reach})
        self.reach = reach
        self.cubes: dict[str, np.ndarray] = {}
        self.gripper = np.zeros(3)
        self.binormal = np.array([1.0, 0.0, 0.0])
        self.closed = False
        self.held: str | None = None
        self.steps = 0

    def reset(self, seed: int) -> Observation:
        rng = np.random.default_rng(seed)
        a = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.2, -0.05), HALF])
        b = np.array([rng.uniform(-0.1, 0.1), rng.uniform(0.05, 0.2), HALF])
        self.cubes = {"red cube": a, "green cube": b}
        self.gripper = np.array([0.0, 0.0, 0.2])
        self.binormal = np.array([1.0, 0.0, 0.0])
        self.closed, self.held = False, None
        return self.observe()

    def observe(self) -> Observation:
        img = np.zeros((16, 16, 3), np.uint8)
        for (rows, cols), channel in PAINTED.values():
            img[rows, cols, channel] = 255
        return Observation(img, np.zeros((16, 16)), np.zeros((16, 16), np.int32), np.eye(3), np.eye(3, 4))

    def part_masks(self, obs: Observation) -> dict[str, np.ndarray]:
        """The squares observe() paints, one per cube."""
        masks = {}
        for name, (where, _) in PAINTED.items():
            masks[name] = np.zeros(obs.rgb.shape[:2], bool)
            masks[name][where] = True
        return masks

    def scene(self, obs: Observation) -> SceneInfo:
        parts = tuple(Part(n, c, [2 * HALF] * 3, [1, 0, 0], [0, 0, 1], [0, -1, 0], source="mesh")
                      for n, c in self.cubes.items())
        return SceneInfo(parts, GripperPose(self.gripper, [0, 0, -1], self.binormal, self.closed))

    def execute(self, goal: GoalPose) -> Outcome:
        if np.linalg.norm(goal.position) > self.reach or goal.position[2] < 0.0:
            return Outcome("unreachable", float(np.linalg.norm(goal.position - self.gripper)), 0.0, 10,
                           self.closed, self.success(), "out of reach")
        self.gripper = goal.position.copy()
        self.binormal = goal.binormal.copy()
        if self.held:
            self.cubes[self.held] = self.gripper.copy()
        if goal.gripper == 1 and not self.closed:
            self.closed = True
            for n, c in self.cubes.items():
                if np.linalg.norm(c - self.gripper) < 0.015:
                    self.held = n
        elif goal.gripper == 0 and self.closed:
            self.closed = False
            if self.held:
                c = self.cubes[self.held]
                below = [o for n, o in self.cubes.items() if n != self.held and np.linalg.norm(o[:2] - c[:2]) < 0.03]
                c[2] = (max(o[2] for o in below) + 2 * HALF) if below else HALF
                self.held = None
        return Outcome("reached", 0.0, 0.0, 10, self.closed, self.success())

    def success(self) -> bool:
        a, b = self.cubes["red cube"], self.cubes["green cube"]
        return self.held is None and np.linalg.norm(a[:2] - b[:2]) < 0.03 and abs(a[2] - b[2] - 2 * HALF) < 0.005

    def state(self) -> dict:
        out = {n: {"position": c.tolist(), "quat_wxyz": [1.0, 0.0, 0.0, 0.0], "size": [2 * HALF] * 3,
                   "longitudinal": [1.0, 0.0, 0.0]} for n, c in self.cubes.items()}
        out["flags"] = {"is_grasped": self.held is not None}
        return out

    def snapshot(self) -> object:
        # Copies, so that later moves (which update the cube arrays in place) never reach into a snapshot.
        return ({n: c.copy() for n, c in self.cubes.items()}, self.gripper.copy(), self.binormal.copy(), self.closed,
                self.held, self.steps)

    def restore(self, snapshot: object) -> None:
        cubes, gripper, binormal, self.closed, self.held, self.steps = snapshot  # type: ignore[misc]
        self.cubes = {n: c.copy() for n, c in cubes.items()}
        self.gripper, self.binormal = gripper.copy(), binormal.copy()

    def close(self) -> None:
        pass
