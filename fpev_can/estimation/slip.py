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
"""

from __future__ import annotations

import math

HYSTERESIS = 0.8
LAMBDA_BOUND = 1.0


class SlipRatioEstimator:
    """One wheel's slip ratio estimate; :meth:`step` once per sample."""

    __slots__ = ("r", "ts", "min_speed", "eps", "lam", "speed", "eq10")

    def __init__(
        self,
        radius_m: float,
        sample_time_s: float,
        min_speed_radps: float,
        slip_floor_mps: float,
        initial_speed_mps: float = 0.0,
        form: str = "eq10",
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

    def reset(self, speed_mps: float = 0.0) -> None:
        self.speed, self.lam, self.eq10 = speed_mps, 0.0, False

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
