"""The paper's GRPO objective (Sec. 3.3) over multi-turn rollouts: group-normalised advantages and the clipped ratio,
averaged per token inside each assistant turn, then over turns, then over the group (``rmdata.train.losses``).

For one initial state the policy plays K rollouts; rollout k gets reward r_k (1 on task success, else 0) and the
advantage A_k = (r_k - mean(r)) / (std(r) + eps) over its group (std with Bessel's correction, as DeepSeekMath's
GRPO and TRL compute it). A group whose rewards are all equal has std 0 and every A_k = 0: it adds nothing to the
gradient (``GroupAdvantages.flat`` counts such groups, so that the logs can say how many a batch wasted).

Every token t of rollout k's assistant turns gets the same A_k; with ratio = pi_theta / pi_old of that token, the
objective is min(ratio A_k, clip(ratio, 1 - eps, 1 + eps) A_k), optionally minus beta times the k3 estimate of the
KL divergence to a frozen reference policy (exp(ref - logp) - (ref - logp) - 1, per token, unbiased and >= 0). The
loss is minus its turn mean over the rollouts: only positions in ``mask`` (the policy's own tokens) count, so the
user turns, the scene tables and the images carry no loss and no gradient. With one optimisation step per batch of
rollouts (the paper's "update iteration 1"), pi_old is the policy itself, the ratio is 1 in value, and the gradient
is that of A_k log pi_theta; the clip matters once a batch is reused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rmdata.train.losses import turn_mean

if TYPE_CHECKING:
    import torch

EPS = 1e-4  # added to the group's std: a group of rewards {0, 1} with K = 2 has std 0.71, so this changes little


@dataclass(frozen=True)
class GroupAdvantages:
    """Advantages of a batch of rollouts, in the order of their rewards."""

    values: tuple[float, ...]
    groups: int
    flat: int  # groups whose rewards were all equal: no gradient from them


def group_advantages(rewards: Sequence[float], group: Sequence[int] | None = None, k: int | None = None,
                     eps: float = EPS) -> GroupAdvantages:
    """A_k = (r_k - mean) / (std + eps) within each group. Groups are given by ``group`` (one label per reward) or
    as consecutive runs of ``k`` rewards."""
    import statistics

    if group is None:
        if not k or len(rewards) % k:
            raise ValueError(f"{len(rewards)} rewards do not split into groups of {k}")
        group = [i // k for i in range(len(rewards))]
    if len(group) != len(rewards):
        raise ValueError("one group label per reward")
    members: dict[int, list[int]] = {}
    for i, g in enumerate(group):
        members.setdefault(g, []).append(i)
    out = [0.0] * len(rewards)
    flat = 0
    for idx in members.values():
        rs = [float(rewards[i]) for i in idx]
        if len(rs) < 2 or max(rs) == min(rs):
            flat += 1
            continue  # no spread: every advantage is 0
        mean, std = statistics.fmean(rs), statistics.stdev(rs)
        for i, r in zip(idx, rs, strict=True):
            out[i] = (r - mean) / (std + eps)
    return GroupAdvantages(tuple(out), len(members), flat)


def grpo_loss(logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor, mask: torch.Tensor, *,
              clip: float = 0.2, beta: float = 0.0, ref_logp: torch.Tensor | None = None) -> torch.Tensor:
    """Minus the paper's objective. ``logp``, ``old_logp`` (and ``ref_logp``): (R, T) log-probabilities of each
    rollout's tokens under the policy, the policy that sampled them and the reference; ``advantages`` (R,);
    ``mask`` (R, T) bool, True on the policy's own tokens (each assistant turn a run of them)."""
    import torch

    ratio = torch.exp(logp - old_logp.detach())
    adv = advantages.to(logp.dtype)[:, None]
    per_token = torch.minimum(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
    if beta:
        if ref_logp is None:
            raise ValueError("beta > 0 needs the reference policy's log-probabilities")
        diff = ref_logp.detach() - logp
        per_token = per_token - beta * (torch.exp(diff) - diff - 1.0)
    return -turn_mean(per_token, mask)


__all__ = ["EPS", "GroupAdvantages", "group_advantages", "grpo_loss"]
