"""One station fed from a log (:class:`Lane`) and where its per-cycle results wait
(:class:`CycleBuffer`) until they go to a :class:`CycleSink` a block at a time."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Protocol as TypingProtocol

import numpy as np

from fpev_can.config import Config
from fpev_can.nodes.protocol import Protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import FAULT_BITS


class CycleSink(TypingProtocol):
    """Where a lane's per-cycle results go, a block of cycles at a time."""

    def write(self, block: dict[str, np.ndarray]) -> None: ...


class CycleBuffer:
    """Per-cycle results of one station, in flat lists until :meth:`take`."""

    FIELDS = ("t", "omega", "omega_dot", "slip", "torque", "speed", "speed_ref", "mode", "faults")

    def __init__(self, n: int, reference: bool = False) -> None:
        self.n = n
        self.reference = reference  # the blocks carry speed_ref (the profile binds one)
        self.clear()

    def clear(self) -> None:
        self.t: list[float] = []
        self.omega: list[float] = []
        self.omega_dot: list[float] = []
        self.slip: list[float] = []
        self.torque: list[float] = []
        self.speed: list[float] = []
        self.speed_ref: list[float] = []  # the car's own speed (NaN: no reference)
        self.mode: list[int] = []
        self.faults: list[int] = []

    def __len__(self) -> int:
        return len(self.t)

    def record(
        self, t: float, st: ControllerStation, torque: list[float], speed_ref: float = math.nan
    ) -> None:
        out = st.core.out
        self.t.append(t)
        self.omega += out.omega
        self.omega_dot += out.omega_dot
        self.slip += out.slip
        self.torque += torque[: self.n]
        self.speed.append(out.speed_est)
        self.speed_ref.append(speed_ref)
        self.mode.append(st.mode)
        self.faults.append(st.fault_word)

    def take(self, first_cycle: int) -> dict[str, np.ndarray]:
        """The buffered cycles as arrays (per-wheel ones ``[cycles, n]``); empties the buffer."""
        n = self.n
        block = {
            "cycle": np.arange(first_cycle, first_cycle + len(self.t), dtype=np.int64),
            "t": np.asarray(self.t, float),
        }
        for k in ("omega", "omega_dot", "slip", "torque"):
            block[k] = np.asarray(getattr(self, k), float).reshape(-1, n)
        block["speed"] = np.asarray(self.speed, float)
        if self.reference:
            block["speed_ref"] = np.asarray(self.speed_ref, float)
        block["mode"] = np.asarray(self.mode, np.int16)
        block["faults"] = np.asarray(self.faults, np.int64)
        self.clear()
        return block


class Lane:
    """One station fed from the log, with its label and results."""

    def __init__(
        self,
        cfg: Config,
        proto: Protocol,
        label: str,
        sink: CycleSink,
        emulate_bits: int | None = None,
        encode_outputs: bool = True,
    ) -> None:
        self.station = ControllerStation(
            cfg, proto, emulate_load_bits=emulate_bits, encode_outputs=encode_outputs
        )
        self.label = label
        self.emulate_bits = emulate_bits
        self.buffer = CycleBuffer(proto.n, proto.reference is not None)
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
