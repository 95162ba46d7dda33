"""Training a TRL dialogue export with its per-message loss flags honoured.

SFTTrainer with ``assistant_only_loss=True`` trains every assistant turn: its collator labels the tokens inside the
chat template's ``{% generation %}`` blocks and nothing else. An export made with ``--mask-mistakes`` says, in its
``rmdata_loss`` column, which of those turns must carry no loss (a teacher's recorded mistake stays in the context,
so that the next turn's correction makes sense, but is not taught). ``honour_loss_flags(trainer)`` wraps the
trainer's collator so that the labelled spans of the flagged-off answers are masked too.

The k-th labelled span of a sample is its k-th assistant message: the template renders the messages in order and
each answer is one generation block. A sample whose spans do not match its assistant messages one to one (a
template that splits or merges answers, truncation that cut one) is refused rather than guessed at.

    trainer = SFTTrainer(model=..., args=SFTConfig(assistant_only_loss=True, remove_unused_columns=False, ...),
                         train_dataset=load_from_disk("OUT/dataset"), processing_class=processor)
    honour_loss_flags(trainer)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rmdata.format.sft_layouts import LOSS_KEY

IGNORE = -100  # the label torch's cross-entropy and every HF trainer skip


def label_spans(labels: Sequence[int]) -> list[tuple[int, int]]:
    """[start, end) of each run of labels that carry loss (!= -100), in order."""
    spans, start = [], None
    for i, v in enumerate(labels):
        if v != IGNORE and start is None:
            start = i
        elif v == IGNORE and start is not None:
            spans.append((start, i))
            start = None
    if start is not None:
        spans.append((start, len(labels)))
    return spans


def assistant_flags(example: dict[str, Any]) -> list[bool]:
    """The loss flag of each assistant message of an exported sample, in order."""
    messages, flags = example["messages"], example[LOSS_KEY]
    if len(flags) != len(messages):
        raise ValueError(f"{LOSS_KEY} has {len(flags)} flags for {len(messages)} messages")
    return [bool(f) for m, f in zip(messages, flags, strict=True) if m["role"] == "assistant"]


class LossFlagCollator:
    """A collator that labels as ``inner`` does, then masks the answers whose ``rmdata_loss`` flag is False."""

    def __init__(self, inner: Callable[[list[dict[str, Any]]], dict[str, Any]]):
        self.inner = inner

    def __call__(self, examples: list[dict[str, Any]]) -> dict[str, Any]:
        missing = [i for i, ex in enumerate(examples) if LOSS_KEY not in ex]
        if missing:
            raise ValueError(f"example {missing[0]} has no {LOSS_KEY!r} column: set remove_unused_columns=False in "
                             "the SFTConfig, and train a TRL dialogue export of rmdata")
        flags = [assistant_flags(ex) for ex in examples]
        batch = self.inner([{k: v for k, v in ex.items() if k != LOSS_KEY} for ex in examples])
        labels = batch["labels"]
        for row, want in enumerate(flags):
            spans = label_spans(labels[row].tolist())
            if len(spans) != len(want):
                raise ValueError(f"sample {row}: {len(spans)} labelled spans for {len(want)} assistant messages; "
                                 "the chat template must put each answer in one {% generation %} block, untruncated")
            for (start, end), keep in zip(spans, want, strict=True):
                if not keep:
                    labels[row, start:end] = IGNORE
        return batch


def honour_loss_flags(trainer) -> LossFlagCollator:
    """Wrap an SFTTrainer's collator (built with ``assistant_only_loss=True``) in ``LossFlagCollator``; returns it.
    The flags only reach the collator when the trainer keeps the dataset's extra columns."""
    args = trainer.args
    if not getattr(args, "assistant_only_loss", False):
        raise ValueError("honour_loss_flags needs SFTConfig(assistant_only_loss=True): without it every token of "
                         "the dialogue carries loss and there are no answer spans to mask")
    if getattr(args, "remove_unused_columns", False):
        raise ValueError(f"SFTConfig(remove_unused_columns=True) drops the {LOSS_KEY!r} column before the "
                         "collator sees it: set remove_unused_columns=False")
    if not isinstance(trainer.data_collator, LossFlagCollator):
        trainer.data_collator = LossFlagCollator(trainer.data_collator)
    return trainer.data_collator


__all__ = ["LossFlagCollator", "assistant_flags", "honour_loss_flags", "label_spans"]
