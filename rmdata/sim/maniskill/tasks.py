"""ManiSkill3's tasks as task-registry entries: the paper's seven SIMPLER-style tasks on procedural scenes
(``scenes.py``, ``drawer.py``), and two of ManiSkill's own (StackCube-v1, PickCube-v1 as a lift).

Importing this module is cheap: ManiSkill, SAPIEN and torch are imported by the factories, when a task is made.
Part names follow the registry's convention ("<object>" or "<object> <part>"; ``parts[0]`` is the manipulated one,
for move_near the episode's moved object comes from ``state()["main_part"]``).
"""

from __future__ import annotations

from dataclasses import dataclass

from rmdata.sim.entry import TaskEntry, check_choice
from rmdata.sim.maniskill.simpler import simpler_parts

SIMPLER_TASKS = ("stack_cube", "put_carrot_on_plate", "put_spoon_on_towel")  # those with a ManiSkill3 real2sim scene


@dataclass(frozen=True)
class SuiteTask:
    name: str
    env_id: str
    instruction: str  # may hold {placeholders} that the env fills per episode
    parts: dict[str, str]  # part name -> env attribute holding the actor or link
    description: str


SUITE = (
    SuiteTask("lift_can", "RmLiftCan-v1", "pick up the can and lift it", {"can body": "can"},
              "a standing can (r 3.2 cm, h 12 cm); success: grasped with its bottom 10 cm above the table"),
    SuiteTask("move_near", "RmMoveNear-v1", "move the {object} near the {target}",
              {"apple": "apple", "orange": "orange", "sponge": "sponge"},
              "three objects in a row, one moved near another (chosen per seed); success: centres within 7 cm (xy), "
              "released and resting, the others moved less than 3 cm"),
    SuiteTask("stack_cube", "RmStackCube-v1", "stack the green cube on top of the yellow cube",
              {"green cube": "green", "yellow cube": "yellow"},
              "two 4 cm cubes; success: green on yellow, released and still"),
    SuiteTask("put_carrot_on_plate", "RmPutCarrotOnPlate-v1", "put the carrot on the plate",
              {"carrot": "carrot", "plate": "plate"},
              "a lying carrot (capsule, 11 cm) and a plate (disc, 19 cm); success: the carrot rests on the plate"),
    SuiteTask("put_spoon_on_towel", "RmPutSpoonOnTowel-v1", "put the spoon on the towel",
              {"spoon handle": "spoon_handle", "spoon bowl": "spoon_bowl", "towel": "towel"},
              "a spoon (handle + bowl, one rigid body) and a 15 cm towel; success: the spoon rests on the towel"),
    SuiteTask("open_drawer", "RmOpenDrawer-v1", "open the drawer",
              {"drawer handle": "drawer_handle", "drawer front": "drawer_front", "cabinet": "cabinet_body"},
              "a cabinet with one drawer (0-0.22 m), closed at reset; success: opened at least 0.15 m"),
    SuiteTask("close_drawer", "RmCloseDrawer-v1", "close the drawer",
              {"drawer handle": "drawer_handle", "drawer front": "drawer_front", "cabinet": "cabinet_body"},
              "the same cabinet, the drawer open 0.15-0.2 m at reset; success: closed to at most 0.02 m"),
)


def _episode_instruction(env) -> str:
    return env.instruction


def _episode_main_part(env) -> str:
    return env.main_part


def maniskill_task(task: SuiteTask):
    """The adapter's spec of a suite task (imports ManiSkill and registers the scenes)."""
    from rmdata.sim.maniskill.adapter import ManiSkillTask, ensure_quiet_assets, task_success

    # The scenes import ManiSkill, which imports mujoco: the asset prompt and MuJoCo's GL backend are set first, as
    # the adapter does, or a MetaWorld task made later in this process finds GLFW and no display.
    ensure_quiet_assets()
    import rmdata.sim.maniskill.drawer  # noqa: F401  (registers the Rm*Drawer-v1 envs with ManiSkill)
    import rmdata.sim.maniskill.scenes  # noqa: F401  (registers the other Rm*-v1 envs)

    return ManiSkillTask(task.name, task.env_id, task.instruction, dict(task.parts), task_success, task.description,
                         instruction_of=_episode_instruction, main_part_of=_episode_main_part)


def _make(task: SuiteTask):
    def make(view: str | None = None, variant: str | None = None, **options):
        from rmdata.sim.maniskill.adapter import ManiSkillSim

        check_choice(view, ("default",), "view", task.name)
        if variant == "simpler":  # its own messages: which tasks have a SIMPLER scene, which assets are missing
            from rmdata.sim.maniskill.simpler import make_simpler

            return make_simpler(task.name, **options)
        check_choice(variant, ("procedural",), "variant", task.name)
        # A fresh scene per reset (+0.2 s): PhysX keeps contact state across resets that no state dict restores, so
        # without it an episode would depend on the episodes run before it, not only on its seed.
        return ManiSkillSim(maniskill_task(task), **{"fresh_physics": True, **options})

    return make


SUITE_TASKS: dict[str, TaskEntry] = {
    t.name: TaskEntry(t.name, "maniskill3", t.instruction, tuple(t.parts), _make(t),
                      variants=("procedural", "simpler") if t.name in SIMPLER_TASKS else ("procedural",),
                      variant_parts={"simpler": simpler_parts(t.name)} if t.name in SIMPLER_TASKS else {},
                      description=f"ManiSkill3 procedural scene {t.env_id}: {t.description}")
    for t in SUITE}


# ---------------------------------------------------------------------------------- ManiSkill3's own tasks
def _builtin(spec_name: str):
    def make(view: str | None = None, variant: str | None = None, **options):
        from rmdata.sim.maniskill.adapter import ManiSkillSim

        check_choice(view, ("default",), "view", spec_name)
        check_choice(variant, ("builtin",), "variant", spec_name)
        # A fresh scene per reset, as for the suite's tasks: PickCube's grasp flag read "grasped" right after a reset
        # that followed an episode ending with the cube in the fingers (PhysX's contacts outlive a state reset).
        return ManiSkillSim(BUILTIN_SPECS[spec_name](), **{"fresh_physics": True, **options})

    return make


def _stack_cube_spec():
    from rmdata.sim.maniskill.adapter import ManiSkillTask, stack_success

    return ManiSkillTask("ms3_stack_cube", "StackCube-v1", "stack the red cube on top of the green cube",
                         {"red cube": "cubeA", "green cube": "cubeB"}, stack_success,
                         "ManiSkill3 StackCube-v1: two 4 cm cubes, random placement and yaw")


def _lift_cube_spec():
    from rmdata.sim.maniskill.adapter import ManiSkillTask, lift_success

    return ManiSkillTask("lift_cube", "PickCube-v1", "pick up the red cube and lift it",
                         {"red cube": "cube"}, lift_success,
                         "ManiSkill3 PickCube-v1 as a lift task: success when the cube is grasped "
                         "10 cm above the table")


BUILTIN_SPECS = {"ms3_stack_cube": _stack_cube_spec, "lift_cube": _lift_cube_spec}

BUILTIN_TASKS: dict[str, TaskEntry] = {
    "ms3_stack_cube": TaskEntry("ms3_stack_cube", "maniskill3", "stack the red cube on top of the green cube",
                                ("red cube", "green cube"), _builtin("ms3_stack_cube"), variants=("builtin",),
                                description="ManiSkill3's own StackCube-v1 with its own success flag"),
    "lift_cube": TaskEntry("lift_cube", "maniskill3", "pick up the red cube and lift it",
                           ("red cube",), _builtin("lift_cube"), variants=("builtin",),
                           description="ManiSkill3 PickCube-v1; success: grasped 10 cm above the table"),
}
