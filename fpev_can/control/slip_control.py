"""Slip ratio controller (SRC, eq. 13-14) over the wheel-speed PI minor loop.

    V^ = r w (1 - lambda^)                (eq. 13)
    w* = V^ / (r (1 - lambda*))           (eq. 14)
    T_pi = PI(w* - w), gains from eq. 15 at the estimated lambda^

How driver and traction control meet: traction control only ever reduces the driver's
torque. The command is min(T_driver, T_pi) while the driver pushes (T_driver > 0) and slip
control is enabled; below the slip target w* > w, the PI asks for more than the driver and
the driver's torque passes through unchanged. The PI's integrator tracks whatever torque is
finally applied: while the driver's torque passes, the integrator holds it, so the PI
output T_driver + Kp e meets the driver's torque exactly at the target (e = 0) and takes
over without a jump; while in control it is back-calculated against the limits. Negative
driver torque (braking) passes through: this controller does traction only.
"""

from __future__ import annotations

from fpev_can.control.wheel_speed import WheelSpeedPI


class SlipRatioController:
    """One wheel's SRC: returns the traction-limited torque before output limits."""

    __slots__ = ("r", "j", "m", "pi", "active")

    def __init__(
        self,
        radius_m: float,
        inertia_kgm2: float,
        corner_mass_kg: float,
        pole_hz: float,
        sample_time_s: float,
    ) -> None:
        self.r, self.j, self.m = radius_m, inertia_kgm2, corner_mass_kg
        self.pi = WheelSpeedPI(pole_hz, sample_time_s)
        self.active = False

    def inertia_eff(self, lam: float) -> float:
        """Eq. 15's J + r^2 M (1 - lambda)."""
        return self.j + self.r * self.r * self.m * (1.0 - lam)

    def step(
        self, omega: float, lam_est: float, slip_target: float, driver_torque: float, enabled: bool
    ) -> float:
        """Torque request for this sample (call :meth:`applied` with the final command)."""
        v_est = self.r * omega * (1.0 - lam_est)
        omega_ref = v_est / (self.r * (1.0 - slip_target))
        t_pi = self.pi.step(omega_ref, omega, self.inertia_eff(lam_est))
        if enabled and driver_torque > 0.0 and t_pi < driver_torque:
            self.active = True
            return t_pi
        self.active = False
        return driver_torque

    def applied(self, torque: float) -> None:
        """Tell the loop which torque was sent after limits (anti-windup and preload).

        In control, the integrator is back-calculated so the PI output equals the sent
        torque (no windup against the limits). Otherwise it holds the sent torque, so the
        PI output, T + Kp e, crosses the driver's torque exactly at the slip target.
        """
        if self.active:
            self.pi.track(torque)
        else:
            self.pi.preload(torque)
