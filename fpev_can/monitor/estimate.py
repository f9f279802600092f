"""The estimator run by the monitor itself, on the frames it hears, for a profile whose
controller publishes no slip (an observe-only car such as the RAV4 profile).

It is the replay's own machinery (:class:`~fpev_can.replay.engine.LogReplay` in
``estimate`` mode: the same station, checks and estimator as ``fpev-can replay``, the
cycles on the frames' clock when no sensor comes every cycle), fed the frames in the
batches the monitor receives them, listen-only: the station's outputs go nowhere. What
comes out is each cycle's slip per wheel, wheel speeds and speed estimate.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from fpev_can.logio.frames import Frames
from fpev_can.nodes.setup import Setup
from fpev_can.replay.engine import LogReplay

#: Cycles between two points of the slip history (1 kHz cycles: 100 points a second).
HISTORY_STRIDE = 10


class _Latest:
    """A replay lane's sink that keeps the last cycle and a thinned slip history."""

    def __init__(self, n: int, history_s: float) -> None:
        self.n = n
        self.history_s = history_s
        self.slip: tuple[float, ...] | None = None
        self.omega: tuple[float, ...] | None = None
        self.speed: float | None = None
        self.t: float | None = None
        #: (t, slip per wheel) every :data:`HISTORY_STRIDE` cycles
        self.history: deque[tuple[float, tuple[float, ...]]] = deque()

    def write(self, block: dict[str, np.ndarray]) -> None:
        if not len(block["t"]):
            return
        self.t = float(block["t"][-1])
        self.slip = tuple(block["slip"][-1].tolist())
        self.omega = tuple(block["omega"][-1].tolist())
        self.speed = float(block["speed"][-1])
        keep = block["cycle"] % HISTORY_STRIDE == 0
        for t, slips in zip(block["t"][keep].tolist(), block["slip"][keep].tolist(), strict=True):
            self.history.append((t, tuple(slips)))
        while self.history and self.history[0][0] < self.t - self.history_s:
            self.history.popleft()


class LiveEstimate:
    """The replay's estimator on live frames: :meth:`feed` frames, read the latest cycle."""

    def __init__(self, setup: Setup, history_s: float = 3.0) -> None:
        self.sink = _Latest(setup.protocol.n, history_s)
        self.replay = LogReplay(setup, mode="estimate", sinks=[self.sink], flush_cycles=1 << 10)

    def feed(
        self,
        t: Sequence[float],
        can_id: Sequence[int],
        data: Sequence[bytes],
        is_extended: Sequence[bool],
        is_fd: Sequence[bool],
    ) -> None:
        """Run the estimator over frames received in this order (times in seconds)."""
        n = len(t)
        if not n:
            return
        width = max(len(d) for d in data)
        frames = Frames.allocate(n, 8 if width <= 8 else 64)
        frames.t[:] = t
        frames.can_id[:] = can_id
        frames.is_extended[:] = is_extended
        frames.is_fd[:] = is_fd
        frames.dlc[:] = [len(d) for d in data]
        buf = frames.data
        for i, d in enumerate(data):
            buf[i, : len(d)] = np.frombuffer(d, np.uint8)
        self.replay.feed(frames)
        for lane in self.replay.lanes:
            lane.flush()

    def slip(self, wheel: int) -> float | None:
        """The latest cycle's slip estimate of ``wheel`` (None before the first cycle)."""
        s = self.sink.slip
        return None if s is None or not math.isfinite(s[wheel]) else s[wheel]

    def speed_mps(self) -> float | None:
        """The latest cycle's vehicle speed estimate."""
        v = self.sink.speed
        return None if v is None or not math.isfinite(v) else v
