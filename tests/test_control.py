import math

import numpy as np
import pytest

from fpev_can.control.limits import TorqueLimiter
from fpev_can.control.slip_control import SlipRatioController
from fpev_can.control.wheel_speed import WheelSpeedPI

TS = 0.001


def test_pi_gains_eq15_pole_placement():
    pi = WheelSpeedPI(5.0, TS)
    kp, ki = pi.gains(20.0)
    wp = 2 * math.pi * 5
    assert kp == pytest.approx(2 * wp * 20) and ki == pytest.approx(wp * wp * 20)
    # closed loop J s^2 + Kp s + Ki: double root at -wp
    roots = np.roots([20.0, kp, ki])
    assert np.allclose(roots, -wp, rtol=1e-3)


def _inertia_loop(j, pole_hz, steps, ref=1.0):
    pi = WheelSpeedPI(pole_hz, TS)
    w, out = 0.0, []
    for _ in range(steps):
        t = pi.step(ref, w, j)
        w += TS * t / j  # the plant of eq. 15, exact over a hold with constant torque
        out.append(w)
    return np.array(out)


def test_minor_loop_closed_loop_poles_in_discrete_time():
    # Identify the loop's discrete poles from its free response: y[k] is a sum of p^k terms.
    j, f = 15.0, 5.0
    y = 1.0 - _inertia_loop(j, f, 600)
    # fit a 2nd order AR model y[k] = a1 y[k-1] + a2 y[k-2]
    A = np.column_stack([y[1:-1], y[:-2]])
    a1, a2 = np.linalg.lstsq(A, y[2:], rcond=None)[0]
    poles = np.roots([1, -a1, -a2])
    wp = 2 * math.pi * f
    s_poles = np.log(poles.astype(complex)) / TS  # back to the s-plane
    # Discretization splits the double pole by O(wp Ts) relative; both stay near -wp.
    assert np.all(np.abs(s_poles + wp) < 0.25 * wp)
    assert np.mean(s_poles.real) == pytest.approx(-wp, rel=0.05)


def test_minor_loop_step_response_double_pole():
    j, f = 10.0, 5.0
    wp = 2 * math.pi * f
    y = _inertia_loop(j, f, 400)
    t = (np.arange(400) + 1) * TS
    analytic = 1 - np.exp(-wp * t) + wp * t * np.exp(-wp * t)
    assert np.max(np.abs(y - analytic)) < 0.03


def _src():
    return SlipRatioController(0.287, 2.25, 325.0, 5.0, TS)


def test_driver_torque_passes_below_target():
    src = _src()
    for _ in range(100):
        t = src.step(omega=10.0, lam_est=0.05, slip_target=0.2, driver_torque=150.0, enabled=True)
        src.applied(t)
    assert t == 150.0 and not src.active


def test_takeover_exactly_at_target_without_jump():
    src = _src()
    torques, lams = [], np.linspace(0.05, 0.4, 351)
    for lam in lams:
        t = src.step(10.0, float(lam), 0.2, 300.0, True)
        src.applied(max(0.0, t))
        torques.append(max(0.0, t))
    torques = np.array(torques)
    first_cut = np.argmax(torques < 300.0)
    assert lams[first_cut] == pytest.approx(0.2, abs=0.002)  # not before the target
    assert np.max(np.abs(np.diff(torques))) < 40.0  # and without a jump
    assert torques[-1] < 100.0  # then it cuts hard


def test_disabled_or_braking_passes_through():
    src = _src()
    assert src.step(10.0, 0.9, 0.2, 300.0, enabled=False) == 300.0
    assert src.step(10.0, 0.9, 0.2, -100.0, enabled=True) == -100.0


def test_limiter_bounds_rate_and_nan():
    lim = TorqueLimiter(500.0, 0.0, 50000.0, TS)
    assert lim.command(1000.0, 1000.0) == 50.0  # rate limit from 0
    for _ in range(20):
        t = lim.command(1000.0, 1000.0)
    assert t == 500.0  # magnitude limit
    assert lim.command(math.nan, 1000.0) == 450.0  # NaN request -> towards 0 at the rate
    assert lim.command(400.0, math.inf) == 0.0  # non-finite driver = none: cut to 0
    lim2 = TorqueLimiter(500.0, 0.0, 1e9, TS)
    assert lim2.command(300.0, 100.0) == 100.0  # never above the driver
    assert lim2.command(-50.0, 100.0) == 0.0  # traction floor
