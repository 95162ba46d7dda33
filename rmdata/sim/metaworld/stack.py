"""A MetaWorld stacking task (MetaWorld has none): two 4 cm cubes on MetaWorld's own table, arm and mocap control.

``SawyerStackEnvV3`` subclasses MetaWorld's pick-place env, so that the hand, the mocap weld, the 500-step cap and
the seeding behave exactly as in every MetaWorld task; only the scene file, the placement and the evaluation differ.
Importing this module imports metaworld and mujoco: import it inside factories only.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from gymnasium.spaces import Box
from metaworld.envs.sawyer_pick_place_v3 import SawyerPickPlaceEnvV3

XML_PATH = Path(__file__).parent / "assets" / "sawyer_stack.xml"
ENV_ID = "rm-stack-v3"
CUBE_HALF = 0.02  # m
MIN_SEPARATION = 0.10  # m between the cubes' centres at reset: room for the open fingers (9 cm) around either
MAX_YAW = np.pi / 6  # rad: the cubes are placed turned a little, so that their axes are not all the world's
STACK_XY = 0.02  # m: green centre within this (half a cube) of the blue one's, horizontally ...
STACK_Z = 0.006  # m: ... with its centre one cube height above the blue one's, to within this ...
REST_SPEED = 0.05  # m/s: ... and still, i.e. resting rather than falling past


def _metaworld_asset_dir() -> Path:
    import metaworld

    return Path(metaworld.__file__).parent / "assets" / "sawyer_xyz"


def model_xml() -> str:
    """Our scene file with its MetaWorld-relative includes, meshes and textures resolved against the installed
    metaworld: MuJoCo resolves those relative to the top file's folder, which is ours, not MetaWorld's."""
    base = _metaworld_asset_dir()
    text = XML_PATH.read_text()
    text = re.sub(r'file="([^"]+)"', lambda m: f'file="{(base / m.group(1)).resolve()}"', text)
    # The included files name their meshes and textures "../objects/...", relative to MetaWorld's sawyer_xyz/.
    return re.sub(r"<mujoco>", f'<mujoco model="{ENV_ID}">\n<compiler meshdir="{base}" texturedir="{base}"/>',
                  text, count=1)


class SawyerStackEnvV3(SawyerPickPlaceEnvV3):
    """Stack the green cube on the blue cube. ``info["success"]``: green resting on blue, not held."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # rand vec: green x, y, yaw, blue x, y, yaw. Green nearer the robot, blue farther, both on the pick-place
        # area the arm reaches well from its rest pose.
        self._random_reset_space = Box(np.array([-0.12, 0.56, -MAX_YAW, -0.12, 0.72, -MAX_YAW]),
                                       np.array([0.12, 0.66, MAX_YAW, 0.12, 0.82, MAX_YAW]), dtype=np.float64)
        self.init_config["obj_init_pos"] = np.array([0.0, 0.6, CUBE_HALF])

    @property
    def model_name(self) -> str:
        return str(XML_PATH)  # must exist for gymnasium; _initialize_simulation reads it with resolved includes

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = mujoco.MjModel.from_xml_string(model_xml())
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ objects
    def _cube_pos(self, colour: str) -> np.ndarray:
        return self.data.body(f"{colour}_cube").xpos.copy()

    def _get_id_main_object(self) -> int:
        return self.data.geom("green_cube_geom").id

    def _get_pos_objects(self) -> np.ndarray:
        return np.concatenate([self._cube_pos("green"), self._cube_pos("blue")])

    def _get_quat_objects(self) -> np.ndarray:
        return np.concatenate([self.data.body("green_cube").xquat, self.data.body("blue_cube").xquat])

    def _place(self, colour: str, x: float, y: float, yaw: float) -> None:
        adr = self.model.joint(f"{colour}_cube_joint").qposadr[0]
        vadr = self.model.joint(f"{colour}_cube_joint").dofadr[0]
        qpos, qvel = self.data.qpos.copy(), self.data.qvel.copy()
        qpos[adr:adr + 7] = [x, y, CUBE_HALF, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        qvel[vadr:vadr + 6] = 0.0
        self.set_state(qpos, qvel)

    def reset_model(self) -> np.ndarray:
        self._reset_hand()
        vec = self._get_state_rand_vec()
        while np.linalg.norm(vec[:2] - vec[3:5]) < MIN_SEPARATION:
            vec = self._get_state_rand_vec()
        self._place("green", *vec[:3])
        self._place("blue", *vec[3:])
        self.obj_init_pos = self._cube_pos("green")
        self._target_pos = self._cube_pos("blue") + np.array([0.0, 0.0, 2 * CUBE_HALF])  # green's centre, stacked
        self.model.site("goal").pos = self._target_pos
        self.init_tcp = self.tcp_center
        return self._get_obs()

    # ------------------------------------------------------------------ evaluation
    def stacked(self) -> bool:
        green, blue = self._cube_pos("green"), self._cube_pos("blue")
        vadr = self.model.joint("green_cube_joint").dofadr[0]
        speed = float(np.linalg.norm(self.data.qvel[vadr:vadr + 3]))
        return bool(np.linalg.norm(green[:2] - blue[:2]) <= STACK_XY
                    and abs(green[2] - blue[2] - 2 * CUBE_HALF) <= STACK_Z and speed <= REST_SPEED)

    def evaluate_state(self, obs: np.ndarray, action: np.ndarray) -> tuple[float, dict[str, Any]]:
        held = bool(self.touching_main_object)
        success = self.stacked() and not held
        green = self._cube_pos("green")
        info = {
            "success": float(success),
            "near_object": float(np.linalg.norm(green - self.tcp_center) <= 0.03),
            "grasp_success": float(held and green[2] > self.obj_init_pos[2] + 0.01),
            "obj_to_target": float(np.linalg.norm(green - self._target_pos)),
            "grasp_reward": 0.0,
            "in_place_reward": 0.0,
            "unscaled_reward": float(success),
        }
        return float(success), info


def make_env() -> SawyerStackEnvV3:
    return SawyerStackEnvV3()
