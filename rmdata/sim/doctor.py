"""`rmdata doctor`: do the simulators' renderers work here? Says what is missing instead of a SAPIEN or MuJoCo
traceback. Both are checked: SAPIEN (ManiSkill3) through Vulkan, MuJoCo (MetaWorld) through EGL or OSMesa."""

from __future__ import annotations

import time

from rmdata.errors import RendererError

MUJOCO_TASK = "mw_close_drawer"  # the quickest MetaWorld task to build


def _render_once(task: str, help_text: str) -> float:
    from rmdata.sim.tasks import get_task

    t = time.perf_counter()
    sim = get_task(task).make(image_size=64)
    try:
        obs = sim.reset(0)
        if obs.rgb.size == 0 or int(obs.rgb.max()) == 0:
            raise RendererError(f"{task}: the renderer produced an empty (black) frame. {help_text}")
    finally:
        sim.close()
    return time.perf_counter() - t


def check_renderer() -> str:
    """Create one task of each simulator, render one frame each, and report; raises RendererError with a fix when
    either cannot. MuJoCo goes first: ManiSkill imports mujoco too, and mujoco fixes its GL backend on import."""
    from rmdata.sim.rendering import MUJOCO_GL_HELP, VULKAN_HELP, select_gl_backend
    from rmdata.sim.tasks import DEFAULT_TASK

    mujoco_s = _render_once(MUJOCO_TASK, MUJOCO_GL_HELP)
    backend = select_gl_backend()
    sapien_s = _render_once(DEFAULT_TASK, VULKAN_HELP)
    return (f"renderer ok: MuJoCo ({backend}): {MUJOCO_TASK} created, reset and rendered in {mujoco_s:.1f} s\n"
            f"renderer ok: SAPIEN (Vulkan): {DEFAULT_TASK} created, reset and rendered in {sapien_s:.1f} s")
