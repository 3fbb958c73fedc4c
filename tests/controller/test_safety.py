import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from resem3d.controller.core import ArmController, CoreConfig
from resem3d.controller.costs import default_reach_spec
from resem3d.controller.mppi import MPPIConfig
from resem3d.controller.safety import EStop, Watchdog, check_state, safe_command
from resem3d.robots import get_robot

torch.set_num_threads(1)
PANDA = get_robot("panda")
LO, HI, VMAX = PANDA.lower, PANDA.upper, PANDA.velocity_limit * 0.5
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(frac=arrays(np.float64, 7, elements=st.floats(0, 1)),
       u=arrays(np.float64, 7, elements=st.floats(-1e6, 1e6)),
       dt=st.floats(1e-3, 1.0))
def test_safe_command_never_leaves_limits(frac, u, dt):
    q = LO + frac * (HI - LO)
    cmd = safe_command(q, u, dt, LO, HI, VMAX)
    assert (np.abs(cmd) <= VMAX + 1e-12).all()
    q1 = q + cmd * dt
    assert (q1 >= LO - 1e-9).all() and (q1 <= HI + 1e-9).all()


@settings(max_examples=100, deadline=None)
@given(u=arrays(np.float64, 7, elements=floats), over=arrays(np.float64, 7, elements=st.floats(-0.5, 0.5)))
def test_safe_command_non_finite_and_outside(u, over):
    q = np.where(over > 0, HI + over, LO + over)      # some joints outside the range
    cmd = safe_command(q, u, 0.05, LO, HI, VMAX)
    assert np.isfinite(cmd).all() and (np.abs(cmd) <= VMAX + 1e-12).all()
    if not np.isfinite(u).all():
        assert (cmd == 0).all()
    # a joint outside its range never moves further out
    assert not (((q > HI) & (cmd > 0)) | ((q < LO) & (cmd < 0))).any()


def test_velocity_scaling_keeps_direction():
    u = np.array([4.0, 2.0, 0, 0, 0, 0, 0])
    cmd = safe_command(PANDA.home_q, u, 0.01, LO, HI, 1.0)
    np.testing.assert_allclose(cmd[:2], [1.0, 0.5])


def test_watchdog_and_estop():
    w = Watchdog(0.1)
    assert not w.fresh(0.0)
    w.feed(1.0)
    assert w.fresh(1.05) and w.fresh(1.099) and not w.fresh(1.101)
    assert w.age(1.5) == pytest.approx(0.5)
    e = EStop()
    e.engage()
    assert e.engaged and e.reason
    e.release()
    assert not e.engaged
    assert check_state([0.0] * 6, 7) and check_state([math.nan] * 7, 7) and check_state([0.0] * 7, 7) is None


@pytest.fixture(scope="module")
def controller():
    cfg = CoreConfig(mppi=MPPIConfig(samples=32, horizon=8, noise_var=10.0, noise_pool=2))
    return ArmController(PANDA, cfg)


@settings(max_examples=8, deadline=None)
@given(target=arrays(np.float64, 3, elements=st.floats(-1.5, 1.5)),
       start=arrays(np.float64, 7, elements=st.floats(0, 1)),
       noise=arrays(np.float64, (15, 7), elements=st.floats(-0.02, 0.02)))
def test_closed_loop_never_exceeds_limits(controller, target, start, noise):
    """Random (also unreachable) targets, random starts near the limits, state noise: limits hold."""
    ctl = controller
    ctl.set_spec(default_reach_spec(target), 0.0)
    q = LO + np.clip(start, 0, 1) * (HI - LO)
    dt = ctl.cfg.mppi.dt
    for k in range(15):
        q_meas = np.clip(q + noise[k], LO, HI)          # measurement noise, still a valid state
        r = ctl.step(q_meas, k * dt)
        assert (np.abs(r.command) <= ctl.u_max + 1e-9).all()
        q_next = q_meas + r.command * dt
        assert (q_next >= LO - 1e-9).all() and (q_next <= HI + 1e-9).all()
        q = q_next


def test_controller_rejects_bad_state_and_stops(controller):
    ctl = controller
    ctl.set_spec(default_reach_spec([0.4, 0.0, 0.4]), 0.0)
    r = ctl.step([math.nan] * 7, 0.0)
    assert r.state == "fault" and "not finite" in r.message and not r.command.any()
    r = ctl.step(PANDA.home_q[:6], 0.0)
    assert r.state == "fault" and not r.command.any()
    ctl.estop.engage("test")
    r = ctl.step(PANDA.home_q, 0.0)
    assert r.state == "stopped" and not r.command.any()
    ctl.estop.release()
    assert ctl.step(PANDA.home_q, 0.1).state in ("running", "converged")
    ctl.set_spec(None, 0.2)
    r = ctl.step(PANDA.home_q, 0.2)
    assert r.state == "idle" and not r.command.any()
