"""Per-sample segmentation losses: BCE + Dice (3DResT's L_s and, weighted, L_u).

For a sample with logits z_i and targets y_i ∈ {0, 1} over its n points:
- BCE = mean_i [−y_i log σ(z_i) − (1 − y_i) log(1 − σ(z_i))];
- Dice = 1 − (2 Σ σ(z_i) y_i + 1) / (Σ σ(z_i) + Σ y_i + 1) (soft Dice with smoothing 1, as in 3D-STMN's loss).
`seg_loss` returns one value per sample (B,) so that QDW can weight them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def bce_per_sample(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(logits, target.float(), reduction="none").mean(dim=-1)


def dice_per_sample(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    p = torch.sigmoid(logits)
    t = target.float()
    return 1.0 - (2.0 * (p * t).sum(-1) + smooth) / (p.sum(-1) + t.sum(-1) + smooth)


def seg_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BCE + Dice per sample: logits and target (B, n) -> (B,)."""
    return bce_per_sample(logits, target) + dice_per_sample(logits, target)


def weighted_loss(logits: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """mean_j w_j·(BCE + Dice)_j over the batch (w = 1 when `weights` is None)."""
    per = seg_loss(logits, target)
    if weights is not None:
        per = per * weights.to(per)
    return per.mean()


def hard_iou(pred_logits: torch.Tensor, pseudo: torch.Tensor) -> torch.Tensor:
    """IoU per sample between [σ(pred) ≥ 0.5] and a boolean pseudo-label (B, n) -> (B,), +1e-6 as the metric."""
    p = pred_logits >= 0
    g = pseudo.bool()
    inter = (p & g).sum(-1).float()
    return inter / (g.sum(-1).float() + p.sum(-1).float() - inter + 1e-6)
