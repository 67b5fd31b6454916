"""The CPL loss against values computed by hand."""

import math

import pytest
import torch as th

from sb3_cpl.common.losses import bc_loss, cpl_loss, preference_accuracy, segment_advantage


def _neg_log_sigmoid(x: float) -> float:
    return -math.log(1.0 / (1.0 + math.exp(-x)))


@pytest.mark.parametrize(
    ("a1", "a2", "label", "lam", "expected"),
    [
        # second wins, lambda 0.5: -log sigmoid(A2 - 0.5 * A1) = -log sigmoid(-1 - 0.5 * -3) = -log sigmoid(0.5)
        (-3.0, -1.0, 1.0, 0.5, 0.474076984),
        # first wins, lambda 0.5: -log sigmoid(A1 - 0.5 * A2) = -log sigmoid(-3 + 0.5) = -log sigmoid(-2.5)
        (-3.0, -1.0, 0.0, 0.5, 2.578889734),
        # lambda 1 is plain Bradley-Terry: -log sigmoid(A2 - A1) = -log sigmoid(2)
        (-3.0, -1.0, 1.0, 1.0, 0.126928011),
        # a tie with lambda 1: 0.5 * (-log sigmoid(2)) + 0.5 * (-log sigmoid(-2))
        (-3.0, -1.0, 0.5, 1.0, 0.5 * 0.126928011 + 0.5 * 2.126928011),
        # soft label 0.8, lambda 0.75: 0.8 * -log sigmoid(-2 + 0.75 * 0.5) + 0.2 * -log sigmoid(-0.5 + 0.75 * 2)
        (-0.5, -2.0, 0.8, 0.75, 0.8 * 1.804744635 + 0.2 * 0.313261688),
    ],
)
def test_cpl_loss_hand_values(a1, a2, label, lam, expected):
    loss = cpl_loss(th.tensor([a1]), th.tensor([a2]), th.tensor([label]), contrastive_bias=lam)
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    # and the closed form, independently
    direct = label * _neg_log_sigmoid(a2 - lam * a1) + (1 - label) * _neg_log_sigmoid(a1 - lam * a2)
    assert loss.item() == pytest.approx(direct, rel=1e-6)


def test_cpl_loss_is_mean_over_pairs_and_stable():
    a1 = th.tensor([-3.0, -0.5, -1e4])
    a2 = th.tensor([-1.0, -2.0, 0.0])
    label = th.tensor([1.0, 0.8, 0.0])
    per_pair = [cpl_loss(a1[i : i + 1], a2[i : i + 1], label[i : i + 1], 0.5).item() for i in range(3)]
    assert cpl_loss(a1, a2, label, 0.5).item() == pytest.approx(sum(per_pair) / 3, rel=1e-6)
    # huge advantages neither overflow nor give NaN: first wins with A1 - 0.5*A2 = -1e4 -> loss ~ 1e4
    assert per_pair[2] == pytest.approx(1e4, rel=1e-6)


def test_cpl_loss_gradient_pushes_winner_up_and_loser_down():
    a1 = th.tensor([-2.0], requires_grad=True)
    a2 = th.tensor([-2.0], requires_grad=True)
    cpl_loss(a1, a2, th.tensor([1.0]), 0.5).backward()
    assert a2.grad.item() < 0 < a1.grad.item()  # descent raises A2 (winner), lowers A1
    s = 1 / (1 + math.exp(-(-2.0 + 0.5 * 2.0)))  # sigmoid(A2 - 0.5 A1)
    assert a2.grad.item() == pytest.approx(-(1 - s), rel=1e-5)
    assert a1.grad.item() == pytest.approx(0.5 * (1 - s), rel=1e-5)


def test_segment_advantage_masks_padding():
    log_prob = th.tensor([[-1.0, -2.0, -100.0], [-0.5, -0.5, -0.5]])
    mask = th.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    adv = segment_advantage(log_prob, mask, alpha=0.1)
    assert adv.tolist() == pytest.approx([-0.3, -0.15])
    assert bc_loss(log_prob, mask).item() == pytest.approx((1 + 2 + 1.5) / 5)


def test_preference_accuracy_ignores_ties():
    a1 = th.tensor([0.0, 0.0, 0.0, 5.0])
    a2 = th.tensor([1.0, -1.0, 1.0, 0.0])
    label = th.tensor([1.0, 1.0, 0.5, 0.0])
    assert preference_accuracy(a1, a2, label).item() == pytest.approx(2 / 3)
    assert math.isnan(preference_accuracy(a1[2:3], a2[2:3], label[2:3]).item())
