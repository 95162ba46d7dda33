"""`rmdata doctor`: does the simulator's renderer work here? Says what is missing instead of a SAPIEN traceback."""

from __future__ import annotations

import time

from rmdata.errors import RendererError


def check_renderer() -> str:
    """Create the default task, render one frame, and report; raises RendererError with a fix when it cannot."""
    from rmdata.sim.rendering import VULKAN_HELP
    from rmdata.sim.tasks import DEFAULT_TASK, get_task

    t = time.perf_counter()
    sim = get_task(DEFAULT_TASK).make(image_size=64)
    try:
        obs = sim.reset(0)
        if obs.rgb.size == 0 or int(obs.rgb.max()) == 0:
            raise RendererError("the renderer produced an empty (black) frame. " + VULKAN_HELP)
    finally:
        sim.close()
    return f"renderer ok: {DEFAULT_TASK} created, reset and rendered in {time.perf_counter() - t:.1f} s"
