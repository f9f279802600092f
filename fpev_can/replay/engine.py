"""The replay state machine: recorded frames in, chunk by chunk, per-cycle results out.

Modes:

* ``estimate``: the estimator runs on the recorded sensor frames; the torque it feeds the
  force observer is the recorded TORQUE_CMD (what the live controller sent), or the
  driver's TORQUE_DEMAND when the log has no torque commands. Its stations encode no
  output frames (they would go nowhere): only which frames each cycle sends.
* ``shadow``: the controller runs too and its torque frames are compared, bit for bit,
  with the recorded ones (process replay). Cycle boundaries follow the recording: when a
  recorded TORQUE_CMD shows the live controller ran a cycle the replay has not (a
  deadline cycle), the replay runs it there too; the final zero-torque command the
  service sends on exit is recognised and not compared.

A log the node wrote marks its own frames (``T``, ``Tx``): those are its outputs, every
other frame an input, and its torque frames mark its cycles (no clock). A wall-clock one
is replayed by the node's time rules on the log's times (``ControllerNode._serve``): a
frame's receive time is its log time, a frame logged before the entry it follows was
dropped as stale, a gap of more than the stall gap since the last frame or cycle was a
stall. In an unmarked log, frames on the controller's transmit IDs are its outputs, but
for a torque frame it cannot have sent: a bad CRC, or a counter that does not continue
its own sequence: another node on our ID, an input the live station saw too
(TX_ID_CONFLICT), fed to the replay's station. Recorded and replayed
torque frames are compared by cycle, not by position: each own recorded frame belongs to
the replay cycle it follows in the log (or, for a deadline cycle, the next one). Frames
are taken in file order (the order the live controller read them); out-of-order and
repeated timestamps are counted, not reordered. Only data frames of one channel in the
DBC's frame format are replayed (:mod:`~fpev_can.replay.kinds`).

A setup that emulates a coarser encoder (:class:`~fpev_can.nodes.setup.Setup`'s
``emulate_bits``) runs a second station on the load-side positions reduced to N bits (the
lower bits dropped, as the paper's experiment decimated its 20-bit encoder), with the
cutoff of that resolution, side by side with the full one.

Memory does not grow with the log: :class:`LogReplay` takes :class:`Frames` chunks, keeps
counters and the last few frames it needs across a chunk boundary, and hands each lane's
per-cycle results to its sink (:class:`CycleSink`) every ``flush_cycles`` cycles. The one
look-ahead it needs (is this zero-torque command the log's last?) holds back the frames
from a chunk's last torque command until the next command or the end of the log, at most
``MAX_HOLD_FRAMES`` frames.
"""

from __future__ import annotations

import math
import struct
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Protocol as TypingProtocol

import numpy as np

from fpev_can.canbus.rx import NEVER
from fpev_can.core import MODE_OFF
from fpev_can.errors import ConfigError
from fpev_can.logio.frames import DIR_TX, Frames, ReadReport
from fpev_can.nodes.controller import LOCKSTEP_EPOCH_S, ages_at, stall_gap_s
from fpev_can.nodes.setup import Setup
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.station_io import Frame
from fpev_can.replay.kinds import FrameSelect
from fpev_can.replay.reference import ReferenceSpeed
from fpev_can.replay.shadow import ShadowCompare
from fpev_can.safety import FAULT_BITS, FAULT_NAMES
from fpev_can.vehicles.protocol import Protocol
from fpev_can.vehicles.vehicle_frames import TorqueReading, VehicleFrames


class CycleSink(TypingProtocol):
    """Where a lane's per-cycle results go, a block of cycles at a time."""

    def write(self, block: dict[str, np.ndarray]) -> None: ...


class CycleBuffer:
    """Per-cycle results of one station until :meth:`take`: each cycle's numbers packed as
    one row of raw doubles (one ``struct`` call per cycle; taken by one copy, with no
    Python float per value to keep, convert or free), its mode and fault word in lists."""

    def __init__(self, n: int, reference: bool = False) -> None:
        self.n = n
        self.reference = reference  # the blocks carry speed_ref (the profile binds one)
        #: A row: t, omega, omega_dot, slip and torque (n each), speed, speed_ref.
        self.width = 3 + 4 * n
        self.pack_row = struct.Struct(f"{self.width}d").pack  # native doubles, as numpy's
        self.clear()

    def clear(self) -> None:
        #: One packed row per cycle, joined once by :meth:`take` (a growing bytearray
        #: would copy itself over and over as it grows).
        self.rows: list[bytes] = []
        self.mode: list[int] = []
        self.faults: list[int] = []

    def __len__(self) -> int:
        return len(self.mode)

    def record(
        self, t: float, st: ControllerStation, torque: list[float], speed_ref: float = math.nan
    ) -> None:
        """One cycle; ``speed_ref`` is the car's own speed (NaN: no reference)."""
        out = st.core.out
        row = [t]
        row += out.omega
        row += out.omega_dot
        row += out.slip
        row += torque[: self.n]
        row.append(out.speed_est)
        row.append(speed_ref)
        self.rows.append(self.pack_row(*row))  # (a row of another length: struct.error)
        self.mode.append(st.mode)
        self.faults.append(st.fault_word)

    def take(self, first_cycle: int) -> dict[str, np.ndarray]:
        """The buffered cycles as arrays (per-wheel ones ``[cycles, n]``); empties the buffer."""
        n = self.n
        rows = np.frombuffer(b"".join(self.rows), float).reshape(-1, self.width)
        block = {
            "cycle": np.arange(first_cycle, first_cycle + len(self), dtype=np.int64),
            "t": rows[:, 0].copy(),
        }
        for j, k in enumerate(("omega", "omega_dot", "slip", "torque")):
            block[k] = rows[:, 1 + j * n : 1 + (j + 1) * n].copy()
        block["speed"] = rows[:, -2].copy()
        if self.reference:
            block["speed_ref"] = rows[:, -1].copy()
        block["mode"] = np.asarray(self.mode, np.int16)
        block["faults"] = np.asarray(self.faults, np.int64)
        self.clear()
        return block


class Lane:
    """One station fed from the log, with its label and results."""

    def __init__(
        self, setup: Setup, label: str, sink: CycleSink, encode_outputs: bool = True
    ) -> None:
        self.station = ControllerStation(setup, encode_outputs=encode_outputs)
        proto = setup.protocol
        self.label = label
        self.emulate_bits = setup.emulate_bits
        self.buffer = CycleBuffer(proto.n, proto.inputs.reference_speed is not None)
        self.sink = sink
        self.flushed = 0
        #: (cycle, CAN ID, payload) of replayed torque frames not yet compared
        self.replayed: deque[tuple[int, int, bytes]] = deque()
        self.replayed_count = 0
        self.fault_cycles = 0
        self.faults_by_bit = np.zeros(FAULT_BITS, np.int64)
        self.on_block: Callable[[dict[str, np.ndarray]], None] | None = None
        self.rolling_checked = False  # see LogReplay._start_rolling

    def flush(self) -> None:
        if len(self.buffer):
            count = len(self.buffer)
            block = self.buffer.take(self.flushed)
            faults = block["faults"]
            self.fault_cycles += int(np.count_nonzero(faults))
            self.faults_by_bit += ((faults[:, None] >> np.arange(FAULT_BITS)) & 1).sum(axis=0)
            if self.on_block is not None:
                self.on_block(block)
            self.sink.write(block)
            self.flushed += count


#: A pause of more than this many sender periods between the frames of the cycle's sensor
#: set (or, for a profile without one, of the wheels' messages) is a gap.
GAP_CYCLES = 3
MAX_GAPS = 100  # gaps listed in the summary (all are counted)
#: Frames held back at most while waiting to learn whether a zero-torque command is the
#: log's last (the exit command); beyond it, the command counts as not the last.
MAX_HOLD_FRAMES = 1 << 20
MODES = ("estimate", "shadow")


class LogReplay:
    """Replay one log chunk by chunk: :meth:`feed` each :class:`Frames`, then :meth:`finish`."""

    def __init__(
        self,
        setup: Setup,
        *,
        mode: str = "estimate",
        sinks: Sequence[CycleSink],
        flush_cycles: int = 1 << 13,
        progress: Callable[[int], None] | None = None,
        channel: str | None = None,
    ) -> None:
        cfg, proto = setup.cfg, setup.protocol
        if mode not in MODES:
            raise ValueError(f"unknown replay mode {mode!r} (estimate or shadow)")
        if mode == "shadow" and not proto.outputs.torque_messages:
            raise ConfigError(
                f"{proto.profile_source}: the profile has no torque outputs "
                "(observe only): shadow mode has nothing to compare; replay "
                "it in estimate mode"
            )
        self.cfg, self.proto, self.mode = cfg, proto, mode
        #: The recorded torque frames read as the vehicle's inverters read them.
        self.torque_readings = VehicleFrames(proto).torque_readings
        encode = mode != "estimate"  # estimate mode's stations send nothing: no encoding
        native = setup.native()
        self.lanes = [
            Lane(native, f"{cfg.encoders.load_bits} bit", sinks[0], encode_outputs=encode)
        ]
        if setup is not native:
            fc = setup.station_cfg.estimator.cutoff_hz
            self.lanes.append(
                Lane(
                    setup,
                    f"{setup.emulate_bits} bit (emulated, {fc:g} Hz)",
                    sinks[1],
                    encode_outputs=encode,
                )
            )
        self.flush_cycles = flush_cycles
        self.progress = progress
        self.torque_id = (
            proto.torque_message.frame_id if bool(proto.outputs.torque_messages) else -1
        )
        self._init_reference_and_clock(proto)
        self.tx_ids = np.asarray(proto.tx_ids, np.uint32)
        self.rx_ids = np.asarray(proto.rx_ids + self.extra_rx_ids, np.uint32)
        self.period = cfg.estimator.sample_time_s
        gap_ids = proto.sensor_ids or proto.wheel_ids  # a clocked profile: its wheels' frames
        self.gap_ids = np.asarray(gap_ids, np.uint32)
        self.gap_s = GAP_CYCLES * self.period * max([proto.periods[f] for f in gap_ids] or [1])
        self.shadow = ShadowCompare(proto.outputs.torque_messages, proto.guards)
        self.torque_ids = frozenset(self.shadow.codecs)
        self.select = FrameSelect(proto, channel)
        self.recorded_torque: list[float] | None = None
        self.ids_seen: Counter[int] = Counter()  # 29-bit IDs with bit 32 set
        self.frames_read = 0
        self.used = 0
        self.gaps: list[dict] = []
        self.gap_count = 0
        self.last_sensor_t: float | None = None
        self.t_min: float | None = None
        self.t_max: float | None = None
        self.held: Frames | None = None  # frames from a possible exit command on
        #: The log marks the controller's own frames (T, Tx): set by the first chunk with one
        self.marked = False
        self.wall_clock: bool | None = None  # not lockstep (those start at LOCKSTEP_EPOCH_S)
        self.stall_gap = stall_gap_s(self.period, cfg.service.deadline_s)
        self.last_event = math.nan  # log time of the node's last frame or cycle
        self.done = 0  # frames run through the stations

    def _init_reference_and_clock(self, proto: Protocol) -> None:
        """The car's own speed (profile ``inputs.reference_speed``), compared with the
        estimate; and the clock of a profile without sensors at the cycle rate."""
        self.reference = ReferenceSpeed(proto) if proto.inputs.reference_speed is not None else None
        self.ref_id = self.reference.frame_id if self.reference is not None else -1
        #: the reference goes to the stations too only if it is one of their inputs
        self.ref_is_input = self.ref_id in proto.rx_ids
        self.extra_rx_ids = [self.ref_id] if self.ref_id >= 0 and not self.ref_is_input else []
        if self.reference is not None:
            ref = self.reference
            self.lanes[0].on_block = lambda b: ref.accumulate(b["speed"], b["speed_ref"])
        #: No sensor message at the cycle rate (observe only, a car's 83 Hz wheel
        #: speeds): the cycles run on the log's clock, one per period of log time.
        self.clocked = not proto.sensor_ids
        self.clock_t0: float | None = None
        self.clock_cycles = 0

    # ------------------------------------------------------------------ input
    def feed(self, frames: Frames) -> None:
        """Take the next chunk of the log (file order)."""
        if not len(frames):
            return
        self._count_time(frames)
        if self.wall_clock is None:
            self.wall_clock = not abs(float(frames.t[0]) - LOCKSTEP_EPOCH_S) < 1e-6
        frames = self.select.select(frames)
        self.marked = self.marked or bool(np.any(frames.direction == DIR_TX))
        self._count(frames)
        if self.held is not None:
            frames = Frames.concat([self.held, frames])
            self.held = None
        own_torque = frames.can_id == self.torque_id
        if self.marked:
            own_torque &= frames.direction == DIR_TX
        torque_at = np.flatnonzero(own_torque)
        if len(torque_at) and len(frames) - torque_at[-1] <= MAX_HOLD_FRAMES:
            j = int(torque_at[-1])
            if self._exit_candidate(frames.payload(j)):
                self._run(frames.take(slice(0, j)), last_torque=-1)
                self.held = frames.take(slice(j, None))
                return
        self._run(frames, last_torque=-1)

    def finish(self, report: ReadReport) -> dict:
        """Run what was held back, flush every lane, and return the summary."""
        self.select.check_channel_found()
        if self.held is not None:
            held, self.held = self.held, None
            self._run(held, last_torque=0)
        for lane in self.lanes:
            lane.flush()
        return self._summary(report)

    # ------------------------------------------------------------------ bookkeeping
    def _count_time(self, frames: Frames) -> None:
        """Frames read and the earliest and latest timestamp (a log can go backwards)."""
        self.frames_read += len(frames)
        t = frames.t[~np.isnan(frames.t)]
        if len(t):
            lo, hi = float(t.min()), float(t.max())
            self.t_min = lo if self.t_min is None else min(self.t_min, lo)
            self.t_max = hi if self.t_max is None else max(self.t_max, hi)

    def _count(self, frames: Frames) -> None:
        """Counters over the selected frames: IDs, frames used, gaps."""
        ids = frames.can_id
        keys = ids.astype(np.int64) | (frames.is_extended.astype(np.int64) << 32)
        uniq, counts = np.unique(keys, return_counts=True)
        self.ids_seen.update(dict(zip(uniq.tolist(), counts.tolist(), strict=True)))
        self.used += int(np.count_nonzero(np.isin(ids, self.rx_ids)))
        idx = np.flatnonzero(np.isin(ids, self.gap_ids))
        if not len(idx):
            return
        t = frames.t[idx]
        prev = self.last_sensor_t
        self.last_sensor_t = float(t[-1])
        if prev is not None:
            t = np.concatenate(([prev], t))
            lines = np.concatenate(([0], frames.line[idx]))
        else:
            lines = frames.line[idx]
        dt = np.diff(t)
        where = np.flatnonzero(dt > self.gap_s) + 1
        self.gap_count += len(where)
        for i in where[: max(0, MAX_GAPS - len(self.gaps))].tolist():
            self.gaps.append(
                {"line": int(lines[i]), "t": float(t[i]), "duration_s": float(dt[i - 1])}
            )

    def _exit_candidate(self, data: bytes) -> bool:
        reading = self.torque_readings[self.torque_id]
        return reading.read(data) and _is_exit_command(reading)

    # ------------------------------------------------------------------ the loop
    def _run(self, frames: Frames, last_torque: int) -> None:
        """Feed ``frames`` to the stations; ``last_torque`` is the index of the log's last
        torque command in ``frames`` if it is there, else -1."""
        n = len(frames)
        if not n:
            return
        lanes = self.lanes
        torque_id, torque_ids = self.torque_id, self.torque_ids
        shadow = self.shadow
        marked = self.marked
        on_tx_id = np.isin(frames.can_id, self.tx_ids)
        # own frames: by the log's mark, else by ID (and checksum, counter: own_cycle)
        own = (frames.direction == DIR_TX) if marked else on_tx_id
        # typed lists: the compiled loop indexes them natively (numpy's are Any)
        foreign: list[bool] = (on_tx_id & ~own).tolist()
        is_tx: list[bool] = own.tolist()
        t_list: list[float] = frames.t.tolist()
        id_list: list[int] = frames.can_id.tolist()
        line_list: list[int] = frames.line.tolist()
        payloads: list[bytes] = frames.payloads()
        single = lanes[0] if len(lanes) == 1 else None
        # a log that marks the controller's torque frames has its cycles in it: no clock
        clocked = self.clocked and not (marked and torque_id >= 0)
        ref_id, reference = self.ref_id, self.reference
        progress, step, done = self.progress, max(1, n // 50), self.done
        timed = marked and bool(self.wall_clock)  # the node's time rules: see the module
        last_event, stall_gap = self.last_event, self.stall_gap
        for k in range(n):
            if progress is not None and k % step == 0:
                progress(done + k)
            cid = id_list[k]
            if timed:  # (last_event NaN before the first: no stale frame, no stall)
                t = t_list[k]
                if t < last_event and not is_tx[k]:  # dropped as stale
                    self._drop_stale(cid)
                    continue
                if t - last_event > stall_gap and k != last_torque:  # (not the exit command)
                    self._stalled(t)
                last_event = t
            if is_tx[k]:
                if cid not in torque_ids or self._own_torque(
                    cid, payloads[k], line_list[k], k == last_torque, t_list[k]
                ):
                    continue
            elif foreign[k] and cid in torque_ids:  # received on our torque ID
                shadow.foreign += 1
            if clocked:
                self._tick(t_list[k])
            if cid == ref_id:
                assert reference is not None
                reference.take(payloads[k])
                if not self.ref_is_input:
                    continue
            if single is not None:
                self._on_frame(single, cid, payloads[k], t_list[k])
                continue
            for lane in lanes:
                self._on_frame(lane, cid, payloads[k], t_list[k])
        self.last_event = last_event
        self.done += n
        if progress is not None:
            progress(self.done)
        if self.mode != "estimate":  # keep one recorded frame back: it may be the exit command
            shadow.compare(lanes[0].replayed, keep=1)
        for lane in lanes:
            lane.flush()

    def _drop_stale(self, cid: int) -> None:
        for lane in self.lanes:
            lane.station.drop_stale(cid)

    def _stalled(self, t: float) -> None:
        for lane in self.lanes:
            lane.station.stalled(ages_at(t))

    def _own_torque(self, cid: int, data: bytes, line: int, last: bool, t: float) -> bool:
        """A frame the controller sent on one of its torque IDs: taken as its output
        (True), or, when it is another node's on our ID, left to be fed as an input, as
        it was live (False)."""
        reading = self.torque_readings[cid]
        valid = reading.read(data)
        cycle = self.shadow.own_cycle(
            cid,
            valid,
            reading.counter if valid else None,
            self.lanes[0].station.stats.cycles,
            self.marked,
        )
        if cycle is None:
            return False
        if cid == self.torque_id:
            self._recorded_torque(cycle, line, data, reading if valid else None, last, t)
        else:  # another inverter's frame
            self._other_torque(cycle, cid, data, reading if valid else None, line)
        return True

    def _on_frame(self, lane: Lane, cid: int, data: bytes, t: float) -> None:
        """One frame to a lane's station; a cycle it completes is recorded (by its torque
        frame; for a profile without torque outputs, by the cycle count)."""
        st = lane.station
        before = st.stats.cycles
        out = st.on_frame(cid, data, t if self.marked and self.wall_clock else None)
        if out:
            self._after_cycle(lane, out, t)
        if self.torque_id < 0 and st.stats.cycles != before:
            self._record(lane, t, st.core.out.torque)

    def _after_cycle(self, lane: Lane, out: list[Frame], t: float) -> None:
        self._emit(lane, out, t)
        if self.mode == "estimate" and self.recorded_torque is None:  # the driver's request
            st = lane.station
            st.core.last_torque[:] = [st.inp.driver_torque] * st.n

    def _emit(self, lane: Lane, out: list[Frame], t: float) -> None:
        st = lane.station
        estimate = self.mode == "estimate"
        for cid, data in out:
            if cid in self.torque_ids:
                lane.replayed_count += 1
                if not estimate and lane is self.lanes[0]:
                    lane.replayed.append((st.stats.cycles - 1, cid, data))
            if cid == self.torque_id:
                torque = (
                    self.recorded_torque
                    if estimate and self.recorded_torque is not None
                    else st.core.out.torque
                )
                self._record(lane, t, torque)

    def _recorded_torque(
        self,
        cycle: int,
        line: int,
        data: bytes,
        reading: TorqueReading | None,
        last: bool,
        t: float,
    ) -> None:
        """An own recorded frame of the first torque message, of ``cycle`` (``reading``:
        it read, None if its length or checksum is wrong): run that cycle if the replay
        has not (a deadline cycle, but for the exit command), take its torque."""
        if self.mode != "estimate":
            self.shadow.record(cycle, line, self.torque_id, data)
        exit_cmd = last and reading is not None and _is_exit_command(reading)
        for lane in self.lanes:  # the live controller ran a cycle here: so does the replay
            if lane.station.stats.cycles <= cycle and not exit_cmd:
                self._emit(lane, lane.station.on_deadline(), t)
        if reading is None:  # marked as sent, yet unreadable (an edited log): no torque from it
            return
        recorded = self.recorded_torque
        if recorded is None:
            recorded = self.recorded_torque = [0.0] * self.proto.n
        else:  # the wheels this message does not carry: 0 until another message's frame
            for i in range(len(recorded)):
                recorded[i] = 0.0
        torque = reading.torque
        for j, i in enumerate(reading.wheels):
            recorded[i] = torque[j]
        if self.mode == "estimate":
            self._feed_recorded(recorded)

    def _other_torque(
        self, cycle: int, cid: int, data: bytes, reading: TorqueReading | None, line: int
    ) -> None:
        """An own recorded frame of a torque message other than the first (one per
        inverter): compared in shadow mode; its wheels' torques feed the estimate."""
        if self.mode != "estimate":
            self.shadow.record(cycle, line, cid, data)
        recorded = self.recorded_torque
        if recorded is not None and reading is not None:
            torque = reading.torque
            for j, i in enumerate(reading.wheels):
                recorded[i] = torque[j]
            if self.mode == "estimate":
                self._feed_recorded(recorded)

    def _feed_recorded(self, recorded: list[float]) -> None:
        """The recorded torques into each lane's core, as the torque its estimate uses."""
        for lane in self.lanes:
            last_torque = lane.station.core.last_torque
            for i in range(len(last_torque)):
                last_torque[i] = recorded[i]

    def _record(self, lane: Lane, t: float, torque: list[float]) -> None:
        self._start_rolling(lane)
        # compared from the first cycle on which every wheel has given a reading
        ref = (
            self.reference.value
            if self.reference is not None and lane.rolling_checked
            else math.nan
        )
        lane.buffer.record(t, lane.station, torque, ref)
        if len(lane.buffer) >= self.flush_cycles:
            lane.flush()

    def _tick(self, t: float) -> None:
        """A clocked profile: run every cycle the log's clock has reached by time ``t``."""
        if self.clock_t0 is None:
            self.clock_t0 = t
        period, observe_only = self.period, not self.proto.outputs.torque_messages
        while t - self.clock_t0 >= (self.clock_cycles + 1) * period:
            self.clock_cycles += 1
            tc = self.clock_t0 + self.clock_cycles * period
            for lane in self.lanes:
                out = lane.station.on_deadline()
                if observe_only:  # no torque frame marks the cycle: record each one
                    self._record(lane, tc, lane.station.core.out.torque)
                else:
                    self._after_cycle(lane, out, tc)

    @staticmethod
    def _start_rolling(lane: Lane) -> None:
        """Once every wheel has given a reading: a log that starts with the car moving
        starts the speed estimate at the wheels' speed (the paper's starts from rest)."""
        if lane.rolling_checked:
            return
        st = lane.station
        if all(w.check.age < NEVER for w in st.wheels):
            lane.rolling_checked = True
            st.core.start_rolling()

    # ------------------------------------------------------------------ summary
    def _summary(self, report: ReadReport) -> dict:
        known = set(self.proto.codec.by_id)
        unknown = {
            f"0x{key & 0xFFFFFFFF:08X}" if key >> 32 else f"0x{key:03X}": c
            for key, c in sorted(self.ids_seen.items())
            if key not in known
        }
        st = self.lanes[0].station
        err = st.error_counts()
        duration = (
            (self.t_max - self.t_min) if self.t_min is not None and self.t_max is not None else 0.0
        )
        s = {
            "log": report.path,
            "format": report.fmt,
            "mode": self.mode,
            "lines_read": report.lines_read,
            "frames_read": self.frames_read,
            "frames_used": self.used,
            "unknown_ids": unknown,
            "bad_lines": [
                {"line": b.line, "reason": b.reason, "text": b.text} for b in report.bad_lines
            ],
            "bad_line_count": report.bad_count,
            "bad_by_reason": dict(report.bad_by_reason),
            "crc_errors": err["crc_errors"],
            "dlc_errors": err["dlc_errors"],
            "counter_errors": err["counter_repeated"] + err["counter_jumps"] + err["counter_wrong"],
            "frames_lost_by_counter": err["frames_lost"],
            "out_of_order": report.out_of_order,
            "repeated_timestamps": report.repeated_timestamps,
            "gaps": self.gaps,
            "gap_count": self.gap_count,
            "duration_s": float(duration),
            "cycles": st.stats.cycles,
            "deadline_cycles": st.stats.deadline_cycles,
            "tx_id_conflicts": st.stats.tx_id_conflicts,
            "foreign_torque_frames": self.shadow.foreign,
            "stalls": st.stats.stalls,
            "safe_stop_cycles": st.stats.safe_stop_cycles,
            "degraded_cycles": st.stats.degraded_cycles,
            "fault_cycles": self.lanes[0].fault_cycles,
            "faults_by_bit": {
                FAULT_NAMES.get(b, f"bit{b}"): int(c)
                for b, c in enumerate(self.lanes[0].faults_by_bit.tolist())
                if c
            },
            **self.select.summary(),
        }
        if self.reference is not None:
            s.update(self._reference_summary(s))
        if self.mode == "shadow":
            lane = self.lanes[0]
            s["process_replay"] = self.shadow.finish(
                lane.replayed, lane.replayed_count, lane.station.stats.cycles
            )
        return s

    def _reference_summary(self, s: dict) -> dict:
        """The reference's figures; its checksum and length errors join the totals."""
        assert self.reference is not None
        ref = self.reference.summary()
        if not self.ref_is_input:
            s["crc_errors"] += ref["speed_ref_crc_errors"]
            s["dlc_errors"] += ref["speed_ref_dlc_errors"]
        return ref


def _is_exit_command(reading: TorqueReading) -> bool:
    """The zero-torque command the service sends on exit (when it is the log's last)."""
    return reading.mode == MODE_OFF and not any(reading.torque)
