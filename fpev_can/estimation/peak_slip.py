"""Online estimate of the slip of peak friction, per wheel: the adaptive slip target.

Fed each cycle with what the core already has, the wheel's slip ratio estimate lambda^
(eq. 10) and its driving force (eq. 6), it fits the local shape of the mu-lambda curve
and puts the slip target a margin below the slip of peak friction it finds.

Friction. mu^ = (T~ - J w') / (r Fz), Fz = g M / 4: eq. 6 over the normal load, with the
torque sent passed through the same two first-order lags (the differentiator's cutoff)
that the encoder path puts on w' (:mod:`fpev_can.estimation.differentiator`). Unfiltered,
every torque step shows as a spike of mu^ one lag long (the torque leads w'), the error
3 to 5 times larger in slip control on ice. The data are averaged over blocks of
BLOCK_S (10 ms): the noise of w' (the encoder's quantization, differentiated twice) is
blue, so a block mean removes most of it and the means are nearly independent, as least
squares assumes; a block whose mu^ spreads by more than SPREAD_MAX (the drivetrain
oscillating in its backlash) is not used.

Model. Near the operating point the curve is taken as mu = mu_p x exp(1 - x), x =
lambda / lambda_p (peak mu_p at lambda_p). Its logarithm is linear in two parameters,

    y = ln(mu / lambda) = a + b lambda,      lambda_p = -1 / b,   mu_p = lambda_p e^(a - 1),

which recursive least squares with a forgetting factor (time constant ``memory_s``) fits
to the block means taken in slip control, near the target (within BAND) and while the
slip moves slowly (GATE_RATE), errors clipped at CLIP standard deviations. Of the model
only level and slope count: where it settles, the target lambda* = (1 - ``margin``)
lambda_p satisfies 1 + b lambda* = ``margin``, i.e. the measured curve's elasticity
d ln mu / d ln lambda equals the margin there. That is a property of the road, not of the
model, so the target lands where the curve has flattened to that elasticity whatever the
tyre: with the margin 0.05, at 0.8-0.9 of the true peak slip and 0.99-0.998 of the peak
friction on the packaged surfaces (0.97 or more for Magic Formula sets with peaks from
0.1 to 0.65). The estimated mu_p is within 1 % of the true peak, the estimated lambda_p
3-16 % below the true one (the model's peak is sharper than a Magic Formula's).

Why this method. The slip-slope method (Gustafsson 1997) sees only the slope at small
slip and needs a table from slope to surface, which an unseen tyre defeats; extremum
seeking with a sinusoidal dither needs the dither slow against the slip loop (5 Hz) and
converges in seconds; a three-parameter curve (a local quadratic, Burckhardt) needs the
curvature, which a small dither near a flat peak (snow, ice) cannot resolve against the
noise of mu^. Level and local slope are what the data near one operating point give,
and two parameters take two numbers per update: this is the gradient (RLS of the mu-lambda
slope with forgetting and a dither) approach, in logarithms so that the slope reads
directly as a distance to the peak.

Steps. The target moves to (1 - margin) lambda_p from the data's mean slip in ln lambda
``step_gain`` times as far as the fit says (the fixed-point iteration over-relaxed: on a
Magic Formula's falling side the fit's lambda_p is only a little below the slip, so one
step at a time would take seconds; above 3 a sharp peak makes the iteration
oscillate), never past lambda_p itself, at most ``rise_max_per_s`` up and
``fall_max_per_s`` down (a target that rises faster than the slip can follow lets the
driver's full torque through the slip controller).

Excitation. Held at its target the slip carries no information on the slope, so while
the slip controller acts the target is modulated by a triangle of relative amplitude
``dither`` at ``dither_hz`` (the launch and a change of road excite it far more).

Trust. The estimate is used while the relative standard deviation of lambda_p (the
residual variance, floored at NOISE_VAR_MIN, times the RLS covariance) is at most
``trust_rel_std``; a block without data is no information, so the covariance grows by
the forgetting factor and trust lapses by itself without excitation, and a fit without
data for ``memory_s`` is forgotten. An untrusted estimate's last target holds for
``memory_s``, then the target returns to the fixed one. A change of road (the friction
of CHANGE_BLOCKS blocks off by CHANGE_LOG in ln mu from the blocks before, the slip not)
forgets the fit and sends the target to the fixed one. Invalid inputs (a sensor fault, a
value not finite) reset everything: the fixed target at once. Apart from the dither the
target stays in [``slip_min``, ``slip_max``].

Sign. The estimator works on magnitudes: a pair counts when lambda^ and mu^ have one
sign, so driving (both > 0) and braking (both < 0, the curve mirrored; the torque then the
motor's less the friction brake's) feed one fit and give the same target, a magnitude
that the caller gives the manoeuvre's sign (:mod:`fpev_can.control.slip_target`, which
restarts the estimate with the other fixed target when the driver starts or stops
braking).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

from fpev_can.config import Config
from fpev_can.estimation.differentiator import tau_from_cutoff

#: Slip magnitudes below it carry no shape information (and ln(mu / lambda) blows up).
SLIP_FLOOR = 0.01
#: Friction magnitudes below it are not a wheel at its grip.
MU_FLOOR = 0.01
#: The data are averaged over blocks of this duration before the fit: the driving
#: force's noise (the encoder's quantization, twice differentiated) is blue, so a block
#: mean removes most of it and the block means are nearly independent, as RLS assumes.
BLOCK_S = 0.01
#: A block whose driving force spreads (standard deviation) more than this fraction of
#: its mean is not used: the drivetrain oscillates (backlash), the force is not the road's.
SPREAD_MAX = 0.15
#: Initial covariance (no knowledge of a and b); the forgetting stops at COVARIANCE_MAX.
COVARIANCE_START = 1.0e4
COVARIANCE_MAX = 1.0e12
#: Floor of the residual variance the trust test takes (0.1 % in friction): a fit that is
#: never excited loses trust however well it matches.
NOISE_VAR_MIN = 1.0e-6
#: Robust fit: once the fit has WARM blocks, an error beyond CLIP standard deviations
#: counts as CLIP (the driving force spikes at a torque step).
CLIP = 3.0
WARM = 10
#: A change of road: the mean ln mu of the last CHANGE_BLOCKS blocks differs from that of
#: the CHANGE_BLOCKS before by CHANGE_LOG more than their ln lambda does (the friction
#: jumps, the slip does not; an oscillation of the driving force averages out); the fit
#: is forgotten and the next SETTLE blocks (the transition) are skipped.
CHANGE_LOG = 0.15
CHANGE_BLOCKS: Final = 3
SETTLE = 3
#: Data count while the slip changes at most this fast (per second): quasi-static.
GATE_RATE: Final = 1.0
#: Data count within this fraction of the target (the model is local to it).
BAND: Final = 0.5


class PeakSlipEstimator:
    """One wheel's peak-friction slip estimate and the slip target it gives.

    :meth:`step` once per cycle returns the target; :attr:`trusted` says whether it is
    the estimate's (True) or the fixed one (False); :attr:`peak_slip` and
    :attr:`peak_mu` are the estimate (0 while none is trusted).
    """

    __slots__ = (
        "r",
        "j",
        "fz",
        "lag",
        "torque_1",
        "torque_2",
        "fixed",
        "margin",
        "slip_min",
        "slip_max",
        "gain",
        "rho",
        "block",
        "gate_step",
        "dither",
        "phase_step",
        "trust_var",
        "rise_step",
        "fall_step",
        "doubt",
        "a",
        "b",
        "p00",
        "p01",
        "p11",
        "noise_var",
        "slip_mean",
        "history",
        "ring_slip",
        "ring_mu",
        "seen",
        "settle",
        "idle",
        "idle_max",
        "tick",
        "count",
        "sum_slip",
        "sum_mu",
        "sum_mu2",
        "slip_last",
        "goal",
        "phase",
        "base",
        "target",
        "trusted",
        "peak_slip",
        "peak_mu",
    )

    def __init__(
        self,
        fixed_target: float,
        sample_time_s: float,
        *,
        radius_m: float,
        inertia_kgm2: float,
        normal_load_n: float,
        cutoff_hz: float,
        margin: float,
        slip_min: float,
        slip_max: float,
        memory_s: float,
        dither: float,
        dither_hz: float,
        trust_rel_std: float,
        rise_max_per_s: float,
        fall_max_per_s: float,
        step_gain: float,
    ) -> None:
        if not 0.0 < slip_min <= slip_max:
            raise ValueError(f"need 0 < slip_min <= slip_max, got {slip_min}, {slip_max}")
        self.block = max(1, round(BLOCK_S / sample_time_s))
        block_s = self.block * sample_time_s
        if memory_s <= block_s:
            raise ValueError(f"memory_s ({memory_s}) must exceed the block ({block_s} s)")
        self.r, self.j, self.fz = radius_m, inertia_kgm2, normal_load_n
        self.lag = sample_time_s / (tau_from_cutoff(cutoff_hz) + sample_time_s)
        self.torque_1 = self.torque_2 = 0.0
        self.fixed = fixed_target
        self.margin = margin
        self.slip_min = slip_min
        self.slip_max = slip_max
        self.gain = step_gain
        self.rho = 1.0 - block_s / memory_s
        self.gate_step = GATE_RATE * block_s
        self.dither = dither
        self.phase_step = 4.0 * dither_hz * sample_time_s  # triangle: 4 quarter periods
        self.trust_var = trust_rel_std * trust_rel_std
        self.rise_step = rise_max_per_s * sample_time_s
        self.fall_step = fall_max_per_s * sample_time_s
        self.a = self.b = self.p01 = self.noise_var = 0.0
        self.p00 = self.p11 = COVARIANCE_START
        self.history = 0
        #: ln lambda and ln mu of the last 2 CHANGE_BLOCKS whole blocks, oldest first
        self.ring_slip = [0.0] * (2 * CHANGE_BLOCKS)
        self.ring_mu = [0.0] * (2 * CHANGE_BLOCKS)
        self.seen = self.settle = self.tick = self.count = self.idle = self.doubt = 0
        self.idle_max = max(1, round(memory_s / block_s))
        self.sum_slip = self.sum_mu = self.sum_mu2 = self.slip_last = self.phase = 0.0
        self.slip_mean = self.goal = self.base = self.target = fixed_target
        self.trusted = False
        self.peak_slip = self.peak_mu = 0.0

    def forget(self, changed: bool = False) -> None:
        """Forget the fit (no data for long, or the road ``changed``: then the target
        heads for the fixed one at once and the next SETTLE blocks are skipped)."""
        self.a = self.b = self.p01 = self.noise_var = 0.0
        self.p00 = self.p11 = COVARIANCE_START
        self.seen = 0
        self.settle = SETTLE if changed else 0
        self.trusted = False
        self.peak_slip = self.peak_mu = 0.0
        if changed:
            self.goal = self.fixed
            self.doubt = self.idle_max

    def restart(self, fixed_target: float) -> None:
        """Forget everything, ``fixed_target`` the fallback from now on (a new manoeuvre:
        the driver starts or stops braking)."""
        self.fixed = fixed_target
        self.reset()

    def reset(self) -> None:
        """Forget everything (a sensor fault): the fixed target from this cycle on."""
        self.forget(changed=True)
        self.settle = self.history = self.tick = self.count = 0
        self.sum_slip = self.sum_mu = self.sum_mu2 = self.phase = 0.0
        self.slip_mean = self.goal = self.base = self.target = self.fixed
        self.doubt = self.idle_max

    def step(
        self, slip: float, torque_nm: float, omega_dot: float, valid: bool, in_control: bool
    ) -> float:
        """One cycle: the wheel's slip ratio estimate, the torque sent last cycle and the
        wheel's acceleration estimate, whether its inputs are valid, whether the slip
        controller is in control; returns the slip target."""
        lag = self.lag
        self.torque_1 += lag * (torque_nm - self.torque_1)
        self.torque_2 += lag * (self.torque_1 - self.torque_2)
        mu = (self.torque_2 - self.j * omega_dot) / (self.r * self.fz)
        if not valid or not (-math.inf < slip < math.inf and -math.inf < mu < math.inf):
            self.reset()
            return self.target
        lam, m = abs(slip), abs(mu)
        base = self.base
        if in_control and slip * mu > 0.0 and lam >= SLIP_FLOOR and m >= MU_FLOOR:
            self.sum_slip += lam
            self.sum_mu += m
            self.sum_mu2 += m * m
            self.count += 1
        self.tick += 1
        if self.tick >= self.block:
            fresh = False
            count = self.count
            mu_mean = self.sum_mu / count if count else 0.0
            spread = self.sum_mu2 / count - mu_mean * mu_mean if count else 0.0
            if count == self.tick and spread <= (SPREAD_MAX * mu_mean) ** 2:
                # a whole block of data, the driving force not oscillating within it
                mean = self.sum_slip / count
                log_slip, log_mu = math.log(mean), math.log(mu_mean)
                if self._road_changed(log_slip, log_mu):
                    self.forget(changed=True)
                # quasi-static (the slip moved slowly) and near the target (the model is
                # local to it)
                elif (
                    abs(mean - self.slip_last) <= self.gate_step
                    and (1.0 - BAND) * base <= mean <= (1.0 + BAND) * base
                ):
                    fresh = self._update(mean, log_mu - log_slip)
                self.slip_last = mean
            self._decide(fresh)
            self.tick = self.count = 0
            self.sum_slip = self.sum_mu = self.sum_mu2 = 0.0
        goal = self.goal
        base = min(goal, base + self.rise_step) if goal > base else max(goal, base - self.fall_step)
        self.base = base
        if in_control:  # the probe: a triangle of relative amplitude ``dither``
            phase = self.phase + self.phase_step
            if phase >= 4.0:
                phase -= 4.0
            self.phase = phase
            tri = phase - 1.0 if phase < 2.0 else 3.0 - phase  # -1 .. 1
            base = base * (1.0 + self.dither * tri)
        self.target = base
        return base

    def _road_changed(self, log_slip: float, log_mu: float) -> bool:
        """Push a whole block's means; True if the mean ln mu of the last CHANGE_BLOCKS
        blocks differs from that of the CHANGE_BLOCKS before by CHANGE_LOG more than
        their mean ln lambda does: the friction jumped, the slip did not."""
        ring_slip, ring_mu = self.ring_slip, self.ring_mu
        size = len(ring_slip)
        for i in range(size - 1):
            ring_slip[i] = ring_slip[i + 1]
            ring_mu[i] = ring_mu[i + 1]
        ring_slip[size - 1], ring_mu[size - 1] = log_slip, log_mu
        self.history += 1
        if self.history < size:
            return False
        d_slip = d_mu = 0.0
        half = size // 2
        for i in range(half):
            d_slip += ring_slip[half + i] - ring_slip[i]
            d_mu += ring_mu[half + i] - ring_mu[i]
        return abs(d_mu) - abs(d_slip) > CHANGE_LOG * half

    def _update(self, lam: float, y: float) -> bool:
        """One block mean into the RLS fit of y = a + b lam; a change of road forgets
        (returns False)."""
        if self.settle:  # the transition after a change of road
            self.settle -= 1
            return False
        rho = self.rho
        p00, p01, p11 = self.p00, self.p01, self.p11
        err = y - self.a - self.b * lam
        q0 = p00 + p01 * lam
        q1 = p01 + p11 * lam
        den = rho + q0 + q1 * lam
        if self.seen >= WARM:  # robust: an error beyond CLIP standard deviations counts
            spread = CLIP * math.sqrt(self.noise_var * den)  # as CLIP (torque-step spikes)
            err = min(spread, max(-spread, err))
        k0, k1 = q0 / den, q1 / den
        self.a += k0 * err
        self.b += k1 * err
        self.p00 = p00 - k0 * q0
        self.p01 = p01 - k0 * q1
        self.p11 = p11 - k1 * q1
        post = err * rho / den  # the error after the update
        self.noise_var = rho * self.noise_var + (1.0 - rho) * post * post
        self.slip_mean = rho * self.slip_mean + (1.0 - rho) * lam if self.seen else lam
        self.seen += 1
        return True

    def _decide(self, fresh: bool) -> None:
        """After each block (``fresh``: with data): grow the covariance (forgetting), judge
        the fit, set the goal. An estimate without data for ``memory_s`` is forgotten."""
        if fresh:
            self.idle = 0
        else:
            self.idle += 1
            if self.idle >= self.idle_max and self.seen > 0:
                self.forget()
        rho = self.rho
        if self.p00 + self.p11 < COVARIANCE_MAX:  # a block without data adds no information
            self.p00 /= rho
            self.p01 /= rho
            self.p11 /= rho
        b = self.b
        # var(lambda_p) / lambda_p^2 = var(b) / b^2 (lambda_p = -1 / b)
        self.trusted = (
            self.seen >= WARM
            and b < 0.0
            and max(self.noise_var, NOISE_VAR_MIN) * self.p11 <= self.trust_var * b * b
        )
        if not self.trusted:  # the last goal holds for memory_s, then the fixed target
            self.peak_slip = self.peak_mu = 0.0
            self.doubt += 1
            if self.doubt >= self.idle_max:
                self.goal = self.fixed
            return
        self.doubt = 0
        self.peak_slip = -1.0 / b
        self.peak_mu = self.peak_slip * math.exp(self.a - 1.0)
        # the target (1 - margin) lambda_p, the step to it from the data's mean slip taken
        # ``step_gain`` times as far in log terms, but never beyond lambda_p
        op = self.slip_mean
        goal = op * math.exp(self.gain * math.log((1.0 - self.margin) * self.peak_slip / op))
        goal = min(goal, self.peak_slip)
        self.goal = min(self.slip_max, max(self.slip_min, goal))


def adaptive_targets(cfg: Config, cutoffs_hz: Sequence[float]) -> list[PeakSlipEstimator] | None:
    """One estimator per wheel (its differentiator cutoff in ``cutoffs_hz``) when
    ``controller.slip_target_mode`` is adaptive, else None."""
    ctl, at, v = cfg.controller, cfg.adaptive_target, cfg.vehicle
    if ctl.slip_target_mode != "adaptive":
        return None
    return [
        PeakSlipEstimator(
            ctl.slip_target,
            cfg.estimator.sample_time_s,
            radius_m=v.tire_radius_m,
            inertia_kgm2=v.wheel_inertia_kgm2,
            normal_load_n=v.gravity_mps2 * v.corner_mass_kg,
            cutoff_hz=fc,
            margin=at.margin,
            slip_min=at.slip_min,
            slip_max=at.slip_max,
            memory_s=at.memory_s,
            step_gain=at.step_gain,
            dither=at.dither,
            dither_hz=at.dither_hz,
            trust_rel_std=at.trust_rel_std,
            rise_max_per_s=at.rise_max_per_s,
            fall_max_per_s=at.fall_max_per_s,
        )
        for fc in cutoffs_hz
    ]
