"""The shipped scripted teacher, in the real simulator, on every task: one short episode each, honest and noisy,
and every turn it writes is fit to train on (the base prompt's format after folding, the target line equal to the
ACTION, nothing below the table, grasps across elongated parts, mistakes named by the next hint)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from rmdata.collect.annotators.scripted import ScriptedAnnotator
from rmdata.collect.episode import run_episode
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.dialogue.reasoning import MISTAKE_HINT, hint_kind, stated_target
from rmdata.sim.tasks import TASKS

FORMAT = re.compile(r"\s*<think>(?:(?!</?think>).)*</think>\s*<answer>(?:(?!</?answer>).)*</answer>\s*", re.S)


@pytest.fixture(scope="module", params=sorted(TASKS))
def sim(request):
    s = TASKS[request.param].make(image_size=128)
    yield s
    s.close()


def check_turns(ep) -> None:
    for m in ep.folded:
        if m.role == "assistant":
            assert FORMAT.fullmatch(m.text), m.text[:200]
    for r in ep.rounds:
        a, t = r.action, stated_target(r.assistant_text)
        assert a is not None and t is not None, r.assistant_text[-300:]
        assert np.abs(t.position - a.position).max() < 0.0015 and t.gripper == a.gripper
        assert np.abs(t.binormal - a.binormal).max() < 0.002 and np.abs(t.longitudinal - a.longitudinal).max() < 0.002
        assert a.position[2] >= 0.0
    for r, nxt in zip(ep.rounds, ep.rounds[1:], strict=False):
        if r.teacher_mistake:
            assert hint_kind(nxt.hint) == MISTAKE_HINT[r.teacher_mistake], (r.teacher_mistake, nxt.hint)


@pytest.mark.sim
@pytest.mark.parametrize("noise, seed", [(0.0, 0), (0.3, 1)])
def test_the_scripted_teacher_solves_every_task_with_data_fit_to_train_on(sim, noise, seed):
    entry = TASKS[sim.task.name]
    ep = run_episode(sim, ScriptedTeacher(noise=noise), ScriptedAnnotator(), seed=seed, max_rounds=15,
                     episode_id="t", main_part=entry.parts[0])
    assert ep.meta.success, (ep.meta.failure, [r.outcome.message if r.outcome else r.parse_error for r in ep.rounds])
    check_turns(ep)
