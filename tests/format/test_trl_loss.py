"""The loss-flag collator's own rules (the real SFTTrainer path is in test_export_sft.py): spans map to assistant
messages in order, a mismatch is refused, and a trainer that would drop the flags is refused up front."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from rmdata.format.sft_layouts import LOSS_KEY
from rmdata.format.trl_loss import IGNORE, LossFlagCollator, honour_loss_flags, label_spans


def test_label_spans_are_the_runs_that_carry_loss():
    x = IGNORE
    assert label_spans([x, 1, 2, x, x, 3, x, 4, 5]) == [(1, 3), (5, 6), (7, 9)]
    assert label_spans([x, x]) == [] and label_spans([7]) == [(0, 1)]


def _example(flags):
    roles = ["user", "assistant"] * (len(flags) // 2)
    return {"messages": [{"role": r, "content": []} for r in roles], LOSS_KEY: flags, "images": []}


def _inner(labels):
    def collate(examples):
        assert all(LOSS_KEY not in ex for ex in examples)  # TRL's collator never sees rmdata's column
        return {"labels": torch.tensor(labels)}
    return collate


def test_flagged_off_answers_lose_their_labels():
    x = IGNORE
    collator = LossFlagCollator(_inner([[x, 5, 6, x, 7, x, 8, 9]]))
    batch = collator([_example([False, True, False, False, False, True])])
    assert batch["labels"].tolist() == [[x, 5, 6, x, x, x, 8, 9]]


def test_spans_that_do_not_match_the_answers_are_refused():
    x = IGNORE
    collator = LossFlagCollator(_inner([[x, 5, x, 6, x, 7]]))  # three spans, two answers
    with pytest.raises(ValueError, match="3 labelled spans for 2 assistant messages"):
        collator([_example([False, True, False, True])])
    with pytest.raises(ValueError, match="remove_unused_columns=False"):
        collator([{"messages": []}])


def test_a_trainer_that_drops_the_flags_is_refused():
    trainer = SimpleNamespace(args=SimpleNamespace(assistant_only_loss=True, remove_unused_columns=True),
                              data_collator=_inner([[1]]))
    with pytest.raises(ValueError, match="remove_unused_columns=False"):
        honour_loss_flags(trainer)
    trainer.args.assistant_only_loss = False
    with pytest.raises(ValueError, match="assistant_only_loss=True"):
        honour_loss_flags(trainer)
    trainer.args = SimpleNamespace(assistant_only_loss=True, remove_unused_columns=False)
    wrapped = honour_loss_flags(trainer)
    assert trainer.data_collator is wrapped and honour_loss_flags(trainer) is wrapped  # wrapped once
