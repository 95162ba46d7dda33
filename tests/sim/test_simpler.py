"""--variant simpler without SIMPLER's assets (they come from a model hub, never fetched at run time)."""

from __future__ import annotations

import pytest

from rmdata.errors import ConfigError, SimulatorError
from rmdata.sim.maniskill import simpler
from rmdata.sim.maniskill.tasks import SIMPLER_TASKS
from rmdata.sim.tasks import get_task


def test_the_three_bridge_tasks_offer_the_variant():
    assert set(SIMPLER_TASKS) == set(simpler.SIMPLER_SCENES)
    for name in SIMPLER_TASKS:
        assert get_task(name).variants == ("procedural", "simpler")
    assert get_task("lift_can").variants == ("procedural",)


@pytest.mark.parametrize("task", SIMPLER_TASKS)
def test_absent_assets_say_what_is_missing_and_how_to_get_it(tmp_path, monkeypatch, task):
    monkeypatch.setenv("MS_ASSET_DIR", str(tmp_path))
    with pytest.raises(SimulatorError) as e:
        get_task(task).make(variant="simpler")
    msg = str(e.value)
    assert "bridge_v2_real2sim" in msg and "widowx250s" in msg and str(tmp_path) in msg
    assert "download_asset" in msg and "procedural" in msg
    # with only the robot present, only the scene assets are named
    (tmp_path / "data" / "robots" / "widowx").mkdir(parents=True)
    assert simpler.missing_assets() == ["bridge_v2_real2sim"]


@pytest.mark.parametrize("task", ["lift_can", "move_near", "open_drawer", "close_drawer"])
def test_google_robot_tasks_have_no_simpler_scene_in_maniskill3(task):
    with pytest.raises(ConfigError, match="ManiSkill2"):
        get_task(task).make(variant="simpler")


@pytest.mark.parametrize("task", SIMPLER_TASKS)
def test_simpler_scenes_report_the_registry_part_names_of_their_variant(task):
    entry = get_task(task)
    names = entry.parts_for("simpler")
    assert names == tuple(simpler.SIMPLER_SCENES[task][1])
    # the manipulated object is the procedural scene's (SIMPLER's spoon is one mesh: "spoon", not "spoon handle")
    assert names[0].split()[0] == entry.parts_for("procedural")[0].split()[0]
    assert entry.parts_for(None) == entry.parts
    assert set(names) - {"spoon"} <= set(entry.parts)


@pytest.mark.sim
def test_the_recorded_control_mode_is_the_one_the_env_runs():
    """A spec that asks for another controller (SIMPLER's WidowX takes delta targets) records it, not pd_ee_pose."""
    import dataclasses

    from rmdata.sim.maniskill.adapter import ManiSkillSim
    from rmdata.sim.maniskill.tasks import SUITE, maniskill_task

    spec = dataclasses.replace(maniskill_task(SUITE[0]), env_kwargs={"control_mode": "pd_ee_delta_pose"})
    sim = ManiSkillSim(spec, image_size=64)
    try:
        assert sim.task.reset_kwargs["control_mode"] == "pd_ee_delta_pose"
        assert sim._u.control_mode == "pd_ee_delta_pose"
    finally:
        sim.close()
