import math

import numpy as np
import pytest
import torch
from scipy.signal import savgol_filter

from resem3d.controller.mppi import MPPI, MPPIConfig, NonFiniteCost, bspline_basis, halton_spline_noise, savgol_matrix

torch.set_num_threads(1)


def test_savgol_matrix_is_scipys_filter():
    U = np.random.default_rng(0).normal(size=(16, 7))
    S = savgol_matrix(16, 9, 2)
    np.testing.assert_allclose(S @ U, savgol_filter(U, 9, 2, axis=0, mode="interp"), atol=1e-12)
    # short horizons shrink the window, and a window <= order means no filtering
    assert savgol_matrix(6, 9, 2).shape == (6, 6)
    np.testing.assert_allclose(savgol_matrix(3, 9, 2), np.eye(3), atol=1e-12)


def test_halton_spline_noise_is_smooth_and_unit_variance():
    cfg = MPPIConfig(samples=512, horizon=16)
    B = bspline_basis(16, 4, 2)
    np.testing.assert_allclose(np.linalg.norm(B, axis=1), 1.0)
    d = halton_spline_noise(cfg, 7, 2).numpy()
    assert d.shape == (2, 512, 16, 7)
    assert abs(d.std() - 1.0) < 0.1 and abs(d.mean()) < 0.05
    # smooth in time: consecutive steps are far more alike than independent draws would be
    step = np.diff(d, axis=2).std()
    assert step < 0.5
    # the two pool batches differ (fresh low-discrepancy points, not one reused set)
    assert np.abs(d[0] - d[1]).mean() > 0.5


def _quadratic(target):
    def cost(q, u):
        return ((q - target) ** 2).sum(-1)
    return cost


def test_mean_and_null_samples_and_shift():
    cfg = MPPIConfig(samples=64, horizon=8, noise_var=0.1)
    m = MPPI(cfg, 3, u_max=1.0)
    m.seed_mean(torch.tensor([0.5, -0.5, 2.0]))
    assert m.mean[:, 2].max() == 1.0                     # clamped to u_max
    m.mean[3] = 0.25
    m.shift()
    assert torch.allclose(m.mean[2], torch.tensor(0.25)) and torch.equal(m.mean[-1], m.mean[-2])
    U = m.sample()
    assert torch.equal(U[-2], m.mean) and torch.count_nonzero(U[-1]) == 0
    assert U.abs().max() <= 1.0


def test_converges_on_a_quadratic_and_keeps_eta_in_band():
    cfg = MPPIConfig(samples=256, horizon=8, dt=0.1, noise_var=0.3, beta_adapt_iters=10)
    m = MPPI(cfg, 3, u_max=1.0)
    target = torch.tensor([0.5, -0.3, 0.2])
    q = torch.zeros(3)
    etas = []
    for _ in range(60):
        u, info = m.step(q, _quadratic(target))
        q = q + u * cfg.dt
        etas.append(info.eta)
    assert torch.linalg.norm(q - target) < 0.02
    assert np.median(etas[5:]) >= cfg.eta_min * 0.9 and np.median(etas[5:]) <= cfg.eta_max * 1.1


def test_non_finite_costs():
    cfg = MPPIConfig(samples=32, horizon=4)
    m = MPPI(cfg, 2, u_max=1.0)

    def some_nan(q, u):
        c = (q ** 2).sum(-1)
        c[:10] = math.nan
        return c

    u, info = m.step(torch.zeros(2), some_nan)
    assert torch.isfinite(u).all() and info.finite_fraction == pytest.approx(22 / 32)
    before = m.mean.clone()
    with pytest.raises(NonFiniteCost):
        m.step(torch.zeros(2), lambda q, u: torch.full(q.shape[:2], math.nan))
    assert torch.equal(m.mean, torch.cat((before[1:], before[-1:])))  # only shifted, not updated


def test_config_is_validated():
    with pytest.raises(ValueError, match="gamma"):
        MPPIConfig(gamma=1.5)
    with pytest.raises(ValueError, match="u_max"):
        MPPI(MPPIConfig(samples=8, horizon=4), 2, u_max=[1.0, math.nan])
