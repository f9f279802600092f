"""Configuration: YAML files loaded into frozen dataclasses.

Every section is a frozen dataclass; :func:`load_config` checks each key against the
dataclass fields, each value against the field's type and its range (``field(metadata=
{"min": ..., "max": ...})``), and raises :class:`~fpev_can.errors.ConfigError` naming the
file and the dotted key (``configs/x.yaml: vehicle.mass_kg: must be > 0, got -3``).

Units are SI throughout; the key names carry them (``_kg``, ``_m``, ``_s``, ``_hz``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

from fpev_can.dataclass_build import build_dataclass
from fpev_can.errors import ConfigError
from fpev_can.inputfiles import read_yaml

PACKAGE_DATA = Path(__file__).parent / "data"

#: The corners, in the order of every per-wheel fault bit; which of them a car has, and in
#: which order, is its vehicle profile's ``wheels`` (``vehicle.wheels`` = n uses its first n).
WHEELS = ("FL", "FR", "RL", "RR")
#: The slip ratio target lambda* when none is configured or a DRIVER_REQ's is refused.
SLIP_TARGET_DEFAULT = 0.2
#: Largest slip ratio target the controller takes (config key and DRIVER_REQ.SLIP_TARGET).
SLIP_TARGET_MAX: Final = 0.9
#: The braking slip ratio target when none is configured or a requested one is refused
#: (negative: the wheel turns slower than the car, lambda = (r w - V) / V).
BRAKE_SLIP_TARGET_DEFAULT = -0.15
#: Sections whose keys describe the car: a vehicle profile's ``config:`` may set them
#: (:func:`fpev_can.vehicles.profile.apply_profile_config`), and the safety limits below
#: only tighter. Every other key is the operator's.
PROFILE_SECTIONS = (
    "vehicle",
    "drivetrain",
    "encoders",
    "accelerometer",
    "tire",
    "estimator",
    "brake",
)
#: The safety limits and which change loosens each: raising it (up), lowering it (down),
#: turning the check off (off). A profile may loosen one only where the operator's
#: ``service.profile_may_loosen`` names it.
LIMITS = {
    "estimator.sample_time_s": "up",  # timeouts in cycles: longer in time
    "controller.torque_max_nm": "up",
    "controller.torque_min_nm": "down",
    "controller.torque_rate_max_nm_per_s": "up",
    "controller.respin_torque_max_nm": "up",  # drive torque while the driver brakes
    "brake.regen_torque_max_nm": "up",
    "brake.friction_torque_max_nm": "up",
    "service.deadline_s": "up",
    "service.lockstep_deadline_s": "up",
    "service.timeout_cycles": "up",
    "service.max_counter_delta": "up",
    "service.driver_timeout_s": "up",
    "service.recovery_cycles": "down",
    "service.accel_hold_max_s": "up",
    "service.accel_max_mps2": "up",
    "service.encoder_check": "off",
    "service.encoder_margin_rad": "up",
    "service.encoder_confirm_cycles": "up",
    "service.wheel_speed_max_radps": "up",
    "service.wheel_accel_max_radps2": "up",
}


def _rng(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    doc: str = "",
) -> dict:
    return {"min": lo, "max": hi, "lo_open": lo_open, "hi_open": hi_open, "doc": doc}


def num(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    doc: str = "",
) -> Any:
    """A numeric field with a default and an allowed range."""
    return field(default=default, metadata=_rng(lo, hi, lo_open=lo_open, hi_open=hi_open, doc=doc))


def opt(default: Any = None, doc: str = "", *, factory: Any = None) -> Any:
    """A non-numeric field (string, flag, choice, list) with a default and its meaning."""
    if factory is not None:
        return field(default_factory=factory, metadata={"doc": doc})
    return field(default=default, metadata={"doc": doc})


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class VehicleConfig:
    """The car: body and wheels. Each simulated corner carries a quarter of ``mass_kg``."""

    mass_kg: float = num(1183.0, 0, 10000, lo_open=True, doc="whole vehicle mass M")
    wheel_inertia_kgm2: float = num(
        2.25, 0, 100, lo_open=True, doc="J of eq. 6: all inertia seen at the wheel"
    )
    tire_radius_m: float = num(0.287, 0.05, 2.0, doc="r; Table I's 0.574 m is the tyre's diameter")
    wheels: int = num(
        len(WHEELS),
        1,
        len(WHEELS),
        doc="corners in use (the vehicle profile's first n); 1 is the paper's quarter car",
    )
    rolling_resistance: float = num(0.01, 0, 0.2, doc="rolling resistance coefficient")
    drag_area_m2: float = num(0.7, 0, 10, doc="Cd*A for aerodynamic drag")
    air_density_kgm3: float = num(1.2, 0, 2, doc="air density for aerodynamic drag")
    gravity_mps2: float = num(9.81, 9.0, 10.5, doc="g, for the normal load g M / 4")

    @property
    def corner_mass_kg(self) -> float:
        """Mass per corner: the M of eq. 15 and the normal load Fz = g M / 4."""
        return self.mass_kg / 4.0

    @property
    def body_mass_kg(self) -> float:
        """The mass the simulated wheels accelerate (eq. 7): a quarter per corner."""
        return self.corner_mass_kg * self.wheels


@dataclass(frozen=True)
class DrivetrainConfig:
    """Motor, reduction gear and output shaft between motor and wheel (two-mass model)."""

    gear_ratio: float = num(7.0, 1, 50, doc="motor turns per wheel turn")
    motor_inertia_kgm2: float = num(
        0.002, 0, 1, lo_open=True, doc="rotor inertia on the motor shaft"
    )
    stiffness_nm_per_rad: float = num(2.0e5, 1e3, 1e8, doc="torsional stiffness, wheel side")
    damping_nms_per_rad: float = num(200.0, 0, 1e5, doc="torsional damping, wheel side")
    backlash_rad: float = num(0.0005, 0, 0.1, doc="total gear backlash, wheel side")


@dataclass(frozen=True)
class EncoderConfig:
    """Absolute encoders: n-bit position per revolution, sent as counts modulo 2^n."""

    load_bits: int = num(20, 4, 32, doc="load-side (wheel) encoder resolution")
    motor_bits: int = num(16, 4, 32, doc="motor-side encoder resolution, on the motor shaft")


@dataclass(frozen=True)
class AccelerometerConfig:
    """Longitudinal accelerometer: true acceleration + offset + noise, then quantized."""

    offset_mps2: float = num(0.0, -5, 5, doc="constant bias added to the true acceleration")
    noise_std_mps2: float = num(0.02, 0, 5, doc="standard deviation of white noise")
    resolution_mps2: float = num(0.001, 0, 1, doc="quantization step; 0 for none")


@dataclass(frozen=True)
class SurfaceConfig:
    """Magic Formula coefficients: Fx / Fz = D sin(C atan(B k - E (B k - atan(B k))))."""

    B: float = num(10.0, 0, 100, lo_open=True, doc="stiffness factor")
    C: float = num(1.9, 0, 5, lo_open=True, doc="shape factor")
    D: float = num(1.0, 0, 3, lo_open=True, doc="peak factor: the friction coefficient's peak")
    E: float = num(0.97, -10, 1, doc="curvature factor")


def _default_surfaces() -> dict[str, SurfaceConfig]:
    return {
        "dry": SurfaceConfig(10.0, 1.9, 1.0, 0.97),
        "wet": SurfaceConfig(12.0, 2.3, 0.82, 1.0),
        "snow": SurfaceConfig(5.0, 2.0, 0.3, 1.0),
        "ice": SurfaceConfig(4.0, 2.0, 0.1, 1.0),
    }


@dataclass(frozen=True)
class TireConfig:
    """Tyre model: named surfaces and the slip-speed floor of eq. 3."""

    surfaces: dict[str, SurfaceConfig] = opt(  # noqa: RUF009 - opt() is field()
        doc="named Magic Formula surfaces the road profile refers to", factory=_default_surfaces
    )
    slip_speed_floor_mps: float = num(
        0.1, 0, 5, lo_open=True, doc="epsilon of eq. 3, keeps the slip finite at rest"
    )
    relaxation_length_m: float = num(
        0.0,
        0,
        5,
        doc="sigma of the tyre's transient slip: the force follows the slip through a "
        "first-order lag of sigma / max(|r w|, |V|, eps) (sigma / |V| in braking); passenger "
        "car tyres 0.1-0.3 m (Pacejka, Tire and Vehicle Dynamics, ch. 7); 0: off",
    )


@dataclass(frozen=True)
class EstimatorConfig:
    """Pseudo-differentiator, driving force observer and slip ratio estimator (SRE)."""

    sample_time_s: float = num(0.001, 1e-5, 0.1, doc="Ts of the control cycle")
    cutoff_hz: float = num(
        240.0, 0.1, 5000, lo_open=True, doc="fc of s/(1+tau s), tau = 1/(2 pi fc)"
    )
    discretization: Literal["backward_euler", "tustin"] = opt(
        "backward_euler", "of s/(1+tau s); backward Euler is always stable"
    )
    resistance_cutoff_hz: float = num(
        2.0, 0, 1000, lo_open=True, doc="low-pass of the driving resistance observer, eq. 9"
    )
    min_wheel_speed_radps: float = num(
        0.5, 0, 100, lo_open=True, doc="below it eq. 10 is singular: speed form is used"
    )
    use_motor_encoder: bool = opt(False, "estimate from the motor-side encoder / gear ratio")
    sre_form: Literal["eq10", "speed"] = opt(
        "eq10", "eq. 10 as written, or integrated in its speed form d/dt[(1-l) r w] = a"
    )
    reanchor_tau_s: float = num(
        0.0,
        0,
        1000,
        doc="time constant of the blend of the speed "
        "estimate toward the anchor wheels' speed while their slip is "
        "known to be small; 0: off (the paper's estimator)",
    )
    reanchor_torque_max_nm: float = num(
        20.0,
        0,
        5000,
        doc="re-anchoring on driven wheels only "
        "while every driven wheel's |torque| is at most this",
    )
    reanchor_spread: float = num(
        0.02,
        0,
        1,
        doc="re-anchoring only while the anchor wheels' speeds agree within this fraction",
    )
    brake_reaccel_mps2: float = num(
        5.0,
        0,
        1000,
        lo_open=True,
        doc="while braking, r w' above this marks an anti-lock release: at the re-acceleration "
        "peak after it the speed estimate is raised to r w if below it",
    )


@dataclass(frozen=True)
class ControllerConfig:
    """Slip ratio controller (eq. 13-14) with the wheel-speed PI minor loop (eq. 15)."""

    slip_target: float = num(SLIP_TARGET_DEFAULT, 0, SLIP_TARGET_MAX, lo_open=True, doc="lambda*")
    pole_hz: float = num(5.0, 0, 200, lo_open=True, doc="double closed-loop pole of the PI")
    torque_max_nm: float = num(500.0, 0, 5000, lo_open=True, doc="|T| limit per wheel")
    torque_min_nm: float = num(
        0.0, -5000, 0, doc="lowest torque traction control may command (0: no regen)"
    )
    torque_rate_max_nm_per_s: float = num(
        50000.0, 0, 1e7, lo_open=True, doc="|dT/dt| limit per wheel"
    )
    brake_slip_target: float = num(
        BRAKE_SLIP_TARGET_DEFAULT,
        -SLIP_TARGET_MAX,
        0,
        hi_open=True,
        doc="lambda* while the driver brakes, (r w - V) / V: the middle of the 0.1-0.2 an "
        "anti-lock brake holds",
    )
    brake_handover_speed_mps: float = num(
        2.5,
        0,
        20,
        doc="below this speed estimate the slip estimate is not trusted: the friction brake "
        "alone holds the brake torque (its error grows as 1/V)",
    )
    brake_hold_ratio: float = num(
        0.9,
        0,
        1,
        lo_open=True,
        doc="below the handover speed, the share of the last slip-limited brake torque held "
        "(below 1: a wheel held past the tyre's peak, where a fixed torque is unstable, "
        "returns before it)",
    )
    respin_torque_max_nm: float = num(
        0.0,
        0,
        5000,
        doc="largest positive motor torque while the driver brakes, to spin a locking wheel "
        "up; 0: none (the output rule's default)",
    )
    slip_target_mode: Literal["fixed", "adaptive"] = opt(
        "fixed",
        "fixed: lambda* is slip_target (brake_slip_target while the driver brakes); "
        "adaptive: each wheel's estimate of its peak-friction slip (section "
        "adaptive_target), negative while braking, the fixed target while it has none it "
        "trusts; a target the driver's request carries wins in both",
    )


@dataclass(frozen=True)
class BrakeConfig:
    """Braking: the motors' regenerative torque and the friction brakes, per wheel."""

    regen_torque_max_nm: float = num(
        5000.0,
        0,
        5000,
        doc="the motor's largest regenerative (negative) torque at the wheel above the fade "
        "speed; 5000, the top of the range: no limit but controller.torque_max_nm",
    )
    regen_fade_speed_mps: float = num(
        0.0,
        0,
        50,
        doc="below this wheel surface speed r|w| the regenerative limit falls linearly to 0 "
        "at standstill (EVs' regeneration fades below about 5-15 km/h); 0: no fade",
    )
    friction_torque_max_nm: float = num(
        0.0, 0, 20000, doc="largest friction brake torque per wheel; 0: no friction brake"
    )
    friction_lag_s: float = num(
        0.07,
        0.001,
        1,
        doc="time constant of the friction brake's first-order lag from request to torque "
        "(a hydraulic brake builds pressure in about 50-100 ms)",
    )


@dataclass(frozen=True)
class AdaptiveTargetConfig:
    """The slip target from each wheel's estimate of its peak-friction slip
    (``controller.slip_target_mode: adaptive``; :mod:`fpev_can.estimation.peak_slip`).
    Slips are magnitudes: the same values hold while braking, the target negative."""

    margin: float = num(
        0.05,
        0,
        0.5,
        hi_open=True,
        doc="target = (1 - margin) x the estimated peak slip: where the measured "
        "elasticity d ln mu / d ln lambda is margin",
    )
    slip_min: float = num(
        0.03, 0, SLIP_TARGET_MAX, lo_open=True, doc="lowest adaptive target (a magnitude)"
    )
    slip_max: float = num(
        0.5, 0, SLIP_TARGET_MAX, lo_open=True, doc="highest adaptive target (a magnitude)"
    )
    memory_s: float = num(
        0.3,
        0.02,
        60,
        doc="time constant of the fit's forgetting; also how long an idle or "
        "doubtful estimate holds before the fixed target",
    )
    step_gain: float = num(
        2.0,
        1,
        3,
        doc="each step to the target goes this many times as far (in ln lambda) as the fit "
        "says, never past the estimated peak; above 3 a sharp peak makes it oscillate",
    )
    dither: float = num(
        0.1, 0, 0.5, doc="relative amplitude of the triangle on the target while in control"
    )
    dither_hz: float = num(2.0, 0, 100, lo_open=True, doc="frequency of that triangle")
    trust_rel_std: float = num(
        0.3,
        0,
        10,
        lo_open=True,
        doc="the estimate is used while its peak slip's relative standard deviation is at "
        "most this",
    )
    rise_max_per_s: float = num(
        0.3, 0, 1000, lo_open=True, doc="fastest rise of the target (slip ratio per second)"
    )
    fall_max_per_s: float = num(
        1.0, 0, 1000, lo_open=True, doc="fastest fall of the target (slip ratio per second)"
    )


@dataclass(frozen=True)
class SimulationConfig:
    """The plant's fixed-step integration and its random seed."""

    substeps: int = num(10, 1, 1000, doc="RK4 steps per control cycle (0.1 ms at 1 kHz)")
    seed: int = num(0, 0, 2**32 - 1, doc="random seed of sensor noise (same seed, same run)")


@dataclass(frozen=True)
class Segment:
    """A road segment: ``surface`` from time ``from_s`` (or distance ``from_m``) on."""

    surface: str = opt("dry", "a name from tire.surfaces")
    from_s: float | None = opt(None, "start time of the segment")
    from_m: float | None = opt(None, "start distance of the segment (instead of from_s)")


@dataclass(frozen=True)
class TorqueStep:
    """Driver demand from ``from_s`` on: ``torque_nm`` per wheel (negative: a brake request as
    torque) or ``brake_decel_mps2``; ``slip_control`` enables SRC; the battery's regen limit."""

    from_s: float = num(0.0, 0, None, doc="start time of the step")
    torque_nm: float = num(0.0, -5000, 5000, doc="driver torque request per wheel")
    slip_control: bool = opt(True, "slip ratio control enabled (false: open loop)")
    brake_decel_mps2: float = num(0.0, 0, 30, doc="brake request as a deceleration; 0: none")
    regen_limit_nm: float | None = num(None, 0, None, doc="battery's regen limit; None: none")


@dataclass(frozen=True)
class ScenarioConfig:
    """What happens: duration, road profile and driver demand over time."""

    duration_s: float = num(0.3, 0, 36000, lo_open=True, doc="simulated time")
    initial_speed_mps: float = num(0.0, 0, 100, doc="vehicle speed at t = 0")
    road: tuple[Segment, ...] = opt(
        (Segment("ice", from_s=0.0),), "road profile: surface segments in order"
    )
    driver: tuple[TorqueStep, ...] = opt(
        (TorqueStep(0.0, 300.0, False), TorqueStep(0.05, 300.0, True)),
        "driver demand: torque steps in order",
    )


@dataclass(frozen=True)
class BusConfig:
    """Where the CAN frames go: any python-can interface.

    Unset keys (None) fall back to python-can's own configuration: CAN_INTERFACE,
    CAN_CHANNEL, CAN_BITRATE and ``~/.canrc``. The command line (-i, -c, -b, --fd,
    --data-bitrate) overrides the config.
    """

    interface: str | None = opt(
        None, "python-can interface: socketcan, pcan, kvaser, vector, virtual, ..."
    )
    channel: str | None = opt(None, "interface channel, e.g. can0 (SocketCAN) or PCAN_USBBUS1")
    bitrate: int | None = num(
        None, 10_000, 8_000_000, doc="nominal bit rate in bit/s; SocketCAN sets it with ip link"
    )
    fd: bool = opt(False, "open the bus as CAN FD")
    data_bitrate: int | None = num(
        None, 10_000, 16_000_000, doc="CAN FD data-phase bit rate in bit/s"
    )
    dbc: str | None = opt(None, "DBC file of the bus; None: the packaged fpev4.dbc")
    kernel_filters: bool = opt(
        True,
        "receive only the service's frame IDs (acceptance filters where the interface has them)",
    )


@dataclass(frozen=True)
class ServiceConfig:
    """The controller node's loop: deadline, status rate, timeouts, real-time options."""

    deadline_s: float = num(0.0008, 1e-5, 1, doc="after the first sensor frame of a cycle")
    status_period_s: float = num(0.01, 0.001, 10, doc="CTRL_STATUS and CTRL_SLIP period")
    timeout_cycles: int = num(5, 1, 10000, doc="a frame older than this many cycles is lost")
    max_counter_delta: int = num(5, 1, 15, doc="largest rolling-counter step accepted")
    driver_timeout_s: float = num(0.008, 0.001, 10, doc="driver request age that stops torque")
    recovery_cycles: int = num(50, 1, 100000, doc="clean cycles before a fault clears")
    accel_hold_max_s: float = num(0.5, 0, 60, doc="slip control on a held Fdr at most this")
    accel_max_mps2: float = num(
        20.0, 0, 1000, lo_open=True, doc="|ACC_X| above it is implausible: the frame is dropped"
    )
    encoder_check: bool = opt(True, "check load side against motor side / gear ratio")
    encoder_margin_rad: float = num(
        0.001,
        0,
        1,
        doc="load/motor-side plausibility margin on top of backlash + 2 torque_max / stiffness",
    )
    encoder_confirm_cycles: int = num(3, 1, 1000, doc="mismatching cycles before LOAD_ENC")
    wheel_speed_max_radps: float = num(
        300.0,
        0,
        1e5,
        lo_open=True,
        doc="a wheel sample (encoder step or wheel speed) "
        "implying a faster wheel is implausible: dropped",
    )
    wheel_accel_max_radps2: float = num(
        2000.0,
        0,
        1e7,
        lo_open=True,
        doc="a wheel sample implying a larger wheel acceleration is implausible: dropped",
    )
    reconnect_min_s: float = num(0.05, 0.001, 60, doc="first wait before reopening the bus")
    reconnect_max_s: float = num(2.0, 0.001, 600, doc="back-off ceiling, doubling from min")
    lockstep_deadline_s: float = num(0.5, 0.001, 60, doc="deadline in lockstep mode")
    realtime: bool = opt(False, "SCHED_FIFO, CPU affinity and locked memory (as --realtime)")
    rt_priority: int = num(50, 1, 99, doc="SCHED_FIFO priority with realtime")
    cpu: int | None = num(None, 0, None, doc="CPU to pin the controller to; None: any")
    profile_may_loosen: tuple[str, ...] = opt(
        (),
        "safety limits (config.LIMITS, e.g. service.driver_timeout_s) a vehicle profile's "
        "config may loosen; unlisted, a profile may only tighten them",
    )


@dataclass(frozen=True)
class Config:
    """A whole configuration file."""

    name: str = opt("default", "the configuration's name, in reports and plots")
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    drivetrain: DrivetrainConfig = field(default_factory=DrivetrainConfig)
    encoders: EncoderConfig = field(default_factory=EncoderConfig)
    accelerometer: AccelerometerConfig = field(default_factory=AccelerometerConfig)
    tire: TireConfig = field(default_factory=TireConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    brake: BrakeConfig = field(default_factory=BrakeConfig)
    adaptive_target: AdaptiveTargetConfig = field(default_factory=AdaptiveTargetConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)


# --------------------------------------------------------------------------- loading


def _validate(cfg: Config) -> None:
    """Cross-field checks that single-key ranges cannot express."""
    reflected = cfg.drivetrain.motor_inertia_kgm2 * cfg.drivetrain.gear_ratio**2
    if reflected >= cfg.vehicle.wheel_inertia_kgm2:
        raise ConfigError(
            f"drivetrain.motor_inertia_kgm2: reflected to the wheel ({reflected:.3g} kgm2) it "
            f"must stay below vehicle.wheel_inertia_kgm2 ({cfg.vehicle.wheel_inertia_kgm2})"
        )
    if not cfg.scenario.road:
        raise ConfigError(
            "scenario.road: needs at least one segment, e.g. [{surface: dry, from_s: 0.0}]"
        )
    for i, seg in enumerate(cfg.scenario.road):
        where = f"scenario.road[{i}]"
        if seg.surface not in cfg.tire.surfaces:
            raise ConfigError(
                f"{where}.surface: unknown surface {seg.surface!r} (known: "
                f"{', '.join(cfg.tire.surfaces)})"
            )
        if (seg.from_s is None) == (seg.from_m is None) and i > 0:
            raise ConfigError(f"{where}: give exactly one of from_s or from_m")
    kinds = {"s" if seg.from_m is None else "m" for seg in cfg.scenario.road}
    if len(kinds) > 1:
        raise ConfigError("scenario.road: mix of from_s and from_m; use one kind")
    for name, steps in (
        ("road", [s.from_s if s.from_m is None else s.from_m for s in cfg.scenario.road]),
        ("driver", [s.from_s for s in cfg.scenario.driver]),
    ):
        starts = [x or 0.0 for x in steps]
        if starts != sorted(starts):
            raise ConfigError(f"scenario.{name}: segments must be in increasing order")
    if not cfg.scenario.driver:
        raise ConfigError("scenario.driver: needs at least one step")
    svc, ctl = cfg.service, cfg.controller
    if svc.reconnect_min_s > svc.reconnect_max_s:
        raise ConfigError(
            f"service.reconnect_min_s: {svc.reconnect_min_s} s is above "
            f"service.reconnect_max_s ({svc.reconnect_max_s} s)"
        )
    if ctl.torque_min_nm < -ctl.torque_max_nm:
        raise ConfigError(
            f"controller.torque_min_nm: {ctl.torque_min_nm} Nm is below "
            f"-controller.torque_max_nm ({-ctl.torque_max_nm} Nm)"
        )
    unknown = [k for k in svc.profile_may_loosen if k not in LIMITS]
    if unknown:
        raise ConfigError(
            f"service.profile_may_loosen: {unknown[0]} is not a safety limit (they are: "
            f"{', '.join(LIMITS)})"
        )
    if svc.encoder_confirm_cycles >= svc.recovery_cycles:
        raise ConfigError(
            f"service.encoder_confirm_cycles: {svc.encoder_confirm_cycles} must "
            f"be below service.recovery_cycles ({svc.recovery_cycles}), else a "
            "failed load-side encoder flickers between faulted and clear"
        )
    at = cfg.adaptive_target
    if at.slip_min > at.slip_max:
        raise ConfigError(
            f"adaptive_target.slip_min: {at.slip_min} is above adaptive_target.slip_max "
            f"({at.slip_max})"
        )
    if at.memory_s < 10 * cfg.estimator.sample_time_s:
        raise ConfigError(
            f"adaptive_target.memory_s: {at.memory_s} s is below 10 cycles of "
            f"estimator.sample_time_s ({cfg.estimator.sample_time_s} s)"
        )
    fc, ts = cfg.estimator.cutoff_hz, cfg.estimator.sample_time_s
    if fc >= 0.5 / ts:
        raise ConfigError(
            f"estimator.cutoff_hz: {fc} Hz is at or above Nyquist "
            f"({0.5 / ts:g} Hz for sample_time_s {ts})"
        )


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Build and validate a :class:`Config` from a plain mapping (as read from YAML)."""
    try:
        cfg = build_dataclass(Config, data, "")
        _validate(cfg)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except TypeError as exc:  # a dataclass refused its arguments
        raise ConfigError(f"{source}: {exc}") from None
    return cfg


#: The configuration the vehicle commands (run, sim, demo, replay, bench) use by default.
DEFAULT_CONFIG = PACKAGE_DATA / "fpev4_sawyer.yaml"
#: The base of the paper's study and the sweeps (Table II's quarter car).
PAPER_CONFIG = PACKAGE_DATA / "paper_sim.yaml"
#: The base of the braking study: the quarter car with friction brake and regeneration.
BRAKING_CONFIG = PACKAGE_DATA / "braking.yaml"


def load_config(path: str | Path | None = None) -> Config:
    """Load a YAML configuration file; ``None`` gives the commands' default, the packaged
    fpev4_sawyer.yaml (:data:`DEFAULT_CONFIG`)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    return config_from_dict(read_yaml(path) or {}, str(path))


def with_overrides(cfg: Config, overrides: dict[str, Any], source: str = "override") -> Config:
    """Return ``cfg`` with dotted keys replaced (``{"encoders.load_bits": 12}``), validated."""
    data = to_dict(cfg)
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if not isinstance(node, dict) or part not in node:
                raise ConfigError(f"{source}: {dotted}: unknown key")
            node = node[part]
        if not isinstance(node, dict) or parts[-1] not in node:
            raise ConfigError(f"{source}: {dotted}: unknown key")
        node[parts[-1]] = value
    return config_from_dict(data, source)


def to_dict(cfg: Any) -> Any:
    """Plain, YAML/JSON-ready form of a config (tuples become lists)."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg
