"""The GRPO objective's pieces against hand computations: group advantages, the clipped ratio averaged per turn, the
KL term, and no gradient on positions outside the policy's own tokens."""

from __future__ import annotations

import math

import pytest
import torch

from rmdata.train.grpo_loss import EPS, group_advantages, grpo_loss


def test_group_advantages_are_normalised_within_each_group():
    adv = group_advantages([1, 0, 0, 0, 1, 1, 1, 1], k=4)
    # group 1: mean 0.25, sample std sqrt(0.25) = 0.5; group 2: all equal, no spread
    hi, lo = 0.75 / (0.5 + EPS), -0.25 / (0.5 + EPS)
    assert adv.values[:4] == pytest.approx((hi, lo, lo, lo))
    assert adv.values[4:] == (0.0, 0.0, 0.0, 0.0)
    assert (adv.groups, adv.flat) == (2, 1)
    pair = group_advantages([1, 0], k=2)  # K = 2: std sqrt(0.5)
    assert pair.values == pytest.approx((0.5 / (math.sqrt(0.5) + EPS), -0.5 / (math.sqrt(0.5) + EPS)))
    labelled = group_advantages([0, 1, 1, 0], group=["a", "b", "a", "b"])
    assert labelled.values == pytest.approx((-0.5 / (math.sqrt(0.5) + EPS), 0.5 / (math.sqrt(0.5) + EPS),
                                             0.5 / (math.sqrt(0.5) + EPS), -0.5 / (math.sqrt(0.5) + EPS)))
    with pytest.raises(ValueError, match="groups of 4"):
        group_advantages([1, 0, 1], k=4)


def test_the_loss_is_the_clipped_ratio_averaged_per_turn_then_over_rollouts():
    # Rollout 0: two turns (tokens 1-2 and 4); rollout 1: one turn (tokens 1-3). Positions 0, 3 of rollout 0 and 0, 4 of
    # rollout 1 are prompt and user turns.
    mask = torch.tensor([[0, 1, 1, 0, 1], [0, 1, 1, 1, 0]], dtype=torch.bool)
    old = torch.log(torch.full((2, 5), 0.5))
    ratios = torch.tensor([[9.0, 1.1, 1.5, 9.0, 0.5], [9.0, 0.7, 1.0, 1.3, 9.0]])
    logp = (old + torch.log(ratios)).requires_grad_()
    adv = torch.tensor([1.0, -2.0])
    loss = grpo_loss(logp, old, adv, mask, clip=0.2)
    # per token min(r A, clip(r) A): rollout 0 (A = 1): 1.1, min(1.5, 1.2) = 1.2, min(0.5, 0.8) = 0.5
    # rollout 1 (A = -2): min(-1.4, -1.6) = -1.6, -2, min(-2.6, -2.4) = -2.6
    r0 = ((1.1 + 1.2) / 2 + 0.5) / 2
    r1 = (-1.6 - 2.0 - 2.6) / 3
    assert loss.item() == pytest.approx(-(r0 + r1) / 2, rel=1e-6)
    loss.backward()
    assert torch.all(logp.grad[~mask] == 0)  # prompt and user tokens: no gradient
    assert logp.grad[0, 2] == 0  # clipped above with a positive advantage: no gradient either
    assert logp.grad[1, 1] == 0  # clipped below with a negative one: neither
    assert logp.grad[0, 1] != 0 and logp.grad[0, 4] != 0 and logp.grad[1, 3] != 0


def test_with_the_sampling_policy_the_gradient_is_advantage_times_score():
    # One update per batch (the paper's iteration 1): pi_old = pi_theta, ratio 1 in value.
    mask = torch.tensor([[1, 1, 1, 0]], dtype=torch.bool)
    logp = torch.tensor([[-1.0, -2.0, -0.5, -3.0]], requires_grad=True)
    loss = grpo_loss(logp, logp.detach(), torch.tensor([0.7]), mask)
    assert loss.item() == pytest.approx(-0.7)
    loss.backward()
    assert torch.allclose(logp.grad, torch.tensor([[-0.7 / 3, -0.7 / 3, -0.7 / 3, 0.0]]))


def test_the_kl_term_is_the_k3_estimate_against_the_reference():
    mask = torch.tensor([[1, 1]], dtype=torch.bool)
    logp = torch.tensor([[-1.0, -2.0]])
    ref = torch.tensor([[-1.5, -1.0]])
    plain = grpo_loss(logp, logp, torch.tensor([0.0]), mask)
    with_kl = grpo_loss(logp, logp, torch.tensor([0.0]), mask, beta=0.1, ref_logp=ref)
    k3 = [math.exp(d) - d - 1 for d in (-0.5, 1.0)]
    assert plain.item() == 0.0 and with_kl.item() == pytest.approx(0.1 * sum(k3) / 2)
    with pytest.raises(ValueError, match="reference"):
        grpo_loss(logp, logp, torch.tensor([0.0]), mask, beta=0.1)
