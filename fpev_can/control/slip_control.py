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
over without a jump; while in control it is back-calculated against the limits.

Braking (:meth:`SlipRatioController.step_braking`, the driver's request D < 0): the same
loop on the braking form of the slip, lambda = (r w - V) / V,

    w* = V^ (1 + lambda*) / r              lambda* < 0 (``controller.brake_slip_target``)
    T = max(D, T_pi)                       slip control only ever lessens the braking,

with V^ the braking-form speed estimate, and eq. 15's effective inertia J + r^2 M V / (r w)
written in the braking form, J + r^2 M / (1 + lambda): one variable-gain pole placement
for both directions (:meth:`SlipRatioController.inertia_eff`). T is the wheel's whole brake
torque; :mod:`fpev_can.control.braking` splits it between motor and friction brake.
"""

from __future__ import annotations

from typing import Final

from fpev_can.control.wheel_speed import WheelSpeedPI

#: Lowest braking slip that eq. 15's braking gain J + r^2 M / (1 + lambda) uses: a locked
#: wheel (lambda -> -1) would make it infinite; at -0.5 it is J + 2 r^2 M.
BRAKE_GAIN_SLIP_MIN: Final = -0.5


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

    def inertia_eff(self, lam: float, braking: bool = False) -> float:
        """Eq. 15's J + r^2 M V / (r w): J + r^2 M (1 - lambda) with the driving form of
        lambda, J + r^2 M / (1 + lambda) with the braking form (lambda held at
        :data:`BRAKE_GAIN_SLIP_MIN` or above)."""
        if braking:
            return self.j + self.r * self.r * self.m / (1.0 + max(lam, BRAKE_GAIN_SLIP_MIN))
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

    def step_braking(
        self,
        omega: float,
        speed_est: float,
        lam_est: float,
        slip_target: float,
        driver_torque: float,
        enabled: bool,
    ) -> float:
        """The wheel's whole brake torque for this sample while the driver brakes
        (``driver_torque`` < 0; call :meth:`applied` with the total that was sent)."""
        omega_ref = speed_est * (1.0 + slip_target) / self.r
        t_pi = self.pi.step(omega_ref, omega, self.inertia_eff(lam_est, True))
        if enabled and t_pi > driver_torque:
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
