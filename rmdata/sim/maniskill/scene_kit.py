"""What every procedural ManiSkill3 table scene shares: the Panda on ManiSkill's table, the camera, shape builders,
seeded placement, and ``RmTableEnv``, the base scene every task env extends.

Conventions (shared with the adapter in ``adapter.py``): the table top is z = 0 (TableSceneBuilder), the Panda base
sits at (-0.615, 0, 0) like in ManiSkill's own table tasks, +x points away from the robot. Every named part is its own
actor or articulation *link*, so that it gets its own segmentation id. Every reset puts the arm at a fixed start
configuration and every object at a place drawn from a generator seeded by the episode seed, with zero velocities,
so a reset is reproducible by seed. Importing this module imports ManiSkill and SAPIEN, but registers no env.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose

ROBOT_BASE = (-0.615, 0.0, 0.0)
MAX_STEPS = 100_000  # the adapter steps the unwrapped env and keeps its own round budget: no TimeLimit cut-off
# SAPIEN capsules and cylinders lie along their local x axis; this turns x into z (an upright can, a flat disc).
X_TO_Z = (np.sqrt(0.5), 0.0, -np.sqrt(0.5), 0.0)
STATIC_SPEED = 0.02  # m/s: a part slower than this is resting
HANDLE_FRICTION = 2.0  # as the Panda's finger pads
ROUND_DAMPING = 2.0  # angular damping of round objects (1/s)
LYING_DAMPING = 10.0  # angular damping of a lying capsule (1/s): it settles within a few tenths of a second
# The table tasks' camera: in front of the table, left of the robot's reach, looking back and down at the objects.
# Measured over the scripted solves (6 seeds x 5 tasks, every round, arm starting at ManiSkill's rest pose): the arm
# hid a part (< 20 visible points) in 3% of the rounds, against 26% for a view over the robot's left shoulder and 83%
# over its head, and the parts' centres were off by 7 mm on average (12 mm from the shoulder). With START_QPOS: 4%.
# The drawer scenes have their own camera.
CAMERA_EYE = (0.3, 0.3, 0.6)
CAMERA_TARGET = (-0.1, 0.0, 0.05)
CAMERA_FOV = 1.0  # rad


# ---------------------------------------------------------------------------------------------------------- helpers
def yaw_q(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _material(color) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=[*color[:3], 1.0], roughness=0.7)


def unit_sphere_mesh() -> str:
    """Path of a unit icosphere OBJ, written once into a cache folder: SAPIEN builds convex shapes and visuals from
    files only, and a sphere mesh scaled per axis is an ellipsoid (a fruit that does not roll, a spoon bowl)."""
    folder = Path(os.environ.get("RMDATA_CACHE_DIR", Path.home() / ".cache" / "rmdata")) / "meshes"
    path = folder / "unit_icosphere_3.obj"
    if not path.exists():
        import trimesh

        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".obj")
        with os.fdopen(fd, "w") as f:
            f.write(trimesh.exchange.obj.export_obj(trimesh.creation.icosphere(subdivisions=3, radius=1.0)))
        os.replace(tmp, path)  # atomic: a concurrent process sees the old state or the whole file
    return str(path)


def add_shape(builder, kind: str, color, *, pose=None, density: float = 500.0, friction: float | None = None,
              **size) -> None:
    """One collision shape and its identical visual on an actor or link builder. ``kind``: box (half_size), cylinder /
    capsule (radius, half_length; along local x), ellipsoid (radii). ``friction``: the surface's, else PhysX's
    default."""
    pose = pose or sapien.Pose()
    mat = _material(color)
    surface = None if friction is None else sapien.physx.PhysxMaterial(friction, friction, 0.0)
    phys = dict(pose=pose, density=density, material=surface)
    if kind == "box":
        builder.add_box_collision(half_size=size["half_size"], **phys)
        builder.add_box_visual(pose=pose, half_size=size["half_size"], material=mat)
    elif kind in ("cylinder", "capsule"):
        getattr(builder, f"add_{kind}_collision")(radius=size["radius"], half_length=size["half_length"], **phys)
        getattr(builder, f"add_{kind}_visual")(pose=pose, radius=size["radius"], half_length=size["half_length"],
                                              material=mat)
    elif kind == "ellipsoid":
        mesh = unit_sphere_mesh()
        builder.add_convex_collision_from_file(mesh, scale=size["radii"], **phys)
        builder.add_visual_from_file(mesh, pose=pose, scale=size["radii"], material=mat)
    else:
        raise ValueError(f"unknown shape kind {kind!r}")


def set_pose(obj, p, q=(1.0, 0.0, 0.0, 0.0)) -> None:
    """Place an actor or an articulation's root and zero its velocities (a reset must not inherit motion)."""
    obj.set_pose(Pose.create_from_pq(torch.tensor([p], dtype=torch.float32), torch.tensor([q], dtype=torch.float32)))
    zero = torch.zeros((1, 3))
    if hasattr(obj, "set_root_linear_velocity"):
        obj.set_root_linear_velocity(zero)
        obj.set_root_angular_velocity(zero)
        if obj.max_dof:
            obj.set_qvel(torch.zeros((1, obj.max_dof)))
    else:
        obj.set_linear_velocity(zero)
        obj.set_angular_velocity(zero)


def sample_apart(rng: np.random.Generator, n: int, lo, hi, min_dist: float, tries: int = 1000) -> np.ndarray:
    """n xy points uniform in the box [lo, hi], pairwise at least min_dist apart (rejection sampling)."""
    for _ in range(tries):
        pts = rng.uniform(lo, hi, size=(n, 2))
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        if (d[np.triu_indices(n, 1)] >= min_dist).all():
            return pts
    raise RuntimeError(f"cannot place {n} objects {min_dist} m apart in {lo}..{hi}")


def position_of(obj) -> np.ndarray:
    return obj.pose.p[0].cpu().numpy().astype(np.float64)


def speed_of(obj) -> float:
    return float(torch.linalg.norm(obj.linear_velocity[0]))


def _flags(**kw) -> dict:
    """evaluate() returns batched bool tensors, like ManiSkill's own tasks."""
    return {k: torch.tensor([bool(v)]) for k, v in kw.items()}


# ------------------------------------------------------------------------------------------------------- the base
class RmTableEnv(BaseEnv):
    """The table, the Panda, the camera and the reset plumbing; subclasses build and place their objects.

    Subclass hooks: ``_build()`` (create objects), ``_place(rng)`` (pose every object; ``rng`` is seeded by the
    episode seed), ``_checks()`` (a dict of named booleans, "success" among them). ``instruction`` and ``main_part``
    may be set per episode in ``_place``.
    """

    SUPPORTED_ROBOTS = ["panda"]
    SUPPORTED_REWARD_MODES = ("sparse", "none")
    instruction = ""
    main_part = ""
    camera_eye, camera_target = CAMERA_EYE, CAMERA_TARGET
    # The arm's joints at reset (7 arm joints + 2 fingers). ManiSkill's rest pose hangs the hand 18 cm over the middle
    # of the table, where it hides objects behind it from the camera; tucked, the hand waits up and back, pointing
    # down (TCP at (-0.2, 0, 0.4), from the Panda's IK started at the rest pose), and no part is hidden at reset.
    START_QPOS = (0.0, -0.4505, 0.0, -2.3428, 0.0, 1.8923, 0.7854, 0.04, 0.04)

    def __init__(self, *args, robot_uids="panda", **kwargs):
        kwargs.setdefault("reward_mode", "sparse")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=self.camera_eye, target=self.camera_target)
        return [CameraConfig("base_camera", pose, 256, 256, CAMERA_FOV, 0.01, 100)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=[0.6, 0.7, 0.6], target=[0.0, 0.0, 0.15])
        return CameraConfig("render_camera", pose, 512, 512, 1, 0.01, 100)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=ROBOT_BASE))

    def _load_scene(self, options: dict):
        self.table_scene = TableSceneBuilder(self, robot_init_qpos_noise=0.0)
        self.table_scene.build()
        self._build()

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            self.table_scene.initialize(env_idx)  # table; robot base and rest pose
            self.agent.reset(torch.tensor([self.START_QPOS], dtype=torch.float32))
            # ManiSkill seeds torch with the episode seed around this call: derive numpy's generator from it.
            rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,))))
            self._place(rng)

    def _get_obs_extra(self, info: dict):
        return dict(tcp_pose=self.agent.tcp_pose.raw_pose)

    def evaluate(self):
        return _flags(**self._checks())

    def _build(self) -> None:
        raise NotImplementedError

    def _place(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _checks(self) -> dict:
        raise NotImplementedError

    # --------------------------------------------------------------------------- shared building and checks
    def _actor(self, name: str, kind: str, color, *, density: float = 500.0, pose=None, **size):
        b = self.scene.create_actor_builder()
        add_shape(b, kind, color, pose=pose, density=density, **size)
        if kind == "ellipsoid":
            # A round body released on the table rolls away (PhysX has no rolling resistance). An invisible flat
            # footing under it (as an apple's flattened bottom) lets it stand, and damping stops its rocking.
            rx, ry, rz = size["radii"]
            b.add_cylinder_collision(pose=sapien.Pose([0, 0, 0.002 - rz], X_TO_Z), radius=0.6 * min(rx, ry),
                                     half_length=0.002, density=density)
        b.set_initial_pose(sapien.Pose(p=[0, 0, 1.0 + 0.3 * len(self.scene.actors)]))  # apart until placed
        actor = b.build(name=name)
        if kind == "ellipsoid":
            actor.set_angular_damping(ROUND_DAMPING)
        elif kind == "capsule":
            # A capsule lying down rolls as freely (a released carrot rolled 6 cm across the plate and off it, a
            # nudged one 5 cm over three rounds): a real carrot is no perfect cylinder and hardly rolls at all.
            actor.set_angular_damping(LYING_DAMPING)
        return actor

    def _grasped(self, obj) -> bool:
        return bool(self.agent.is_grasping(obj)[0])

    def _resting_on(self, obj, support, inside: float, above: float) -> bool:
        """``obj`` rests on ``support``: its centre within ``inside`` (xy) of the support's centre, higher than
        ``above`` over the support's centre, not held and still."""
        d = position_of(obj) - position_of(support)
        return (float(np.linalg.norm(d[:2])) <= inside and float(d[2]) >= above and not self._grasped(obj)
                and speed_of(obj) < STATIC_SPEED)


def register(env_id: str):
    return register_env(env_id, max_episode_steps=MAX_STEPS)
