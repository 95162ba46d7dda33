"""The scene table from the camera in the real simulator: boxes as exact as the visible faces allow, and a table that
depends on the seed and the moves only (the part tracker is reset with the episode and rewound with a snapshot)."""

from __future__ import annotations

import numpy as np
import pytest

from rmdata.records import GoalPose
from rmdata.sim.tasks import get_task

pytestmark = pytest.mark.sim

CUBE = 0.04


@pytest.fixture(scope="module")
def sim():
    s = get_task("stack_cube").make()
    yield s
    s.close()


def _table(scene) -> list[np.ndarray]:
    return [np.concatenate([p.center, p.size, p.longitudinal, p.normal, p.binormal]) for p in scene.parts]


@pytest.mark.parametrize("seed", range(5))
def test_first_round_cubes_are_4cm_cubes_resting_upright(sim, seed):
    # Seen from the camera, a cube shows its top and one or two sides; looking nearly straight at a side, PCA of the
    # top and that side reads a cube tilted by ~42 degrees, 5.6 x 4.0 x 2.9 cm (seed 1's green cube did).
    est, exact = sim.scene_with_truth(sim.reset(seed))
    for p, q in zip(est.parts, exact.parts, strict=True):
        assert p.source.startswith("points") and p.n_points >= 50, p
        np.testing.assert_allclose(p.size, CUBE, atol=0.005, err_msg=p.name)
        assert p.normal @ [0, 0, 1] > np.cos(np.radians(5)), p
        assert np.linalg.norm(p.center - q.center) < 0.005, (p, q)


def test_the_same_seed_and_moves_give_the_same_table_and_a_snapshot_rewinds_it(sim):
    def rounds():
        scene = sim.scene(sim.reset(2))
        tables = [_table(scene)]
        cube = scene.part("green cube")
        goals = [GoalPose([*cube.center[:2], z], [0, 0, -1], cube.binormal, 0) for z in (0.12, 0.06)]
        snap = None
        for goal in goals:  # down over the green cube: the arm hides some of the yellow one, whose box is held
            sim.execute(goal)
            if snap is None:
                snap = sim.snapshot()
            tables.append(_table(sim.scene(sim.observe())))
        return tables, snap, goals

    first, snap, goals = rounds()
    again, _, _ = rounds()
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(np.array(a), np.array(b))
    sim.restore(snap)  # back to after the first move: the second move redone reads as it did
    np.testing.assert_array_equal(np.array(_table(sim.scene(sim.observe()))), np.array(first[1]))
    sim.execute(goals[1])
    np.testing.assert_allclose(np.array(_table(sim.scene(sim.observe()))), np.array(first[2]), atol=1e-3)
