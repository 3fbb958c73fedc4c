"""Prediction with a trained checkpoint: a point cloud and an expression -> the referred object's points.

`Predictor(checkpoint_path, device="cpu")` loads the model the checkpoint was validated and tested
with (its `eval_model`: the student, or the EMA teacher of a semi-supervised run trained with
`eval_model="teacher"`); `weights="student"` / `"teacher"` picks one explicitly. `predict(points, colors, expression)`
draws `head_points` (4096) points of the cloud at random (a fixed seed, so the answer is
repeatable); the backbone runs on the first `num_points` of them, the mask head on all of them (the
fused features interpolated to each, as in training), and every other point takes the logit of its
nearest head point (a k-d tree, nearest-neighbour upsampling), so a 50k-point cloud costs the model
on 4096 points plus one tree query. A superpoint model's superpoints are those of the head points
(superpoints.py), so its mask follows them. Returns a bool mask (N,) = σ(logit) ≥ 0.5.

`threads` (default 1) sets the process's torch threads when the predictor is made (the service's
process only predicts; training runs in worker processes): on 2 shared cores one thread answered a
50k-point request in a median 122 ms (184 ms with a new expression, which MiniLM encodes), two
threads in 447 ms (968 ms), at load average ~9 (a 1 % supervised checkpoint, decode of the .npy included).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

from resem3d.trainer.superpoints import superpoints
from resem3d.trainer.text import encode
from resem3d.trainer.train import _eval_weights, _pick, load_checkpoint, model_from_checkpoint

MIN_POINTS = 32


class Predictor:
    def __init__(self, checkpoint_path: str | Path, device: str = "cpu", weights: str | None = None,
                 head_points: int = 4096, threads: int = 1) -> None:
        if weights not in (None, "student", "teacher"):
            raise ValueError(f"weights {weights!r} is not 'student' or 'teacher'")
        if head_points < 64:
            raise ValueError(f"head_points {head_points} is below 64")
        self.head_points = int(head_points)
        if threads:
            torch.set_num_threads(int(threads))
        ck = load_checkpoint(checkpoint_path)
        self.device = torch.device(device)
        self.model = model_from_checkpoint(ck, weights or _eval_weights(ck)).to(self.device).eval()
        self.num_points = int(ck["params"]["num_points"])
        self.seed = int(ck["params"]["seed"])

    @functools.lru_cache(maxsize=256)
    def _words(self, expression: str) -> torch.Tensor:
        return encode([expression])[0]

    def logits(self, points: np.ndarray, colors: np.ndarray | None, expression: str) -> np.ndarray:
        xyz, rgb, text = self._validate(points, colors, expression)
        n = len(xyz)
        rng = np.random.default_rng(self.seed)
        # the head runs on at most `head_points` points (the backbone's are their first `num_points`)
        sub = _pick(n, self.num_points, rng) if n <= self.num_points else rng.permutation(n)[: self.head_points]
        w = self._words(text).unsqueeze(0).to(self.device)
        wm = torch.ones(w.shape[:2], dtype=torch.bool, device=self.device)
        qx = torch.from_numpy(xyz[sub]).unsqueeze(0).to(self.device)
        qc = torch.from_numpy(rgb[sub]).unsqueeze(0).to(self.device)
        nb = self.num_points
        sp = None
        if self.model.cfg.backbone == "superpoints":  # the head points' own superpoints
            sp = torch.from_numpy(superpoints(xyz[sub], rgb[sub])).unsqueeze(0).to(self.device)
        with torch.inference_mode():
            out = self.model(qx[:, :nb], qc[:, :nb], w, wm, qx, qc, sp=None if sp is None else sp[:, :nb],
                             query_sp=sp)[0].float().cpu().numpy()
        if len(sub) == n and n > self.num_points:  # every point had its own logit
            full = np.empty(n, np.float32)
            full[sub] = out
            return full
        if n <= self.num_points:
            full = np.empty(n, np.float32)
            full[sub] = out  # repeated indices carry the same logit
            return full
        # every point takes the logit of its nearest head point (head points keep their own)
        from scipy.spatial import cKDTree

        _, j = cKDTree(xyz[sub]).query(xyz, k=1, workers=-1)
        return out[j]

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
