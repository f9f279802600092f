"""The braking inputs of a :class:`~fpev_can.nodes.station.ControllerStation` (the brake
request and its loss, the battery's regenerative limit) and its output side: the
schedule, encoding and byte-level checks of the torque, friction brake and status
frames (each message at its own rate, with its own counter)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from fpev_can.canbus.rx import RxCheck
from fpev_can.canbus.tx_check import FrictionOutputCheck
from fpev_can.config import Config
from fpev_can.core import MODE_SAFE_STOP, ControllerCore, CycleInput
from fpev_can.safety import DRIVER_LOST
from fpev_can.vehicles.integrity import COUNTER_WRAP
from fpev_can.vehicles.protocol import Protocol, friction_check

Frame = tuple[int, bytes]
log = logging.getLogger("fpev_can.station")


@dataclass
class StationStats:
    cycles: int = 0
    frames_rx: int = 0
    frames_tx: int = 0
    deadline_cycles: int = 0
    tx_id_conflicts: int = 0
    unknown_frames: int = 0
    safe_stop_cycles: int = 0
    degraded_cycles: int = 0
    stalls: int = 0
    #: Torque frames the output check refused (not sent).
    frames_refused: int = 0


class StationIO:
    """The braking inputs and the output frames; the station is one."""

    proto: Protocol
    n: int
    inp: CycleInput
    core: ControllerCore
    checks: dict[int, RxCheck]
    timeouts: dict[int, int]
    driver_timeout: int
    status_every: int
    friction_check: FrictionOutputCheck
    output_refused: str | None
    stats: StationStats

    def _init_brake_inputs(self, p: Protocol) -> None:
        """The brake request's and the regenerative limit's checks (None: not bound).
        A brake request is lost only once one has arrived (:meth:`_take_brake`)."""
        self.brake_check = (
            self.checks[p.inputs.brake_message.frame_id]
            if p.inputs.brake_message is not None
            else None
        )
        self.regen_check = (
            self.checks[p.inputs.regen_limit.mc.frame_id]
            if p.inputs.regen_limit is not None
            else None
        )
        #: Lost when a frame is driver_timeout_s late (in cycles after the last).
        self.brake_timeout = (
            p.periods[p.inputs.brake_message.frame_id] - 1 + self.driver_timeout
            if p.inputs.brake_message is not None
            else 0
        )
        #: A valid brake request has arrived since the start.
        self.brake_seen = False
        if self.regen_check is not None:
            self.inp.regen_limit = 0.0  # none received yet: the friction brake takes it all

    def _take_brake(self, raised: int) -> int:
        """The brake request into the core's input. Lost (a frame driver_timeout_s late,
        once one has arrived; none yet: no request): DRIVER_LOST, so safe stop (no motor
        torque), with the last valid request held, which the core gives the friction
        brake unmodulated."""
        inp, p, chk = self.inp, self.proto, self.brake_check
        assert chk is not None
        if chk.age == 0:
            v = chk.values
            self.brake_seen = True
            if p.inputs.brake_decel is not None:
                inp.brake_decel = v[p.inputs.brake_decel.index] * p.inputs.brake_decel.factor
            if p.inputs.brake_torque is not None:
                inp.brake_torque = v[p.inputs.brake_torque.index] * p.inputs.brake_torque.factor
            if p.inputs.brake_slip_target is not None:
                inp.brake_slip_target = (
                    v[p.inputs.brake_slip_target.index] * p.inputs.brake_slip_target.factor
                )
        elif chk.age > self.brake_timeout and self.brake_seen:
            raised |= 1 << DRIVER_LOST
        return raised

    def _take_regen(self) -> None:
        """The battery's regenerative limit; lost (Nt of its periods) or none yet: 0."""
        reg, b = self.regen_check, self.proto.inputs.regen_limit
        assert reg is not None and b is not None
        if reg.age == 0:
            self.inp.regen_limit = reg.values[b.index] * b.factor
        elif reg.age > self.timeouts[b.mc.frame_id]:
            self.inp.regen_limit = 0.0  # lost: no regeneration, the friction brake takes it

    def _init_outputs(self, protocol: Protocol, encode: bool, cfg: Config) -> None:
        """The output side. ``encode`` False (estimate replay, whose outputs go nowhere):
        each cycle returns its frames' IDs with empty payloads, the same frames in the
        same order, none encoded."""
        ts = cfg.estimator.sample_time_s
        self.status_every = max(1, int(round(cfg.service.status_period_s / ts)))
        self.encode_outputs = encode
        self.unencoded_torque: list[Frame] = [
            (m.frame_id, b"") for m in protocol.outputs.torque_messages
        ]
        self.tx_counter = 0
        self.status_counter = 0
        self.status_periods = 0  # status periods so far
        periods = protocol.periods
        #: Per report message: status periods between its frames (its period in whole
        #: status periods, at least one), its own counter.
        self.report_every = {
            m.frame_id: max(1, round(periods[m.frame_id] / self.status_every))
            for m in protocol.outputs.report_messages
        }
        self.report_counters = dict.fromkeys(self.report_every, 0)
        #: Per friction message: control cycles between its frames, its own counter.
        self.friction_every = {
            m.frame_id: periods[m.frame_id] for m in protocol.outputs.friction_messages
        }
        self.friction_counters = dict.fromkeys(self.friction_every, 0)
        self.friction_check = friction_check(protocol)
        #: Why the output check refused a torque frame (None: never): safe stop from then on.
        self.output_refused: str | None = None

    def _friction_frames(self, friction: list[float], request: float, cycle: int) -> list[Frame]:
        """The friction brake frames due in ``cycle`` (each message at its rate), checked
        on their bytes (a frame that fails is not sent, the station goes to safe stop)."""
        every, counters = self.friction_every, self.friction_counters
        due = {fid: c for fid, c in counters.items() if cycle % every[fid] == 0}
        if not due:
            return []
        for fid, c in due.items():
            counters[fid] = (c + 1) & COUNTER_WRAP
        if not self.encode_outputs:
            return [(fid, b"") for fid in due]
        frames = self.proto.friction_frames(friction, due)
        refused = self.friction_check.check(frames, request)
        if refused is None:
            return frames
        if self.output_refused is None:
            log.error("output check: %s: friction frame not sent; safe stop until restart", refused)
            self.output_refused = refused
        self.stats.frames_refused += 1
        return []

    def _report_frames(self, mode: int, fault_word: int) -> list[Frame]:
        """The status frames due this status period (each message at its rate, with its
        own counter)."""
        k = self.status_periods
        self.status_periods += 1
        self.status_counter = (self.status_counter + 1) & COUNTER_WRAP
        every, counters = self.report_every, self.report_counters
        due = {fid: c for fid, c in counters.items() if k % every[fid] == 0}
        for fid, c in due.items():
            counters[fid] = (c + 1) & COUNTER_WRAP
        if not self.encode_outputs:
            return [(fid, b"") for fid in due]
        out = self.core.out
        status = {
            "slip_target": out.slip_target,
            "target_source": [float(v) for v in out.target_source],
            "peak_slip": out.peak_slip,
            "peak_mu": out.peak_mu,
        }
        return self.proto.report_frames(
            out.speed_est,
            mode,
            fault_word,
            self.stats.deadline_cycles,
            out.slip,
            0,
            wheel_status=status,
            due=due,
        )

    def _refuse_output(self, reason: str) -> list[Frame]:
        """A torque frame failed the output check: it is not sent, and the station stays
        in safe stop until it is restarted; zero-torque frames go instead if they pass."""
        if self.output_refused is None:
            log.error("output check: %s: torque frame not sent; safe stop until restart", reason)
            self.output_refused = reason
        self.stats.frames_refused += 1
        p = self.proto
        zero = p.torque_frames([0.0] * self.n, MODE_SAFE_STOP, self.tx_counter)
        return zero if p.output_check.check(zero, 0.0, True) is None else []
