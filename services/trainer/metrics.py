"""3D-RES mask metrics (reference-facts §3.2, 3D-STMN's `get_iou` and test loop).

- per-expression IoU = |P∩G| / (|G| + |P| − |P∩G| + 1e-6), P = σ(logit) ≥ 0.5 (i.e. logit ≥ 0), G = gt > 0.5;
- mIoU = mean of the per-expression IoUs (over expressions, not objects or scenes);
- Acc@0.25 / Acc@0.5 = fraction of expressions with IoU **strictly greater** than 0.25 / 0.5;
- each reported overall, on `unique` (the target's class occurs once in its scene) and on `multiple`.

Figures are fractions in [0, 1]; a subset with no expression reports None.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

EPS = 1e-6


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU of two boolean (or 0/1) point masks with the reference's +1e-6 in the denominator."""
    pred = np.asarray(pred).astype(bool).ravel()
    gt = np.asarray(gt).astype(bool).ravel()
    if pred.shape != gt.shape:
        raise ValueError(f"prediction has {pred.size} points, ground truth {gt.size}")
    inter = float(np.count_nonzero(pred & gt))
    return inter / (float(gt.sum()) + float(pred.sum()) - inter + EPS)


def logits_iou(logits: np.ndarray, gt: np.ndarray) -> float:
    """IoU of the prediction σ(logit) ≥ 0.5 (logit ≥ 0) against gt > 0.5."""
    return mask_iou(np.asarray(logits) >= 0.0, np.asarray(gt) > 0.5)


def summarize(ious: Sequence[float]) -> dict:
    ious = np.asarray(list(ious), dtype=float)
    if ious.size == 0:
        return {"miou": None, "acc25": None, "acc50": None, "n": 0}
    return {"miou": float(ious.mean()), "acc25": float((ious > 0.25).mean()),
            "acc50": float((ious > 0.5).mean()), "n": int(ious.size)}


def report(ious: Sequence[float], unique: Iterable[bool]) -> dict:
    """{"overall": {...}, "unique": {...}, "multiple": {...}}, each with miou, acc25, acc50, n."""
    ious = np.asarray(list(ious), dtype=float)
    unique = np.asarray(list(unique), dtype=bool)
    if unique.shape != ious.shape:
        raise ValueError(f"{ious.size} IoUs but {unique.size} unique flags")
    return {"overall": summarize(ious), "unique": summarize(ious[unique]),
            "multiple": summarize(ious[~unique])}
