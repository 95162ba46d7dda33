"""Five of the paper's seven SIMPLER-style tasks as procedural ManiSkill3 scenes for the Panda arm, built from
primitives only (no asset download ever): lift a can, move one object near another, stack cubes, put a carrot on a
plate, put a spoon on a towel. The drawer tasks are in ``drawer.py``; what every scene shares is in ``scene_kit.py``.

Importing this module registers the envs with ManiSkill (``register_env``); import it only where ManiSkill is wanted.
"""

from __future__ import annotations

import numpy as np
import sapien

from rmdata.scene.pose import quat_wxyz_to_matrix
from rmdata.sim.maniskill.scene_kit import (
    STATIC_SPEED,
    X_TO_Z,
    RmTableEnv,
    add_shape,
    position_of,
    register,
    sample_apart,
    set_pose,
    speed_of,
    yaw_q,
)


# --------------------------------------------------------------------------------------------- 1. lift the can
@register("RmLiftCan-v1")
class LiftCanEnv(RmTableEnv):
    """A standing soda can (SIMPLER's "pick coke can"); success: grasped with its bottom 10 cm above the table."""

    instruction = "pick up the can and lift it"
    main_part = "can body"
    CAN_RADIUS, CAN_HEIGHT = 0.032, 0.12
    LIFT = 0.10

    def _build(self):
        self.can = self._actor("can", "cylinder", (0.8, 0.05, 0.05), density=300.0, pose=sapien.Pose(q=X_TO_Z),
                               radius=self.CAN_RADIUS, half_length=self.CAN_HEIGHT / 2)

    def _place(self, rng):
        # Shifted toward the robot (SIMPLER's appendix shifts the can by -0.1 m in x for reachability).
        x, y = rng.uniform([-0.15, -0.15], [0.05, 0.15])
        set_pose(self.can, [x, y, self.CAN_HEIGHT / 2], yaw_q(rng.uniform(-np.pi, np.pi)))

    def can_bottom(self) -> float:
        """Lowest point of the can over the table, also when it tilts in the gripper."""
        axis = quat_wxyz_to_matrix(self.can.pose.q[0].cpu().numpy())[:, 2]
        tilt = float(np.sqrt(max(0.0, 1.0 - axis[2] ** 2)))
        return float(position_of(self.can)[2] - self.CAN_HEIGHT / 2 * abs(axis[2]) - self.CAN_RADIUS * tilt)

    def _checks(self):
        grasped = self._grasped(self.can)
        lifted = self.can_bottom() >= self.LIFT
        return dict(success=grasped and lifted, is_grasped=grasped, is_lifted=lifted)


# ---------------------------------------------------------------------------------------------- 2. move near
@register("RmMoveNear-v1")
class MoveNearEnv(RmTableEnv):
    """Three small objects in a row; per seed one is to be moved near another ("move the apple near the sponge").
    Success (SIMPLER's move-near): the moved object rests within NEAR of the target, the others moved < KEEP."""

    instruction = "move the {object} near the {target}"
    # "Near": centres within 7 cm in xy. The objects touch at 4.3-5 cm; the part centres seen from one camera are
    # off by up to ~1 cm (visible faces only), so a goal-pose oracle can aim at ~5 cm and still land inside.
    NEAR, KEEP = 0.07, 0.03
    # name -> (shape, colour, size). Flattened ellipsoids rest without rolling (PhysX has no rolling friction: a true
    # sphere nudged once rolls away). At most 4.4 cm wide, for the 8 cm gripper and room between them.
    OBJECTS = {
        "apple": ("ellipsoid", (0.75, 0.08, 0.08), dict(radii=(0.021, 0.021, 0.018))),
        "orange": ("ellipsoid", (1.0, 0.5, 0.05), dict(radii=(0.022, 0.022, 0.019))),
        "sponge": ("box", (0.55, 0.8, 0.2), dict(half_size=(0.022, 0.015, 0.012))),
    }

    def _build(self):
        self.objects = {n: self._actor(n, kind, color, density=400.0, **size)
                        for n, (kind, color, size) in self.OBJECTS.items()}
        for n, actor in self.objects.items():  # the adapter finds parts by attribute name
            setattr(self, n, actor)
        self.resting_z = {n: (size.get("radii") or size.get("half_size"))[2]  # centre height on the table
                          for n, (_, _, size) in self.OBJECTS.items()}

    def _place(self, rng):
        names = list(self.OBJECTS)
        order = rng.permutation(len(names))
        x0 = rng.uniform(-0.14, 0.0)
        self.start = {}
        for slot, k in enumerate(order):  # a row across the table, 13 cm apart, jittered
            n = names[k]
            x, y = x0 + rng.uniform(-0.02, 0.02), (slot - 1) * 0.13 + rng.uniform(-0.015, 0.015)
            set_pose(self.objects[n], [x, y, self.resting_z[n]], yaw_q(rng.uniform(-np.pi, np.pi)))
            self.start[n] = np.array([x, y])
        src, dst = rng.choice(len(names), size=2, replace=False)
        self.source, self.target = names[src], names[dst]
        self.instruction = MoveNearEnv.instruction.format(object=self.source, target=self.target)
        self.main_part = self.source

    def _checks(self):
        xy = {n: position_of(a)[:2] for n, a in self.objects.items()}
        moved = self.objects[self.source]
        near = float(np.linalg.norm(xy[self.source] - xy[self.target])) <= self.NEAR
        others_kept = all(np.linalg.norm(xy[n] - self.start[n]) < self.KEEP for n in xy if n != self.source)
        on_table = abs(position_of(moved)[2] - self.resting_z[self.source]) < 0.01
        grasped = self._grasped(moved)
        resting = on_table and not grasped and speed_of(moved) < STATIC_SPEED
        return dict(success=near and others_kept and resting, is_grasped=grasped, is_near=near,
                    others_kept=others_kept)


# --------------------------------------------------------------------------------------------- 3. stack cubes
@register("RmStackCube-v1")
class StackCubeEnv(RmTableEnv):
    """A green 4 cm cube onto a yellow one; success: green on yellow, still, released."""

    instruction = "stack the green cube on top of the yellow cube"
    main_part = "green cube"
    HALF = 0.02

    def _build(self):
        self.green = self._actor("green_cube", "box", (0.1, 0.75, 0.15), half_size=[self.HALF] * 3)
        self.yellow = self._actor("yellow_cube", "box", (0.95, 0.85, 0.1), half_size=[self.HALF] * 3)

    def _place(self, rng):
        for cube, (x, y) in zip((self.green, self.yellow), sample_apart(rng, 2, [-0.15, -0.12], [0.05, 0.12], 0.1),
                                strict=True):
            set_pose(cube, [x, y, self.HALF], yaw_q(rng.uniform(-np.pi, np.pi)))

    def _checks(self):
        d = position_of(self.green) - position_of(self.yellow)
        on = float(np.linalg.norm(d[:2])) <= self.HALF and abs(float(d[2]) - 2 * self.HALF) <= 0.008
        grasped = self._grasped(self.green)
        return dict(success=on and not grasped and speed_of(self.green) < STATIC_SPEED, is_grasped=grasped,
                    is_green_on_yellow=on)


# ----------------------------------------------------------------------------------- 4./5. put X on Y (shared)
class PutOnEnv(RmTableEnv):
    """An object to carry and a flat support, placed apart; subclasses give shapes and the success geometry."""

    MIN_APART = 0.2
    AREA = ([-0.2, -0.2], [0.06, 0.2])

    def _place(self, rng):
        (ox, oy), (sx, sy) = sample_apart(rng, 2, *self.AREA, self.MIN_APART)
        self._place_object(ox, oy, rng.uniform(-np.pi, np.pi))
        set_pose(self.support, [sx, sy, self.SUPPORT_HALF_THICKNESS], yaw_q(rng.uniform(-np.pi, np.pi)))


@register("RmPutCarrotOnPlate-v1")
class PutCarrotOnPlateEnv(PutOnEnv):
    """A carrot (an orange capsule lying down) and a plate (a thin disc); success: the carrot rests on the plate."""

    instruction = "put the carrot on the plate"
    main_part = "carrot"
    CARROT_RADIUS, CARROT_HALF_LENGTH = 0.014, 0.042  # 11.2 cm long
    PLATE_RADIUS, SUPPORT_HALF_THICKNESS = 0.095, 0.006

    def _build(self):
        self.carrot = self._actor("carrot", "capsule", (0.95, 0.45, 0.05), radius=self.CARROT_RADIUS,
                                  half_length=self.CARROT_HALF_LENGTH)
        self.support = self.plate = self._actor(
            "plate", "cylinder", (0.92, 0.92, 0.88), density=1500.0, pose=sapien.Pose(q=X_TO_Z),
            radius=self.PLATE_RADIUS, half_length=self.SUPPORT_HALF_THICKNESS)

    def _place_object(self, x, y, yaw):
        set_pose(self.carrot, [x, y, self.CARROT_RADIUS], yaw_q(yaw))

    def _checks(self):
        # Centre over the disc and higher than a carrot lying on the table beside the plate could be.
        on = self._resting_on(self.carrot, self.plate, self.PLATE_RADIUS - 0.01,
                              self.SUPPORT_HALF_THICKNESS + self.CARROT_RADIUS / 2)
        return dict(success=on, is_grasped=self._grasped(self.carrot), is_carrot_on_plate=on)


@register("RmPutSpoonOnTowel-v1")
class PutSpoonOnTowelEnv(PutOnEnv):
    """A spoon (a box handle and an ellipsoid bowl: two links of one free articulation on a fixed joint, so each
    has its own segmentation id while the spoon stays one rigid body) and a flat towel; success: the spoon's centre
    rests over the towel's footprint."""

    instruction = "put the spoon on the towel"
    main_part = "spoon handle"
    HANDLE_HALF = (0.05, 0.008, 0.006)  # 10 cm x 1.6 cm x 1.2 cm
    BOWL_RADII = (0.028, 0.02, 0.01)
    BOWL_OFFSET = 0.024  # bowl centre beyond the handle's end: the two overlap by 4 mm, a seamless spoon
    TOWEL_HALF, SUPPORT_HALF_THICKNESS = 0.075, 0.003  # 15 x 15 cm, 6 mm thick

    def _build(self):
        b = self.scene.create_articulation_builder()
        handle = b.create_link_builder()
        handle.set_name("handle")
        add_shape(handle, "box", (0.75, 0.75, 0.78), half_size=self.HANDLE_HALF)
        bowl = b.create_link_builder(handle)
        bowl.set_name("bowl")
        bowl.set_joint_name("bowl_joint")
        # Both bottoms level with each other, so the spoon lies flat on the table.
        dz = self.BOWL_RADII[2] - self.HANDLE_HALF[2]
        bowl.set_joint_properties("fixed", [], sapien.Pose([self.HANDLE_HALF[0] + self.BOWL_OFFSET, 0, dz]),
                                  sapien.Pose())
        add_shape(bowl, "ellipsoid", (0.7, 0.7, 0.74), radii=self.BOWL_RADII)
        b.set_initial_pose(sapien.Pose(p=[0.0, 0.5, 1.0]))
        self.spoon = b.build(name="spoon", fix_root_link=False)
        self.spoon_handle, self.spoon_bowl = self.spoon.links_map["handle"], self.spoon.links_map["bowl"]
        self.support = self.towel = self._actor(
            "towel", "box", (0.45, 0.62, 0.8), density=300.0,
            half_size=(self.TOWEL_HALF, self.TOWEL_HALF, self.SUPPORT_HALF_THICKNESS))

    def _place_object(self, x, y, yaw):
        # (x, y) is the spoon's middle; the root (handle) frame lies behind it along the spoon.
        tip = self.HANDLE_HALF[0] + self.BOWL_OFFSET + self.BOWL_RADII[0]  # bowl's far end, from the handle centre
        back = (tip - self.HANDLE_HALF[0]) / 2
        set_pose(self.spoon, [x - back * np.cos(yaw), y - back * np.sin(yaw), self.HANDLE_HALF[2]], yaw_q(yaw))

    def spoon_center(self) -> np.ndarray:
        return (position_of(self.spoon_handle) + position_of(self.spoon_bowl)) / 2

    def _checks(self):
        R = quat_wxyz_to_matrix(self.towel.pose.q[0].cpu().numpy())
        local = R.T @ (self.spoon_center() - position_of(self.towel))
        # Over the footprint and higher than a spoon lying on the table (its centre 3 mm over the towel's) could be.
        over = bool((np.abs(local[:2]) <= self.TOWEL_HALF).all() and local[2] >= 2.5 * self.SUPPORT_HALF_THICKNESS)
        grasped = self._grasped(self.spoon_handle) or self._grasped(self.spoon_bowl)
        still = speed_of(self.spoon_handle) < STATIC_SPEED
        return dict(success=over and not grasped and still, is_grasped=grasped, is_spoon_on_towel=over)

