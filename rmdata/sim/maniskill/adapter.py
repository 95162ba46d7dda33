"""ManiSkill3 adapter (CPU): reset by seed, one rendered frame per round, scene parts from the segmented depth cloud,
goal poses executed closed-loop with absolute end-effector control (``pd_ee_pose``), success from the task.

Quirks owned here:
- with a sensor observation mode every ``env.step`` renders; the adapter switches the env's private ``_obs_mode`` to
  ``state_dict`` while it moves and renders once per round afterwards (10x cheaper per round);
- ``pd_ee_pose`` takes the pose in the robot *base* frame with intrinsic XYZ Euler angles, gripper +1 open / -1 closed;
- an unreachable target fails silently (the arm holds still or stops short): the adapter measures what was reached;
- a missing asset would open an interactive download prompt: it is switched off before ManiSkill is imported.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from rmdata.errors import RendererError, SimulatorError
from rmdata.records import GoalPose, GripperPose, Outcome, Part, SceneInfo
from rmdata.scene.fit import DegenerateCloudError, part_from_box
from rmdata.scene.pose import (
    angle_between_deg,
    axes_from_matrix,
    matrix_to_euler_xyz,
    quat_wxyz_to_matrix,
    rotation_from_axes,
)
from rmdata.sim.parts import ExactBoxes, PartTracker
from rmdata.sim.rendering import VULKAN_HELP
from rmdata.sim.simulator import Observation, TaskInfo, deproject
from rmdata.sim.view import OCCLUDED_OUTLINE, occluded_outline

__all__ = ["ManiSkillSim", "ManiSkillTask", "collision_vertices", "occluded_outline", "task_success"]

GRIPPER_LINK_WORDS = ("hand", "finger", "tcp", "gripper")  # the robot links that are the gripper, by name
POSITION_TOLERANCE = 0.01  # m: a move that ends closer than this counts as reached
ANGLE_TOLERANCE_DEG = 5.0
CONVERGED_POSITION = 0.002  # m: stop stepping early once this close and still
CONVERGED_ANGLE_DEG = 1.0
MIN_VISIBLE_POINTS = 20  # fewer visible points than this (occluded part): fall back to the exact mesh box
# A part whose outline runs along the robot, in front of it, for more than MAX_OCCLUDED_OUTLINE of its length is
# partly hidden by the arm. What stays visible can put its box centimetres off (measured, gripper lowered onto it:
# carrot 2-3 cm, spoon handle up to 2.3 cm; a cube behind the hand only 2-4 mm): when its centre is more than
# MAX_OCCLUDED_DRIFT (xy) off the exact box's, the exact box stands in, as for a hidden part.
MAX_OCCLUDED_OUTLINE = 0.1
MAX_OCCLUDED_DRIFT = 0.01  # m


@dataclass(frozen=True)
class ManiSkillTask:
    """A ManiSkill3 task: the env, the instruction, and which actor each named part is."""

    name: str
    env_id: str
    instruction: str
    parts: dict[str, str]  # part name -> attribute of the env holding the actor or articulation link
    success: Callable[[object], bool]
    description: str = ""
    env_kwargs: dict = field(default_factory=dict)
    # Tasks that choose per episode what to do ("move the apple near the sponge"): read from the env after each reset.
    instruction_of: Callable[[object], str] | None = None  # the episode's own instruction
    main_part_of: Callable[[object], str] | None = None  # the part name the episode manipulates (state()["main_part"])


def _flag(info: dict, key: str) -> bool:
    return bool(np.asarray(info[key].cpu() if hasattr(info[key], "cpu") else info[key]).reshape(-1)[0])


def task_success(env) -> bool:
    """The env's own success flag (ManiSkill's tasks and rmdata's procedural scenes both report one)."""
    return _flag(env.evaluate(), "success")


stack_success = task_success


def lift_success(env, height: float = 0.10) -> bool:
    # PickCube's own success flag asks for a hidden goal point in the air; "lift" is its grasp flag plus a height.
    info = env.evaluate()
    z = float(env.cube.pose.p[0, 2])
    return _flag(info, "is_grasped") and z >= height


def ensure_quiet_assets() -> None:
    # Never let ManiSkill ask "download? [y/n]" on stdin (a collector has none; an annotator's would be eaten).
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    # ManiSkill imports mujoco, which fixes its GL backend at import: choose it first, so that a MetaWorld task made
    # later in the same process still renders.
    from rmdata.sim.rendering import select_gl_backend

    try:
        select_gl_backend()
    except RendererError:
        pass  # only MetaWorld needs it; its own adapter reports this


def _as_np(x) -> np.ndarray:
    if hasattr(x, "cpu"):
        x = x.cpu().numpy()
    return np.asarray(x)


def collision_vertices(obj) -> np.ndarray:
    """Vertices (N, 3) of the collision shapes of an actor or an articulation link, in its own frame.

    Not ManiSkill's ``get_first_collision_mesh``: links lack it, and its trimesh cylinders and capsules lie along z
    while PhysX's lie along x (a standing can would come out lying down).
    """
    import sapien.physx as physx
    import trimesh

    comp = obj._objs[0]  # the first sub-scene's object (CPU simulation runs one): a link component or an entity
    if not isinstance(comp, physx.PhysxRigidBaseComponent):
        comp = next(c for c in comp.components if isinstance(c, physx.PhysxRigidBaseComponent))
    x_along_z = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])  # trimesh's z axis onto x
    parts = []
    for shape in comp.get_collision_shapes():
        if isinstance(shape, physx.PhysxCollisionShapeBox):
            m = trimesh.creation.box(extents=2 * np.asarray(shape.half_size))
        elif isinstance(shape, physx.PhysxCollisionShapeSphere):
            m = trimesh.creation.icosphere(radius=shape.radius)
        elif isinstance(shape, physx.PhysxCollisionShapeCapsule):
            m = trimesh.creation.capsule(height=2 * shape.half_length, radius=shape.radius)
            m.apply_transform(x_along_z)
        elif isinstance(shape, physx.PhysxCollisionShapeCylinder):
            m = trimesh.creation.cylinder(radius=shape.radius, height=2 * shape.half_length)
            m.apply_transform(x_along_z)
        elif isinstance(shape, (physx.PhysxCollisionShapeConvexMesh, physx.PhysxCollisionShapeTriangleMesh)):
            m = trimesh.Trimesh(np.asarray(shape.vertices) * np.asarray(shape.scale), shape.get_triangles())
        else:  # planes: unbounded, no box
            continue
        m.apply_transform(shape.get_local_pose().to_transformation_matrix())
        parts.append(np.asarray(m.vertices, dtype=np.float64))
    if not parts:
        raise SimulatorError(f"{getattr(obj, 'name', obj)!r} has no bounded collision shape")
    return np.concatenate(parts)


class ManiSkillSim(ExactBoxes):
    """One ManiSkill3 env in this process (CPU simulation allows one env per process)."""

    def __init__(self, task: ManiSkillTask, *, image_size: int = 256, scene_source: str = "points",
                 max_steps_per_move: int = 80, gripper_steps: int = 15, fresh_physics: bool = False):
        """``fresh_physics``: rebuild the scene at every reset (+0.2 s a reset). A reset restores every pose and
        velocity, but PhysX keeps contact state across it that no state dict holds, so the same seed and the same
        goals can end differently after different earlier episodes (seen: a released apple 1.7 cm apart). Rebuilt,
        an episode depends on its seed and goals only."""
        if scene_source not in ("points", "mesh"):
            raise ValueError(f"scene_source must be 'points' or 'mesh', not {scene_source!r}")
        ensure_quiet_assets()
        import gymnasium as gym
        import mani_skill
        import mani_skill.envs  # noqa: F401  (registers the envs)

        self.spec = task
        self.scene_source = scene_source
        self.max_steps = max_steps_per_move
        self.gripper_steps = gripper_steps
        self.fresh_physics = fresh_physics
        import torch

        # Without CUDA, ask for the CPU renderer outright (ManiSkill would warn and fall back on every env).
        kwargs = dict(obs_mode="rgb+depth+segmentation", control_mode="pd_ee_pose",
                      sensor_configs=dict(width=image_size, height=image_size), render_mode=None,
                      render_backend="gpu" if torch.cuda.is_available() else "cpu")
        kwargs.update(task.env_kwargs)
        try:
            self._env = gym.make(task.env_id, **kwargs)
        except Exception as e:  # SAPIEN raises plain RuntimeErrors; classify the ones a user can fix
            msg = str(e)
            if "physical device" in msg or "rendering device" in msg or "Vulkan" in msg or "vk::" in msg:
                raise RendererError(VULKAN_HELP) from e
            if "download" in msg.lower() or "asset" in msg.lower():
                raise SimulatorError(f"{task.env_id} needs assets that are not installed: {msg}") from e
            raise SimulatorError(f"could not create {task.env_id}: {msg}") from e
        self._u = self._env.unwrapped
        self._obs_mode = self._u._obs_mode
        self.task = TaskInfo(name=task.name, instruction=task.instruction, env_id=task.env_id,
                             env_version=f"mani_skill {mani_skill.__version__}",
                             reset_kwargs={"obs_mode": kwargs["obs_mode"], "control_mode": kwargs["control_mode"],
                                           "image_size": image_size, "scene_source": scene_source})
        self._gripper_cmd = 1.0  # +1 open
        self._R0 = np.eye(3)
        self._axes0 = (np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
        self._last_obs: dict | None = None
        self._robot_seg_ids: np.ndarray | None = None
        self._hand_seg_ids: np.ndarray | None = None
        self._part_seg_ids: dict[str, int] | None = None
        self._vertices: dict[str, tuple[object, np.ndarray]] = {}  # part -> (its entity, collision vertices)
        self._robot_entities: list | None = None
        self._tracker = PartTracker()

    # ------------------------------------------------------------------ frames
    def _tcp(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self._u.agent.tcp.pose
        return _as_np(pose.p)[0].astype(np.float64), quat_wxyz_to_matrix(_as_np(pose.q)[0])

    def _root(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self._u.agent.robot.pose
        return _as_np(pose.p)[0].astype(np.float64), quat_wxyz_to_matrix(_as_np(pose.q)[0])

    def _finger_gap(self) -> float:
        q = _as_np(self._u.agent.robot.get_qpos())[0]
        return float(q[-2] + q[-1])

    # ------------------------------------------------------------------ seam
    def reset(self, seed: int) -> Observation:
        self._u._obs_mode = self._obs_mode  # execute() may have left it at state_dict
        try:
            obs, _ = self._u.reset(seed=int(seed), options={"reconfigure": True} if self.fresh_physics else None)
            if self.fresh_physics:
                self._robot_seg_ids = self._hand_seg_ids = self._part_seg_ids = None  # new entities
                self._robot_entities = None
        except Exception as e:
            raise SimulatorError(f"reset of {self.spec.env_id} failed: {e}") from e
        self._gripper_cmd = 1.0
        self._vertices.clear()
        self._tracker.reset()  # a new episode: no part has a last round
        _, self._R0 = self._tcp()
        self._axes0 = axes_from_matrix(self._R0)
        self._last_obs = obs
        if self.spec.instruction_of is not None:  # chosen by the env for this episode
            self.task = replace(self.task, instruction=str(self.spec.instruction_of(self._u)))
        return self._observation(obs, {})

    def observe(self) -> Observation:
        t = time.perf_counter()
        self._u._obs_mode = self._obs_mode
        obs = self._u.get_obs()
        self._last_obs = obs
        return self._observation(obs, {"render": time.perf_counter() - t})

    def _observation(self, obs: dict, timings: dict) -> Observation:
        cam = next(iter(obs["sensor_data"]))
        sd, sp = obs["sensor_data"][cam], obs["sensor_param"][cam]
        return Observation(
            rgb=_as_np(sd["rgb"])[0],
            depth=_as_np(sd["depth"])[0, ..., 0].astype(np.float64) / 1000.0,  # int16 millimetres
            segmentation=_as_np(sd["segmentation"])[0, ..., 0].astype(np.int32),
            intrinsic=_as_np(sp["intrinsic_cv"])[0].astype(np.float64),
            extrinsic=_as_np(sp["extrinsic_cv"])[0].astype(np.float64),
            camera=cam, timings=timings)

    def gripper_pose(self) -> GripperPose:
        p, R = self._tcp()
        l, b = axes_from_matrix(R)
        return GripperPose(p, l, b, closed=self._gripper_cmd < 0, opening=self._finger_gap())

    def _mesh_part(self, name: str, actor) -> Part:
        pose = actor.pose
        p, R = _as_np(pose.p)[0].astype(np.float64), quat_wxyz_to_matrix(_as_np(pose.q)[0])
        # One rule for exact boxes in every adapter (rmdata.scene.fit.part_from_box): the actor's own axes by extent.
        return part_from_box(name, self._local_vertices(name, actor) @ R.T + p, R)

    def _local_vertices(self, name: str, actor) -> np.ndarray:
        """``collision_vertices`` of a part, built once per episode: its shapes do not change, and building them
        (trimesh primitives) took ~1 ms a part, several times a round. Checked against the entity, in case the env
        rebuilt its scene."""
        comp = actor._objs[0]
        hit = self._vertices.get(name)
        if hit is None or hit[0] is not comp:
            hit = self._vertices[name] = (comp, collision_vertices(actor))
        return hit[1]

    def _robot_ids(self) -> np.ndarray:
        if self._robot_seg_ids is None:  # fixed until the scene is rebuilt
            self._robot_seg_ids = np.array([int(_as_np(l.per_scene_id).reshape(-1)[0])
                                            for l in self._u.agent.robot.links])
        return self._robot_seg_ids

    def _view_ids(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        if self._hand_seg_ids is None:  # fixed until the scene is rebuilt, as the robot's ids
            hand = [int(_as_np(l.per_scene_id).reshape(-1)[0]) for l in self._u.agent.robot.links
                    if any(w in l.name for w in GRIPPER_LINK_WORDS)]
            self._hand_seg_ids = np.array(hand, dtype=np.int64)
        robot = self._robot_ids()
        arm = robot[~np.isin(robot, self._hand_seg_ids)]
        return ({n: np.array([i]) for n, i in self._part_ids().items()}, self._hand_seg_ids, arm)

    def _held_parts(self) -> set[str]:
        if self._gripper_cmd > 0:  # commanded open (+1): nothing is held, and each contact query costs ~1 ms
            return set()
        held = set()
        touching = self._touching_robot()
        for name, attr in self.spec.parts.items():
            try:
                obj = self._part_object(attr)
                # ManiSkill's is_grasping (every agent's) needs contact forces between the fingers and the object:
                # a part the robot does not touch is not held, and the test costs ~2 ms of small torch operations.
                if touching is not None and not any(e == obj._bodies[0].entity for e in touching):
                    continue
                if bool(_as_np(self._u.agent.is_grasping(obj)).reshape(-1)[0]):
                    held.add(name)
            except Exception:  # an agent without is_grasping, or an object it cannot test: say nothing of it
                return set()
        return held

    def _touching_robot(self) -> list | None:
        """The entities in contact with a robot link now, or None where the physics cannot list its contacts (GPU
        simulation)."""
        try:
            contacts = self._u.scene.px.get_contacts()
            if self._robot_entities is None:
                self._robot_entities = [link._bodies[0].entity for link in self._u.agent.robot.links]
        except Exception:
            return None
        links = self._robot_entities
        out = []
        for c in contacts:
            a, b = c.bodies[0].entity, c.bodies[1].entity
            if any(a == link for link in links):
                out.append(b)
            if any(b == link for link in links):
                out.append(a)
        return out

    def _part_ids(self) -> dict[str, int]:
        if self._part_seg_ids is None:  # fixed until the scene is rebuilt
            self._part_seg_ids = {name: int(_as_np(self._part_object(attr).per_scene_id).reshape(-1)[0])
                                  for name, attr in self.spec.parts.items()}
        return self._part_seg_ids

    def _part_pixels(self, obs: Observation) -> dict[str, np.ndarray]:
        """Every named part's pixels in ``obs``: its segmentation holds ManiSkill's per-scene ids, one per actor or
        link, and each part is one of them. ``obs`` must come from the current scene (a ``fresh_physics`` reset
        rebuilds it with new ids)."""
        return {name: obs.segmentation == i for name, i in self._part_ids().items()}

    def _scene(self, obs: Observation, truth: bool) -> tuple[SceneInfo, list[Part]]:
        parts, exact = [], []
        for name, attr in self.spec.parts.items():
            actor = self._part_object(attr)
            mesh = self._mesh_part(name, actor) if truth or self.scene_source == "mesh" else None
            exact.append(mesh)
            parts.append(mesh if self.scene_source == "mesh" else self._seen_part(obs, name, actor, mesh))
        if self.scene_source != "mesh":
            self._tracker.remember(parts)
        return SceneInfo(tuple(parts), self.gripper_pose()), exact

    def _seen_part(self, obs: Observation, name: str, actor, mesh: Part | None) -> Part:
        ids = self._part_ids()
        mask, outline = self._masks(obs)[name], self._outline(obs, name)
        pts = deproject(obs.depth, mask, obs.intrinsic, obs.extrinsic, bounds=outline.bounds)
        if len(pts) < MIN_VISIBLE_POINTS:
            # Occluded (usually by the gripper holding it): the exact box keeps the table complete.
            return self._tracker.from_exact(mesh or self._mesh_part(name, actor))
        others = np.array([i for n, i in ids.items() if n != name], dtype=np.int64)
        robot = self._robot_ids()
        # is_occluded's cover (robot and other parts) and the robot's alone, from one pass over the outline
        cover = outline.cover({"any": np.concatenate([robot, others]), "robot": robot}, in_front=0.0)
        occluded = outline.border or cover["any"] > OCCLUDED_OUTLINE
        try:
            part = self._tracker.from_points(name, pts, occluded)
        except DegenerateCloudError:
            return self._tracker.from_exact(mesh or self._mesh_part(name, actor))
        if cover["robot"] > MAX_OCCLUDED_OUTLINE:
            mesh = mesh or self._mesh_part(name, actor)
            if np.linalg.norm(part.center[:2] - mesh.center[:2]) > MAX_OCCLUDED_DRIFT:
                return self._tracker.from_exact(mesh)
        return part

    def _part_object(self, attr: str):
        """The env's actor or link for a part: an attribute ("cube")
        or an entry of a dict attribute ("objs[carrot]")."""
        if attr.endswith("]") and "[" in attr:
            base, key = attr[:-1].split("[", 1)
            return getattr(self._u, base)[key]
        return getattr(self._u, attr)

    def _step(self, pos_root: np.ndarray, euler: np.ndarray, grip: float) -> None:
        import torch

        action = torch.tensor(np.concatenate([pos_root, euler, [grip]])[None], dtype=torch.float32)
        self._u.step(action)

    def execute(self, goal: GoalPose) -> Outcome:
        """Move to the goal pose with the current gripper command, then open/close if the goal asks for it."""
        R_goal = rotation_from_axes(goal.longitudinal, goal.binormal, *self._axes0) @ self._R0
        root_p, root_R = self._root()
        pos_root = root_R.T @ (goal.position - root_p)
        euler = matrix_to_euler_xyz(root_R.T @ R_goal)
        self._u._obs_mode = "state_dict"  # no rendering while moving; observe() restores it
        steps, best, stall = 0, np.inf, 0
        try:
            while steps < self.max_steps:
                self._step(pos_root, euler, self._gripper_cmd)
                steps += 1
                p, R = self._tcp()
                err, ang = float(np.linalg.norm(p - goal.position)), angle_between_deg(R, R_goal)
                if err < CONVERGED_POSITION and ang < CONVERGED_ANGLE_DEG:
                    break
                # An unreachable target fails silently: the arm stops making progress short of it.
                # Progress counts rotation too (1 degree ~ 1 mm), or a large turn in place looks like a stall.
                metric = err + 0.001 * ang
                if metric < best - 5e-4:
                    best, stall = metric, 0
                else:
                    stall += 1
                    if stall >= 12:
                        break
            new_cmd = -1.0 if goal.gripper == 1 else 1.0
            if new_cmd != self._gripper_cmd:
                self._gripper_cmd = new_cmd
                prev = self._finger_gap()
                for _ in range(self.gripper_steps):
                    self._step(pos_root, euler, self._gripper_cmd)
                    steps += 1
                    gap = self._finger_gap()
                    if abs(gap - prev) < 1e-4 and _ > 4:
                        break
                    prev = gap
        except Exception as e:
            raise SimulatorError(f"stepping {self.spec.env_id} failed: {e}") from e
        p, R = self._tcp()
        err, ang = float(np.linalg.norm(p - goal.position)), angle_between_deg(R, R_goal)
        ok = err <= POSITION_TOLERANCE and ang <= ANGLE_TOLERANCE_DEG
        msg = "" if ok else (f"the gripper stopped {err * 100:.1f} cm and {ang:.0f} degrees away from the target: "
                             "the pose is out of reach or something blocks the way")
        return Outcome(status="reached" if ok else "unreachable", position_error=err, angle_error_deg=ang,
                       steps=steps, gripper_closed=self._gripper_cmd < 0, success=self.success(), message=msg)

    def success(self) -> bool:
        return bool(self.spec.success(self._u))

    def state(self) -> dict:
        out = {}
        for name, attr in self.spec.parts.items():
            a = self._part_object(attr)
            exact = self._mesh_part(name, a)
            out[name] = {"position": _as_np(a.pose.p)[0].tolist(), "quat_wxyz": _as_np(a.pose.q)[0].tolist(),
                         "size": exact.size.tolist(), "longitudinal": exact.longitudinal.tolist()}
        info = self._u.evaluate()
        out["flags"] = {k: _flag(info, k) for k in info if np.asarray(_as_np(info[k])).dtype == bool}
        out["gripper"] = self.gripper_pose().to_dict()
        if self.spec.main_part_of is not None:
            out["main_part"] = str(self.spec.main_part_of(self._u))
        return out

    def snapshot(self) -> object:
        """ManiSkill's state dict (every actor's and articulation's pose, velocities, joint positions; the
        controller's targets) and the adapter's gripper command, which ``execute`` holds across rounds. PhysX's
        contacts are in no state dict (see ``fresh_physics``): a restored scene is the same scene, but a move redone
        from it may end a little differently (0.1 mm seen), and contact-based flags (``is_grasped`` in ``state()``)
        read as of the last physics step until the next move."""
        import copy

        # Deep copies (of torch tensors too): the env updates some of its tensors in place.
        return {"adapter": "maniskill", "state": copy.deepcopy(self._u.get_state_dict()),
                "gripper_cmd": self._gripper_cmd, "tracker": self._tracker.snapshot(),
                "elapsed_steps": copy.deepcopy(getattr(self._u, "_elapsed_steps", None))}

    def restore(self, snapshot: object) -> None:
        import copy

        if not (isinstance(snapshot, dict) and snapshot.get("adapter") == "maniskill"):
            raise SimulatorError(f"not a ManiSkill snapshot: {type(snapshot).__name__}")
        state = copy.deepcopy(snapshot["state"])  # set_state_dict may keep references; a snapshot stays reusable
        try:
            self._u.set_state_dict(state)
            if "controller" in state:  # set_state_dict restores the simulation only
                self._u.agent.set_controller_state(state["controller"])
        except Exception as e:
            raise SimulatorError(f"restoring {self.spec.env_id} failed: {e}") from e
        self._gripper_cmd = snapshot["gripper_cmd"]
        self._tracker.restore(snapshot["tracker"])  # scene() then reads as it did at the snapshot
        if snapshot["elapsed_steps"] is not None:
            self._u._elapsed_steps = copy.deepcopy(snapshot["elapsed_steps"])

    def close(self) -> None:
        try:
            self._env.close()
        except Exception:
            pass
