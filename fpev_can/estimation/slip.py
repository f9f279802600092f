"""Slip ratio estimation without vehicle speed (SRE, eq. 10).

Per wheel, with the body acceleration estimate ``a = (sum Fd - Fdr) / M`` (eq. 7 with the
observers of eq. 6 and eq. 9), eq. 10 reads

    lambda' = -(w'/w) lambda + (w' - a / r) / w,

which is eq. 10 exactly when all wheels share one w' and stays right when they do not.

Discretization: over one sample the coefficients ``A = w'/w`` and ``B = (w' - a/r)/w``
are held and the linear ODE is solved exactly,

    lambda[k+1] = lambda[k] exp(-A Ts) + B Ts phi(-A Ts),   phi(x) = (e^x - 1) / x,

which stays stable for any A Ts > 0 (a wheel spinning up from rest, where forward Euler
diverges once A Ts > 2) and grows as the true error does when A < 0 (eq. 12).

Near standstill eq. 10 is singular (w -> 0). Below ``min_speed`` the estimator integrates
the vehicle speed instead, V[k+1] = V[k] + Ts a (never below 0), and reports eq. 3's
lambda = (r w - V) / max(r |w|, V, eps); it hands over to eq. 10 above ``min_speed`` with
that lambda, and back (below 0.8 min_speed) with V = r w (1 - lambda). In continuous time
both forms are the same equation: (1 - lambda) r w = V.

``form="speed"`` uses the speed form at every speed. It is eq. 10 multiplied by w and
integrated exactly: d/dt [(1 - lambda) r w] = a needs no w'/w, so the lag of w' (second
differentiator stage) behind w (first stage) cannot enter; eq. 10 as written integrates
w'/w, which is the log-derivative of the w it divides only if w' is that w's derivative.

:meth:`SlipRatioEstimator.anchor` re-anchors the speed on wheels known not to slip (the
option of :mod:`fpev_can.estimation.anchor`, off by default).

Braking form (:meth:`SlipRatioEstimator.start_braking` to :meth:`~SlipRatioEstimator.
stop_braking`, while the driver brakes). Eq. 10 converges only while w'/w > 0 (eq. 12):
in braking w'/w < 0 and its error grows as 1/w, and its driving-form lambda =
(r w - V) / (r w) runs to -inf as the wheel locks. So while braking the estimator keeps
the speed, V[k+1] = max(0, V[k] + Ts a), and reports the braking form of eq. 3,

    lambda = (r w - V) / max(V, |r w|, eps)        ((r w - V) / V while r w < V),

which is -1 for a locked wheel and never singular. Its error from a speed error dV is
dV r w / V^2 ~ dV / V: 0.006 at 60 km/h for 0.1 m/s, 0.07 at 5 km/h. So the speed is
re-anchored where the slip is known:

* at brake onset, V = r w (lambda = 0) when the wheel carried no more than
  ``estimator.reanchor_torque_max_nm`` the cycle before (the driver was off the
  accelerator: only rolling slip); else the driving estimate carries on;
* at each re-acceleration peak of an anti-lock cycle: once the wheel has re-accelerated
  (r w' above ``estimator.brake_reaccel_mps2`` while braking: the brake released it) and
  w' turns negative again, V = max(V, r w). At that peak the tyre's force balances the
  brake torque, so it brakes and its slip is negative: the car is at least as fast as the
  wheel. The anchor is one-sided on purpose: the slip there is not known to be 0 (a slip
  controller releases only as far as its target), and an estimate that is too low is the
  dangerous one (it drives the wheel deeper than the target), one too high only brakes
  less;

and below the controller's handover speed nobody trusts it
(:mod:`fpev_can.control.braking`).
"""

from __future__ import annotations

import math
from typing import Final

HYSTERESIS: Final = 0.8
LAMBDA_BOUND: Final = 1.0


class SlipRatioEstimator:
    """One wheel's slip ratio estimate; :meth:`step` once per sample."""

    __slots__ = (
        "r",
        "ts",
        "min_speed",
        "eps",
        "lam",
        "speed",
        "eq10",
        "braking",
        "reaccel",
        "rising",
        "peaks",
    )

    def __init__(
        self,
        radius_m: float,
        sample_time_s: float,
        min_speed_radps: float,
        slip_floor_mps: float,
        initial_speed_mps: float = 0.0,
        form: str = "eq10",
        reaccel_mps2: float = math.inf,
    ) -> None:
        if form not in ("eq10", "speed"):
            raise ValueError(f"unknown SRE form {form!r} (eq10 or speed)")
        self.r = radius_m
        self.ts = sample_time_s
        # The speed form is the same equation integrated as V' = a at every speed.
        self.min_speed = min_speed_radps if form == "eq10" else float("inf")
        self.eps = slip_floor_mps
        self.speed = initial_speed_mps
        self.lam = 0.0
        self.eq10 = False
        #: In the braking form (between start_braking and stop_braking).
        self.braking = False
        #: Wheel surface acceleration that marks an anti-lock release (inf: none).
        self.reaccel = reaccel_mps2
        self.rising = False
        #: Re-acceleration peaks anchored so far.
        self.peaks = 0

    def reset(self, speed_mps: float = 0.0) -> None:
        self.speed, self.lam, self.eq10 = speed_mps, 0.0, False
        self.braking = self.rising = False

    def start_braking(self, omega: float, slip_known_small: bool) -> None:
        """The driver starts braking: the braking form from the next :meth:`step`; with
        ``slip_known_small`` (no torque on the wheel before), V = r w and lambda = 0."""
        self.braking, self.rising = True, False
        if slip_known_small:
            self.speed = max(0.0, self.r * omega)
            self.lam = 0.0

    def stop_braking(self, omega: float) -> None:
        """The driver stops braking: back to the driving form with the speed estimate the
        braking form has, and eq. 10's lambda = 1 - V / (r w) that goes with it."""
        self.braking = self.rising = False
        vw = self.r * omega
        self.eq10 = omega >= self.min_speed
        if self.eq10:
            self.lam = min(LAMBDA_BOUND, max(-LAMBDA_BOUND, 1.0 - self.speed / vw))
            self.speed = vw * (1.0 - self.lam)
        else:
            self.lam = (vw - self.speed) / max(abs(vw), self.speed, self.eps)

    def anchor(self, omega: float, speed_mps: float, gain: float) -> float:
        """Blend the speed estimate toward ``speed_mps`` by ``gain`` (0..1) after
        :meth:`step` (:mod:`fpev_can.estimation.anchor`), keeping (1 - lambda) r w = V in
        eq. 10 mode; returns the slip ratio that goes with the new speed."""
        self.speed = v = max(0.0, self.speed + gain * (speed_mps - self.speed))
        vw = self.r * omega
        if self.eq10:
            self.lam = min(LAMBDA_BOUND, max(-LAMBDA_BOUND, 1.0 - v / vw))
            self.speed = vw * (1.0 - self.lam)
        else:
            self.lam = (vw - v) / max(abs(vw), v, self.eps)
        return self.lam

    def resync(self, speed_mps: float, omega: float) -> None:
        """Restart from a trusted vehicle speed at wheel speed ``omega`` (eq. 3's lambda)."""
        self.speed = max(0.0, speed_mps)
        vw = self.r * omega
        self.lam = min(
            LAMBDA_BOUND, max(-LAMBDA_BOUND, (vw - self.speed) / max(abs(vw), self.speed, self.eps))
        )

    def step(self, omega: float, omega_dot: float, accel_est: float) -> float:
        """Advance one sample with w, w' of this wheel and the body acceleration estimate."""
        r, ts = self.r, self.ts
        if self.braking:
            return self.step_braking(omega, omega_dot, accel_est)
        if self.eq10:
            if omega < HYSTERESIS * self.min_speed:
                self.eq10 = False
                self.speed = max(0.0, r * omega * (1.0 - self.lam))
            else:
                a = omega_dot / omega
                b = (omega_dot - accel_est / r) / omega
                x = -a * ts
                if abs(x) < 1e-9:
                    lam = self.lam + b * ts
                else:
                    lam = self.lam * math.exp(x) + b * ts * (math.expm1(x) / x)
                lam = min(LAMBDA_BOUND, max(-LAMBDA_BOUND, lam))
                self.lam = lam
                self.speed = r * omega * (1.0 - lam)
                return lam
        self.speed = max(0.0, self.speed + ts * accel_est)
        vw = r * omega
        self.lam = (vw - self.speed) / max(abs(vw), self.speed, self.eps)
        if omega >= self.min_speed:
            self.eq10 = True
        return self.lam

    def step_braking(self, omega: float, omega_dot: float, accel_est: float) -> float:
        """One sample of the braking form (module docstring): the speed integrated,
        re-anchored at a re-acceleration peak, and lambda = (r w - V) / V."""
        r = self.r
        vw = r * omega
        speed = self.speed + self.ts * accel_est
        if self.rising:
            if omega_dot <= 0.0:  # the peak after an anti-lock release
                self.rising = False
                self.peaks += 1
                if vw > speed:
                    speed = vw
        elif r * omega_dot > self.reaccel:
            self.rising = True
        self.speed = speed = max(0.0, speed)
        self.lam = lam = (vw - speed) / max(abs(vw), speed, self.eps)
        return lam
