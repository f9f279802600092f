"""Where the monitor's frames come from: a recorded log played at its pace, or a live bus.

Both give ``poll(wall_dt) -> list[Frame]``: the frames that became due since the last
call. :class:`LogPlayer` is pure (the caller passes the wall-clock time that went by);
:class:`BusListener` only receives: it never sends on the bus.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections import deque
from pathlib import Path
from typing import NamedTuple

import can

from fpev_can.errors import FpevError
from fpev_can.logio import read_log

#: A bus timestamp further than this from the wall clock is on the adapter's own clock.
CLOCK_TOLERANCE_S = 10.0


class Frame(NamedTuple):
    """One received frame as the model takes it."""

    t: float
    can_id: int
    data: bytes
    is_extended: bool = False
    is_fd: bool = False


class LogPlayer:
    """A recorded log played at ``speed`` times its recorded pace, with pause and seek.

    ``position`` is the log time up to which frames have been handed out. Seeking
    backwards sets ``rewound``: the caller resets its model and feeds from the start
    (the frames are in memory, so this is quick and the figures come out as if played).
    """

    def __init__(self, frames: list[Frame], name: str, speed: float = 1.0) -> None:
        if speed <= 0:
            raise FpevError(f"--speed must be positive, not {speed:g}")
        self.frames = frames
        self.name = name
        self.speed = speed
        self.times = [f.t for f in frames]
        self.t_start = self.times[0] if frames else 0.0
        self.t_end = self.times[-1] if frames else 0.0
        self.position = self.t_start
        self.index = 0  # frames[:index] have been handed out
        self.paused = False
        self.rewound = False

    @classmethod
    def from_file(cls, path: Path, speed: float = 1.0) -> LogPlayer:
        """Read any log ``replay`` reads; :class:`FpevError` if it has no frames."""
        frames, report = read_log(path)
        if report.error:
            raise FpevError(f"{path}: {report.error}")
        data = frames.payloads()
        keep = (~(frames.is_error | frames.is_remote)).tolist()
        rows = zip(
            frames.t.tolist(),
            frames.can_id.tolist(),
            data,
            frames.is_extended.tolist(),
            frames.is_fd.tolist(),
            keep,
            strict=True,
        )
        return cls([Frame(t, i, d, e, fd) for t, i, d, e, fd, k in rows if k], str(path), speed)

    @property
    def finished(self) -> bool:
        """Every frame has been handed out."""
        return self.index >= len(self.frames)

    @property
    def elapsed(self) -> float:
        """Log seconds played."""
        return self.position - self.t_start

    def poll(self, wall_dt: float) -> list[Frame]:
        """Advance by ``wall_dt`` wall seconds (nothing while paused); the frames now due."""
        if not self.paused:
            self.position = min(self.position + wall_dt * self.speed, self.t_end)
        return self._due()

    def play_to(self, elapsed: float) -> list[Frame]:
        """Jump to ``elapsed`` log seconds from the start (backwards sets ``rewound``)."""
        target = min(max(self.t_start + elapsed, self.t_start), self.t_end)
        if target < self.position:
            self.index = 0
            self.rewound = True
        self.position = target
        return self._due()

    def seek(self, delta_s: float) -> list[Frame]:
        """Move by ``delta_s`` log seconds, forward or back."""
        return self.play_to(self.elapsed + delta_s)

    def _due(self) -> list[Frame]:
        end = bisect.bisect_right(self.times, self.position)
        due = self.frames[self.index : end]
        self.index = max(self.index, end)
        return due


class BusListener:
    """Receives from an open python-can bus in a thread; ``poll`` hands the frames over.

    It never sends: the bus object is used for ``recv`` and ``shutdown`` only.
    """

    def __init__(self, bus: can.BusABC, name: str) -> None:
        self.bus = bus
        self.name = name
        self.paused = False
        self.rewound = False
        self.finished = False
        self.error: str | None = None
        self._queue: deque[Frame] = deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="monitor-rx", daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.1)
            except (can.CanError, OSError) as exc:
                self.error = f"{self.name}: receive failed: {exc}"
                self._stop.wait(0.5)
                continue
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            self.error = None
            now = time.time()
            # Some adapters stamp with their own clock (time since power-on): then the
            # receive time, so that "since" and rates are on the wall clock.
            t = msg.timestamp if abs(msg.timestamp - now) < CLOCK_TOLERANCE_S else now
            self._queue.append(
                Frame(t, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)
            )

    def poll(self, wall_dt: float = 0.0) -> list[Frame]:
        """Every frame received since the last call."""
        q = self._queue
        return [q.popleft() for _ in range(len(q))]

    def seek(self, delta_s: float) -> list[Frame]:
        """A live bus cannot seek: nothing happens."""
        return []

    def close(self) -> None:
        """Stop receiving and shut the bus down."""
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()
