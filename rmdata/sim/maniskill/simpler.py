"""``--variant simpler``: the same task names on ManiSkill3's real-to-sim SIMPLER scenes, when their assets are here.

SIMPLER's scenes need ManiSkill's ``bridge_v2_real2sim`` assets and the WidowX robot, both fetched from a model hub;
rmdata never downloads at run time, so without them it says what is missing and how to get it. Only the three
Bridge (WidowX) tasks exist in ManiSkill3; SIMPLER's Google-robot tasks (pick coke can, move near, drawers) exist only
on the ManiSkill2 stack, and rmdata runs them as procedural scenes instead.

The WidowX takes *delta* end-effector targets, not absolute ones: ``SimplerSim`` turns each absolute goal into a
bounded delta per step, so everything above the adapter stays the same. This path cannot be exercised without the
assets (they are not on PyPI); it is kept deliberately thin.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rmdata.errors import ConfigError, SimulatorError

# task -> (ManiSkill3 env id, {part name: entry of the env's ``objs`` dict}, instruction). The names are the
# procedural scenes' where the object is the same; SIMPLER's spoon is one mesh with one segmentation id, so it is
# "spoon" (the procedural spoon's handle and bowl are two links). The first part is the manipulated one.
SIMPLER_SCENES = {
    "stack_cube": ("StackGreenCubeOnYellowCubeBakedTexInScene-v1",
                   {"green cube": "objs[baked_green_cube_3cm]", "yellow cube": "objs[baked_yellow_cube_3cm]"},
                   "stack the green cube on top of the yellow cube"),
    "put_carrot_on_plate": ("PutCarrotOnPlateInScene-v1",
                            {"carrot": "objs[bridge_carrot_generated_modified]",
                             "plate": "objs[bridge_plate_objaverse_larger]"}, "put the carrot on the plate"),
    "put_spoon_on_towel": ("PutSpoonOnTableClothInScene-v1",
                           {"spoon": "objs[bridge_spoon_generated_modified]",
                            "towel": "objs[table_cloth_generated_shorter]"}, "put the spoon on the towel"),
}
WIDOWX_CONTROL = "arm_pd_ee_target_delta_pose_align2_gripper_pd_joint_pos"
MAX_STEP_POS = 0.02  # m per control step: the delta controller is driven in small bounded steps
MAX_STEP_ROT = 0.15  # rad per control step


def simpler_parts(task: str) -> tuple[str, ...]:
    """The part names a SIMPLER scene reports, manipulated part first (the task registry lists them per variant)."""
    return tuple(SIMPLER_SCENES[task][1])


def _first_part(name: str):
    return lambda env: name


def asset_dir() -> Path:
    # ManiSkill's own rule (mani_skill.ASSET_DIR), computed here so that checking costs no ManiSkill import.
    return Path(os.getenv("MS_ASSET_DIR", os.path.join(os.path.expanduser("~"), ".maniskill"))) / "data"


def missing_assets() -> list[str]:
    need = {"bridge_v2_real2sim": asset_dir() / "tasks" / "bridge_v2_real2sim_dataset",
            "widowx250s": asset_dir() / "robots" / "widowx"}
    return [name for name, path in need.items() if not path.is_dir()]


def check_available(task: str) -> None:
    """Raise a clear error when ``task`` has no SIMPLER scene here, saying why and what to do."""
    if task not in SIMPLER_SCENES:
        raise ConfigError(
            f"task {task!r} has no SIMPLER scene in ManiSkill3: SIMPLER's Google-robot tasks exist only on the "
            f"ManiSkill2 stack. Use the procedural variant (the default); the SIMPLER variant exists for: "
            f"{', '.join(SIMPLER_SCENES)}")
    missing = missing_assets()
    if missing:
        cmds = " and ".join(f"'python -m mani_skill.utils.download_asset {m} -y'" for m in missing)
        raise SimulatorError(
            f"the SIMPLER scene of {task!r} needs ManiSkill assets that are not installed in {asset_dir()}: "
            f"{', '.join(missing)}. On a machine with network access run {cmds} (MS_ASSET_DIR chooses the folder), "
            "then copy that folder here; or use the procedural variant, which needs no download.")


def make_simpler(task: str, **options):
    check_available(task)
    from rmdata.sim.maniskill.adapter import ManiSkillTask, task_success

    env_id, parts, instruction = SIMPLER_SCENES[task]
    spec = ManiSkillTask(task, env_id, instruction, parts, task_success, f"SIMPLER real2sim scene {env_id}",
                         env_kwargs={"control_mode": WIDOWX_CONTROL}, main_part_of=_first_part(next(iter(parts))))
    return _simpler_sim_class()(spec, **options)


def _simpler_sim_class():
    from rmdata.scene.pose import matrix_to_euler_xyz
    from rmdata.sim.maniskill.adapter import ManiSkillSim

    class SimplerSim(ManiSkillSim):
        """The WidowX of SIMPLER's scenes, driven toward absolute goals through its delta end-effector controller."""

        def _step(self, pos_root: np.ndarray, euler: np.ndarray, grip: float) -> None:
            import torch
            from scipy.spatial.transform import Rotation

            p, R = self._tcp()
            root_p, root_R = self._root()
            cur_root = root_R.T @ (p - root_p)
            dp = np.clip(pos_root - cur_root, -MAX_STEP_POS, MAX_STEP_POS)
            R_target = Rotation.from_euler("XYZ", euler).as_matrix()
            dR = R_target @ (root_R.T @ R).T
            drot = np.clip(matrix_to_euler_xyz(dR), -MAX_STEP_ROT, MAX_STEP_ROT)
            action = torch.tensor(np.concatenate([dp, drot, [grip]])[None], dtype=torch.float32)
            self._u.step(action)

    return SimplerSim
