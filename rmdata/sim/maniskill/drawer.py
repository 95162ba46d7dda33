"""The drawer tasks (open it, close it) as a procedural ManiSkill3 scene for the Panda: a cabinet articulation built
from boxes, its drawer on a prismatic joint and its handle on a link of its own (its own segmentation id).

Importing this module registers the envs with ManiSkill (``register_env``); import it only where ManiSkill is wanted.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from rmdata.sim.maniskill.scene_kit import (
    HANDLE_FRICTION,
    ROBOT_BASE,
    X_TO_Z,
    RmTableEnv,
    add_shape,
    register,
    set_pose,
    yaw_q,
)


# -------------------------------------------------------------------------------------------- 6./7. the drawer
class DrawerEnv(RmTableEnv):
    """A cabinet (fixed body) with one drawer on a prismatic joint (0..0.22 m) and a vertical bar handle on its own
    link; the front faces the robot.

    Reaching a low handle from the rest pose swings the arm into the table (the IK ignores joint limits and starts
    from the current joints), so each episode starts from START_QPOS: the hand already pointing 60 degrees down toward
    the cabinet, fingers opening sideways, above and behind the handle region. From there the grasp frame for the
    vertical bar needs (almost) no turn, and every goal pose of the open/close sequences (pre-grasp, grasp, pull 0.2 m
    or push shut, back off) stays 0.3 rad or more inside the joint limits, with no IK branch flip (checked with the
    Panda's IK over the placement range). 45 degrees down drove joint 6 onto its limit for handles near the robot; a
    horizontal approach needs sideways-elbow solutions; a horizontal bar needs the hand rolled 90 degrees, and its
    20 cm width then reaches into the cabinet front.
    """

    main_part = "drawer handle"
    # From the robot's left, lower than the table view: sees the drawer front, the handle and the cabinet top, and
    # the hand at START_QPOS hides none of them.
    camera_eye, camera_target = (-0.3, 0.6, 0.5), (0.15, 0.0, 0.12)
    TRAVEL = 0.22
    D, W, H = 0.30, 0.40, 0.28  # cabinet depth (x), width (y), height
    Z0, Z1 = 0.08, 0.24  # the drawer opening; the handle's centre sits at mid-height, 0.16 m over the table
    WALL = 0.02
    FRONT_T = 0.018  # drawer front thickness
    # A short vertical bar (5.6 cm tall), 3.5 cm off the front. Short, because a hand pointing 60 degrees down closes
    # on the bar's middle and the bar's upper end comes 0.87 cm closer to the palm per cm up: the palm is 3.4 cm
    # behind the TCP, so a bar reaching more than ~3.9 cm above its middle hits it (and pushes the drawer).
    HANDLE_OUT, HANDLE_HALF_LEN, HANDLE_R = 0.035, 0.02, 0.008
    # Handle this far from the robot base in the closed state (SIMPLER's appendix too shifts the cabinet away from
    # the robot for reachability). Nearer, a drawer pulled fully open brings the hand so close to the base that the
    # IK flips joints 1 and 3 by pi (shoulder near its singularity) when backing off.
    HANDLE_DISTANCE = (0.73, 0.77)
    # From the Panda's IK (many start guesses, the in-limit solution nearest the rest pose): TCP at (-0.05, 0, 0.33),
    # pointing along (0.5, 0, -0.866), fingers opening along (0, -1, 0). Gripper open.
    START_QPOS = (0.0, -0.1347, 0.0, -2.4191, 0.0, 2.808, 0.7854, 0.04, 0.04)
    JOINT_DAMPING, JOINT_FRICTION = 2.0, 0.05

    def _build(self):
        D, W, H, Z0, Z1, t = self.D, self.W, self.H, self.Z0, self.Z1, self.WALL
        wood, front, metal = (0.55, 0.38, 0.22), (0.78, 0.62, 0.42), (0.2, 0.2, 0.22)
        b = self.scene.create_articulation_builder()
        b.disable_self_collisions = True  # links sit millimetres apart; only the robot and objects should touch
        body = b.create_link_builder()
        body.set_name("body")
        for (cx, cy, cz), (hx, hy, hz) in [((0, 0, Z0 / 2), (D / 2, W / 2, Z0 / 2)),  # plinth
                                           ((0, 0, (Z1 + H) / 2), (D / 2, W / 2, (H - Z1) / 2)),  # top
                                           ((0, -(W - t) / 2, (Z0 + Z1) / 2), (D / 2, t / 2, (Z1 - Z0) / 2)),
                                           ((0, (W - t) / 2, (Z0 + Z1) / 2), (D / 2, t / 2, (Z1 - Z0) / 2)),
                                           (((D - t) / 2, 0, (Z0 + Z1) / 2), (t / 2, W / 2, (Z1 - Z0) / 2))]:
            add_shape(body, "box", wood, pose=sapien.Pose([cx, cy, cz]), half_size=[hx, hy, hz])
        # Cabinet frame: origin at the bottom centre, the front face at x = -D/2 facing -x (the robot). The prismatic
        # axis is the joint frame's x; turned by 180 degrees about z, opening (q > 0) moves the drawer toward -x.
        turn = yaw_q(np.pi)
        drawer = b.create_link_builder(body)
        drawer.set_name("drawer_front")
        drawer.set_joint_name("drawer_joint")
        drawer.set_joint_properties("prismatic", [[0.0, self.TRAVEL]],
                                    sapien.Pose([-D / 2, 0, (Z0 + Z1) / 2], turn), sapien.Pose([0, 0, 0], turn),
                                    damping=self.JOINT_DAMPING)
        add_shape(drawer, "box", front, pose=sapien.Pose([-self.FRONT_T / 2, 0, 0]),
                  half_size=[self.FRONT_T / 2, W / 2 - 0.004, (Z1 - Z0) / 2 - 0.003])
        tray = b.create_link_builder(drawer)  # the box behind the front: seen when open, never a named part
        tray.set_name("tray")
        tray.set_joint_name("tray_joint")
        tray.set_joint_properties("fixed", [], sapien.Pose(), sapien.Pose())
        depth, half_w, half_h = D - t - 0.01, W / 2 - t - 0.005, (Z1 - Z0) / 2 - 0.01
        for (cx, cy, cz), (hx, hy, hz) in [((depth / 2, 0, -half_h), (depth / 2, half_w, 0.005)),
                                           ((depth / 2, -half_w + 0.005, 0), (depth / 2, 0.005, half_h)),
                                           ((depth / 2, half_w - 0.005, 0), (depth / 2, 0.005, half_h)),
                                           ((depth - 0.005, 0, 0), (0.005, half_w, half_h))]:
            add_shape(tray, "box", wood, pose=sapien.Pose([cx, cy, cz]), half_size=[hx, hy, hz])
        handle = b.create_link_builder(drawer)  # its own link: its own segmentation id
        handle.set_name("handle")
        handle.set_joint_name("handle_joint")
        handle.set_joint_properties("fixed", [], sapien.Pose([-self.FRONT_T - self.HANDLE_OUT, 0, 0]), sapien.Pose())
        # A rubber-gripped bar: the fingers hold it by friction alone while pulling (they close across the pull).
        add_shape(handle, "capsule", metal, pose=sapien.Pose(q=X_TO_Z), radius=self.HANDLE_R,
                  half_length=self.HANDLE_HALF_LEN, friction=HANDLE_FRICTION)
        for side in (-1, 1):  # the posts holding the bar off the front (+x points into the cabinet)
            add_shape(handle, "box", metal, pose=sapien.Pose([self.HANDLE_OUT / 2, 0, side * self.HANDLE_HALF_LEN]),
                      half_size=[self.HANDLE_OUT / 2, 0.005, 0.005])
        b.set_initial_pose(sapien.Pose(p=[0.5, 0, 0]))
        self.cabinet = b.build(name="cabinet", fix_root_link=True)
        links = self.cabinet.links_map
        self.cabinet_body, self.drawer_front, self.drawer_handle = links["body"], links["drawer_front"], links["handle"]
        self.drawer_joint = self.cabinet.joints_map["drawer_joint"]
        # The articulation builder drops joint friction: set it (and the damping, once more) on the built joint.
        for j in self.drawer_joint._objs:
            j.set_drive_properties(0.0, self.JOINT_DAMPING)
            j.friction = self.JOINT_FRICTION

    def _place(self, rng):
        dist = rng.uniform(*self.HANDLE_DISTANCE)
        y = rng.uniform(-0.08, 0.08)
        yaw = rng.uniform(-np.radians(8), np.radians(8))
        # The cabinet's origin lies behind the handle along its facing direction.
        back = self.D / 2 + self.FRONT_T + self.HANDLE_OUT
        hx = ROBOT_BASE[0] + dist
        set_pose(self.cabinet, [hx + back * np.cos(yaw), y + back * np.sin(yaw), 0.0], yaw_q(yaw))
        self.cabinet.set_qpos(torch.tensor([[self._start_opening(rng)]]))

    def opening(self) -> float:
        return float(self.cabinet.qpos[0, 0])

    def _start_opening(self, rng) -> float:
        raise NotImplementedError


@register("RmOpenDrawer-v1")
class OpenDrawerEnv(DrawerEnv):
    instruction = "open the drawer"
    OPENED = 0.15

    def _start_opening(self, rng):
        return 0.0

    def _checks(self):
        return dict(success=self.opening() >= self.OPENED, is_grasped=self._grasped(self.drawer_handle))


@register("RmCloseDrawer-v1")
class CloseDrawerEnv(DrawerEnv):
    instruction = "close the drawer"
    CLOSED = 0.02

    def _start_opening(self, rng):
        return rng.uniform(0.15, 0.2)

    def _checks(self):
        return dict(success=self.opening() <= self.CLOSED, is_grasped=self._grasped(self.drawer_handle))
