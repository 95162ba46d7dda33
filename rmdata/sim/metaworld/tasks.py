"""MetaWorld's tasks as task-registry entries: four of its own (basketball, soccer, drawer close) and rmdata's stack
task on its arm and table (``stack.py``), each under the paper's two camera views.

Importing this module is cheap: the adapter (and with it mujoco and metaworld) is imported when a task is made.
"""

from __future__ import annotations

from collections.abc import Callable

from rmdata.sim.entry import TaskEntry, check_choice
from rmdata.sim.metaworld.spec import VIEWS, MetaWorldTask, PartSpec, SuccessView


def info_success(sim: SuccessView) -> bool:
    return bool(sim.info.get("success", 0.0))


LIFT_HEIGHT = 0.08  # m above its initial height: a lift task's part counts as lifted


def grasp_lift_success(sim: SuccessView) -> bool:
    # basketball-v3's own success is the hoop shot; "grasp the basketball" is MetaWorld's grasp flag (lifted 3 cm,
    # no contact check) plus both pads on the ball and a real lift.
    lift = sim.part_position(sim.spec.main_part)[2] - sim.initial_height
    return bool(sim.info.get("grasp_success", 0.0)) and sim.grasped() and lift >= LIFT_HEIGHT


MW_SPECS: dict[str, MetaWorldTask] = {
    "mw_grasp_basketball": MetaWorldTask(
        "mw_grasp_basketball", "basketball-v3", "grasp the basketball and lift it",
        {"basketball": PartSpec("basketball", round=True), "hoop": PartSpec("hooplink")},
        "basketball", grasp_lift_success,
        f"MetaWorld basketball-v3 as a grasp task: success when both fingers hold the ball {LIFT_HEIGHT * 100:.0f} cm "
        "above where it lay"),
    "mw_soccer": MetaWorldTask(
        "mw_soccer", "soccer-v3", "move the soccer ball into the gate",
        {"soccer ball": PartSpec("soccer_ball1", round=True), "gate": PartSpec("soccer_goal")},
        "soccer ball", info_success, "MetaWorld soccer-v3; success: the ball within 7 cm of the gate's centre"),
    "mw_stack": MetaWorldTask(
        "mw_stack", "rm-stack-v3", "stack the green cube on top of the blue cube",
        {"green cube": PartSpec("green_cube"), "blue cube": PartSpec("blue_cube")},
        "green cube", info_success,
        "two 4 cm cubes on MetaWorld's table and arm (pick-place scene); success: green resting on blue, not held"),
    "mw_close_drawer": MetaWorldTask(
        "mw_close_drawer", "drawer-close-v3", "close the drawer",
        {"drawer handle": PartSpec("drawer_link", geoms=("objGeom",)),
         "drawer": PartSpec("drawer_link", exclude=("objGeom",)), "cabinet": PartSpec("drawercase_link")},
        "drawer handle", info_success, "MetaWorld drawer-close-v3; success: the drawer pushed within 5.5 cm of shut"),
}


def _factory(name: str) -> Callable[..., object]:
    def make(view: str | None = None, variant: str | None = None, **options):
        from rmdata.sim.metaworld.adapter import MetaWorldSim  # mujoco and metaworld load here, when a task is made

        view = check_choice(view, tuple(VIEWS), "view", name)
        check_choice(variant, ("metaworld",), "variant", name)
        return MetaWorldSim(MW_SPECS[name], view=view, **options)

    return make


MW_TASKS: dict[str, TaskEntry] = {
    name: TaskEntry(name, "metaworld", spec.instruction, tuple(spec.parts), _factory(name), views=tuple(VIEWS),
                    variants=("metaworld",), description=spec.description)
    for name, spec in MW_SPECS.items()}
