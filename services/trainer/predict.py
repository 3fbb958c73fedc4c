"""Prediction with a trained checkpoint: a point cloud and an expression -> the referred object's points.

`Predictor(checkpoint_path, device="cpu")` loads the checkpoint's student (`weights="teacher"` takes
the EMA teacher of a semi-supervised run when it has one). `predict(points, colors, expression)`
runs the backbone on `num_points` points drawn from the cloud (a fixed seed, so the answer is
repeatable) and propagates the fused features back to every point, so any number of points is
covered at the backbone's cost plus one interpolation; returns a bool mask (N,) = σ(logit) ≥ 0.5.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from resem3d.trainer.text import encode
from resem3d.trainer.train import _pick, load_checkpoint, model_from_checkpoint

MIN_POINTS = 32


class Predictor:
    def __init__(self, checkpoint_path: str | Path, device: str = "cpu", weights: str = "student") -> None:
        if weights not in ("student", "teacher"):
            raise ValueError(f"weights {weights!r} is not 'student' or 'teacher'")
        ck = load_checkpoint(checkpoint_path)
        self.device = torch.device(device)
        self.model = model_from_checkpoint(ck, weights).to(self.device).eval()
        self.num_points = int(ck["params"]["num_points"])
        self.seed = int(ck["params"]["seed"])

    @functools.lru_cache(maxsize=256)
    def _words(self, expression: str) -> torch.Tensor:
        return encode([expression])[0]

    def logits(self, points: np.ndarray, colors: np.ndarray | None, expression: str) -> np.ndarray:
        xyz, rgb, text = self._validate(points, colors, expression)
        n = len(xyz)
        idx = _pick(n, self.num_points, np.random.default_rng(self.seed))
        w = self._words(text).unsqueeze(0).to(self.device)
        wm = torch.ones(w.shape[:2], dtype=torch.bool, device=self.device)
        qx = torch.from_numpy(xyz).unsqueeze(0).to(self.device)
        qc = torch.from_numpy(rgb).unsqueeze(0).to(self.device)
        with torch.inference_mode():
            out = self.model(qx[:, idx], qc[:, idx], w, wm, qx, qc)
        return out[0].float().cpu().numpy()

    def predict(self, points: np.ndarray, colors: np.ndarray | None, expression: str) -> np.ndarray:
        """Bool mask (N,) of the points of the object `expression` refers to."""
        return self.logits(points, colors, expression) >= 0.0

    @staticmethod
    def _validate(points, colors, expression):
        if not isinstance(expression, str) or not expression.strip():
            raise ValueError("expression must be a non-empty string")
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        if not np.issubdtype(pts.dtype, np.number):
            raise ValueError(f"points must be numbers, got {pts.dtype}")
        if len(pts) < MIN_POINTS:
            raise ValueError(f"too few points: {len(pts)} (at least {MIN_POINTS})")
        pts = pts.astype(np.float32)
        if not np.isfinite(pts).all():
            raise ValueError("points contain NaN or infinite values")
        if colors is None:
            rgb = np.full_like(pts, 0.5)
        else:
            rgb = np.asarray(colors)
            if rgb.shape != pts.shape:
                raise ValueError(f"colors must have shape {pts.shape}, got {rgb.shape}")
            if not np.issubdtype(rgb.dtype, np.number):
                raise ValueError(f"colors must be numbers, got {rgb.dtype}")
            rgb = rgb.astype(np.float32)
            if not np.isfinite(rgb).all():
                raise ValueError("colors contain NaN or infinite values")
            if rgb.min() < 0 or rgb.max() > 1:
                raise ValueError(f"colors must lie in [0, 1], got [{rgb.min():.3g}, {rgb.max():.3g}]")
        return np.ascontiguousarray(pts), np.ascontiguousarray(rgb), expression.strip()
