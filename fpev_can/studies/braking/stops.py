"""Straight-line stops: the runs of the braking study and their metrics.

Every stop starts at ``V0`` (60 km/h) with the driver asking for ``DEMAND_G`` (1 g) as a
deceleration from the first cycle on (the estimators start rolling with the car: the
brake comes on after a steady drive), on one surface of the configuration's
``tire.surfaces``, and ends when the car's true speed falls to ``STOP_SPEED_MPS``.
Variants: with slip control at 20 and 12 bit (at 12 bit the paper's 12 Hz cutoff), each
with the fixed target ``controller.brake_slip_target`` (``20bit``, ``12bit``) and with the
adaptive one (``controller.slip_target_mode: adaptive``, the configuration's
``adaptive_target``: ``20bit_adaptive``, ``12bit_adaptive``), and without slip control
(``slip_control: false``: the driver's request goes to the brakes unmodulated, and the
wheels lock where the road cannot give it; the same for both targets).

Metrics per surface and variant (``braking.json``), speeds and slips true unless named:

``stopping_distance_m``         distance to standstill with slip control
``locked_stopping_distance_m``  the same stop without slip control
``mean_decel_mps2``             V0 / stopping time, with slip control
``slip_rms``                    RMS of slip - target (the one in use each cycle) over the
                                cycles slip control limited the braking in
                                (MODE_SLIP_CONTROL), above 10 km/h
``slip_est_err_rms``            RMS of estimated - true slip while braking above 10 km/h
``lock_ms``                     time any wheel spent below slip -0.3 above 10 km/h
``regen_energy_kj``             energy the motors took in, the integral of -T w
``friction_energy_kj``          energy the friction brakes turned into heat

(energies of the simulated corners: a quarter of the car's with ``vehicle.wheels: 1``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fpev_can.config import Config, to_dict, with_overrides
from fpev_can.core import MODE_SLIP_CONTROL
from fpev_can.estimation.differentiator import CUTOFF_HZ
from fpev_can.nodes.setup import load_setup
from fpev_can.physics.tire import magic_formula, peak
from fpev_can.sim.closed_loop import Trajectory, run_closed_loop

if TYPE_CHECKING:
    from pathlib import Path

    from fpev_can.sim.lockstep import LoopResult

V0_MPS = 60.0 / 3.6
DEMAND_G = 1.0
STOP_SPEED_MPS = 0.01
#: Metrics count above this speed (10 km/h), where the slip estimate is trusted.
TRUSTED_SPEED_MPS = 10.0 / 3.6
#: A wheel below this slip is locking.
LOCK_SLIP = -0.3
BITS = (20, 12)
#: The slip target modes of the controlled stops (``controller.slip_target_mode``).
TARGET_MODES = ("fixed", "adaptive")
#: The keys of each entry of braking.json, in order.
METRICS = (
    "stopping_distance_m",
    "locked_stopping_distance_m",
    "mean_decel_mps2",
    "slip_rms",
    "slip_est_err_rms",
    "lock_ms",
    "regen_energy_kj",
    "friction_energy_kj",
)

Progress = Callable[[str], None]


def variant_name(bits: int, mode: str = "fixed") -> str:
    """The name of a stop in braking.json and the CSVs: ``20bit`` (fixed target),
    ``20bit_adaptive``, ``20bit_locked`` (mode ``locked``: no slip control)."""
    return f"{bits}bit" if mode == "fixed" else f"{bits}bit_{mode}"


def stop_config(
    cfg: Config,
    surface: str,
    bits: int = 20,
    *,
    slip_control: bool = True,
    target_mode: str = "fixed",
    demand_mps2: float | None = None,
    road: list[dict] | None = None,
    extra: dict | None = None,
) -> Config:
    """``cfg`` set up for one stop from V0 on ``surface`` (or the segments ``road``):
    the encoder's bits (and the paper's cutoff for them), the driver's demand (default
    ``DEMAND_G``), slip control on or off, the slip target's mode; ``extra``: more
    overrides."""
    g = cfg.vehicle.gravity_mps2
    demand = DEMAND_G * g if demand_mps2 is None else demand_mps2
    overrides: dict = {
        "encoders.load_bits": bits,
        "estimator.cutoff_hz": CUTOFF_HZ.get(bits, cfg.estimator.cutoff_hz),
        "controller.slip_target_mode": target_mode,
        "scenario.initial_speed_mps": V0_MPS,
        "scenario.duration_s": stop_time_bound(cfg, demand),
        "scenario.road": road or [{"surface": surface, "from_s": 0.0}],
        "scenario.driver": [
            {
                "from_s": 0.0,
                "torque_nm": 0.0,
                "brake_decel_mps2": demand,
                "slip_control": slip_control,
            }
        ],
    }
    overrides.update(extra or {})
    return with_overrides(
        cfg, overrides, f"braking stop on {surface}, {bits} bit, {target_mode} target"
    )


def stop_time_bound(cfg: Config, demand_mps2: float) -> float:
    """A duration no stop from V0 outlasts: at the lowest of the demand and every
    surface's locked-wheel friction, with a margin."""
    g = cfg.vehicle.gravity_mps2
    mu = min(min(abs(magic_formula(-1.0, s)), peak(s)[1]) for s in cfg.tire.surfaces.values())
    decel = min(demand_mps2, mu * g)
    return 1.5 * V0_MPS / decel + 1.0


def run_stop(cfg: Config) -> Trajectory:
    """One stop (``cfg`` from :func:`stop_config`), to standstill."""
    return run_closed_loop(cfg, stop_below_mps=STOP_SPEED_MPS)


def run_stop_over_can(
    cfg: Config,
    vehicle: str | None = None,
    on_cycle: Callable[[object], None] | None = None,
    log_path: Path | None = None,
) -> tuple[Trajectory, LoopResult]:
    """The stop of ``cfg`` (from :func:`stop_config`) over CAN: the controller node and
    the simulated vehicle in lockstep on a virtual bus, every input and output (brake
    request, regenerative limit, torque and friction brake commands) a frame of the
    vehicle profile ``vehicle`` (None: the packaged fpev4), to standstill. The profile's
    configuration keys apply; ``on_cycle`` is called after each vehicle cycle; the traffic
    goes to ``log_path`` if given."""
    from fpev_can.sim.lockstep import run_lockstep_loop

    res = run_lockstep_loop(
        load_setup(cfg, vehicle=vehicle),
        on_vehicle_cycle=on_cycle,
        log_path=log_path,
        until=lambda v: v.truth.column("speed")[-1] <= STOP_SPEED_MPS,
    )
    return res.trajectory, res


def ideal_distances(cfg: Config) -> dict[str, dict[str, float]]:
    """Per surface, the stop from V0 at the tyre's peak friction: the rigid quarter car's
    V0^2 / (2 mu_peak g), and the same with the plant's rolling resistance and drag
    (which brake too: on ice 0.01 g of rolling resistance is a tenth of the road's)."""
    g, v = cfg.vehicle.gravity_mps2, cfg.vehicle
    drag = 0.5 * v.air_density_kgm3 * v.drag_area_m2 / v.mass_kg
    out = {}
    for name, s in cfg.tire.surfaces.items():
        slip, mu = peak(s)
        out[name] = {
            "peak_slip": -slip,
            "mu_peak": mu,
            "rigid_m": V0_MPS**2 / (2.0 * mu * g),
            "with_resistance_m": _distance(mu * g + v.rolling_resistance * g, drag),
        }
    return out


def _distance(decel: float, drag_per_v2: float) -> float:
    """Distance from V0 to rest at a deceleration decel + drag v^2 (exact)."""
    k = drag_per_v2
    return math.log1p(k * V0_MPS**2 / decel) / (2.0 * k) if k > 0 else V0_MPS**2 / (2 * decel)


def stop_metrics(tr: Trajectory, cfg: Config) -> dict[str, float]:
    """The metrics of one stop with slip control (module docstring), less the locked
    distance; NaN where no cycle counts (slip control never limited the braking)."""
    ts = cfg.estimator.sample_time_s
    braking = tr.driver_request < 0.0
    fast = (tr.speed_true > TRUSTED_SPEED_MPS) & braking
    slip, est = tr.slip_true, tr.slip_est
    limited = fast & (tr.mode == MODE_SLIP_CONTROL)
    omega = np.abs(tr.omega_true)
    return {
        "stopping_distance_m": float(tr.distance_true[-1] - tr.distance_true[0]),
        "mean_decel_mps2": float(V0_MPS / (tr.t[-1] - tr.t[0])),
        "slip_rms": _rms(slip[limited] - tr.slip_target[limited]),
        "slip_est_err_rms": _rms(est[fast] - slip[fast]),
        "lock_ms": float(np.sum(np.any(slip < LOCK_SLIP, axis=1) & fast) * ts * 1e3),
        "regen_energy_kj": float(np.sum(-tr.motor_true * tr.omega_true) * ts / 1e3),
        "friction_energy_kj": float(np.sum(tr.friction_true * omega) * ts / 1e3),
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


@dataclass
class BrakingResult:
    """braking.json's entries (surface -> variant -> metric), the references, the runs."""

    entries: dict[str, dict[str, dict[str, float]]]
    reference: dict
    #: (surface, variant) -> trajectory; variants by :func:`variant_name`, ``locked`` too
    traces: dict[tuple[str, str], Trajectory]


def run_braking(cfg: Config, progress: Progress | None = None) -> BrakingResult:
    """Every stop of the study on every surface of ``cfg.tire.surfaces``; ``progress`` is
    called with the name of each stop when it is done."""
    entries: dict[str, dict[str, dict[str, float]]] = {}
    traces: dict[tuple[str, str], Trajectory] = {}
    for surface in cfg.tire.surfaces:
        entries[surface] = {}
        for bits in BITS:
            locked = run_stop(stop_config(cfg, surface, bits, slip_control=False))
            traces[surface, variant_name(bits, "locked")] = locked
            if progress:
                progress(f"{surface}, {bits} bit, locked")
            locked_m = float(locked.distance_true[-1] - locked.distance_true[0])
            for mode in TARGET_MODES:
                tr = run_stop(stop_config(cfg, surface, bits, target_mode=mode))
                name = variant_name(bits, mode)
                traces[surface, name] = tr
                if progress:
                    progress(f"{surface}, {bits} bit, slip control, {mode} target")
                m = stop_metrics(tr, cfg)
                m["locked_stopping_distance_m"] = locked_m
                entries[surface][name] = {k: m[k] for k in METRICS}
    reference = {
        "v0_mps": V0_MPS,
        "demand_mps2": DEMAND_G * cfg.vehicle.gravity_mps2,
        "brake_slip_target": cfg.controller.brake_slip_target,
        "ideal_stopping_distance_m": ideal_distances(cfg),
        "config": to_dict(cfg),
    }
    return BrakingResult(entries, reference, traces)


def runs(cfg: Config) -> int:
    """How many stops :func:`run_braking` runs (for a progress bar)."""
    return len(cfg.tire.surfaces) * len(BITS) * (1 + len(TARGET_MODES))
