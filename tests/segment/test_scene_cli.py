"""``rmdata scene`` end to end: a simulator's held-out frame recorded as a RealSense ROS 2 bag (colour, aligned depth in
millimetres, camera_info), segmented by the bundled segmenter over the bundled support database, back-projected and
fitted: the part's row must sit where the simulator put the part."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rmdata.segment.defaults import DEFAULT_CHECKPOINT, DEFAULT_DATABASE
from rmdata.testing.bags import write_realsense_bag

TASK, SEED, PART = "lift_can", 10_000, "can body"  # a query seed: never a support seed of the database


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from rmdata.sim.tasks import get_task

    sim = get_task(TASK).make(image_size=256, scene_source="points")
    try:
        obs = sim.reset(SEED)
        truth = sim.scene(obs).part(PART)
    finally:
        sim.close()
    tmp = tmp_path_factory.mktemp("scene")
    mm = np.round(np.nan_to_num(obs.depth) * 1000).astype(np.uint16)
    bag = write_realsense_bag(tmp / "bag", "rosbag2", [(obs.rgb, mm)], obs.intrinsic, mcap=True)
    extrinsics = tmp / "T.json"
    extrinsics.write_text(json.dumps({"T_camera_world": np.asarray(obs.extrinsic).tolist()}))
    return bag, extrinsics, truth, tmp


def _rmdata(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "rmdata", *args], capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.mark.sim
@pytest.mark.proc
def test_a_recorded_bag_gives_the_part_where_the_simulator_put_it(recorded):
    bag, extrinsics, truth, tmp = recorded
    assert DEFAULT_CHECKPOINT.is_dir() and DEFAULT_DATABASE.is_dir()
    run = _rmdata("scene", "--bag", str(bag), "--parts", PART, "--extrinsics", str(extrinsics), "--json",
                  "--masks-out", str(tmp / "masks"))
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    (row,) = [p for p in result["scene"]["parts"] if p["name"] == PART]
    centre = np.array(row["center"])
    assert np.linalg.norm(centre - truth.center) < 0.015, (centre, truth.center)
    assert result["gripper_assumed"] is True  # no robot state was given: the stand-in row is flagged
    assert (tmp / "masks" / "can_body.png").is_file()
    prompt = _rmdata("scene", "--bag", str(bag), "--parts", PART, "--extrinsics", str(extrinsics),
                     "--instruction", "pick up the can")
    assert prompt.returncode == 0, prompt.stderr
    assert PART in prompt.stdout and "pick up the can" in prompt.stdout


@pytest.mark.sim
@pytest.mark.proc
def test_a_part_the_database_does_not_hold_is_a_clear_error(recorded):
    bag, extrinsics, _, _ = recorded
    run = _rmdata("scene", "--bag", str(bag), "--parts", "purple giraffe", "--extrinsics", str(extrinsics))
    assert run.returncode != 0 and "Traceback" not in run.stderr
    assert "purple giraffe" in run.stderr
