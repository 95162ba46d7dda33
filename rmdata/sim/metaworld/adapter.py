"""MetaWorld adapter (MuJoCo, CPU): reset by seed, one rendered RGB-D + segmentation frame per round from a fixed
camera, scene parts from the segmented depth cloud, goal positions executed closed-loop through MetaWorld's mocap.

Quirks owned here:
- the GL backend is fixed when mujoco is imported: MUJOCO_GL is chosen (EGL, else OSMesa) before that, once;
- MetaWorld ignores ``reset(seed=)``: the adapter seeds ``env.seed()`` and draws placements from the seeded stream;
- ``env.step`` raises past 500 steps: the step counter is rewound before every move (no reward depends on it);
- the hand always points down with its fingers closing along world y: orientations are recorded, not executed;
- the corner cameras render upside down: images are turned 180 degrees and the extrinsic with them;
- observation quaternions differ by task (xyzw, wxyz, zeros): poses are read from ``data`` directly.
Importing this module imports neither mujoco nor metaworld (the adapter does, when it is built); the tasks are
in ``tasks.py``, their specs in ``spec.py``.
"""

from __future__ import annotations

import time
from importlib import metadata

import numpy as np

from rmdata.errors import RendererError, SimulatorError
from rmdata.records import GoalPose, GripperPose, Outcome, Part, SceneInfo
from rmdata.scene.fit import DegenerateCloudError, part_from_box
from rmdata.scene.pose import angle_between_deg, frame_from_axes
from rmdata.sim.metaworld.spec import VIEWS, MetaWorldTask, PartSpec
from rmdata.sim.parts import ExactBoxes, PartTracker
from rmdata.sim.rendering import MUJOCO_GL_HELP, select_gl_backend
from rmdata.sim.simulator import Observation, TaskInfo, deproject
from rmdata.sim.view import is_occluded

GRIPPER_BODY_WORDS = ("hand", "claw", "pad")  # the Sawyer's bodies that are its gripper, by name
POSITION_TOLERANCE = 0.01  # m: a move that ends closer than this counts as reached
ANGLE_NOTE_DEG = 5.0  # an asked orientation further than this from the fixed one is mentioned in the outcome
CONVERGED_POSITION = 0.002  # m: stop stepping once this close ...
CONVERGED_SPEED = 2e-4  # m per step: ... and this still
GAIN = 10.0  # mocap step = clip(GAIN * error, -1, 1) * 1 cm: NOTES' controller, 0.5-3 mm in 23-52 steps
STALL_STEPS = 15  # steps without 0.5 mm of progress before a move counts as blocked
MIN_VISIBLE_POINTS = 20  # fewer visible points than this (occluded part): fall back to the exact geometry
BOUNDS_SLACK = 0.005  # m: goals this far outside the hand's box are still taken as on its edge
GRIP_CLOSE, GRIP_OPEN = 1.0, -1.0  # MetaWorld's last action component
PAD_HALF_THICKNESS = 0.003  # m, MetaWorld's finger pads (box half-size along the opening axis)
# The fixed gripper frame: pointing down, fingers opening along world y.
LONGITUDINAL = np.array([0.0, 0.0, -1.0])
BINORMAL = np.array([0.0, 1.0, 0.0])

def _env_class(env_id: str):
    if env_id == "rm-stack-v3":
        from rmdata.sim.metaworld.stack import SawyerStackEnvV3

        return SawyerStackEnvV3
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return ALL_V3_ENVIRONMENTS[env_id]


# ---------------------------------------------------------------------------------------------------- geometry
def _unit_sphere_points() -> np.ndarray:
    d = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 dtype=np.float64)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _geom_local_points(model, g: int) -> np.ndarray:
    """Points spanning a geom, in its own frame: mesh vertices, sphere samples, else the corners of its AABB."""
    import mujoco

    t = model.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_MESH:
        m = model.geom_dataid[g]
        a, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
        return np.asarray(model.mesh_vert[a:a + n], dtype=np.float64)
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return _unit_sphere_points() * model.geom_size[g][0]
    centre, half = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
    signs = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    return centre + signs * half


def _depth_and_geom_ids(r) -> tuple[np.ndarray, np.ndarray]:
    """Metric depth and per-pixel geom ids (-1: no geom) of the scene last given to ``r``, from ONE render.

    mujoco.Renderer would render twice (its depth mode and its segmentation mode both switch on the segment flags,
    so both passes draw the same picture); on a CPU rasteriser a pass costs about a third of a round's frame, so
    the depth buffer is read from the segmentation pass itself. What is reproduced here from Renderer.render
    (mujoco 3.3.0, the version metaworld 3.1.1 pins): the flags, the reverse-Z to metric conversion, the segid to
    object mapping and the vertical flip; tests/sim/test_metaworld.py checks it equals the two-pass result.
    """
    import mujoco

    scene, model, ctx, rect = r.scene, r.model, r._mjr_context, r._rect
    h, w = r.height, r.width
    ids3 = np.empty((h, w, 3), np.uint8)
    z = np.empty((h, w), np.float32)
    saved = scene.flags.copy()
    try:
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        if r._gl_context:
            r._gl_context.make_current()
        mujoco.mjr_render(rect, scene, ctx)
        mujoco.mjr_readPixels(ids3, z, rect, ctx)
    finally:
        np.copyto(scene.flags, saved)
    # Reverse-Z depth buffer to metres, in float32 constants as glFrustum has them, the division in float64.
    extent = model.stat.extent
    near, far = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
    c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
    dd = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
    depth = (dd / (z.astype(np.float64) + c)).astype(np.float32).astype(np.float64)
    # Colour channels hold segid + 1 (0: background); only geoms are parts (other object types are decorations).
    segid = ids3[..., 0].astype(np.int64) | (ids3[..., 1].astype(np.int64) << 8) | (ids3[..., 2].astype(np.int64) << 16)
    lut = np.full(scene.ngeom + 2, -1, np.int32)  # the last entry: ids no geom has (blended edge colours)
    for g in scene.geoms[:scene.ngeom]:
        if g.segid != -1 and g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
            lut[g.segid + 1] = g.objid
    return np.flipud(depth), np.flipud(lut[np.minimum(segid, scene.ngeom + 1)])


# ---------------------------------------------------------------------------------------------------- the adapter
class MetaWorldSim(ExactBoxes):
    """One MetaWorld env and its renderer in this process."""

    def __init__(self, task: MetaWorldTask, *, image_size: int = 256, scene_source: str = "points",
                 view: str = "1", max_steps_per_move: int = 200, gripper_steps: int = 40):
        if scene_source not in ("points", "mesh"):
            raise ValueError(f"scene_source must be 'points' or 'mesh', not {scene_source!r}")
        if view not in VIEWS:
            raise ValueError(f"view must be one of {', '.join(VIEWS)}, not {view!r}")
        backend = select_gl_backend()
        import mujoco

        self.spec = task
        self.scene_source = scene_source
        self.max_steps = max_steps_per_move
        self.gripper_steps = gripper_steps
        self.camera = VIEWS[view]
        try:
            env = _env_class(task.env_id)()
        except Exception as e:
            raise SimulatorError(f"could not create MetaWorld {task.env_id}: {e}") from e
        # Placements come from env.np_random (seeded in reset) rather than from a task fixed at creation.
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        self._env = env
        model = env.model
        model.light_castshadow[:] = 0  # 2-6x faster frames; NOTES
        model.mat_reflectance[:] = 0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, image_size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, image_size)
        try:
            self._renderer = mujoco.Renderer(model, image_size, image_size)
        except Exception as e:  # PyOpenGL/EGL raise assorted errors; all mean "no usable GL here"
            env.close()
            if backend == "glfw":
                raise RendererError(
                    "mujoco was imported before MUJOCO_GL was set, so it chose GLFW, which needs a display. Set "
                    "MUJOCO_GL=egl (or osmesa) in the environment, or create the MetaWorld task before anything "
                    f"imports mujoco. ({e})") from e
            raise RendererError(f"{MUJOCO_GL_HELP} (GL backend {backend or 'unset'}: {e})") from e
        self._scene_option = mujoco.MjvOption()
        self._scene_option.sitegroup[:] = 0  # goal markers are simulator annotations, not things a camera sees
        self._cam_id = model.camera(self.camera).id
        self._part_geoms = {name: self._geoms_of(p) for name, p in task.parts.items()}
        self._part_points = {name: [(g, _geom_local_points(model, g)) for g in gs]
                             for name, gs in self._part_geoms.items()}
        main = task.parts[task.main_part]
        self._main_collision = {g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(main.body).id
                                and (model.geom_contype[g] or model.geom_conaffinity[g])}
        self._pads = (model.geom("leftpad_geom").id, model.geom("rightpad_geom").id)
        # MetaWorld's tcp_center, by site index: its property looks both sites up by name on every call (~65 us),
        # and the closed loop reads it every physics step.
        self._tcp_sites = (model.site("rightEndEffector").id, model.site("leftEndEffector").id)
        # What can hide a part: the arm (every geom of the body tree the fingers hang from) and the other parts.
        robot_root = model.body_rootid[model.geom_bodyid[self._pads[0]]]
        robot = [g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] == robot_root]
        self._occluders = {name: np.array(robot + [g for n, gs in self._part_geoms.items() if n != name for g in gs])
                           for name in self._part_geoms}
        hand = [g for g in robot if any(w in model.body(model.geom_bodyid[g]).name for w in GRIPPER_BODY_WORDS)]
        self._view = ({n: np.array(gs) for n, gs in self._part_geoms.items()}, np.array(hand, dtype=np.int64),
                      np.array([g for g in robot if g not in hand], dtype=np.int64))
        self._tracker = PartTracker()
        lo, hi = np.asarray(env.mocap_low, float), np.asarray(env.mocap_high, float)
        self._hand_box = (lo, hi)
        self._grip_cmd = GRIP_OPEN
        self._tcp_offset = self._tcp() - self._data.mocap_pos[0]  # TCP minus mocap, ~5 cm down; renewed per reset
        self.info: dict = {}
        self.initial_height = 0.0
        self.task = TaskInfo(
            name=task.name, instruction=task.instruction, env_id=task.env_id,
            env_version=f"metaworld {metadata.version('metaworld')}, mujoco {mujoco.__version__}",
            reset_kwargs={"view": view, "camera": self.camera, "image_size": image_size, "scene_source": scene_source,
                          "seeding": "env.seed(seed), seeded_rand_vec"})

    def _geoms_of(self, p: PartSpec) -> list[int]:
        m = self._env.model
        body = m.body(p.body).id
        out = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and m.geom_group[g] <= 2
               and (not p.geoms or m.geom(g).name in p.geoms) and m.geom(g).name not in p.exclude]
        if not out:
            raise SimulatorError(f"{self.spec.env_id}: part body {p.body!r} has no visible geoms")
        return out

    # ------------------------------------------------------------------ frames and state
    @property
    def _data(self):
        return self._env.data

    def _tcp(self) -> np.ndarray:
        xpos = self._data.site_xpos
        return (xpos[self._tcp_sites[0]] + xpos[self._tcp_sites[1]]) / 2.0  # tcp_center's sum, in its order

    def _finger_gap(self) -> float:
        d = self._data
        return max(0.0, float(abs(d.geom_xpos[self._pads[0]][1] - d.geom_xpos[self._pads[1]][1]))
                   - 2 * PAD_HALF_THICKNESS)

    def gripper_pose(self) -> GripperPose:
        return GripperPose(self._tcp(), LONGITUDINAL, BINORMAL, closed=self._grip_cmd > 0, opening=self._finger_gap())

    def _view_ids(self) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        return self._view

    def _held_parts(self) -> set[str]:
        return {self.spec.main_part} if self.grasped() else set()

    def grasped(self) -> bool:
        """Both finger pads press on the manipulated part."""
        d = self._data
        n = d.ncon
        if n == 0:
            return False
        # The contact list's fields as arrays, once (a struct per contact cost ~6 us each).
        con = d.contact
        force = d.efc_force[con.efc_address[:n]]
        touching = set()
        for a, b, f in zip(con.geom1[:n].tolist(), con.geom2[:n].tolist(), force.tolist(), strict=True):
            pair = {a, b}
            if pair & self._main_collision and f > 0:
                touching |= pair & set(self._pads)
        return len(touching) == 2

    def exact_part(self, name: str) -> Part:
        spec, d = self.spec.parts[name], self._data
        pts = np.concatenate([d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T
                              for g, local in self._part_points[name]])
        R = np.eye(3) if spec.round else d.body(spec.body).xmat.reshape(3, 3).copy()
        return part_from_box(name, pts, R)

    def part_position(self, name: str) -> np.ndarray:
        return self.exact_part(name).center

    def _evaluate(self) -> dict:
        env = self._env
        try:
            _, info = env.evaluate_state(env._get_obs(), np.array([0.0, 0.0, 0.0, self._grip_cmd]))
        except Exception as e:
            raise SimulatorError(f"evaluating {self.spec.env_id} failed: {e}") from e
        return dict(info)

    # ------------------------------------------------------------------ seam
    def reset(self, seed: int) -> Observation:
        try:
            self._env.seed(int(seed))  # reset(seed=) is ignored by MetaWorld
            self._env.reset()
        except Exception as e:
            raise SimulatorError(f"reset of {self.spec.env_id} failed: {e}") from e
        self._grip_cmd = GRIP_OPEN
        self._tracker.reset()  # a new episode: no part has a last round
        self._tcp_offset = self._tcp() - self._data.mocap_pos[0]
        self.initial_height = float(self.part_position(self.spec.main_part)[2])
        self.info = self._evaluate()
        return self.observe()

    def _camera_matrices(self, flip: bool) -> tuple[np.ndarray, np.ndarray]:
        m, d = self._env.model, self._data
        h, w = self._renderer.height, self._renderer.width
        f = 0.5 * h / np.tan(np.radians(m.cam_fovy[self._cam_id]) / 2)  # fovy is vertical; square pixels
        K = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
        # MuJoCo cameras look along -z with y up; OpenCV looks along +z with y down. Turning the image by 180
        # degrees (flip) negates OpenCV's x and y once more.
        axes = np.diag([-1.0, 1.0, -1.0]) if flip else np.diag([1.0, -1.0, -1.0])
        R_cam_to_world = d.cam_xmat[self._cam_id].reshape(3, 3) @ axes
        R = R_cam_to_world.T
        return K, np.concatenate([R, (-R @ d.cam_xpos[self._cam_id])[:, None]], axis=1)

    def observe(self) -> Observation:
        t = time.perf_counter()
        r, d = self._renderer, self._data
        try:
            r.update_scene(d, camera=self._cam_id, scene_option=self._scene_option)
            rgb = r.render()
            depth, geom_ids = _depth_and_geom_ids(r)
        except Exception as e:
            raise RendererError(f"rendering {self.camera} failed: {e}. {MUJOCO_GL_HELP}") from e
        depth[geom_ids < 0] = 0.0  # the sky: no return, as a real depth camera reports it
        # A camera whose up axis points down renders the world upside down (MetaWorld's corner cameras).
        flip = bool(d.cam_xmat[self._cam_id].reshape(3, 3)[2, 1] < 0)
        if flip:
            rgb, depth, geom_ids = rgb[::-1, ::-1], depth[::-1, ::-1], geom_ids[::-1, ::-1]
        K, E = self._camera_matrices(flip)
        return Observation(rgb=np.ascontiguousarray(rgb), depth=np.ascontiguousarray(depth),
                           segmentation=np.ascontiguousarray(geom_ids), intrinsic=K, extrinsic=E,
                           camera=self.camera, timings={"render": time.perf_counter() - t})

    def part_mask(self, obs: Observation, name: str) -> np.ndarray:
        """Pixels of a part in an observation (read-only; its segmentation holds MuJoCo geom ids, -1 for the
        background)."""
        return self._masks(obs)[name]

    def _part_pixels(self, obs: Observation) -> dict[str, np.ndarray]:
        # A part has one or two geoms: comparisons are 2-3 times faster than np.isin's general path.
        seg, out = obs.segmentation, {}
        for name in self.spec.parts:
            first, *rest = self._part_geoms[name]
            mask = seg == first
            for g in rest:
                mask |= seg == g
            out[name] = mask
        return out

    def _scene(self, obs: Observation, truth: bool) -> tuple[SceneInfo, list[Part]]:
        parts, exact = [], []
        for name in self.spec.parts:
            box = self.exact_part(name) if truth or self.scene_source == "mesh" else None
            exact.append(box)
            parts.append(box if self.scene_source == "mesh" else self._seen_part(obs, name, box))
        if self.scene_source != "mesh":
            self._tracker.remember(parts)
        return SceneInfo(tuple(parts), self.gripper_pose()), exact

    def _seen_part(self, obs: Observation, name: str, box: Part | None) -> Part:
        mask, outline = self.part_mask(obs, name), self._outline(obs, name)
        pts = deproject(obs.depth, mask, obs.intrinsic, obs.extrinsic, bounds=outline.bounds)
        try:
            if len(pts) < MIN_VISIBLE_POINTS:
                raise DegenerateCloudError(f"{len(pts)} visible points")
            occluded = is_occluded(outline, self._occluders[name])
            return self._tracker.from_points(name, pts, occluded)
        except DegenerateCloudError:
            # Hidden (by the gripper holding it, or the arm): the exact box keeps the table complete.
            return self._tracker.from_exact(box or self.exact_part(name))

    def _step(self, target: np.ndarray) -> None:
        a = np.clip(GAIN * (target - self._tcp()), -1.0, 1.0)
        _, _, _, _, info = self._env.step(np.append(a, self._grip_cmd).astype(np.float32))
        self.info = info

    def _reachable(self, goal: np.ndarray) -> tuple[np.ndarray, str]:
        """The goal clipped into the box the hand's mocap may move in, and why it had to be clipped ("" if not)."""
        lo, hi = self._hand_box[0] + self._tcp_offset, self._hand_box[1] + self._tcp_offset
        clipped = np.clip(goal, lo, hi)
        why = []
        for k, axis in enumerate("xyz"):
            if goal[k] < lo[k] - BOUNDS_SLACK:
                why.append(f"{axis} = {goal[k]:.3f} is below the lowest {axis} the gripper can reach ({lo[k]:.3f})"
                           if axis == "z" else f"{axis} = {goal[k]:.3f} is less than the gripper's reach "
                                                f"({lo[k]:.3f} to {hi[k]:.3f})")
            elif goal[k] > hi[k] + BOUNDS_SLACK:
                why.append(f"{axis} = {goal[k]:.3f} is more than the gripper's reach ({lo[k]:.3f} to {hi[k]:.3f})")
        return clipped, "; ".join(why)

    def _move(self, target: np.ndarray) -> tuple[int, bool]:
        """Closed-loop steps toward ``target``; returns (steps, stalled)."""
        best, stall, prev = np.inf, 0, self._tcp()
        for steps in range(1, self.max_steps + 1):
            self._step(target)
            p = self._tcp()
            err = float(np.linalg.norm(p - target))
            if err < CONVERGED_POSITION and float(np.linalg.norm(p - prev)) < CONVERGED_SPEED:
                return steps, False
            prev = p
            # Blocked (by the table, an object, the arm's own reach): no progress; the mocap would otherwise keep
            # running ahead of the hand and press ever harder.
            if err < best - 5e-4:
                best, stall = err, 0
            else:
                stall += 1
                if stall >= STALL_STEPS:
                    return steps, err > POSITION_TOLERANCE
        return self.max_steps, float(np.linalg.norm(self._tcp() - target)) > POSITION_TOLERANCE

    def _actuate(self, target: np.ndarray) -> int:
        """Hold the position while the fingers move, until they stop (closed on a part, or fully open/closed)."""
        prev, still = self._finger_gap(), 0
        for steps in range(1, self.gripper_steps + 1):
            self._step(target)
            gap = self._finger_gap()
            still = still + 1 if abs(gap - prev) < 2e-4 else 0
            prev = gap
            if steps >= 8 and still >= 3:
                return steps
        return self.gripper_steps

    def _angle_error(self, goal: GoalPose) -> float:
        try:
            R_goal = frame_from_axes(goal.longitudinal, goal.binormal)
        except ValueError:
            return 180.0
        # The two fingers are alike: b and -b are the same grasp.
        return min(angle_between_deg(R_goal, frame_from_axes(LONGITUDINAL, s * BINORMAL)) for s in (1.0, -1.0))

    def execute(self, goal: GoalPose) -> Outcome:
        """Move the TCP to the goal position (orientation is fixed in MetaWorld), then open/close if asked."""
        target, out_of_box = self._reachable(np.asarray(goal.position, dtype=np.float64))
        self._env.curr_path_length = 0  # MetaWorld raises past 500 steps per episode; a move takes at most ~250
        try:
            steps, stalled = self._move(target)
            new_cmd = GRIP_CLOSE if goal.gripper == 1 else GRIP_OPEN
            if new_cmd != self._grip_cmd:
                self._grip_cmd = new_cmd
                steps += self._actuate(target)
            if stalled:
                # Let go of whatever blocked the hand: put the mocap back on it, so it stops pressing.
                self._data.mocap_pos[0] = self._tcp() - self._tcp_offset
        except Exception as e:
            raise SimulatorError(f"stepping {self.spec.env_id} failed: {e}") from e
        err = float(np.linalg.norm(self._tcp() - goal.position))
        ang = self._angle_error(goal)
        ok = err <= POSITION_TOLERANCE and not out_of_box
        if out_of_box:
            msg = f"the target is out of reach: {out_of_box}; the gripper stopped {err * 100:.1f} cm from it"
        elif not ok:
            msg = (f"the gripper stopped {err * 100:.1f} cm away from the target: the pose is out of reach or "
                   "something blocks the way")
        else:
            msg = ""
        if ang > ANGLE_NOTE_DEG:
            note = (f"the gripper cannot turn here (it always points down with its fingers closing along y), so it "
                    f"kept that orientation, {ang:.0f} degrees from the one asked")
            msg = f"{msg}; {note}" if msg else note
        return Outcome(status="reached" if ok else "unreachable", position_error=err, angle_error_deg=ang,
                       steps=steps, gripper_closed=self._grip_cmd > 0, success=self.success(), message=msg)

    def success(self) -> bool:
        return bool(self.spec.success(self))

    def state(self) -> dict:
        out: dict = {}
        for name, spec in self.spec.parts.items():
            exact = self.exact_part(name)
            out[name] = {"position": exact.center.tolist(), "quat_wxyz": self._data.body(spec.body).xquat.tolist(),
                         "size": exact.size.tolist(), "longitudinal": exact.longitudinal.tolist(),
                         "round": spec.round}
        out["flags"] = {"grasped": self.grasped(), "success": self.success()}
        out["main_part"] = self.spec.main_part
        out["gripper"] = self.gripper_pose().to_dict()
        return out

    def snapshot(self) -> object:
        """MuJoCo's whole integration state (qpos, qvel, act, warm start, ctrl, applied forces, mocap pose, time)
        plus what the adapter and MetaWorld keep beside it: the gripper command, the part tracker, the TCP offset, the
        last info and MetaWorld's frame-stacked previous observation (every ``_get_obs`` shifts it, so it is part of
        the state)."""
        import mujoco

        m, d, env = self._env.model, self._data, self._env
        physics = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(m, d, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        return {"adapter": "metaworld", "physics": physics, "grip_cmd": self._grip_cmd,
                "tracker": self._tracker.snapshot(),
                "tcp_offset": self._tcp_offset.copy(), "info": dict(self.info), "initial_height": self.initial_height,
                "prev_obs": np.copy(env._prev_obs),
                "last_stable_obs": None if env._last_stable_obs is None else np.copy(env._last_stable_obs)}

    def restore(self, snapshot: object) -> None:
        import mujoco

        if not (isinstance(snapshot, dict) and snapshot.get("adapter") == "metaworld"):
            raise SimulatorError(f"not a MetaWorld snapshot: {type(snapshot).__name__}")
        m, d, env, snap = self._env.model, self._data, self._env, snapshot
        mujoco.mj_setState(m, d, snap["physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(m, d)  # positions of bodies, sites and contacts follow from qpos only after this
        self._grip_cmd, self._tcp_offset = snap["grip_cmd"], snap["tcp_offset"].copy()
        self._tracker.restore(snap["tracker"])  # scene() then reads as it did at the snapshot
        self.info, self.initial_height = dict(snap["info"]), snap["initial_height"]
        env._prev_obs = np.copy(snap["prev_obs"])
        env._last_stable_obs = None if snap["last_stable_obs"] is None else np.copy(snap["last_stable_obs"])

    def close(self) -> None:
        # Free the GL context explicitly: left to the garbage collector at exit, EGL raises from __del__.
        for closer in (getattr(self, "_renderer", None), getattr(self, "_env", None)):
            try:
                if closer is not None:
                    closer.close()
            except Exception:
                pass
