"""The replay state machine: recorded frames in, chunk by chunk, per-cycle results out.

Modes:

* ``estimate``: the estimator runs on the recorded sensor frames; the torque it feeds the
  force observer is the recorded TORQUE_CMD (what the live controller sent), or the
  driver's TORQUE_DEMAND when the log has no torque commands.
* ``shadow``: the controller runs too and its torque frames are compared, bit for bit,
  with the recorded ones (process replay). Cycle boundaries follow the recording: when a
  recorded TORQUE_CMD shows the live controller ran a cycle the replay has not (a
  deadline cycle), the replay runs it there too; the final zero-torque command the
  service sends on exit is recognised and not compared.

Frames on the controller's own transmit IDs are recorded outputs, never inputs. Frames
are taken in file order (the order the live controller read them); out-of-order and
repeated timestamps are counted, not reordered.

``emulate_bits`` runs a second station on the load-side positions reduced to N bits (the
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

from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Protocol as TypingProtocol

import numpy as np

from fpev_can.canbus.codec import MessageCodec
from fpev_can.config import Config, with_overrides
from fpev_can.core import MODE_OFF
from fpev_can.estimation.differentiator import cutoff_for_bits
from fpev_can.logio.frames import Frames, ReadReport
from fpev_can.nodes.protocol import Protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import FAULT_BITS, FAULT_NAMES

GAP_CYCLES = 3  # a pause of more than this many periods between sensor frames is a gap
MAX_GAPS = 100  # gaps listed in the summary (all are counted)
#: Frames held back at most while waiting to learn whether a zero-torque command is the
#: log's last (the exit command); beyond it, the command counts as not the last.
MAX_HOLD_FRAMES = 1 << 20
MODES = ("estimate", "shadow")


class CycleSink(TypingProtocol):
    """Where a lane's per-cycle results go, a block of cycles at a time."""

    def write(self, block: dict[str, np.ndarray]) -> None: ...


class CycleBuffer:
    """Per-cycle results of one station, in flat lists until :meth:`take`."""

    FIELDS = ("t", "omega", "omega_dot", "slip", "torque", "speed", "mode", "faults")

    def __init__(self, n: int) -> None:
        self.n = n
        self.clear()

    def clear(self) -> None:
        self.t: list[float] = []
        self.omega: list[float] = []
        self.omega_dot: list[float] = []
        self.slip: list[float] = []
        self.torque: list[float] = []
        self.speed: list[float] = []
        self.mode: list[int] = []
        self.faults: list[int] = []

    def __len__(self) -> int:
        return len(self.t)

    def record(self, t: float, st: ControllerStation, torque: list[float]) -> None:
        out = st.core.out
        self.t.append(t)
        self.omega += out.omega
        self.omega_dot += out.omega_dot
        self.slip += out.slip
        self.torque += torque[:self.n]
        self.speed.append(out.speed_est)
        self.mode.append(st.mode)
        self.faults.append(st.fault_word)

    def take(self, first_cycle: int) -> dict[str, np.ndarray]:
        """The buffered cycles as arrays (per-wheel ones ``[cycles, n]``); empties the buffer."""
        n = self.n
        block = {"cycle": np.arange(first_cycle, first_cycle + len(self.t), dtype=np.int64),
                 "t": np.asarray(self.t, float)}
        for k in ("omega", "omega_dot", "slip", "torque"):
            block[k] = np.asarray(getattr(self, k), float).reshape(-1, n)
        block["speed"] = np.asarray(self.speed, float)
        block["mode"] = np.asarray(self.mode, np.int16)
        block["faults"] = np.asarray(self.faults, np.int64)
        self.clear()
        return block


class Lane:
    """One station fed from the log, with its label and results."""

    def __init__(self, cfg: Config, proto: Protocol, label: str, sink: CycleSink,
                 emulate_bits: int | None = None) -> None:
        self.station = ControllerStation(cfg, proto, emulate_load_bits=emulate_bits)
        self.label = label
        self.emulate_bits = emulate_bits
        self.buffer = CycleBuffer(proto.n)
        self.sink = sink
        self.flushed = 0
        self.replayed: deque[bytes] = deque()   # torque payloads not yet compared
        self.replayed_count = 0
        self.fault_cycles = 0
        self.faults_by_bit = np.zeros(FAULT_BITS, np.int64)

    def flush(self) -> None:
        if len(self.buffer):
            count = len(self.buffer)
            block = self.buffer.take(self.flushed)
            faults = block["faults"]
            self.fault_cycles += int(np.count_nonzero(faults))
            self.faults_by_bit += ((faults[:, None] >> np.arange(FAULT_BITS)) & 1).sum(axis=0)
            self.sink.write(block)
            self.flushed += count


class ShadowCompare:
    """Recorded against replayed TORQUE_CMD payloads, in order, as both arrive."""

    def __init__(self, torque: MessageCodec) -> None:
        self.torque = torque
        self.recorded: deque[tuple[int, bytes]] = deque()  # (line, payload)
        self.recorded_count = 0
        self.matched = 0
        self.compared = 0
        self.first: dict | None = None

    def compare(self, replayed: deque[bytes], keep: int = 0) -> None:
        """Compare the pairs both sides have, keeping ``keep`` recorded ones back."""
        rec = self.recorded
        while replayed and len(rec) > keep:
            line, data = rec.popleft()
            mine = replayed.popleft()
            self._pair(line, data, mine)

    def _pair(self, line: int, data: bytes, mine: bytes | None) -> None:
        if mine == data:
            self.matched += 1
        elif self.first is None:
            self.first = {"index": self.compared, "line": line, "recorded": data.hex().upper(),
                          "replayed": mine.hex().upper() if mine is not None else None,
                          "signal": self._first_signal(data, mine)}
        self.compared += 1

    def _first_signal(self, recorded: bytes, replayed: bytes | None) -> str | None:
        """The first TORQUE_CMD payload signal whose value differs, else COUNTER or CRC
        (None: no replayed frame)."""
        if replayed is None:
            return None
        mc = self.torque
        try:
            a, b = mc.decode_dict(recorded), mc.decode_dict(replayed)
        except ValueError:
            return "DLC"
        order = [*mc.payload_names, *(n for n in mc.signal_names if n not in mc.payload_names)]
        return next((name for name in order if a[name] != b[name]), None)

    def finish(self, replayed: deque[bytes], replayed_count: int) -> dict:
        """The comparison; the exit command (one recorded frame more than replayed) aside."""
        recorded = self.recorded_count
        if recorded and recorded == replayed_count + 1 and self.recorded:
            self.recorded.pop()   # the zero-torque command sent on exit has no cycle behind it
            recorded -= 1
        self.compare(replayed)
        while self.recorded:      # recorded frames the replay never produced
            line, data = self.recorded.popleft()
            self._pair(line, data, None)
        return {"recorded": recorded, "replayed": replayed_count, "matched": self.matched,
                "all_matched": bool(recorded) and self.matched == recorded == replayed_count,
                "first_mismatch": self.first}


class LogReplay:
    """Replay one log chunk by chunk: :meth:`feed` each :class:`Frames`, then :meth:`finish`."""

    def __init__(self, cfg: Config, proto: Protocol, *, mode: str = "estimate",
                 sinks: Sequence[CycleSink], emulate_bits: int | None = None,
                 emulate_cutoff_hz: float | None = None, flush_cycles: int = 1 << 13,
                 progress: Callable[[int], None] | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown replay mode {mode!r} (estimate or shadow)")
        self.cfg, self.proto, self.mode = cfg, proto, mode
        self.lanes = [Lane(cfg, proto, f"{cfg.encoders.load_bits} bit", sinks[0])]
        if emulate_bits is not None:
            fc = emulate_cutoff_hz or cutoff_for_bits(emulate_bits, cfg.encoders.load_bits,
                                                      cfg.estimator.cutoff_hz)
            ecfg = with_overrides(cfg, {"estimator.cutoff_hz": fc}, "--emulate-cutoff")
            self.lanes.append(Lane(ecfg, proto, f"{emulate_bits} bit (emulated, {fc:g} Hz)",
                                   sinks[1], emulate_bits))
        self.flush_cycles = flush_cycles
        self.progress = progress
        self.torque_id = proto.torque.frame_id
        self.tx_ids = np.asarray(proto.tx_ids, np.uint32)
        self.rx_ids = np.asarray(proto.rx_ids, np.uint32)
        self.sensor_ids = np.asarray(proto.sensor_ids, np.uint32)
        self.period = cfg.estimator.sample_time_s
        self.shadow = ShadowCompare(proto.torque)
        self.recorded_torque: list[float] | None = None
        self.ids_seen: Counter[int] = Counter()
        self.frames_read = 0
        self.used = 0
        self.gaps: list[dict] = []
        self.gap_count = 0
        self.last_sensor_t: float | None = None
        self.t_first: float | None = None
        self.t_last: float | None = None
        self.held: Frames | None = None   # frames from a possible exit command on
        self.done = 0                     # frames run through the stations

    # ------------------------------------------------------------------ input
    def feed(self, frames: Frames) -> None:
        """Take the next chunk of the log (file order)."""
        if not len(frames):
            return
        self._count(frames)
        if self.held is not None:
            frames = Frames.concat([self.held, frames])
            self.held = None
        torque_at = np.flatnonzero(frames.can_id == self.torque_id)
        if len(torque_at) and len(frames) - torque_at[-1] <= MAX_HOLD_FRAMES:
            j = int(torque_at[-1])
            if self._exit_candidate(frames.payload(j)):
                self._run(frames.take(slice(0, j)), last_torque=-1)
                self.held = frames.take(slice(j, None))
                return
        self._run(frames, last_torque=-1)

    def finish(self, report: ReadReport) -> dict:
        """Run what was held back, flush every lane, and return the summary."""
        if self.held is not None:
            held, self.held = self.held, None
            self._run(held, last_torque=0)
        for lane in self.lanes:
            lane.flush()
        return self._summary(report)

    # ------------------------------------------------------------------ bookkeeping
    def _count(self, frames: Frames) -> None:
        """Counters over every frame read: IDs, frames used, gaps, first and last time."""
        ids = frames.can_id
        self.frames_read += len(frames)
        uniq, counts = np.unique(ids, return_counts=True)
        self.ids_seen.update(dict(zip(uniq.tolist(), counts.tolist(), strict=False)))
        self.used += int(np.count_nonzero(np.isin(ids, self.rx_ids)))
        if self.t_first is None:
            self.t_first = float(frames.t[0])
        self.t_last = float(frames.t[-1])
        idx = np.flatnonzero(np.isin(ids, self.sensor_ids))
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
        where = np.flatnonzero(dt > GAP_CYCLES * self.period) + 1
        self.gap_count += len(where)
        for i in where[: max(0, MAX_GAPS - len(self.gaps))].tolist():
            self.gaps.append({"line": int(lines[i]), "t": float(t[i]),
                              "duration_s": float(dt[i - 1])})

    def _exit_candidate(self, data: bytes) -> bool:
        p = self.proto
        dec = p.decode_torque(data) if len(data) == p.torque.length else None
        return _is_exit_command(dec)

    # ------------------------------------------------------------------ the loop
    def _run(self, frames: Frames, last_torque: int) -> None:
        """Feed ``frames`` to the stations; ``last_torque`` is the index of the log's last
        torque command in ``frames`` if it is there, else -1."""
        n = len(frames)
        if not n:
            return
        proto, lanes, torque_id = self.proto, self.lanes, self.torque_id
        shadow = self.shadow
        estimate = self.mode == "estimate"
        is_tx = np.isin(frames.can_id, self.tx_ids).tolist()
        t_list = frames.t.tolist()
        id_list = frames.can_id.tolist()
        line_list = frames.line
        payloads = frames.payloads()
        stations = [lane.station for lane in lanes]
        single = lanes[0] if len(lanes) == 1 else None
        progress, step, done = self.progress, max(1, n // 50), self.done
        for k in range(n):
            if progress is not None and k % step == 0:
                progress(done + k)
            cid = id_list[k]
            if is_tx[k]:
                if cid == torque_id:
                    data = payloads[k]
                    shadow.recorded_count += 1
                    if not estimate:
                        shadow.recorded.append((int(line_list[k]), data))
                    dec = proto.decode_torque(data) if len(data) == proto.torque.length \
                        else None
                    exit_cmd = k == last_torque and _is_exit_command(dec)
                    for lane in lanes:  # the live controller ran a cycle here: so does the replay
                        if lane.station.stats.cycles < shadow.recorded_count and not exit_cmd:
                            self._emit(lane, lane.station.on_deadline(), t_list[k])
                    if dec is not None:
                        self.recorded_torque = dec[0]
                        if estimate:
                            for st in stations:
                                st.core.last_torque[:] = self.recorded_torque[:proto.n]
                continue
            if single is not None:
                out = single.station.on_frame(cid, payloads[k])
                if out:
                    self._after_cycle(single, out, t_list[k])
                continue
            for lane in lanes:
                out = lane.station.on_frame(cid, payloads[k])
                if out:
                    self._after_cycle(lane, out, t_list[k])
        self.done += n
        if progress is not None:
            progress(self.done)
        if not estimate:  # keep one recorded frame back: it may be the exit command
            shadow.compare(lanes[0].replayed, keep=1)
        for lane in lanes:
            lane.flush()

    def _after_cycle(self, lane: Lane, out, t: float) -> None:
        self._emit(lane, out, t)
        if self.mode == "estimate" and self.recorded_torque is None:  # the driver's request
            st = lane.station
            st.core.last_torque[:] = [st.inp.driver_torque] * st.n

    def _emit(self, lane: Lane, out, t: float) -> None:
        st = lane.station
        estimate = self.mode == "estimate"
        for cid, data in out:
            if cid == self.torque_id:
                lane.replayed_count += 1
                if not estimate and lane is self.lanes[0]:
                    lane.replayed.append(data)
                torque = (self.recorded_torque if estimate and self.recorded_torque is not None
                          else st.core.out.torque)
                lane.buffer.record(t, st, torque)
                if len(lane.buffer) >= self.flush_cycles:
                    lane.flush()

    # ------------------------------------------------------------------ summary
    def _summary(self, report: ReadReport) -> dict:
        known = set(self.proto.codec.by_id)
        unknown = {f"0x{cid:03X}": c for cid, c in sorted(self.ids_seen.items())
                   if cid not in known}
        st = self.lanes[0].station
        err = st.error_counts()
        duration = (self.t_last - self.t_first) \
            if self.t_first is not None and self.t_last is not None else 0.0
        s = {
            "log": report.path, "format": report.fmt, "mode": self.mode,
            "lines_read": report.lines_read, "frames_read": self.frames_read,
            "frames_used": self.used, "unknown_ids": unknown,
            "bad_lines": [{"line": b.line, "reason": b.reason, "text": b.text}
                          for b in report.bad_lines],
            "bad_line_count": report.bad_count, "bad_by_reason": dict(report.bad_by_reason),
            "crc_errors": err["crc_errors"], "dlc_errors": err["dlc_errors"],
            "counter_errors": err["counter_repeated"] + err["counter_jumps"]
            + err["counter_wrong"],
            "frames_lost_by_counter": err["frames_lost"],
            "out_of_order": report.out_of_order, "repeated_timestamps": report.repeated_timestamps,
            "gaps": self.gaps, "gap_count": self.gap_count, "duration_s": float(duration),
            "cycles": st.stats.cycles, "deadline_cycles": st.stats.deadline_cycles,
            "tx_id_conflicts": st.stats.tx_id_conflicts,
            "safe_stop_cycles": st.stats.safe_stop_cycles,
            "degraded_cycles": st.stats.degraded_cycles,
            "fault_cycles": self.lanes[0].fault_cycles,
            "faults_by_bit": {FAULT_NAMES.get(b, f"bit{b}"): int(c)
                              for b, c in enumerate(self.lanes[0].faults_by_bit.tolist()) if c},
        }
        if self.mode == "shadow":
            lane = self.lanes[0]
            s["process_replay"] = self.shadow.finish(lane.replayed, lane.replayed_count)
        return s


def _is_exit_command(dec) -> bool:
    """The zero-torque command the service sends on exit (when it is the log's last)."""
    return dec is not None and dec[1] == MODE_OFF and not any(dec[0])
