"""Per-sample segmentation losses: BCE + Dice (3DResT's L_s and, weighted, L_u).

For a sample with logits z_i and targets y_i ∈ {0, 1} over its n points:
- BCE = mean_i [−y_i log σ(z_i) − (1 − y_i) log(1 − σ(z_i))];
- Dice = 1 − (2 Σ σ(z_i) y_i + 1) / (Σ σ(z_i) + Σ y_i + 1) (soft Dice with smoothing 1, as in 3D-STMN's loss).
`seg_loss` returns one value per sample (B,) so that QDW can weight them.

`point_mask` (B, n) bool, where given, restricts both terms to the masked points of each sample
(the BCE is the mean over them, the Dice sums run over them; a sample with no masked point has loss
0): the unsupervised loss uses it to leave out the points whose pseudo-label the teacher is not
confident about (train.py's `pseudo_conf`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def bce_per_sample(logits: torch.Tensor, target: torch.Tensor, point_mask: torch.Tensor | None = None
                   ) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(logits, target.float(), reduction="none")
    if point_mask is None:
        return bce.mean(dim=-1)
    m = point_mask.to(bce.dtype)
    return (bce * m).sum(-1) / m.sum(-1).clamp(min=1)


def dice_per_sample(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0,
                    point_mask: torch.Tensor | None = None) -> torch.Tensor:
    p = torch.sigmoid(logits)
    t = target.float()
    if point_mask is not None:
        m = point_mask.to(p.dtype)
        p, t = p * m, t * m
    d = 1.0 - (2.0 * (p * t).sum(-1) + smooth) / (p.sum(-1) + t.sum(-1) + smooth)
    if point_mask is not None:
        d = d * point_mask.any(-1).to(d.dtype)
    return d


def seg_loss(logits: torch.Tensor, target: torch.Tensor, point_mask: torch.Tensor | None = None) -> torch.Tensor:
    """BCE + Dice per sample: logits and target (B, n) -> (B,), over the `point_mask` points if given."""
    return bce_per_sample(logits, target, point_mask) + dice_per_sample(logits, target, point_mask=point_mask)


def weighted_loss(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None,
                  point_mask: torch.Tensor | None = None) -> torch.Tensor:
    """mean_j w_j·(BCE + Dice)_j over the batch (w = 1 when `weights` is None)."""
    per = seg_loss(logits, target, point_mask)
    if weights is not None:
        per = per * weights.to(per)
    return per.mean()


def confident_points(teacher_logits: torch.Tensor, tau: float) -> torch.Tensor | None:
    """(B, n) bool: points whose teacher probability is >= tau or <= 1 − tau; None when tau <= 0.5 (all)."""
    if tau <= 0.5:
        return None
    margin = torch.logit(torch.tensor(float(tau))).item()  # |logit| >= logit(tau)  <=>  max(σ, 1 − σ) >= tau
    return teacher_logits.abs() >= margin


def hard_iou(pred_logits: torch.Tensor, pseudo: torch.Tensor) -> torch.Tensor:
    """IoU per sample between [σ(pred) ≥ 0.5] and a boolean pseudo-label (B, n) -> (B,), +1e-6 as the metric."""
    p = pred_logits >= 0
    g = pseudo.bool()
    inter = (p & g).sum(-1).float()
    return inter / (g.sum(-1).float() + p.sum(-1).float() - inter + 1e-6)
