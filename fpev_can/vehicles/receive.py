"""The receive checks of a vehicle profile bound on its DBC: one
:class:`~fpev_can.canbus.rx.RxCheck` per received message, with the message's guard
(checksum and counter), its rate and the plausible ranges of its bound signals.

The controller station builds them at start (:class:`~fpev_can.nodes.station.ControllerStation`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from fpev_can.canbus.codec import MessageCodec
from fpev_can.canbus.rx import RangeCheck, RxCheck
from fpev_can.config import SLIP_TARGET_MAX, Config
from fpev_can.vehicles.bound import BoundInputs
from fpev_can.vehicles.integrity import FrameGuard
from fpev_can.vehicles.profile import VehicleProfile


def receive_checks(
    cfg: Config,
    profile: VehicleProfile,
    inputs: BoundInputs,
    rx_messages: Sequence[MessageCodec],
    guards: Mapping[str, FrameGuard],
) -> dict[int, RxCheck]:
    """One receive check per message of ``rx_messages``, by CAN ID: its guard, the
    profile's rate, the plausible ranges of the bound ``inputs`` in DBC units (from the
    limits of ``cfg``)."""
    svc, ctl = cfg.service, cfg.controller
    amax = svc.accel_max_mps2 / abs(inputs.accel_x.factor)
    driver_ranges = []
    if inputs.driver_torque is not None:
        tmax = ctl.torque_max_nm / abs(inputs.driver_torque.factor)
        driver_ranges.append(
            RangeCheck(inputs.driver_torque.index, -tmax, tmax, name=inputs.driver_torque.signal)
        )
    if inputs.slip_target is not None:  # 0: none (the core's own target)
        driver_ranges.append(
            RangeCheck(
                inputs.slip_target.index,
                0.0,
                SLIP_TARGET_MAX / inputs.slip_target.factor,
                name=inputs.slip_target.signal,
            )
        )
    brake_ranges = []
    if inputs.brake_decel is not None:
        hi = amax * abs(inputs.accel_x.factor) / abs(inputs.brake_decel.factor)
        brake_ranges.append(
            RangeCheck(inputs.brake_decel.index, 0.0, hi, name=inputs.brake_decel.signal)
        )
    if inputs.brake_torque is not None:
        hi = cfg.brake.friction_torque_max_nm + ctl.torque_max_nm
        hi /= abs(inputs.brake_torque.factor)
        brake_ranges.append(
            RangeCheck(inputs.brake_torque.index, 0.0, hi, name=inputs.brake_torque.signal)
        )
    if inputs.brake_slip_target is not None:  # 0: none
        lo = -SLIP_TARGET_MAX / inputs.brake_slip_target.factor
        brake_ranges.append(
            RangeCheck(
                inputs.brake_slip_target.index, lo, 0.0, name=inputs.brake_slip_target.signal
            )
        )
    ranges_of = {
        inputs.accel_x.mc: (
            RangeCheck(inputs.accel_x.index, -amax, amax, name=inputs.accel_x.signal),
        ),
        inputs.driver_torque.mc if inputs.driver_torque is not None else None: tuple(driver_ranges),
        inputs.brake_message: tuple(brake_ranges),
    }
    if inputs.regen_limit is not None:
        ranges_of[inputs.regen_limit.mc] = (
            RangeCheck(inputs.regen_limit.index, 0.0, float("inf"), name=inputs.regen_limit.signal),
        )
    checks: dict[int, RxCheck] = {}
    for mc in rx_messages:
        ranges = ranges_of.get(mc, ())
        rate = profile.spec(mc.name)[1].rate_hz  # else the DBC's cycle time, if any
        checks[mc.frame_id] = RxCheck(
            mc,
            ranges,
            max_delta=svc.max_counter_delta,
            guard=guards[mc.name],
            period_s=1.0 / rate if rate else None,
        )
    return checks
