"""Offline replay of recorded CAN traffic through the same station code as live.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fpev_can.config import Config, with_overrides
from fpev_can.core import MODE_OFF
from fpev_can.logio.frames import Frames, ReadReport
from fpev_can.nodes.protocol import WHEELS, Protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.studies.paper import CUTOFF_HZ

GAP_CYCLES = 3  # a pause of more than this many periods between sensor frames is a gap


def emulated_cutoff(bits: int, native_bits: int, native_cutoff_hz: float) -> float:
    """The paper's cutoff for ``bits`` if it has one, else fc scaled as 2^(n/2)."""
    if bits in CUTOFF_HZ:
        return CUTOFF_HZ[bits]
    return native_cutoff_hz * 2.0 ** ((bits - native_bits) / 2.0)


@dataclass
class Series:
    """Per-cycle results of one station."""

    label: str
    t: list[float] = field(default_factory=list)
    omega: list[list[float]] = field(default_factory=list)
    omega_dot: list[list[float]] = field(default_factory=list)
    slip: list[list[float]] = field(default_factory=list)
    torque: list[list[float]] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    faults: list[int] = field(default_factory=list)

    def record(self, t: float, st: ControllerStation, torque: list[float]) -> None:
        out = st.core.out
        self.t.append(t)
        self.omega.append(list(out.omega))
        self.omega_dot.append(list(out.omega_dot))
        self.slip.append(list(out.slip))
        self.torque.append(list(torque))
        self.speed.append(out.speed_est)
        self.mode.append(st.mode)
        self.faults.append(st.fault_word)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k), dtype=float)
                for k in ("t", "omega", "omega_dot", "slip", "torque", "speed", "mode",
                          "faults")}


@dataclass
class ReplayResult:
    summary: dict
    series: list[Series]


class _Lane:
    """One station fed from the log, with its torque source and results."""

    def __init__(self, cfg: Config, proto: Protocol, label: str,
                 emulate_bits: int | None = None) -> None:
        self.station = ControllerStation(cfg, proto, emulate_load_bits=emulate_bits)
        self.series = Series(label)
        self.replayed_torque: list[bytes] = []


def replay_frames(frames: Frames, report: ReadReport, cfg: Config, proto: Protocol, *,
                  mode: str = "estimate", emulate_bits: int | None = None,
                  emulate_cutoff_hz: float | None = None,
                  progress: Callable[[int], None] | None = None) -> ReplayResult:
    """Replay ``frames`` (file order); see the module docstring for the modes."""
    if mode not in ("estimate", "shadow"):
        raise ValueError(f"unknown replay mode {mode!r} (estimate or shadow)")
    lanes = [_Lane(cfg, proto, f"{cfg.encoders.load_bits} bit")]
    if emulate_bits is not None:
        fc = emulate_cutoff_hz or emulated_cutoff(emulate_bits, cfg.encoders.load_bits,
                                                  cfg.estimator.cutoff_hz)
        ecfg = with_overrides(cfg, {"estimator.cutoff_hz": fc}, "--emulate-cutoff")
        lanes.append(_Lane(ecfg, proto, f"{emulate_bits} bit (emulated, {fc:g} Hz)",
                           emulate_bits))
    torque_id = proto.torque.frame_id
    id_arr = frames.can_id
    n = len(frames)
    # Per-frame bookkeeping done up front with numpy; the loop only feeds the stations.
    is_tx = np.isin(id_arr, proto.tx_ids)
    used = int(np.count_nonzero(np.isin(id_arr, proto.rx_ids)))
    ids, counts = np.unique(id_arr, return_counts=True)
    ids_seen = dict(zip(ids.tolist(), counts.tolist()))
    gaps = _gaps(frames, np.isin(id_arr, proto.sensor_ids), cfg.estimator.sample_time_s)
    last_torque_k = int(np.flatnonzero(id_arr == torque_id)[-1]) if torque_id in ids_seen \
        else -1
    recorded: list[tuple[int, bytes]] = []   # (index in frames, payload)
    estimate = mode == "estimate"
    recorded_torque: list[float] | None = None
    t_list = frames.t.tolist()
    id_list = id_arr.tolist()
    tx_list = is_tx.tolist()
    payloads = frames.payloads()
    stations = [lane.station for lane in lanes]
    single = stations[0] if len(stations) == 1 else None
    step = max(1, n // 200)
    for k in range(n):
        if progress is not None and k % step == 0:
            progress(k)
        cid = id_list[k]
        if tx_list[k]:
            if cid == torque_id:
                data = payloads[k]
                recorded.append((k, data))
                dec = proto.decode_torque(data) if len(data) == proto.torque.length else None
                exit_cmd = k == last_torque_k and _is_exit_command(dec)
                for lane in lanes:  # the live controller ran a cycle here: so does the replay
                    if lane.station.stats.cycles < len(recorded) and not exit_cmd:
                        _emit(lane, lane.station.on_deadline(), t_list[k], torque_id,
                              recorded_torque, estimate)
                if dec is not None:
                    recorded_torque = dec[0]
                    if estimate:
                        for st in stations:
                            st.core.last_torque[:] = recorded_torque[:proto.n]
            continue
        if single is not None:
            out = single.on_frame(cid, payloads[k])
            if out:
                _after_cycle(lanes[0], out, t_list[k], torque_id, recorded_torque, estimate)
            continue
        for lane in lanes:
            out = lane.station.on_frame(cid, payloads[k])
            if out:
                _after_cycle(lane, out, t_list[k], torque_id, recorded_torque, estimate)
    summary = _summary(frames, report, lanes, proto, used, ids_seen, gaps, recorded, mode)
    return ReplayResult(summary, [lane.series for lane in lanes])


def _is_exit_command(dec) -> bool:
    """The zero-torque command the service sends on exit (when it is the log's last)."""
    return dec is not None and dec[1] == MODE_OFF and not any(dec[0])


def _gaps(frames: Frames, sensor: np.ndarray, period: float) -> list[dict]:
    """Pauses of more than GAP_CYCLES periods between consecutive sensor frames."""
    idx = np.flatnonzero(sensor)
    if len(idx) < 2:
        return []
    t = frames.t[idx]
    dt = np.diff(t)
    where = np.flatnonzero(dt > GAP_CYCLES * period) + 1
    return [{"line": int(frames.line[idx[i]]), "t": float(t[i]), "duration_s": float(dt[i - 1])}
            for i in where]


def _after_cycle(lane: _Lane, out, t: float, torque_id: int, recorded_torque,
                 estimate: bool) -> None:
    _emit(lane, out, t, torque_id, recorded_torque, estimate)
    if estimate and recorded_torque is None:  # no recorded command: the driver's request
        st = lane.station
        st.core.last_torque[:] = [st.inp.driver_torque] * st.n


def _emit(lane: _Lane, out, t: float, torque_id: int, recorded_torque, estimate: bool) -> None:
    st = lane.station
    for cid, data in out:
        if cid == torque_id:
            lane.replayed_torque.append(data)
            torque = (recorded_torque if estimate and recorded_torque is not None
                      else st.core.out.torque)
            lane.series.record(t, st, torque[:st.n])


def _summary(frames: Frames, report: ReadReport, lanes: list[_Lane], proto: Protocol, used: int,
             ids_seen: dict[int, int], gaps: list[dict], recorded, mode: str) -> dict:
    known = set(proto.codec.by_id)
    unknown = {f"0x{cid:03X}": c for cid, c in sorted(ids_seen.items()) if cid not in known}
    gaps_total = len(gaps)
    st = lanes[0].station
    err = st.error_counts()
    t = frames.t
    duration = float(t[-1] - t[0]) if len(t) else 0.0  # file order: robust to a stray stamp
    s = {
        "log": report.path, "format": report.fmt, "mode": mode,
        "lines_read": report.lines_read, "frames_read": len(frames), "frames_used": used,
        "unknown_ids": unknown,
        "bad_lines": [{"line": b.line, "reason": b.reason, "text": b.text}
                      for b in report.bad_lines],
        "bad_line_count": report.bad_count, "bad_by_reason": dict(report.bad_by_reason),
        "crc_errors": err["crc_errors"], "dlc_errors": err["dlc_errors"],
        "counter_errors": err["counter_repeated"] + err["counter_jumps"] + err["counter_wrong"],
        "frames_lost_by_counter": err["frames_lost"],
        "out_of_order": report.out_of_order, "repeated_timestamps": report.repeated_timestamps,
        "gaps": gaps[:100], "gap_count": gaps_total, "duration_s": duration,
        "cycles": st.stats.cycles, "deadline_cycles": st.stats.deadline_cycles,
        "tx_id_conflicts": st.stats.tx_id_conflicts,
    }
    if mode == "shadow":
        s["process_replay"] = _compare(recorded, lanes[0].replayed_torque, frames)
    return s


def _compare(recorded, replayed: list[bytes], frames: Frames) -> dict:
    """Recorded against replayed TORQUE_CMD payloads, in order (the exit command aside)."""
    rec = list(recorded)
    if rec and len(rec) == len(replayed) + 1:
        rec = rec[:-1]  # the zero-torque command sent on exit has no cycle behind it
    matched, first = 0, None
    for i, (k, data) in enumerate(rec):
        mine = replayed[i] if i < len(replayed) else None
        if mine == data:
            matched += 1
        elif first is None:
            first = {"index": i, "line": int(frames.line[k]), "recorded": data.hex().upper(),
                     "replayed": mine.hex().upper() if mine is not None else None}
    return {"recorded": len(rec), "replayed": len(replayed), "matched": matched,
            "all_matched": bool(rec) and matched == len(rec) == len(replayed),
            "first_mismatch": first}


def write_csv(path, series: Series) -> None:
    """One row per cycle: log time, cycle; per wheel w, w_dot, slip, torque; speed; faults."""
    a = series.arrays()
    n = a["omega"].shape[1] if a["omega"].ndim == 2 else 0
    header = ["t", "cycle"]
    for w in WHEELS[:n]:
        header += [f"omega_{w}", f"omega_dot_{w}", f"slip_{w}", f"torque_{w}"]
    header += ["speed_est", "mode", "faults"]
    cols = [a["t"], np.arange(len(a["t"]))]
    for i in range(n):
        cols += [a["omega"][:, i], a["omega_dot"][:, i], a["slip"][:, i], a["torque"][:, i]]
    cols += [a["speed"], a["mode"], a["faults"]]
    table = np.column_stack(cols) if len(a["t"]) else np.zeros((0, len(header)))
    fmt = ["%.6f", "%d"] + ["%.6g"] * (len(header) - 4) + ["%d", "%d"]
    np.savetxt(path, table, delimiter=",", header=",".join(header), comments="", fmt=fmt)

