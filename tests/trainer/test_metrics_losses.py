"""Hand-computed checks of the 3D-RES metrics and the BCE + Dice losses."""

import math

import numpy as np
import pytest
import torch

from resem3d.trainer import metrics
from resem3d.trainer.losses import bce_per_sample, dice_per_sample, hard_iou, seg_loss, weighted_loss


def test_mask_iou_by_hand():
    # P = {0, 1}, G = {0, 2}: |P∩G| = 1, |G| + |P| − |P∩G| = 3
    assert metrics.mask_iou([1, 1, 0, 0], [1, 0, 1, 0]) == pytest.approx(1 / (3 + 1e-6), rel=1e-12)
    # both empty: 0 / 1e-6 = 0
    assert metrics.mask_iou([0, 0], [0, 0]) == 0.0
    # identical non-empty: 2 / (2 + 1e-6)
    assert metrics.mask_iou([1, 1, 0], [1, 1, 0]) == pytest.approx(2 / (2 + 1e-6), rel=1e-12)
    with pytest.raises(ValueError):
        metrics.mask_iou([1, 0], [1, 0, 0])


def test_logits_threshold_is_sigmoid_half():
    # logit 0 -> σ = 0.5 -> predicted positive; -1e-3 -> negative
    assert metrics.logits_iou(np.array([0.0, -1e-3, 2.0]), np.array([1, 0, 1])) == pytest.approx(2 / (2 + 1e-6))
    assert metrics.logits_iou(np.array([-1e-3, -1e-3, 2.0]), np.array([1, 0, 1])) == pytest.approx(1 / (2 + 1e-6))


def test_accuracy_is_strict_and_split():
    ious = [0.25, 0.5, 0.6, 0.1]
    unique = [True, False, False, True]
    rep = metrics.report(ious, unique)
    assert rep["overall"]["miou"] == pytest.approx((0.25 + 0.5 + 0.6 + 0.1) / 4)
    assert rep["overall"]["acc25"] == pytest.approx(2 / 4)   # 0.25 is not > 0.25
    assert rep["overall"]["acc50"] == pytest.approx(1 / 4)   # 0.5 is not > 0.5
    assert rep["unique"]["miou"] == pytest.approx(0.175) and rep["unique"]["n"] == 2
    assert rep["unique"]["acc25"] == 0.0
    assert rep["multiple"]["acc25"] == 1.0 and rep["multiple"]["acc50"] == 0.5
    assert metrics.report([0.3], [True])["multiple"]["miou"] is None


def test_bce_dice_by_hand():
    logits = torch.tensor([[0.0, 0.0]])
    target = torch.tensor([[1.0, 0.0]])
    assert bce_per_sample(logits, target).item() == pytest.approx(math.log(2))
    # σ = 0.5 each: Σpt = 0.5, Σp = 1, Σt = 1 -> 1 − (1 + 1)/(1 + 1 + 1) = 1/3
    assert dice_per_sample(logits, target).item() == pytest.approx(1 / 3)
    assert seg_loss(logits, target).item() == pytest.approx(math.log(2) + 1 / 3)


def test_weighted_loss_and_hard_iou():
    logits = torch.tensor([[0.0, 0.0], [5.0, -5.0]])
    target = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    per = seg_loss(logits, target)
    w = torch.tensor([0.5, 0.0])
    assert weighted_loss(logits, target, w).item() == pytest.approx(float(per[0]) * 0.5 / 2)
    assert weighted_loss(logits, target, None).item() == pytest.approx(float(per.mean()))
    # [σ ≥ 0.5] = [1, 1] vs [1, 0] -> 1/2; [1, 0] vs [1, 0] -> 1
    iou = hard_iou(logits, target.bool())
    assert iou[0].item() == pytest.approx(1 / (2 + 1e-6)) and iou[1].item() == pytest.approx(1 / (1 + 1e-6))


def test_confidence_mask_leaves_out_unsure_points():
    from resem3d.trainer.losses import confident_points

    # teacher probabilities 0.95, 0.6, 0.4, 0.02: with tau 0.9 only the first and the last count
    t = torch.logit(torch.tensor([[0.95, 0.6, 0.4, 0.02]]))
    assert confident_points(t, 0.5) is None  # off: every point
    m = confident_points(t, 0.9)
    assert m.tolist() == [[True, False, False, True]]
    pseudo = t >= 0                          # [1, 1, 0, 0]
    # the student is wrong exactly on the two unsure points: the masked loss does not see them
    student = torch.tensor([[4.0, -4.0, 4.0, -4.0]])
    masked = seg_loss(student, pseudo, m)
    kept = seg_loss(student[:, [0, 3]], pseudo[:, [0, 3]])
    assert masked.item() == pytest.approx(kept.item(), rel=1e-6)
    assert seg_loss(student, pseudo).item() > masked.item() + 0.5
    # by hand: BCE over the kept points = softplus(-4), Dice = 1 − (2σ(4) + 1)/(σ(4) + σ(-4) + 1 + 1)
    s4 = 1 / (1 + math.exp(-4))
    bce = math.log1p(math.exp(-4))
    dice = 1 - (2 * s4 + 1) / (s4 + (1 - s4) + 1 + 1)
    assert masked.item() == pytest.approx(bce + dice, rel=1e-6)
    # a sample with no confident point adds nothing
    none = confident_points(torch.zeros(1, 4), 0.9)
    assert weighted_loss(student, pseudo, None, none).item() == 0.0
