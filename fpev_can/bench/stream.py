"""The benchmarks' input: one cached log of the lockstep closed loop, cut into cycles."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from fpev_can.config import to_dict
from fpev_can.core import CycleInput
from fpev_can.nodes.setup import Setup

log = logging.getLogger(__name__)

Frame = tuple[int, bytes]


def stream_log(
    setup: Setup,
    cycles: int,
    *,
    cache_dir: Path | None = None,
    use_cache: bool = True,
) -> tuple[Path, bool]:
    """A candump -L log of ``cycles`` lockstep closed-loop cycles; (path, taken from cache).

    The log is the controller's view of the virtual bus (sensor and driver frames in,
    torque and status frames out), written by :func:`run_lockstep_loop`. It is cached
    under ``cache_dir`` (default: ``$TMPDIR/fpev-can-bench``) by a hash of configuration,
    DBC and cycle count.
    """
    from fpev_can import __version__
    from fpev_can.sim.lockstep import run_lockstep_loop

    cfg, proto = setup.cfg, setup.protocol
    cache_dir = cache_dir or Path(tempfile.gettempdir()) / "fpev-can-bench"
    cache_dir.mkdir(parents=True, exist_ok=True)
    h = hashlib.sha256()
    h.update(json.dumps(to_dict(cfg), sort_keys=True, default=str).encode())
    h.update(
        repr(sorted((m.frame_id, m.name, tuple(m.signal_names)) for m in proto.codec)).encode()
    )
    h.update(f"{cycles}:{__version__}".encode())
    path = cache_dir / f"stream-{cfg.name}-{cycles}-{h.hexdigest()[:12]}.log"
    if use_cache and path.exists() and path.stat().st_size > 0:
        return path, True
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")  # keeps .log
    t0 = time.perf_counter()
    res = run_lockstep_loop(setup, cycles=cycles, log_path=tmp)
    if res.vehicle.lockstep_timeouts:
        log.warning("stream log: %d lockstep timeouts", res.vehicle.lockstep_timeouts)
    os.replace(tmp, path)
    log.info(
        "wrote the input stream %s (%d cycles) in %.1f s", path, cycles, time.perf_counter() - t0
    )
    return path, False


@dataclass
class Stream:
    """A recorded run cut into controller cycles."""

    cycles: list[list[Frame]]  #: received frames of each cycle, in order
    torque: list[bytes]  #: the TORQUE_CMD payload sent after each cycle
    inputs: list[tuple] = field(default_factory=list)  #: the core's input of each cycle
    frames_in_log: int = 0

    def __len__(self) -> int:
        return len(self.cycles)


def load_stream(path: Path, setup: Setup) -> Stream:
    """Cut the log into cycles (rx frames up to each TORQUE_CMD) and record the core's
    inputs by running a station over them once."""
    from fpev_can.logio import read_log
    from fpev_can.nodes.station import ControllerStation

    frames, _report = read_log(path)
    proto = setup.protocol
    rx_ids, torque_id = set(proto.rx_ids), proto.torque_message.frame_id
    cycles: list[list[Frame]] = []
    torque: list[bytes] = []
    cur: list[Frame] = []
    for _t, cid, data in frames.iter_frames():
        if cid in rx_ids:
            cur.append((cid, data))
        elif cid == torque_id and cur:
            cycles.append(cur)
            torque.append(data)
            cur = []
    stream = Stream(cycles, torque, frames_in_log=len(frames))
    st = ControllerStation(setup)
    inp = st.inp
    for k, group in enumerate(cycles):
        ran = 0
        for cid, data in group:
            ran += sum(1 for fid, _ in st.on_frame(cid, data) if fid == torque_id)
        if ran != 1:
            raise RuntimeError(f"stream cycle {k}: {ran} cycles ran instead of 1")
        stream.inputs.append(
            (
                list(inp.load_counts),
                list(inp.motor_counts),
                list(inp.wheel_fresh),
                list(inp.load_valid),
                inp.accel_x,
                inp.accel_valid,
                inp.driver_torque,
                inp.slip_target,
                inp.slip_enable,
                inp.driver_valid,
            )
        )
    return stream


def fill_input(inp: CycleInput, rec: tuple) -> None:
    """Set ``inp`` to one recorded cycle input of :attr:`Stream.inputs`."""
    (
        inp.load_counts,
        inp.motor_counts,
        inp.wheel_fresh,
        inp.load_valid,
        inp.accel_x,
        inp.accel_valid,
        inp.driver_torque,
        inp.slip_target,
        inp.slip_enable,
        inp.driver_valid,
    ) = rec
