"""The paper's averaging of a per-token loss over a multi-turn dialogue (Sec. 3.3), implemented once for SFT and GRPO.

Both of the paper's losses are ``(1/T) sum_t E[(1/L) sum_i loss(t, i)]``: per sample, each assistant turn's tokens are
averaged, then the turns, then the samples. TRL's token mean instead divides the sum over every trained token by their
count, so a long turn outweighs a short one (a 300-token reasoning against a 40-token correction after a hint). A
*turn* is a run of consecutive trained positions (``mask`` True): the chat template labels each assistant message,
with its end token, and nothing between two of them (the user turn, its image, the next ``<|im_start|>assistant``).
A sample with no trained position adds nothing (and does not count in the mean over samples).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch


def turn_ids(mask: torch.Tensor) -> torch.Tensor:
    """(B, T) long: 1, 2, ... on the positions of each sample's first, second, ... run of True in ``mask``; else 0."""
    import torch

    mask = mask.bool()
    starts = mask & ~torch.nn.functional.pad(mask[:, :-1], (1, 0), value=False)
    return torch.cumsum(starts.long(), dim=1) * mask.long()


def turn_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean over samples of the mean over their turns of the mean of ``values`` (B, T) over each turn's positions
    (``mask`` (B, T) bool: the trained positions). A scalar; 0 (still connected to ``values``) when nothing is
    trained."""
    import torch

    ids = turn_ids(mask)
    batch, _ = values.shape
    n_turns = int(ids.max().item()) if ids.numel() else 0
    if n_turns == 0:
        return (values * 0).sum()
    sums = values.new_zeros(batch, n_turns + 1).scatter_add(1, ids, values * mask)
    counts = values.new_zeros(batch, n_turns + 1).scatter_add(1, ids, mask.to(values.dtype))
    sums, counts = sums[:, 1:], counts[:, 1:]  # column 0 gathered the untrained positions
    has = counts > 0
    per_turn = torch.where(has, sums / counts.clamp(min=1), torch.zeros_like(sums))
    turns = has.sum(dim=1)
    trained = turns > 0
    per_sample = per_turn.sum(dim=1) / turns.clamp(min=1)
    return per_sample[trained].sum() / trained.sum().clamp(min=1)


__all__ = ["turn_ids", "turn_mean"]
