"""The controller service: reads the bus itself, runs the station, sends its frames.

The loop calls ``bus.recv`` directly (no Notifier thread: behind a busy interpreter a
listener thread delays frames by milliseconds). A cycle starts with the first sensor
frame; it runs when the set is complete or at ``deadline_s`` after that first frame,
and when no frame at all arrives a timer cycle runs every period, so lost sensors are
detected in cycles. On exit (SIGINT/SIGTERM set ``stop``) a zero-torque command is sent.

Bus faults (error frames, send failures, interface down) raise BUS_ERROR: torque goes
to zero, the bus is reopened with exponential back-off, and torque returns only after
the sensors have been valid for ``recovery_cycles``.
"""

from __future__ import annotations

import array
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

import can
import numpy as np

from fpev_can.core import MODE_OFF
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import BUS_ERROR

log = logging.getLogger("fpev_can.controller")

BusFactory = Callable[[], can.BusABC]


@dataclass
class ControllerSummary:
    cycles: int
    frames_rx: int
    frames_tx: int
    deadline_misses: int
    crc_errors: int
    counter_errors: int
    dlc_errors: int
    unknown_frames: int
    tx_id_conflicts: int
    bus_errors: int
    reconnects: int
    latency_us: dict[str, float]
    fault_word: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class ControllerNode:
    """Shell around a :class:`ControllerStation` on a python-can bus."""

    def __init__(self, station: ControllerStation, bus: can.BusABC, *, lockstep: bool,
                 bus_factory: BusFactory | None = None, log_writer=None,
                 on_cycle: Callable[[ControllerStation], None] | None = None,
                 channel_name: str = "can0") -> None:
        self.station = station
        self.bus = bus
        self.bus_factory = bus_factory
        self.lockstep = lockstep
        svc = station.cfg.service
        self.period = station.cfg.estimator.sample_time_s
        self.deadline_s = svc.lockstep_deadline_s if lockstep else svc.deadline_s
        self.log_writer = log_writer
        self.on_cycle = on_cycle
        self.latency = array.array("d")
        self.bus_errors = 0
        self.reconnects = 0
        self.stop = threading.Event()
        self.channel_name = channel_name

    # ------------------------------------------------------------------ loop
    def run(self, duration_s: float | None = None) -> ControllerSummary:
        """Serve until ``stop`` is set (or ``duration_s`` passed); return the summary."""
        st, clock = self.station, time.perf_counter
        required = st.required
        end = clock() + duration_s if duration_s else float("inf")
        cycle_deadline = float("inf")
        timer = float("inf") if self.lockstep else clock() + self.period + self.deadline_s
        writer = self.log_writer
        while not self.stop.is_set():
            now = clock()
            if now >= end:
                break
            wake = min(cycle_deadline, timer, end, now + 0.05)
            try:
                msg = self.bus.recv(timeout=max(0.0, wake - now))
            except (can.CanError, OSError, ValueError) as exc:
                self._bus_fault(f"receive failed: {exc}")
                continue
            now = clock()
            frames = None
            if msg is None:
                if now >= cycle_deadline or now >= timer:
                    frames = st.on_deadline()
            elif msg.is_error_frame:
                self.bus_errors += 1
                st.raised |= 1 << BUS_ERROR
                log.warning("error frame on the bus (0x%X)", msg.arbitration_id)
            else:
                if writer is not None:
                    writer.write(msg.timestamp or time.time(), msg.arbitration_id,
                                 bytes(msg.data), msg.is_extended_id)
                if not st.pending and msg.arbitration_id in required:
                    cycle_deadline = now + self.deadline_s
                frames = st.on_frame(msg.arbitration_id, bytes(msg.data))
            if frames:
                self._send(frames)
                self.latency.append((clock() - now) * 1e6)
                cycle_deadline = now + self.deadline_s if st.pending else float("inf")
                if not self.lockstep:
                    timer = now + self.period + self.deadline_s
                if self.on_cycle is not None:
                    self.on_cycle(st)
        self._send_zero_torque()
        return self.summary()

    def _send(self, frames) -> None:
        writer = self.log_writer
        for can_id, data in frames:
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
            try:
                self.bus.send(msg, timeout=0.01)
            except (can.CanError, OSError, ValueError) as exc:
                self._bus_fault(f"send of 0x{can_id:03X} failed: {exc}")
                return
            if writer is not None:
                writer.write(time.time(), can_id, data)

    def _send_zero_torque(self) -> None:
        st = self.station
        data = st.proto.encode_torque([0.0] * st.n, MODE_OFF, st.tx_counter)
        st.tx_counter = (st.tx_counter + 1) & 0xF
        try:
            self._send([(st.proto.torque.frame_id, data)])
            log.info("sent zero torque on exit")
        except Exception as exc:  # the bus may be gone: nothing more can be done
            log.error("could not send zero torque on exit: %s", exc)

    def _bus_fault(self, what: str) -> None:
        """Log, mark BUS_ERROR, reopen the bus with exponential back-off."""
        self.bus_errors += 1
        self.station.raised |= 1 << BUS_ERROR
        log.error("CAN bus fault: %s", what)
        if self.bus_factory is None:
            time.sleep(0.01)
            return
        delay = 0.05
        while not self.stop.is_set():
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001 - a broken bus may fail to close
                pass
            try:
                self.bus = self.bus_factory()
                self.reconnects += 1
                log.warning("CAN bus reopened after fault (reconnect %d)", self.reconnects)
                return
            except Exception as exc:  # noqa: BLE001
                log.error("reopening the CAN bus failed: %s; retry in %.2f s", exc, delay)
                self.stop.wait(delay)
                delay = min(2.0, delay * 2)

    # ------------------------------------------------------------------ report
    def summary(self) -> ControllerSummary:
        st = self.station
        err = st.error_counts()
        lat = np.frombuffer(self.latency, dtype=float) if len(self.latency) else np.zeros(1)
        pct = {f"p{q:g}".replace(".", ""): float(np.percentile(lat, q))
               for q in (50, 99, 99.9)}
        pct["max"] = float(lat.max())
        return ControllerSummary(
            cycles=st.stats.cycles, frames_rx=st.stats.frames_rx, frames_tx=st.stats.frames_tx,
            deadline_misses=st.stats.deadline_cycles, crc_errors=err["crc_errors"],
            counter_errors=err["counter_repeated"] + err["counter_jumps"],
            dlc_errors=err["dlc_errors"], unknown_frames=st.stats.unknown_frames,
            tx_id_conflicts=st.stats.tx_id_conflicts, bus_errors=self.bus_errors,
            reconnects=self.reconnects, latency_us=pct, fault_word=st.fault_word)
