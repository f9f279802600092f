"""The controller's functional core: one cycle of estimation and control for all wheels.

The same object runs in the direct simulation, in the CAN controller node and in log
replay: it takes numbers (:class:`CycleInput`), returns numbers (:class:`CycleOutput`),
and holds no bus, clock or file. Both records are allocated once and reused every cycle.

One cycle, per wheel i (n wheels, Ts the sample time):

1. w_i, w'_i from the load-side encoder (the motor-side one divided by the gear ratio
   when the load side is flagged invalid); a wheel whose frame was lost holds its
   estimate and catches up, interpolating, when the next frame arrives;
2. Fd_i = (T_i - J w'_i) / r with the torque sent last cycle (eq. 6);
3. Fdr = LPF(sum Fd - M a_x) (eq. 9), held while the accelerometer is invalid;
4. lambda^_i from eq. 10 with a = (sum Fd - Fdr) / M (with ``estimator.reanchor_tau_s``
   > 0, the speed behind it re-anchored on wheels known not to slip:
   :mod:`fpev_can.estimation.anchor`);
5. T_i = limits(SRC(w_i, lambda^_i, lambda*_i, T_driver)).

The slip target lambda*_i is the driver's (or VCU's) request when the cycle carries one,
else the fixed target or, with ``controller.slip_target_mode: adaptive``, the wheel's
estimate of its peak-friction slip from lambda^_i and mu^_i = Fd_i / Fz, in driving and in
braking (:mod:`fpev_can.control.slip_target`); :attr:`CycleOutput.target_source` says which.

Braking. The driver's request D per wheel is ``driver_torque``, unless the driver brakes:
``brake_torque`` (N m per wheel) or ``brake_decel`` (m/s^2, as the torque a (M r + J / r)
that decelerates the corner's quarter of the car and its wheel at a) above 0 make
D = -max(brake, -driver_torque), the larger braking request winning and braking always
overriding traction. While D < 0: Fd_i counts the friction brake's modelled torque too
(eq. 6 with T = T_motor - Tf sgn w), step 4 is the braking form with its re-anchoring
(:mod:`fpev_can.estimation.slip`), step 5 the braking slip control (its target negative)
whose total brake
torque :mod:`fpev_can.control.braking` splits into the motor torque ``torque`` and the
friction brake request ``friction_torque``, regenerative first, within ``regen_limit``
(the battery's), the friction brake alone below ``controller.brake_handover_speed_mps``.
A wheel forced to zero or a safe stop cuts the motor torque as in driving and gives that
wheel's friction brake the driver's request unmodulated.

Inputs that are not finite count as invalid whatever their flag says: a NaN or infinite
accelerometer reading holds Fdr, a driver torque that is not finite counts as no request
(0), a slip target outside (0, ``config.SLIP_TARGET_MAX``] (a braking one outside
[-SLIP_TARGET_MAX, 0)) is no request (the core's own target is used); a brake request
that is not finite or not valid counts as none and cuts any traction (D <= 0); a
regenerative limit that is NaN or negative counts as 0. The output always satisfies the
rule of
:meth:`~fpev_can.control.limits.TorqueLimiter.command`.

Each wheel's motion comes from its load-side encoder (with or without a motor-side one)
or from wheel-speed samples at any rate (:class:`WheelSetup`,
:mod:`fpev_can.estimation.speed_source`); a wheel that is not driven gets no torque, but
its inertia force counts in eq. 9 and its slip is estimated.

M is the mass the n wheels accelerate (a quarter of the vehicle per wheel); eq. 15 uses
the quarter per corner. Fault handling on top of the validity flags lives in
:mod:`fpev_can.safety`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

from fpev_can.config import Config
from fpev_can.control.braking import BrakeBlend
from fpev_can.control.limits import TorqueLimiter
from fpev_can.control.slip_control import SlipRatioController
from fpev_can.control.slip_target import NO_SLIP_TARGET, TARGET_FIXED, SlipTargets
from fpev_can.estimation.anchor import SpeedAnchor
from fpev_can.estimation.observer import DrivingResistanceObserver
from fpev_can.estimation.slip import SlipRatioEstimator
from fpev_can.estimation.speed_source import SpeedSampleEstimator
from fpev_can.estimation.wheel import WheelMotionEstimator

# Modes, as in the DBC's MODE/STATE value table.
MODE_OFF: Final = 0
MODE_PASS_THROUGH: Final = 1
MODE_SLIP_CONTROL: Final = 2
MODE_DEGRADED: Final = 3
MODE_SAFE_STOP: Final = 4

_INF: Final = math.inf


@dataclass
class CycleInput:
    """One cycle's inputs; the ``*_valid`` flags come from the receive checks."""

    n: int
    load_counts: list[int] = field(default_factory=list)
    motor_counts: list[int] = field(default_factory=list)
    wheel_fresh: list[bool] = field(default_factory=list)
    load_valid: list[bool] = field(default_factory=list)
    wheel_speed: list[float] = field(default_factory=list)  # rad/s, wheels with a speed source
    #: Per wheel, sender periods since the reading before (the frame counter's step plus
    #: the periods of readings dropped in between); 0: not known, count the cycles.
    wheel_samples: list[int] = field(default_factory=list)
    accel_x: float = 0.0
    accel_valid: bool = True
    driver_torque: float = 0.0
    #: The driver's or VCU's requested target; outside (0, SLIP_TARGET_MAX]: none.
    slip_target: float = NO_SLIP_TARGET
    slip_enable: bool = True
    driver_valid: bool = True
    #: The driver's brake request, as a torque per wheel (N m, >= 0) or a deceleration
    #: (m/s^2, >= 0); 0: none. Either above 0 overrides a positive driver torque.
    brake_torque: float = 0.0
    brake_decel: float = 0.0
    brake_valid: bool = True
    #: The driver's or VCU's requested braking target; outside [-SLIP_TARGET_MAX, 0): none.
    brake_slip_target: float = NO_SLIP_TARGET
    #: The battery's regenerative torque limit per wheel (N m, a magnitude); inf: none.
    regen_limit: float = _INF

    def __post_init__(self) -> None:
        n = self.n
        self.load_counts = self.load_counts or [0] * n
        self.motor_counts = self.motor_counts or [0] * n
        self.wheel_fresh = self.wheel_fresh or [True] * n
        self.load_valid = self.load_valid or [True] * n
        self.wheel_speed = self.wheel_speed or [0.0] * n
        self.wheel_samples = self.wheel_samples or [0] * n


@dataclass(frozen=True)
class WheelSetup:
    """How the core treats one wheel: its motion source (``position``: load-side counts,
    with a motor-side encoder if ``motor``; ``speed``: samples in rad/s), whether it is
    driven (a wheel that is not gets no torque; its estimates still count), and its
    differentiator cutoff (None: ``estimator.cutoff_hz``)."""

    source: str = "position"
    motor: bool = True
    driven: bool = True
    cutoff_hz: float | None = None


@dataclass
class CycleOutput:
    """One cycle's results."""

    n: int
    torque: list[float] = field(default_factory=list)
    slip: list[float] = field(default_factory=list)
    omega: list[float] = field(default_factory=list)
    omega_dot: list[float] = field(default_factory=list)
    src_active: list[bool] = field(default_factory=list)
    #: The friction brake torque requested per wheel (N m, a magnitude).
    friction_torque: list[float] = field(default_factory=list)
    #: Per driven wheel: the slip target in use (negative while braking), where it comes
    #: from (TARGET_*), and the adaptive target's estimate of the peak-friction slip and
    #: friction (magnitudes; 0: none).
    slip_target: list[float] = field(default_factory=list)
    target_source: list[int] = field(default_factory=list)
    peak_slip: list[float] = field(default_factory=list)
    peak_mu: list[float] = field(default_factory=list)
    speed_est: float = 0.0
    resistance_est: float = 0.0
    mode: int = MODE_OFF
    #: The driver's request D the cycle ran with, per wheel (negative: braking).
    driver_request: float = 0.0

    def __post_init__(self) -> None:
        n = self.n
        for name in ("torque", "slip", "omega", "omega_dot", "friction_torque"):
            setattr(self, name, [0.0] * n)
        self.slip_target, self.peak_slip, self.peak_mu = [0.0] * n, [0.0] * n, [0.0] * n
        self.src_active = [False] * n
        self.target_source = [TARGET_FIXED] * n


class ControllerCore:
    """Estimator and controller for ``cfg.vehicle.wheels`` wheels."""

    def __init__(self, cfg: Config, wheels: tuple[WheelSetup, ...] | None = None) -> None:
        self.cfg = cfg
        v, est, ctl = cfg.vehicle, cfg.estimator, cfg.controller
        n = self.n = v.wheels
        ts = est.sample_time_s
        self.r = v.tire_radius_m
        self.j = v.wheel_inertia_kgm2
        self.mass = v.body_mass_kg
        setups = wheels if wheels is not None else tuple(WheelSetup() for _ in range(n))
        if len(setups) != n:
            raise ValueError(f"{len(setups)} wheel setups for vehicle.wheels = {n}")
        fcs = [s.cutoff_hz or est.cutoff_hz for s in setups]
        self.driven = [s.driven for s in setups]
        self.load: list[WheelMotionEstimator | SpeedSampleEstimator] = [
            SpeedSampleEstimator(ts, fc, est.discretization)
            if s.source == "speed"
            else WheelMotionEstimator(cfg.encoders.load_bits, ts, fc, est.discretization)
            for s, fc in zip(setups, fcs, strict=False)
        ]
        self.motor = [
            WheelMotionEstimator(
                cfg.encoders.motor_bits,
                ts,
                fc,
                est.discretization,
                scale=1.0 / cfg.drivetrain.gear_ratio,
            )
            if s.source == "position" and s.motor
            else None
            for s, fc in zip(setups, fcs, strict=False)
        ]
        self.resistance = DrivingResistanceObserver(self.mass, ts, est.resistance_cutoff_hz)
        v0 = cfg.scenario.initial_speed_mps
        self.sre = [
            SlipRatioEstimator(
                self.r,
                ts,
                est.min_wheel_speed_radps,
                cfg.tire.slip_speed_floor_mps,
                v0,
                est.sre_form,
                est.brake_reaccel_mps2,
            )
            for _ in range(n)
        ]
        self.src = [
            SlipRatioController(self.r, self.j, v.corner_mass_kg, ctl.pole_hz, ts) for _ in range(n)
        ]
        self.limit = [
            TorqueLimiter(
                ctl.torque_max_nm,
                ctl.torque_min_nm,
                ctl.torque_rate_max_nm_per_s,
                ts,
                ctl.respin_torque_max_nm,
            )
            for _ in range(n)
        ]
        self._init_braking(cfg)
        #: Re-anchoring of the speed estimate (None: off, the paper's estimator).
        self.anchor = (
            SpeedAnchor(
                self.r,
                ts,
                est.reanchor_tau_s,
                self.driven,
                est.reanchor_torque_max_nm,
                est.reanchor_spread,
                cfg.tire.slip_speed_floor_mps,
            )
            if est.reanchor_tau_s > 0.0
            else None
        )
        self.use_motor = est.use_motor_encoder
        out = self.out = CycleOutput(n)
        self.targets = SlipTargets(
            cfg, fcs, out.slip_target, out.target_source, out.peak_slip, out.peak_mu
        )
        self.last_torque = [0.0] * n
        self._missed = [0] * n

    def _init_braking(self, cfg: Config) -> None:
        """The braking parts (each wheel's brake blend, the constants of braking) and the
        wheel estimates of a run that starts rolling."""
        brake, ctl = cfg.brake, cfg.controller
        self.blend = [
            BrakeBlend(
                min(brake.regen_torque_max_nm, ctl.torque_max_nm),
                brake.regen_fade_speed_mps,
                brake.friction_torque_max_nm,
                brake.friction_lag_s,
                cfg.estimator.sample_time_s,
                ctl.brake_hold_ratio,
            )
            for _ in range(self.n)
        ]
        #: N m per m/s^2 of a deceleration request: a (M r + J / r) per wheel.
        self.decel_torque = cfg.vehicle.corner_mass_kg * self.r + self.j / self.r
        #: Wheel speed over which the friction torque reverses (the plant's, eps / r).
        self.hold_speed = cfg.tire.slip_speed_floor_mps / self.r
        self.friction_max = brake.friction_torque_max_nm
        self.handover_speed = ctl.brake_handover_speed_mps
        self.onset_torque_max = cfg.estimator.reanchor_torque_max_nm
        #: The driver brakes (D < 0) this cycle.
        self.braking = False
        #: Per wheel, the torque acting last cycle: the motor's less the friction brake's.
        self.wheel_torque = [0.0] * self.n
        v0 = cfg.scenario.initial_speed_mps
        if v0 > 0.0:  # a run that starts rolling: every wheel estimate starts at v0 / r
            for wheel in (*self.load, *self.motor):
                if wheel is not None:
                    wheel.reset(v0 / self.r, 0.0)

    def restart_wheel(self, i: int) -> None:
        """Wheel i's frames return after a loss: restart its unwrapping from the next
        reading instead of spreading an increment (that may alias) over the gap."""
        motor = self.motor[i]
        if motor is not None:
            motor.restart_unwrap()
        self.load[i].restart_unwrap()
        self._missed[i] = 0

    def start_rolling(self) -> None:
        """The inputs start with the car moving (a log cut from a drive): every wheel's
        speed estimate starts at its wheel's surface speed r w, slip 0. From rest (every
        wheel below ``estimator.min_wheel_speed_radps``) nothing changes."""
        omegas = self.out.omega
        if max(abs(w) for w in omegas) < self.cfg.estimator.min_wheel_speed_radps:
            return
        for i, w in enumerate(omegas):
            self.sre[i].reset(self.r * w)
            self.out.slip[i] = 0.0
        self.out.speed_est = self.r * sum(omegas) / self.n

    def resync_slip(self, i: int, healthy: list[bool]) -> None:
        """Wheel i's input fault cleared: restart its slip ratio estimate from the vehicle
        speed the ``healthy`` wheels' estimators hold (kept as it is if none is healthy)."""
        speeds = [self.sre[k].speed for k in range(self.n) if healthy[k] and k != i]
        if speeds:
            self.sre[i].resync(sum(speeds) / len(speeds), self.out.omega[i])

    def driver_request(self, inp: CycleInput) -> float:
        """The driver's request D per wheel this cycle (module docstring): the torque,
        unless a brake request makes it -max(brake, -torque); negative: braking."""
        driver = inp.driver_torque
        if not (inp.driver_valid and -_INF < driver < _INF):
            driver = 0.0
        bt, bd = inp.brake_torque, inp.brake_decel * self.decel_torque
        if not inp.brake_valid or not (-_INF < bt < _INF and -_INF < bd < _INF):
            return driver if driver < 0.0 else 0.0  # a brake request unknown: no traction
        brake = bt if bt > bd else bd
        if brake > 0.0:
            return -brake if brake > -driver else driver
        return driver

    def step(
        self, inp: CycleInput, *, forced_zero: list[bool] | None = None, safe_stop: bool = False
    ) -> CycleOutput:
        """Run one cycle. ``forced_zero[i]`` ramps wheel i to zero at the rate limit;
        ``safe_stop`` sets every wheel to zero at once (a cut of torque is always safe);
        either gives the wheel's friction brake the driver's braking request unmodulated."""
        out, n, r = self.out, self.n, self.r
        force_sum = self._wheel_motion(inp)
        omegas, omega_dots = out.omega, out.omega_dot
        ax = inp.accel_x
        accel_ok = inp.accel_valid and -_INF < ax < _INF
        fdr = self.resistance.step(force_sum, ax if accel_ok else 0.0, hold=not accel_ok)
        accel_est = (force_sum - fdr) / self.mass
        driver = out.driver_request = self.driver_request(inp)
        self._braking_changes(driver < 0.0)
        speed_sum = 0.0
        regen = inp.regen_limit
        if not regen >= 0.0:  # NaN or negative: none
            regen = 0.0
        any_active = False
        anchor = None if self.braking else self.anchor
        v_anchor = anchor.reference(omegas, self.last_torque) if anchor is not None else None
        gain = anchor.gain if anchor is not None else 0.0
        for i in range(n):
            lam = self.sre[i].step(omegas[i], omega_dots[i], accel_est)
            if v_anchor is not None:
                lam = self.sre[i].anchor(omegas[i], v_anchor, gain)
            out.slip[i] = lam
            speed_sum += self.sre[i].speed
            if not self.driven[i]:  # measured only: never any torque
                out.torque[i], out.src_active[i], self.last_torque[i] = 0.0, False, 0.0
                out.friction_torque[i] = 0.0
                continue
            blend = self.blend[i]
            available = blend.regen_available(r * omegas[i], regen)
            zero = forced_zero is not None and forced_zero[i]
            target = self.targets.step(
                i,
                inp.brake_slip_target if self.braking else inp.slip_target,
                lam,
                self.wheel_torque[i],
                omega_dots[i],
                accel_ok and inp.load_valid[i] and not (zero or safe_stop),
                self.src[i].active and inp.wheel_fresh[i],
            )
            if self.braking:
                torque = self._brake_wheel(
                    i, lam, target, driver, inp.slip_enable, available, regen, zero, safe_stop
                )
            else:
                request = self.src[i].step(omegas[i], lam, target, driver, inp.slip_enable)
                if request < -available:
                    request = -available
                if safe_stop:
                    torque = self.limit[i].cut()
                elif zero:
                    torque = self.limit[i].command(0.0, driver)  # ramp out
                else:
                    torque = self.limit[i].command(request, driver)
                self.src[i].applied(torque)
                blend.commit(0.0)
                out.friction_torque[i] = 0.0
            active = self.src[i].active
            out.torque[i] = torque
            out.src_active[i] = active
            any_active = any_active or active
            self.last_torque[i] = torque
        out.speed_est = speed_sum / n
        out.resistance_est = fdr
        out.mode = (
            MODE_SAFE_STOP
            if safe_stop
            else MODE_SLIP_CONTROL
            if any_active
            else MODE_PASS_THROUGH
            if driver != 0.0
            else MODE_OFF
        )
        return out

    def _wheel_motion(self, inp: CycleInput) -> float:
        """Steps 1 and 2 for every wheel: w, w' into ``out``; returns sum Fd (eq. 6, with
        the friction brake's modelled torque)."""
        out, r, j = self.out, self.r, self.j
        force_sum = 0.0
        omegas, omega_dots = out.omega, out.omega_dot
        for i in range(self.n):
            motor, load = self.motor[i], self.load[i]
            if not inp.wheel_fresh[i]:  # frame lost this cycle: hold, catch up on the next
                self._missed[i] += 1
                w, wd = omegas[i], omega_dots[i]
            else:
                k = inp.wheel_samples[i] or self._missed[i] + 1
                self._missed[i] = 0
                if isinstance(load, SpeedSampleEstimator):  # a wheel-speed source
                    w, wd = load.step(inp.wheel_speed[i], k)
                elif motor is None:  # no motor-side encoder to fall back on
                    w, wd = load.step(inp.load_counts[i], k)
                elif inp.load_valid[i] and not self.use_motor:
                    motor.step(inp.motor_counts[i], k)
                    w, wd = load.step(inp.load_counts[i], k)
                else:
                    motor.step(inp.motor_counts[i], k)
                    # re-synchronised to the motor side: the load side returns from there
                    load.reset(motor.omega, motor.omega_dot)
                    w, wd = motor.omega, motor.omega_dot
            omegas[i], omega_dots[i] = w, wd
            tf = self.blend[i].friction_avg  # the friction brake opposes the rotation
            if tf != 0.0:
                tf *= math.tanh(w / self.hold_speed)
            torque = self.wheel_torque[i] = self.last_torque[i] - tf
            force_sum += (torque - j * wd) / r
        return force_sum

    def _braking_changes(self, braking: bool) -> None:
        """The driver starts or stops braking: each estimator changes form (re-anchored on
        a wheel that carried no torque), each blend forgets its handover, the slip targets
        change direction."""
        if braking == self.braking:
            return
        self.braking = braking
        self.targets.set_braking(braking)
        omegas, tmax = self.out.omega, self.onset_torque_max
        for i in range(self.n):
            if braking:
                self.sre[i].start_braking(omegas[i], abs(self.last_torque[i]) <= tmax)
                self.src[i].active = False
            else:
                self.sre[i].stop_braking(omegas[i])
                self.blend[i].release()

    def _brake_wheel(
        self,
        i: int,
        lam: float,
        target: float,
        driver: float,
        enabled: bool,
        regen: float,
        regen_input: float,
        forced_zero: bool,
        safe_stop: bool,
    ) -> float:
        """Wheel i's motor torque while the driver brakes (its friction request goes to
        ``out.friction_torque``): slip control above the handover speed, the held torque
        below it, the split of :mod:`fpev_can.control.braking`, the fault reactions."""
        sre, src, blend = self.sre[i], self.src[i], self.blend[i]
        if sre.speed < self.handover_speed and not blend.handed_over:
            blend.hand_over()
        if blend.handed_over:
            hold = blend.held()
            total = hold if hold > driver else driver
            src.active = False
        else:
            total = src.step_braking(self.out.omega[i], sre.speed, lam, target, driver, enabled)
        w, wd = self.out.omega[i], self.out.omega_dot[i]
        ahead = blend.regen_available(self.r * (w + wd * blend.lag), regen_input)
        motor_request, friction = blend.split(total, regen, ahead)
        if safe_stop or forced_zero:
            friction = -driver if -driver < self.friction_max else self.friction_max
            torque = self.limit[i].cut() if safe_stop else self.limit[i].command(0.0, driver)
            src.active = False
        else:
            torque = self.limit[i].command(motor_request, driver)
        blend.commit(friction)
        self.out.friction_torque[i] = friction
        total = torque - blend.friction  # the brake torque acting, by the friction model
        if src.active:
            blend.slip_limited(total)
        src.applied(total)
        return torque
