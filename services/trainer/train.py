"""Training 3D-RES models: the supervised baseline and semi-supervised 3DResT (spec 3drest.md).

Entry points: `train(params, out_dir, progress=None, resume=True) -> dict` and
`evaluate(checkpoint_path, dataset, split) -> dict`; `python -m resem3d.trainer.train --params JSON
--out DIR` runs `train`, also under `torchrun` (one process per rank; gloo on CPU, NCCL on CUDA,
DistributedDataParallel over the student; each rank draws its own share of every batch stream
through a DistributedSampler; rank 0 evaluates and writes checkpoints).

Schedule (choices the paper leaves open; each is a parameter):
- An epoch is `iters_per_epoch` optimizer steps, so both methods get the same steps and labelled
  batch size ("same compute"). Labelled samples are the first round(label_fraction · n) of a
  seeded permutation of the train split (the same set for both methods at the same seed).
- `method="supervised"`: every step is BCE + Dice on a labelled batch (weak augmentation by
  default, `sup_augment`).
- `method="semi"`: the first `burn_in_epochs` epochs are the supervised steps; then the teacher is
  a copy of the student, and every step takes a labelled batch and an unlabelled batch: the teacher
  (no gradient) predicts on a weak augmentation of the unlabelled batch, pseudo-labels are
  [σ(logit) ≥ 0.5]; the student predicts on strong augmentations of both (one forward pass); the
  strong view keeps a random `1 − strong_drop` of the same points, so pseudo-labels are indexed by
  point; L = L_s + λ_u·L_u with L_u = mean_j w_j·(BCE + Dice)_j; the teacher follows
  θ_t ← m·θ_t + (1 − m)·θ_s after each step.
- QDW (`qdw`): w_j = IoU([σ(student_j) ≥ 0.5], Ŷ_j), detached; off: w_j = 1.
- Confidence (`pseudo_conf` = τ, a choice the paper leaves open; 0.5 = off, the spec's plain
  Ŷ = [σ ≥ 0.5] on every point): L_u's BCE and Dice of sample j run only over the points where the
  teacher's max(σ, 1 − σ) ≥ τ (losses.confident_points); the pseudo-label of the others is not
  trusted either way. QDW's IoU and TSCS still use every point.
- `eval_model` (a choice the paper leaves open): which model of a semi-supervised run is validated,
  kept as `best.pt`'s model and tested: "student" or "teacher" (the EMA teacher, the usual choice
  of mean-teacher methods: an average of the student over the last ~1/(1 − m) steps). During
  burn-in there is no teacher and the student is validated. Prediction (predict.py) uses the same.
- Defaults (chosen on the held-out synthetic set, synthetic_seed 100 and seed 100, at 1 % labels;
  validation on 150 expressions, test on 400, so ±2-3 mIoU is noise): the superpoint backbone
  (model.py) on 2048 points a scene, 100 epochs of 20 steps, burn-in 50 epochs, on a set of 2800
  rooms. The set's size is a choice: ScanRefer's train split has 36,665 expressions, so the paper's
  1 % is ~370 labels; 2800 rooms give ~36k train expressions and 374 labels at 1 % (the 1000 rooms
  of before gave 133). Measured there (test mIoU at the best validation checkpoint):
  - backbone: at 1000 rooms, 1 %, 480 steps, the point model 9.4 (256 points) and 10.2 (1024), the
    superpoint model 13.1; at 10 % labels and 2000 steps the superpoint model 36.0 (the point model
    at 480 steps 15.5, earlier): the superpoint model learns which object is meant much sooner;
  - steps: the 10 % model still gains at 2000 steps (validation 0.31 at 480, 0.44 at 2000); the
    1 % supervised model peaks at ~1000-1100 steps (validation 0.235 at epoch 54 of 100) and then
    memorises its labels (training loss 0.2);
  - 2800 rooms, 1 %, 2000 steps: supervised 25.0; semi with burn-in 20 epochs 23.2, without TSCS
    24.0; with burn-in 50 epochs 25.5 (the burn-in ends near the supervised peak, where the
    teacher's pseudo-labels are best: ground-truth IoU 0.23-0.29 against 0.17-0.27 after 20);
    with burn-in 50 and m = 0.999 25.3, with λ_u = 2 23.7; supervised with the strong view 25.0.
  The semi-supervised phase does not beat the supervised model here: the 1 % teacher picks the
  wrong object for most unlabelled expressions (`pseudo_gt_iou` ~0.25), and the masks TSCS
  promotes have a ground-truth IoU of only 0.2-0.4 (`tscs_promoted_gt_iou`), because two superpoint
  masks agree whenever both pick the same wrong object. The 1 % model does not even know the
  classes well: on 600 test expressions its most probable object was the target for 34 % and of
  the target's class for 59 % (unique-class expressions: 37.5 % right). Its confidence ranks its
  picks poorly: the tenth with the widest margin between the two most probable objects is right
  for 59 %. Longer runs widen the gap a little (whole test split, 4698 expressions, defaults
  otherwise): at 100 epochs supervised 23.2, semi 23.8; at 200 epochs (4000 steps) supervised
  23.4, semi 25.4, its teacher's validation still rising at the end; the 200-epoch benchmark would
  take about 20 minutes at 0.01 on this machine, its time target, for +2. Earlier, with the point
  model on 1000 rooms: τ = 0.7 with λ_u = 2 was no better (val 9.3 vs 11.0 mIoU), nor λ_u = 4 with
  m = 0.995 (9.6), m = 0.999 and λ_u = 0.5 (9.37 vs 9.82 test), m = 0.999 and τ = 0.9 (9.05).
- Diagnostics only (history; no loss or decision reads them): `pseudo_gt_iou`, the mean IoU of
  the teacher's pseudo-labels against the unlabelled samples' ground truth, `confident_frac`, the
  fraction of points L_u counts, and `tscs_promoted_gt_iou`, the promoted masks' IoU against theirs.
- TSCS (`tscs`): every `tscs_every` epochs after burn-in, on `tscs_pool` unlabelled samples not yet
  promoted, teacher (weak view) and student (strong view) predict on all the scene's points; a
  sample whose IoU between the two is > `tscs_threshold` joins the labelled set with the teacher's
  mask as its label (and leaves the unlabelled pool). `tscs_consistency="soft"` (a choice of ours,
  off by default) measures the student's probabilities against the pseudo-label instead,
  Σ min(σ_s, Ŷ) / Σ max(σ_s, Ŷ): two superpoint masks agree exactly whenever they pick the same
  superpoints, so the hard IoU is > 0.95 for most wrong picks too. On the held-out set (defaults
  otherwise) the promoted masks' ground-truth IoU rose from ~0.35 to ~0.45-0.5, but the test mIoU
  did not (soft at 0.95: 24.1, soft at 0.8: 25.4, hard: 25.5).
- Augmentation: weak = rotation about z within ±`weak_rot_deg`, isotropic scale within
  ±`weak_scale`, Gaussian jitter `weak_jitter` m; strong = ±`strong_rot_deg`, ±`strong_scale`,
  jitter `strong_jitter`, point dropout `strong_drop`, colour jitter (per-sample gain and offset
  within ±`color_jitter`, per-point noise). Rotations stay small because "left of", "behind" are
  in the room's frame (there is no mirror augmentation for the same reason).
- Optimizer AdamW (`lr`, `weight_decay`), linear warm-up over `warmup_steps` then cosine decay to
  0.1·lr over all steps; gradient norm clipped at `grad_clip`.
- After every `eval_every` epochs rank 0 evaluates the student on `val_max_expressions` validation
  expressions (all points of each scene); the best validation mIoU is `best.pt`. At the end the
  `test_checkpoint` ("best" or "last") is evaluated on the test split.
- `burn_in_from`: the burn-in epochs are the same supervised steps for every run that shares the
  `SHARED_BURN_IN` settings, so a run may start from another run's `checkpoints/burn_in.pt` (written
  at the end of epoch burn_in_epochs − 1 by every run) instead of recomputing them (the benchmark
  does this: its semi-supervised runs continue the supervised run's burn-in).
- Resume: `last.pt` is written after every epoch (atomically) with the student, the teacher,
  the optimizer, the RNG states, the epoch, the promoted set and the history; every epoch draws
  its randomness from generators seeded by (seed, epoch, rank), so a run resumed from it follows
  the same trajectory as one that was never stopped.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.distributed as dist

from resem3d.config import ConfigError, build, check
from resem3d.trainer import metrics
from resem3d.trainer.data import RefDataset, load_dataset
from resem3d.trainer.losses import confident_points, hard_iou, seg_loss, weighted_loss
from resem3d.trainer.model import ModelConfig, RefSegModel
from resem3d.trainer.synthetic import SyntheticParams, default_cache_root, ensure_synthetic
from resem3d.trainer.text import TextFeatures

SECTION = "trainer.train"
# Settings that decide the burn-in (epochs 0 .. burn_in_epochs − 1): a run may take its burn-in from another's.
SHARED_BURN_IN = ("dataset", "synthetic_scenes", "synthetic_seed", "label_fraction", "epochs", "iters_per_epoch",
                  "batch_size", "lr", "weight_decay", "warmup_steps", "grad_clip", "num_points", "seed", "d_model",
                  "centers1", "centers2", "knn", "fusion_layers", "mask_head", "backbone", "burn_in_epochs", "sup_augment", "weak_rot_deg",
                  "weak_scale", "weak_jitter", "eval_every", "val_max_expressions", "max_train_expressions")
Progress = Callable[..., None]


@dataclass(kw_only=True)
class TrainParams:
    dataset: str = "synthetic"          # "synthetic" or a folder in the ScanRefer format (data.py)
    synthetic_scenes: int = 2800        # ~36k train expressions, as ScanRefer's 36,665: 1 % is ~370 of them
    synthetic_seed: int = 0
    cache_dir: str = ""                 # synthetic sets and text features; "" = ~/.cache/resem3d/trainer
    label_fraction: float = 0.01
    method: str = "semi"
    epochs: int = 100
    iters_per_epoch: int = 20
    batch_size: int = 8
    unlabelled_batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 20
    grad_clip: float = 5.0
    num_points: int = 2048
    device: str = "cpu"
    seed: int = 0
    threads: int = 0                    # torch threads per process; 0 = leave as is
    # model
    d_model: int = 96
    centers1: int = 64
    centers2: int = 16
    knn: int = 16
    fusion_layers: int = 2
    mask_head: str = "cosine"           # model.ModelConfig.mask_head: "dot" or "cosine"
    backbone: str = "superpoints"       # model.ModelConfig.backbone: "points" or "superpoints"
    # semi-supervised
    burn_in_epochs: int = 50
    ema_momentum: float = 0.99
    lambda_u: float = 1.0
    pseudo_conf: float = 0.5            # L_u counts a point only where the teacher's max(σ, 1 − σ) >= this
    tscs: bool = True
    tscs_threshold: float = 0.95
    tscs_consistency: str = "hard"      # "hard": IoU([σ_student ≥ 0.5], Ŷ); "soft": Σ min(σ_s, Ŷ) / Σ max(σ_s, Ŷ)
    tscs_every: int = 3
    tscs_pool: int = 64
    qdw: bool = True
    # augmentation
    sup_augment: str = "weak"
    weak_rot_deg: float = 5.0
    weak_scale: float = 0.05
    weak_jitter: float = 0.005
    strong_rot_deg: float = 15.0
    strong_scale: float = 0.15
    strong_jitter: float = 0.01
    strong_drop: float = 0.2
    color_jitter: float = 0.15
    # evaluation
    eval_every: int = 5
    val_max_expressions: int = 150
    eval_teacher: bool = False          # also evaluate the other model on validation (teacher_/student_miou)
    eval_model: str = "teacher"         # semi: the model validated, kept as best and tested ("student"/"teacher")
    test_checkpoint: str = "best"
    test_max_expressions: int = 0       # 0 = the whole test split; else a fixed seeded subset of that size
    max_train_expressions: int = 0      # 0 = all (small runs and tests)
    burn_in_from: str = ""              # a checkpoints/burn_in.pt of a run with the same supervised settings
    eval_batch_size: int = 32

    def __post_init__(self) -> None:
        s = SECTION
        check(isinstance(self.dataset, str) and bool(self.dataset), s, "dataset", self.dataset,
              "'synthetic' or a dataset folder")
        if self.dataset != "synthetic":
            check(Path(self.dataset).is_dir(), s, "dataset", self.dataset, "'synthetic' or an existing folder")
        check(3 <= self.synthetic_scenes <= 100_000, s, "synthetic_scenes", self.synthetic_scenes, "3..100000")
        check(0 < self.label_fraction <= 1, s, "label_fraction", self.label_fraction, "a fraction in (0, 1]")
        check(self.method in ("supervised", "semi"), s, "method", self.method, "'supervised' or 'semi'")
        check(1 <= self.epochs <= 10_000, s, "epochs", self.epochs, "1..10000")
        check(1 <= self.iters_per_epoch <= 100_000, s, "iters_per_epoch", self.iters_per_epoch, "1..100000")
        check(1 <= self.batch_size <= 1024, s, "batch_size", self.batch_size, "1..1024")
        check(1 <= self.unlabelled_batch_size <= 1024, s, "unlabelled_batch_size", self.unlabelled_batch_size,
              "1..1024")
        check(0 < self.lr <= 1.0, s, "lr", self.lr, "0 < lr <= 1")
        check(self.weight_decay >= 0, s, "weight_decay", self.weight_decay, ">= 0")
        check(self.warmup_steps >= 0, s, "warmup_steps", self.warmup_steps, ">= 0")
        check(self.grad_clip > 0, s, "grad_clip", self.grad_clip, "> 0")
        check(64 <= self.num_points <= 200_000, s, "num_points", self.num_points, "64..200000")
        check(self.device == "cpu" or self.device.startswith("cuda"), s, "device", self.device,
              "'cpu', 'cuda' or 'cuda:N'")
        check(self.threads >= 0, s, "threads", self.threads, ">= 0")
        check(self.d_model >= 16 and self.d_model % 4 == 0, s, "d_model", self.d_model, "a multiple of 4, >= 16")
        check(4 <= self.centers2 <= self.centers1 <= self.num_points, s, "centers1", self.centers1,
              "centers2 <= centers1 <= num_points")
        check(1 <= self.knn <= 64, s, "knn", self.knn, "1..64")
        check(1 <= self.fusion_layers <= 8, s, "fusion_layers", self.fusion_layers, "1..8")
        check(self.mask_head in ("dot", "cosine"), s, "mask_head", self.mask_head, "'dot' or 'cosine'")
        check(self.backbone in ("points", "superpoints"), s, "backbone", self.backbone, "'points' or 'superpoints'")
        check(self.burn_in_epochs >= 0 and (self.burn_in_epochs < self.epochs or self.method == "supervised"), s,
              "burn_in_epochs", self.burn_in_epochs, "0 <= burn_in_epochs < epochs (method 'semi')")
        check(0 <= self.ema_momentum < 1, s, "ema_momentum", self.ema_momentum, "0 <= m < 1")
        check(self.lambda_u >= 0, s, "lambda_u", self.lambda_u, ">= 0")
        check(0.5 <= self.pseudo_conf < 1, s, "pseudo_conf", self.pseudo_conf, "in [0.5, 1)")
        check(0 <= self.tscs_threshold <= 1, s, "tscs_threshold", self.tscs_threshold, "in [0, 1]")
        check(self.tscs_every >= 1, s, "tscs_every", self.tscs_every, ">= 1")
        check(self.tscs_consistency in ("hard", "soft"), s, "tscs_consistency", self.tscs_consistency,
              "'hard' or 'soft'")
        check(self.tscs_pool >= 1, s, "tscs_pool", self.tscs_pool, ">= 1")
        check(self.sup_augment in ("weak", "strong", "none"), s, "sup_augment", self.sup_augment,
              "'weak', 'strong' or 'none'")
        for name in ("weak_rot_deg", "strong_rot_deg"):
            check(0 <= getattr(self, name) <= 180, s, name, getattr(self, name), "0..180")
        for name in ("weak_scale", "strong_scale", "color_jitter"):
            check(0 <= getattr(self, name) < 1, s, name, getattr(self, name), "in [0, 1)")
        for name in ("weak_jitter", "strong_jitter"):
            check(0 <= getattr(self, name) <= 0.1, s, name, getattr(self, name), "0..0.1 m")
        check(0 <= self.strong_drop <= 0.8, s, "strong_drop", self.strong_drop, "0..0.8")
        check(self.eval_every >= 1, s, "eval_every", self.eval_every, ">= 1")
        check(self.val_max_expressions >= 1, s, "val_max_expressions", self.val_max_expressions, ">= 1")
        check(self.eval_model in ("student", "teacher"), s, "eval_model", self.eval_model,
              "'student' or 'teacher'")
        check(self.test_checkpoint in ("best", "last"), s, "test_checkpoint", self.test_checkpoint,
              "'best' or 'last'")
        check(self.test_max_expressions >= 0, s, "test_max_expressions", self.test_max_expressions, ">= 0")
        check(self.max_train_expressions >= 0, s, "max_train_expressions", self.max_train_expressions, ">= 0")
        check(self.eval_batch_size >= 1, s, "eval_batch_size", self.eval_batch_size, ">= 1")
        check(not self.burn_in_from or (Path(self.burn_in_from).is_file() and self.method == "semi"), s,
              "burn_in_from", self.burn_in_from, "'' or an existing burn_in.pt (method 'semi')")

    @classmethod
    def from_dict(cls, d: dict) -> "TrainParams":
        """Build from a mapping, rejecting unknown keys by name (ConfigError, a ValueError)."""
        return build(cls, SECTION, d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def model_config(self) -> ModelConfig:
        return ModelConfig(d_model=self.d_model, centers1=self.centers1, centers2=self.centers2, knn=self.knn,
                           fusion_layers=self.fusion_layers, mask_head=self.mask_head,
                           backbone=self.backbone)

    def cache_root(self) -> Path:
        return Path(self.cache_dir) if self.cache_dir else default_cache_root()

    def dataset_root(self) -> Path:
        if self.dataset == "synthetic":
            return ensure_synthetic(SyntheticParams(seed=self.synthetic_seed, num_scenes=self.synthetic_scenes),
                                    self.cache_root())
        return Path(self.dataset)


# ---------------------------------------------------------------- batches and augmentation

@dataclass
class Item:
    scene: object        # data.Scene
    text: str
    mask: np.ndarray | None   # full-cloud bool mask (ground truth or promoted pseudo-label)


def _pick(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k point indices in random order (with replacement only when the cloud has fewer than k)."""
    return rng.permutation(n)[:k] if n >= k else rng.choice(n, size=k, replace=True)


def make_batch(items: list[Item], num_points: int, rng: np.random.Generator, text: TextFeatures,
               device: torch.device, superpoints: bool = False) -> dict:
    """`num_points` random points of each item's scene (+ their superpoint ids as "sp" if asked)."""
    idx = [_pick(len(it.scene.xyz), num_points, rng) for it in items]
    xyz = torch.from_numpy(np.stack([it.scene.xyz[i] for it, i in zip(items, idx)]))
    rgb = torch.from_numpy(np.stack([it.scene.rgb[i] for it, i in zip(items, idx)]))
    words, wmask = text.batch([it.text for it in items])
    out = {"xyz": xyz.to(device), "rgb": rgb.to(device), "words": words.to(device), "wmask": wmask.to(device),
           "sp": None}
    if superpoints:
        out["sp"] = torch.from_numpy(np.stack([it.scene.superpoints()[i] for it, i in zip(items, idx)])).to(device)
    if all(it.mask is not None for it in items):
        out["target"] = torch.from_numpy(np.stack([it.mask[i] for it, i in zip(items, idx)])).to(device)
    return out


def augment(xyz: torch.Tensor, rgb: torch.Tensor, p: TrainParams, kind: str, g: torch.Generator):
    """Weak or strong view: (xyz, rgb, keep) with keep (B, n') the kept point indices or None."""
    if kind == "none":
        return xyz, rgb, None
    B, n, _ = xyz.shape
    dev = xyz.device
    strong = kind == "strong"
    rot = math.radians(p.strong_rot_deg if strong else p.weak_rot_deg)
    sc = p.strong_scale if strong else p.weak_scale
    jit = p.strong_jitter if strong else p.weak_jitter
    th = (torch.rand(B, generator=g) * 2 - 1) * rot
    s = 1 + (torch.rand(B, generator=g) * 2 - 1) * sc
    c, si = torch.cos(th), torch.sin(th)
    R = torch.zeros(B, 3, 3)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -si, si, c, 1
    R = (R * s[:, None, None]).to(dev)
    center = xyz.mean(1, keepdim=True)
    center[..., 2] = 0
    noise = (torch.randn(B, n, 3, generator=g) * jit).clamp(-3 * jit, 3 * jit).to(dev) if jit > 0 else 0
    xyz = (xyz - center) @ R.transpose(1, 2) + center + noise
    keep = None
    if strong:
        cj = p.color_jitter
        gain = 1 + (torch.rand(B, 1, 3, generator=g) * 2 - 1) * cj
        off = (torch.rand(B, 1, 1, generator=g) * 2 - 1) * cj / 2
        pn = torch.randn(B, n, 3, generator=g) * 0.02
        rgb = (rgb * gain.to(dev) + off.to(dev) + pn.to(dev)).clamp(0, 1)
        n_keep = n - int(round(p.strong_drop * n))
        if n_keep < n:
            keep = torch.stack([torch.randperm(n, generator=g)[:n_keep] for _ in range(B)]).to(dev)
            xyz = torch.gather(xyz, 1, keep.unsqueeze(-1).expand(-1, -1, 3))
            rgb = torch.gather(rgb, 1, keep.unsqueeze(-1).expand(-1, -1, 3))
    return xyz, rgb, keep


def _take(x: torch.Tensor | None, keep: torch.Tensor | None) -> torch.Tensor | None:
    return x if keep is None or x is None else torch.gather(x, 1, keep)


# ---------------------------------------------------------------- evaluation

@torch.no_grad()
def predict_full(model: RefSegModel, items: list[Item], p: TrainParams, text: TextFeatures, device,
                 rngs: list[np.random.Generator], kind: str = "none", g: torch.Generator | None = None
                 ) -> list[np.ndarray]:
    """Logits on every point of each item's scene (backbone on `num_points` of them, an optional view)."""
    model.eval()
    out = []
    for start in range(0, len(items), p.eval_batch_size):
        chunk = items[start:start + p.eval_batch_size]
        sizes = [len(it.scene.xyz) for it in chunk]
        M = max(sizes)
        bidx = [_pick(n, p.num_points, r) for n, r in zip(sizes, rngs[start:start + len(chunk)])]
        qx = np.zeros((len(chunk), M, 3), np.float32)
        qc = np.zeros((len(chunk), M, 3), np.float32)
        for k, it in enumerate(chunk):
            n = sizes[k]
            qx[k, :n], qc[k, :n] = it.scene.xyz, it.scene.rgb
            qx[k, n:], qc[k, n:] = it.scene.xyz[0], it.scene.rgb[0]
        qx_t, qc_t = torch.from_numpy(qx), torch.from_numpy(qc)
        nb = p.num_points
        allx = torch.cat([torch.stack([qx_t[k, b] for k, b in enumerate(bidx)]), qx_t], 1)
        allc = torch.cat([torch.stack([qc_t[k, b] for k, b in enumerate(bidx)]), qc_t], 1)
        sp = qsp = None
        if model.cfg.backbone == "superpoints":
            qs = np.zeros((len(chunk), M), np.int64)
            for k, it in enumerate(chunk):
                qs[k, :sizes[k]] = it.scene.superpoints()
                qs[k, sizes[k]:] = qs[k, 0]
            sp = torch.from_numpy(np.stack([qs[k, b] for k, b in enumerate(bidx)])).to(device)
            qsp = torch.from_numpy(qs).to(device)
        if kind != "none":
            # the same view for the backbone and the query points: augment them together, no dropout
            q = dataclasses.replace(p, strong_drop=0.0)
            allx, allc, _ = augment(allx, allc, q, kind, g)
        allx, allc = allx.to(device), allc.to(device)
        words, wmask = text.batch([it.text for it in chunk])
        logits = model(allx[:, :nb], allc[:, :nb], words.to(device), wmask.to(device), allx[:, nb:], allc[:, nb:],
                       sp=sp, query_sp=qsp)
        logits = logits.float().cpu().numpy()
        out += [logits[k, :n] for k, n in enumerate(sizes)]
    return out


def evaluate_model(model: RefSegModel, ds: RefDataset, p: TrainParams, text: TextFeatures, device,
                   max_expressions: int | None = None, seed: int = 12345) -> dict:
    n = len(ds) if max_expressions is None else min(len(ds), max_expressions)
    sel = np.random.default_rng(seed).permutation(len(ds))[:n] if n < len(ds) else np.arange(len(ds))
    # batches of similar cloud sizes waste little on padding
    sel = sorted((int(i) for i in sel), key=lambda i: (len(ds.scenes[ds.samples[i].scene_id].xyz), i))
    items = [Item(ds.scenes[ds.samples[i].scene_id], ds.samples[i].description, None) for i in sel]
    rngs = [np.random.default_rng([seed, int(i)]) for i in sel]
    logits = predict_full(model, items, p, text, device, rngs)
    ious = [metrics.logits_iou(lg, ds.target(int(i))) for lg, i in zip(logits, sel)]
    rep = metrics.report(ious, [ds.samples[int(i)].unique for i in sel])
    rep["per_expression_iou"] = [float(v) for v in ious]
    return rep


# ---------------------------------------------------------------- distributed helpers

def _dist_setup(device: str) -> tuple[int, int, torch.device]:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        dist.init_process_group(backend=backend)
    if dist.is_initialized():
        rank, world = dist.get_rank(), dist.get_world_size()
    else:
        rank, world = 0, 1
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} asked for, but CUDA is not available")
        dev = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if device == "cuda" and world > 1
                           else device)
        torch.cuda.set_device(dev)
    else:
        dev = torch.device("cpu")
    return rank, world, dev


def _barrier(world: int) -> None:
    if world > 1:
        dist.barrier()


def _mean_across(values: list[float], world: int) -> list[float]:
    if world == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return (t / world).tolist()


class Stream:
    """An endless stream of indices into `n` items for this rank: DistributedSampler passes, seeded."""

    def __init__(self, n: int, world: int, rank: int, seed: int, epoch: int) -> None:
        from torch.utils.data.distributed import DistributedSampler

        self.sampler = DistributedSampler(range(n), num_replicas=world, rank=rank, shuffle=True, seed=seed,
                                          drop_last=False)
        self.epoch, self.pass_, self.buf = epoch, 0, []

    def take(self, k: int) -> list[int]:
        while len(self.buf) < k:
            self.sampler.set_epoch(self.epoch * 100_003 + self.pass_)
            self.pass_ += 1
            self.buf += list(self.sampler)
        out, self.buf = self.buf[:k], self.buf[k:]
        return out


# ---------------------------------------------------------------- checkpoints

def _rng_state() -> dict:
    st = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def _set_rng_state(st: dict) -> None:
    torch.set_rng_state(st["torch"])
    np.random.set_state(st["numpy"])
    random.setstate(st["python"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def _save(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(obj, tmp)
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _pack(mask: np.ndarray) -> tuple[int, bytes]:
    return int(mask.size), np.packbits(mask.astype(bool)).tobytes()


def _unpack(packed: tuple[int, bytes]) -> np.ndarray:
    n, b = packed
    return np.unpackbits(np.frombuffer(b, np.uint8), count=n).astype(bool)


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(f"checkpoint {path} is not readable: {exc}") from None


def _eval_weights(ck: dict) -> str:
    """The model a checkpoint is validated and tested with: its `eval_model` when it holds a teacher."""
    return "teacher" if ck.get("teacher") is not None and ck["params"].get("eval_model") == "teacher" else "student"


def model_from_checkpoint(ck: dict, which: str = "student") -> RefSegModel:
    model = RefSegModel(ModelConfig(**ck["model_config"]))
    state = ck[which] if ck.get(which) is not None else ck["student"]
    model.load_state_dict(state)
    return model


# ---------------------------------------------------------------- training

def _lr_at(p: TrainParams, step: int, total: int) -> float:
    if p.warmup_steps and step < p.warmup_steps:
        return p.lr * (step + 1) / p.warmup_steps
    t = (step - p.warmup_steps) / max(1, total - p.warmup_steps)
    return p.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


@torch.no_grad()
def _ema(teacher: RefSegModel, student: RefSegModel, m: float) -> None:
    for pt, ps in zip(teacher.parameters(), student.parameters()):
        pt.mul_(m).add_(ps.detach(), alpha=1 - m)


def _tscs(student: RefSegModel, teacher: RefSegModel, ds: RefDataset, pool: list[int], p: TrainParams,
          text: TextFeatures, device, seed: int, epoch: int) -> tuple[dict[int, np.ndarray], list[float]]:
    """Consistency IoU on `tscs_pool` pool samples; those above the threshold with their pseudo-labels."""
    rng = np.random.default_rng([seed, epoch, 7])
    cand = [pool[i] for i in rng.permutation(len(pool))[: p.tscs_pool]]
    items = [Item(ds.scenes[ds.samples[i].scene_id], ds.samples[i].description, None) for i in cand]
    g = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
    rng_t = [np.random.default_rng([seed, epoch, 8, i]) for i in cand]
    rng_s = [np.random.default_rng([seed, epoch, 9, i]) for i in cand]
    lt = predict_full(teacher, items, p, text, device, rng_t, "weak", g)
    ls = predict_full(student, items, p, text, device, rng_s, "strong", g)
    promoted, ious = {}, []
    for i, a, b in zip(cand, lt, ls):
        if p.tscs_consistency == "soft":  # the student's probabilities against the hard pseudo-label
            prob, y = 1.0 / (1.0 + np.exp(-b.astype(np.float64))), a >= 0
            iou = float(np.minimum(prob, y).sum() / max(np.maximum(prob, y).sum(), 1e-6))
        else:
            iou = metrics.mask_iou(b >= 0, a >= 0)
        ious.append(iou)
        if iou > p.tscs_threshold and (a >= 0).any():
            promoted[i] = a >= 0
    return promoted, ious


def _log(msg: str) -> None:
    print(f"[trainer] {msg}", file=sys.stderr, flush=True)


def train(params: TrainParams, out_dir: Path, progress: Progress | None = None, resume: bool = True) -> dict:
    """Train, checkpoint and evaluate; returns {"test": report, "val_best_miou", "best_epoch", "history", ...}."""
    if not isinstance(params, TrainParams):
        raise TypeError("params must be a TrainParams")
    out_dir = Path(out_dir)
    t_start = time.perf_counter()
    if params.threads:
        torch.set_num_threads(params.threads)
    rank, world, device = _dist_setup(params.device)
    main = rank == 0

    def report(stage: str, fraction: float, **data) -> None:
        if progress is not None and main:
            progress(stage, fraction, **data)

    report("load", 0.0)
    if main:
        root = params.dataset_root()
    _barrier(world)
    root = params.dataset_root()
    train_ds = load_dataset(root, "train")
    if params.max_train_expressions:
        train_ds.samples = train_ds.samples[: params.max_train_expressions]
    val_ds = load_dataset(root, "val")
    test_ds = load_dataset(root, "test")
    all_texts = [s.description for d in (train_ds, val_ds, test_ds) for s in d.samples]
    text_cache = params.cache_root() / "text"
    if main:
        text = TextFeatures.build(all_texts, text_cache)
    _barrier(world)
    if not main:
        text = TextFeatures.build(all_texts, text_cache)
    report("load", 1.0, train_expressions=len(train_ds), val_expressions=len(val_ds),
           test_expressions=len(test_ds))

    n_train = len(train_ds)
    n_lab = max(1, int(round(params.label_fraction * n_train)))
    perm = np.random.default_rng([params.seed, 1]).permutation(n_train)
    labelled = sorted(int(i) for i in perm[:n_lab])
    unlabelled = sorted(int(i) for i in perm[n_lab:])

    torch.manual_seed(params.seed)
    student = RefSegModel(params.model_config()).to(device)
    teacher: RefSegModel | None = None
    opt = torch.optim.AdamW(student.parameters(), lr=params.lr, weight_decay=params.weight_decay)
    promoted: dict[int, np.ndarray] = {}
    history: list[dict] = []
    best = {"miou": -1.0, "epoch": -1}
    start_epoch = 0
    ck_dir = out_dir / "checkpoints"
    last_p, best_p = ck_dir / "last.pt", ck_dir / "best.pt"
    if resume and last_p.is_file():
        ck = load_checkpoint(last_p)
        if ck["params"] != params.to_dict():
            diff = sorted(k for k in set(ck["params"]) | set(params.to_dict())
                          if ck["params"].get(k) != params.to_dict().get(k))
            raise ValueError(f"{last_p} was written with other parameters ({diff}); use another out_dir "
                             "or resume=False")
        student.load_state_dict(ck["student"])
        if ck.get("teacher") is not None:
            teacher = RefSegModel(params.model_config()).to(device)
            teacher.load_state_dict(ck["teacher"])
        opt.load_state_dict(ck["optimizer"])
        promoted = {int(k): _unpack(v) for k, v in ck["promoted"].items()}
        history, best, start_epoch = ck["history"], ck["best"], ck["epoch"] + 1
        _set_rng_state(ck["rng"])
        if main:
            _log(f"resumed from {last_p} after epoch {ck['epoch']}")

    if start_epoch == 0 and params.burn_in_from and params.burn_in_epochs > 0:
        ck = load_checkpoint(params.burn_in_from)
        other = ck["params"]
        diff = sorted(k for k in SHARED_BURN_IN if other.get(k) != getattr(params, k))
        if diff or ck["epoch"] != params.burn_in_epochs - 1:
            raise ValueError(f"{params.burn_in_from} is not this run's burn-in (differs in {diff}, "
                             f"epoch {ck['epoch']} vs {params.burn_in_epochs - 1})")
        student.load_state_dict(ck["student"])
        opt.load_state_dict(ck["optimizer"])
        history, best, start_epoch = ck["history"], ck["best"], ck["epoch"] + 1
        _set_rng_state(ck["rng"])
        if main:
            _log(f"burn-in taken from {params.burn_in_from} (epochs 0..{ck['epoch']})")
            src_best = Path(params.burn_in_from).with_name("burn_in_best.pt")
            if src_best.is_file():  # the burn-in's best checkpoint is this run's best so far
                bk = load_checkpoint(src_best)
                bk["params"] = params.to_dict()
                _save(best_p, bk)

    ddp_student = student
    if world > 1:
        ddp_student = torch.nn.parallel.DistributedDataParallel(
            student, device_ids=[device.index] if device.type == "cuda" else None)

    total_steps = params.epochs * params.iters_per_epoch
    semi = params.method == "semi"
    use_sp = params.backbone == "superpoints"
    for epoch in range(start_epoch, params.epochs):
        t_ep = time.perf_counter()
        rng = np.random.default_rng([params.seed, epoch, rank])
        g = torch.Generator().manual_seed(int(rng.integers(2 ** 62)))
        torch.manual_seed(int(rng.integers(2 ** 62)))
        semi_phase = semi and epoch >= params.burn_in_epochs
        if semi_phase and teacher is None:
            teacher = copy.deepcopy(student)
        lab_items = [Item(train_ds.scenes[train_ds.samples[i].scene_id], train_ds.samples[i].description,
                          train_ds.target(i)) for i in labelled]
        lab_items += [Item(train_ds.scenes[train_ds.samples[i].scene_id], train_ds.samples[i].description, m)
                      for i, m in sorted(promoted.items())]
        pool = [i for i in unlabelled if i not in promoted]
        lab_stream = Stream(len(lab_items), world, rank, params.seed, epoch)
        unl_stream = Stream(len(pool), world, rank, params.seed + 1, epoch) if semi_phase and pool else None
        sums = {"loss": 0.0, "loss_s": 0.0, "loss_u": 0.0, "weight": 0.0, "pseudo_gt_iou": 0.0, "conf_frac": 0.0}
        student.train()
        for it in range(params.iters_per_epoch):
            step = epoch * params.iters_per_epoch + it
            for group in opt.param_groups:
                group["lr"] = _lr_at(params, step, total_steps)
            lb = make_batch([lab_items[i] for i in lab_stream.take(params.batch_size)], params.num_points, rng,
                            text, device, use_sp)
            if unl_stream is None:
                x, c, keep = augment(lb["xyz"], lb["rgb"], params, params.sup_augment if not semi_phase else
                                     "strong", g)
                logits = ddp_student(x, c, lb["words"], lb["wmask"], sp=_take(lb["sp"], keep))
                loss_s = seg_loss(logits, _take(lb["target"], keep)).mean()
                loss_u = torch.zeros(())
                loss = loss_s
                w_mean = 0.0
            else:
                # the unlabelled samples' ground truth comes along only for a diagnostic (the pseudo-labels'
                # IoU against it, `pseudo_gt_iou` in the history); no loss and no decision reads it
                ub = make_batch([Item(train_ds.scenes[train_ds.samples[pool[i]].scene_id],
                                      train_ds.samples[pool[i]].description, train_ds.target(pool[i]))
                                 for i in unl_stream.take(params.unlabelled_batch_size)],
                                params.num_points, rng, text, device, use_sp)
                gt_u = ub.pop("target")
                teacher.eval()
                with torch.no_grad():
                    tx, tc, _ = augment(ub["xyz"], ub["rgb"], params, "weak", g)
                    t_logits = teacher(tx, tc, ub["words"], ub["wmask"], sp=ub["sp"])
                    pseudo = t_logits >= 0
                lx, lc, lkeep = augment(lb["xyz"], lb["rgb"], params, "strong", g)
                sx, sc, skeep = augment(ub["xyz"], ub["rgb"], params, "strong", g)
                B = lx.shape[0]
                L = max(lb["words"].shape[1], ub["words"].shape[1])
                words = torch.zeros(B + sx.shape[0], L, lb["words"].shape[2], device=device)
                wmask = torch.zeros(B + sx.shape[0], L, dtype=torch.bool, device=device)
                words[:B, : lb["words"].shape[1]], wmask[:B, : lb["wmask"].shape[1]] = lb["words"], lb["wmask"]
                words[B:, : ub["words"].shape[1]], wmask[B:, : ub["wmask"].shape[1]] = ub["words"], ub["wmask"]
                both_sp = None if not use_sp else torch.cat([_take(lb["sp"], lkeep), _take(ub["sp"], skeep)])
                logits = ddp_student(torch.cat([lx, sx]), torch.cat([lc, sc]), words, wmask, sp=both_sp)
                loss_s = seg_loss(logits[:B], _take(lb["target"], lkeep)).mean()
                target_u = _take(pseudo, skeep)
                conf = confident_points(_take(t_logits, skeep), params.pseudo_conf)
                w = hard_iou(logits[B:].detach(), target_u) if params.qdw else None
                loss_u = weighted_loss(logits[B:], target_u, w, conf)
                loss = loss_s + params.lambda_u * loss_u
                w_mean = float(w.mean()) if w is not None else 1.0
                sums["pseudo_gt_iou"] += float(hard_iou(t_logits, gt_u).mean())
                sums["conf_frac"] += 1.0 if conf is None else float(conf.float().mean())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(student.parameters(), params.grad_clip)
            opt.step()
            if unl_stream is not None:
                _ema(teacher, student, params.ema_momentum)
            sums["loss"] += float(loss.detach())
            sums["loss_s"] += float(loss_s.detach())
            sums["loss_u"] += float(loss_u.detach())
            sums["weight"] += w_mean
            report("train", (step + 1) / total_steps, epoch=epoch, iteration=it, loss=float(loss.detach()))
        k = params.iters_per_epoch
        ep_loss, ep_s, ep_u, ep_w, ep_pg, ep_cf = _mean_across(
            [sums[n] / k for n in ("loss", "loss_s", "loss_u", "weight", "pseudo_gt_iou", "conf_frac")], world)
        entry = {"epoch": epoch, "phase": "semi" if semi_phase else ("burn_in" if semi else "supervised"),
                 "loss": ep_loss, "loss_s": ep_s, "loss_u": ep_u, "mean_weight": ep_w if semi_phase else None,
                 "pseudo_gt_iou": ep_pg if semi_phase else None, "confident_frac": ep_cf if semi_phase else None,
                 "labelled": len(lab_items), "lr": _lr_at(params, (epoch + 1) * k - 1, total_steps)}
        if semi_phase and params.tscs and (epoch - params.burn_in_epochs + 1) % params.tscs_every == 0 and pool:
            new, ious = _tscs(student, teacher, train_ds, pool, params, text, device, params.seed, epoch)
            promoted.update(new)
            # diagnostic only: how good the promoted pseudo-labels are against the ground truth
            gt_iou = [metrics.mask_iou(m, train_ds.target(i)) for i, m in new.items()]
            entry.update(tscs_promoted=len(new), tscs_checked=len(ious),
                         tscs_mean_iou=float(np.mean(ious)) if ious else None,
                         tscs_promoted_gt_iou=float(np.mean(gt_iou)) if gt_iou else None)
        entry["promoted_total"] = len(promoted)
        entry.update(miou=None, acc25=None, acc50=None)  # validation figures, on evaluated epochs only
        if main and ((epoch + 1) % params.eval_every == 0 or epoch == params.epochs - 1):
            use_teacher = teacher is not None and params.eval_model == "teacher"
            val = evaluate_model(teacher if use_teacher else student, val_ds, params, text, device,
                                 params.val_max_expressions)
            entry.update(miou=val["overall"]["miou"], acc25=val["overall"]["acc25"], acc50=val["overall"]["acc50"],
                         eval_model="teacher" if use_teacher else "student")
            if teacher is not None and params.eval_teacher:
                other = student if use_teacher else teacher
                oval = evaluate_model(other, val_ds, params, text, device, params.val_max_expressions)
                entry["student_miou" if use_teacher else "teacher_miou"] = oval["overall"]["miou"]
        entry["epoch_s"] = time.perf_counter() - t_ep
        history.append(entry)
        if main:
            ck = {"params": params.to_dict(), "model_config": params.model_config().to_dict(), "epoch": epoch,
                  "student": student.state_dict(), "teacher": teacher.state_dict() if teacher is not None else None,
                  "optimizer": opt.state_dict(), "rng": _rng_state(), "history": history, "best": best,
                  "promoted": {int(i): _pack(m) for i, m in promoted.items()}, "dataset_root": str(root)}
            if entry.get("miou") is not None and entry["miou"] > best["miou"]:
                best = {"miou": entry["miou"], "epoch": epoch}
                ck["best"] = best
                _save(best_p, ck)
            _save(last_p, ck)
            if epoch == params.burn_in_epochs - 1:
                # burn_in_best.pt first: a run waiting for burn_in.pt (bench train) then finds both
                if best_p.is_file():
                    _save(ck_dir / "burn_in_best.pt", load_checkpoint(best_p))
                _save(ck_dir / "burn_in.pt", ck)
            (out_dir / "history.json").write_text(json.dumps(history, indent=1))
            _log(f"epoch {epoch}: " + ", ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                                               for k, v in entry.items()))
        report("epoch", (epoch + 1) / params.epochs, **{k: v for k, v in entry.items()})
        _barrier(world)

    result = {}
    if main:
        ck = load_checkpoint(best_p if params.test_checkpoint == "best" and best_p.is_file() else last_p)
        model = model_from_checkpoint(ck, _eval_weights(ck)).to(device)
        report("test", 0.0)
        test = evaluate_model(model, test_ds, params, text, device, params.test_max_expressions or None)
        per = test.pop("per_expression_iou")
        result = {"test": test, "test_checkpoint": params.test_checkpoint, "best_epoch": best["epoch"],
                  "val_best_miou": best["miou"], "labelled_expressions": n_lab,
                  "train_expressions": n_train, "promoted": len(promoted), "history": history,
                  "wall_s": time.perf_counter() - t_start, "world_size": world, "params": params.to_dict()}
        (out_dir / "metrics.json").write_text(json.dumps(result, indent=1))
        (out_dir / "test_ious.json").write_text(json.dumps(per))
        report("test", 1.0, **test["overall"])
    _barrier(world)
    return result


def evaluate(checkpoint_path: str | Path, dataset: str | Path, split: str = "test") -> dict:
    """Metrics of a checkpoint's student on a split: {"overall", "unique", "multiple"} (+ per-expression IoUs).

    `dataset` is "synthetic" (the checkpoint's synthetic set) or a ScanRefer-format folder.
    """
    ck = load_checkpoint(checkpoint_path)
    d = dict(ck["params"])
    if d["dataset"] != "synthetic" and not Path(d["dataset"]).is_dir():
        d["dataset"] = "synthetic"  # the training folder is gone; only the other settings are needed
    params = TrainParams.from_dict(d)
    root = params.dataset_root() if str(dataset) == "synthetic" else Path(dataset)
    ds = load_dataset(root, split)
    text = TextFeatures.build([s.description for s in ds.samples], params.cache_root() / "text")
    model = model_from_checkpoint(ck, _eval_weights(ck))
    return evaluate_model(model, ds, params, text, torch.device("cpu"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m resem3d.trainer.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--params", default="{}", help="TrainParams as JSON text or a path to a JSON file")
    ap.add_argument("--out", required=True, help="output folder (checkpoints/, metrics.json, history.json)")
    ap.add_argument("--no-resume", action="store_true")
    args = ap.parse_args(argv)
    text = Path(args.params).read_text() if os.path.isfile(args.params) else args.params
    try:
        params = TrainParams.from_dict(json.loads(text))
    except (json.JSONDecodeError, ConfigError) as exc:
        print(f"trainer: {exc}", file=sys.stderr)
        return 2
    result = train(params, Path(args.out), resume=not args.no_resume)
    if result:
        print(json.dumps({"test": result["test"], "val_best_miou": result["val_best_miou"],
                          "wall_s": result["wall_s"]}))
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
