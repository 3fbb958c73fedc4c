"""Joint-space MPPI in the form of the official code (m3p2i "halton-spline" mode).

Per call (`MPPI.step(q0, cost_fn)`):
1. warm start: the mean control sequence μ (H x n) is shifted by one step, the
   last element repeated;
2. K samples U_k = clamp(μ + δ_k, −u_max, u_max); sample K−2 is the mean
   itself (δ = 0) and sample K−1 the null (braking) sequence U = 0; an optional
   guide sequence (the controller passes a joint-space line towards an IK
   solution) replaces sample K−3 and is weighted like any other sample;
3. rollouts of the kinematic model q_{t+1} = q_t + u_t·Δt, batched FK in torch,
   step costs c_{k,t} from the cost function;
4. cost-to-go S_k = Σ_t γ^t c_{k,t} (γ = 0.95), S̃ = S − min S, weights
   w_k = exp(−S̃_k/β)/η with η = Σ exp(−S̃_k/β); β is adapted to keep η in
   [η_min, η_max] = [10, 20] (β ← 0.9β above, 1.2β below; official: once per call,
   `beta_adapt_iters` > 1 repeats the adjustment within a call);
5. μ ← (1 − a)·μ + a·Σ_k w_k·U_k (a = 0.98);
6. the output is the Savitzky-Golay filtered copy of μ (window 9, order 2,
   SciPy's ``mode='interp'``, applied as a precomputed H x H matrix); its first
   row is the command.

Smooth noise (a documented choice): as in the official code, Gaussianised Halton
points are used as B-spline knots (n_knots = H // 4 per joint, degree 2). The
official code fits a SciPy smoothing spline to each sample once and reuses the
same δ at every call. Here the spline is the (linear) clamped uniform B-spline
design matrix B (H x n_knots) with its rows scaled to unit norm, so each step's
marginal standard deviation is exactly σ; and a pool of `noise_pool` batches is
drawn from one scrambled Halton sequence (SciPy qmc, seeded) and cycled, so
consecutive calls see different, still low-discrepancy samples. δ is scaled by
σ = sqrt(noise_var) per joint (official variance 10). With `antithetic` (not in
the official code) the second half of the samples are the mirror images −δ of
the first: near the optimum a pair costs about the same, so their noise cancels
in the weighted mean instead of making the arm jitter (the η band forces the
mean over at least ~10 samples even when holding still).

Non-finite rollout costs are replaced by +inf (the sample gets zero weight);
if no sample has a finite cost the call raises `NonFiniteCost` and μ is left
unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
import torch


class NonFiniteCost(RuntimeError):
    """Every rollout cost was NaN or infinite."""


@dataclass(kw_only=True)
class MPPIConfig:
    samples: int = 512
    horizon: int = 16
    dt: float = 1.0 / 15.0
    noise_var: float = 10.0            # per joint, (rad/s)^2 (official 10)
    gamma: float = 0.95
    eta_min: float = 10.0
    eta_max: float = 20.0
    beta_init: float = 1.0
    beta_down: float = 0.9
    beta_up: float = 1.2
    beta_adapt_iters: int = 1
    step_size_mean: float = 0.98
    sg_window: int = 9
    sg_order: int = 2
    knot_scale: int = 4
    spline_degree: int = 2
    noise_pool: int = 16
    null_sample: bool = True
    antithetic: bool = True            # second half of the samples mirrors the first (−δ)
    seed: int = 0

    def __post_init__(self) -> None:
        bad = []
        if self.samples < 4:
            bad.append(f"samples = {self.samples} (need >= 4)")
        if self.horizon < 2:
            bad.append(f"horizon = {self.horizon} (need >= 2)")
        if not (self.dt > 0 and math.isfinite(self.dt)):
            bad.append(f"dt = {self.dt}")
        if not (self.noise_var > 0 and math.isfinite(self.noise_var)):
            bad.append(f"noise_var = {self.noise_var}")
        if not (0 < self.gamma <= 1):
            bad.append(f"gamma = {self.gamma} (need 0 < gamma <= 1)")
        if not (0 < self.eta_min < self.eta_max):
            bad.append(f"eta band [{self.eta_min}, {self.eta_max}]")
        if not (0 < self.step_size_mean <= 1):
            bad.append(f"step_size_mean = {self.step_size_mean}")
        if self.beta_adapt_iters < 1:
            bad.append(f"beta_adapt_iters = {self.beta_adapt_iters}")
        if self.noise_pool < 1:
            bad.append(f"noise_pool = {self.noise_pool}")
        if bad:
            raise ValueError("MPPIConfig: " + "; ".join(bad))


def bspline_basis(horizon: int, n_knots: int, degree: int) -> np.ndarray:
    """(horizon, n_knots) clamped uniform B-spline design matrix, rows scaled to unit L2 norm."""
    from scipy.interpolate import BSpline

    n_knots = max(n_knots, degree + 1)
    inner = np.linspace(0.0, 1.0, n_knots - degree + 1)
    t = np.concatenate([np.zeros(degree), inner, np.ones(degree)])
    x = np.linspace(0.0, 1.0, horizon)
    B = BSpline.design_matrix(x, t, degree).toarray()
    return B / np.linalg.norm(B, axis=1, keepdims=True)


def savgol_matrix(horizon: int, window: int, order: int) -> np.ndarray:
    """S (H, H) with savgol_filter(U, window, order, axis=0, mode='interp') == S @ U."""
    from scipy.signal import savgol_filter

    window = min(window, horizon if horizon % 2 else horizon - 1)
    if window <= order:
        return np.eye(horizon)
    return savgol_filter(np.eye(horizon), window, order, axis=0, mode="interp")


def halton_spline_noise(cfg: MPPIConfig, nu: int, batches: int) -> torch.Tensor:
    """(batches, K, H, nu) unit-variance smooth noise from Gaussianised Halton knots."""
    from scipy.special import erfinv
    from scipy.stats import qmc

    n_knots = max(cfg.horizon // cfg.knot_scale, cfg.spline_degree + 1)
    B = bspline_basis(cfg.horizon, n_knots, cfg.spline_degree)            # (H, n_knots)
    sampler = qmc.Halton(d=n_knots * nu, scramble=True, seed=cfg.seed)
    u = sampler.random(batches * cfg.samples)
    u = np.clip(u, 1e-6, 1 - 1e-6)
    z = math.sqrt(2.0) * erfinv(2.0 * u - 1.0)                             # standard normal knots
    knots = z.reshape(batches, cfg.samples, nu, n_knots)
    delta = np.einsum("hk,bsnk->bshn", B, knots)
    return torch.tensor(delta, dtype=torch.float32)


@dataclass
class StepInfo:
    eta: float
    beta: float
    min_cost: float
    mean_cost: float
    finite_fraction: float
    plan: torch.Tensor = field(repr=False)          # (H, n) smoothed mean
    rollouts: torch.Tensor | None = field(default=None, repr=False)   # (K, H, n) this call's rollouts
    costs: torch.Tensor | None = field(default=None, repr=False)      # (K,) their cost-to-go (inf: non-finite)


class MPPI:
    """Sampling controller; `rollout_cost(q (K,H,n), u (K,H,n)) -> (K,H)` supplies the costs."""

    def __init__(self, cfg: MPPIConfig, nu: int, u_max, dtype=torch.float32) -> None:
        self.cfg = cfg
        self.nu = nu
        self.dtype = dtype
        self.u_max = torch.as_tensor(np.broadcast_to(np.asarray(u_max, dtype=float), (nu,)).copy(), dtype=dtype)
        if not (torch.isfinite(self.u_max).all() and (self.u_max > 0).all()):
            raise ValueError(f"u_max must be finite and > 0, got {self.u_max.tolist()}")
        self.sigma = math.sqrt(cfg.noise_var)
        if cfg.antithetic:
            half = halton_spline_noise(replace(cfg, samples=(cfg.samples + 1) // 2), nu, cfg.noise_pool)
            pool = torch.cat((half, -half), 1)[:, :cfg.samples]
        else:
            pool = halton_spline_noise(cfg, nu, cfg.noise_pool)
        self.pool = (pool * self.sigma).to(dtype)
        self.pool_index = 0
        self.sg = torch.tensor(savgol_matrix(cfg.horizon, cfg.sg_window, cfg.sg_order), dtype=dtype)
        self.discount = cfg.gamma ** torch.arange(cfg.horizon, dtype=dtype)
        self.dt = cfg.dt
        self.reset()

    def reset(self) -> None:
        self.mean = torch.zeros(self.cfg.horizon, self.nu, dtype=self.dtype)
        self.beta = self.cfg.beta_init

    def seed_mean(self, u_seq: torch.Tensor) -> None:
        """Replace the mean sequence (e.g. by an IK-directed seed), clamped to u_max."""
        u_seq = torch.as_tensor(u_seq, dtype=self.dtype).expand(self.cfg.horizon, self.nu)
        self.mean = torch.maximum(torch.minimum(u_seq, self.u_max), -self.u_max).clone()

    def shift(self) -> None:
        self.mean = torch.cat((self.mean[1:], self.mean[-1:]), 0)

    def sample(self, guide: torch.Tensor | None = None, noise_scale: float = 1.0) -> torch.Tensor:
        delta = self.pool[self.pool_index]
        self.pool_index = (self.pool_index + 1) % self.pool.shape[0]
        U = self.mean + delta * noise_scale if noise_scale != 1.0 else self.mean + delta
        U = torch.maximum(torch.minimum(U, self.u_max), -self.u_max)
        U[-2] = self.mean                      # the mean itself is always a sample
        if self.cfg.null_sample:
            U[-1] = 0.0                        # braking
        if guide is not None:                  # an extra candidate sequence (e.g. towards an IK solution)
            U[-3] = torch.maximum(torch.minimum(guide.expand(self.cfg.horizon, self.nu), self.u_max), -self.u_max)
        return U

    def rollout(self, q0: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        return q0 + torch.cumsum(U, dim=1) * self.dt

    def weights(self, S: torch.Tensor) -> tuple[torch.Tensor, float]:
        cfg = self.cfg
        St = S - S.min()
        for i in range(cfg.beta_adapt_iters):
            e = torch.exp(-St / self.beta)
            eta = float(e.sum())
            if eta > cfg.eta_max:
                new = self.beta * cfg.beta_down
            elif eta < cfg.eta_min:
                new = self.beta * cfg.beta_up
            else:
                break
            self.beta = min(max(new, 1e-8), 1e8)
        return e / eta, eta

    def step(self, q0, rollout_cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
             guide: torch.Tensor | None = None, noise_scale: float = 1.0) -> tuple[torch.Tensor, StepInfo]:
        """One iteration from q0; `guide` ((n,) or (H, n)) replaces sample K-3 when given;
        `noise_scale` multiplies σ for this call."""
        q0 = torch.as_tensor(q0, dtype=self.dtype)
        self.shift()
        U = self.sample(guide, noise_scale)
        q = self.rollout(q0, U)
        c = rollout_cost(q, U)                                  # (K, H)
        S = (c * self.discount).sum(1)
        finite = torch.isfinite(S)
        if not bool(finite.any()):
            raise NonFiniteCost("every rollout cost is NaN or infinite")
        S = torch.where(finite, S, torch.full_like(S, math.inf))
        w, eta = self.weights(S)
        a = self.cfg.step_size_mean
        self.mean = (1 - a) * self.mean + a * torch.einsum("k,khn->hn", w, U)
        plan = self.sg @ self.mean
        plan = torch.maximum(torch.minimum(plan, self.u_max), -self.u_max)
        fin = S[finite]
        info = StepInfo(eta=eta, beta=self.beta, min_cost=float(fin.min()), mean_cost=float(fin.mean()),
                        finite_fraction=float(finite.float().mean()), plan=plan, rollouts=q, costs=S)
        return plan[0].clone(), info
