"""Columnar CAN frame container and the report of a log read."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Final

import numpy as np

#: Payload width of ``Frames.data``: 8 for classical CAN, 64 once a CAN FD frame needs it.
CLASSIC_WIDTH, FD_WIDTH = 8, 64

#: CAN FD flag bits as written after ``##`` in ``candump -L`` lines.
CANFD_BRS, CANFD_ESI = 0x01, 0x02

#: ``Frames.direction``: the log does not say (candump without python-can's marker, .csv,
#: .db); received by the node that wrote the log (``R``, ``Rx``); sent by it (``T``, ``Tx``).
DIR_UNKNOWN: Final = 0
DIR_RX: Final = 1
DIR_TX: Final = 2


@dataclass(eq=False)
class Frames:
    """CAN frames as parallel numpy arrays, one row per frame.

    ``can_id`` is the 11- or 29-bit identifier without flag bits; for error frames it holds
    the error class bits (``CAN_ERR_MASK``).  ``dlc`` is the payload length in bytes; for a
    remote frame it is the requested length and the payload is empty.  ``data`` is
    zero-padded, ``[N, 8]`` unless an FD frame longer than 8 bytes needs ``[N, 64]``.
    ``line`` is the 1-based source line, or the 1-based record index for formats read via
    python-can.  ``channel`` indexes ``channel_names``.  ``direction`` is
    :data:`DIR_UNKNOWN`, :data:`DIR_RX` or :data:`DIR_TX`: whether the node that wrote the
    log received the frame or sent it, where the format says (``R``/``T`` of python-can's
    ``candump -L`` lines, ``Rx``/``Tx`` of .asc and .trc, the direction flag of .blf and
    .mf4).
    """

    t: np.ndarray
    can_id: np.ndarray
    is_extended: np.ndarray
    is_remote: np.ndarray
    is_error: np.ndarray
    is_fd: np.ndarray
    fd_flags: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    line: np.ndarray
    channel: np.ndarray
    direction: np.ndarray
    channel_names: tuple[str, ...] = ()

    _COLUMNS = (
        "t",
        "can_id",
        "is_extended",
        "is_remote",
        "is_error",
        "is_fd",
        "fd_flags",
        "dlc",
        "data",
        "line",
        "channel",
        "direction",
    )

    @classmethod
    def empty(cls, width: int = CLASSIC_WIDTH) -> Frames:
        """A container with no frames."""
        return cls.allocate(0, width)

    @classmethod
    def allocate(
        cls, n: int, width: int = CLASSIC_WIDTH, channel_names: tuple[str, ...] = ()
    ) -> Frames:
        """A zero-filled container of ``n`` frames, for readers to fill in place."""
        return cls(
            t=np.zeros(n, np.float64),
            can_id=np.zeros(n, np.uint32),
            is_extended=np.zeros(n, bool),
            is_remote=np.zeros(n, bool),
            is_error=np.zeros(n, bool),
            is_fd=np.zeros(n, bool),
            fd_flags=np.zeros(n, np.uint8),
            dlc=np.zeros(n, np.uint8),
            data=np.zeros((n, width), np.uint8),
            line=np.zeros(n, np.int32),
            channel=np.zeros(n, np.int16),
            direction=np.zeros(n, np.int8),
            channel_names=channel_names,
        )

    @classmethod
    def concat(cls, parts: Iterable[Frames]) -> Frames:
        """Join containers end to end, widening payloads and merging channel names."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        if len(parts) == 1:
            return parts[0]
        names: list[str] = []
        for p in parts:
            names += [n for n in p.channel_names if n not in names]
        code = {n: i for i, n in enumerate(names)}
        width = max(p.data.shape[1] for p in parts)
        cols = {
            c: np.concatenate([getattr(p, c) for p in parts])
            for c in cls._COLUMNS
            if c not in ("data", "channel")
        }
        cols["data"] = np.concatenate(
            [np.pad(p.data, ((0, 0), (0, width - p.data.shape[1]))) for p in parts]
        )
        cols["channel"] = np.concatenate(
            [
                np.array([code[n] for n in p.channel_names] or [0], np.int16)[p.channel]
                for p in parts
            ]
        )
        return cls(**cols, channel_names=tuple(names))

    def __len__(self) -> int:
        return len(self.t)

    def take(self, index: np.ndarray | slice) -> Frames:
        """A new container with the rows picked by a boolean mask, index array or slice."""
        return Frames(
            **{c: getattr(self, c)[index] for c in self._COLUMNS}, channel_names=self.channel_names
        )

    def select_ids(
        self, ids: Iterable[int], *, extended: bool | None = None, data_only: bool = True
    ) -> Frames:
        """Frames whose ``can_id`` is in ``ids``; by default without remote and error frames.

        ``extended`` restricts to 29-bit (True) or 11-bit (False) identifiers.
        """
        mask = np.isin(self.can_id, np.fromiter(ids, np.int64).astype(np.uint32))
        if extended is not None:
            mask &= self.is_extended == extended
        if data_only:
            mask &= ~(self.is_remote | self.is_error)
        return self.take(mask)

    def payload(self, i: int) -> bytes:
        """The data bytes of frame ``i`` (empty for a remote frame)."""
        if self.is_remote[i]:
            return b""
        return self.data[i, : self.dlc[i]].tobytes()

    def payloads(self) -> list[bytes]:
        """All payloads as a list of bytes, built in numpy: the rows of each length as raw
        records (``tolist`` of a void view makes the bytes objects), put in place in an
        object array (remote frames: empty)."""
        width = self.data.shape[1]
        data = np.ascontiguousarray(self.data, np.uint8)
        lengths = np.where(self.is_remote, 0, self.dlc)
        out = np.empty(len(data), object)
        for n in np.unique(lengths).tolist():
            rows = np.flatnonzero(lengths == n)
            if n == 0:
                out[rows] = b""
                continue
            cut = data[rows, :n] if n < width else data[rows]
            records = np.empty(len(rows), object)
            records[:] = np.ascontiguousarray(cut).view(np.dtype((np.void, n))).reshape(-1).tolist()
            out[rows] = records
        return out.tolist()

    def iter_frames(self) -> Iterator[tuple[float, int, bytes]]:
        """Yield ``(t, can_id, payload)`` per frame without per-row numpy indexing."""
        return zip(self.t.tolist(), self.can_id.tolist(), self.payloads(), strict=True)

    def channel_name(self, i: int) -> str:
        """Channel name of frame ``i``."""
        return self.channel_names[self.channel[i]] if self.channel_names else ""

    def out_of_order_count(self) -> int:
        """Number of frames whose timestamp is earlier than the previous timed frame's."""
        return int(np.count_nonzero(np.diff(self._timed()) < 0))

    def repeated_timestamp_count(self) -> int:
        """Number of frames whose timestamp equals the previous timed frame's."""
        return int(np.count_nonzero(np.diff(self._timed()) == 0))

    def _timed(self) -> np.ndarray:
        return self.t[~np.isnan(self.t)]

    def is_time_sorted(self) -> bool:
        """True when no timestamp goes backwards."""
        return self.out_of_order_count() == 0

    def sort_by_time(self) -> Frames:
        """Frames in time order; a stable sort keeps the file order of equal timestamps.

        Returns ``self`` when already in order.  Frames without a time (NaN) go last.
        """
        if self.is_time_sorted():
            return self
        return self.take(np.argsort(self.t, kind="stable"))


@dataclass(frozen=True)
class BadLine:
    """One rejected line: 1-based line number (or record index), reason, text excerpt."""

    line: int
    reason: str
    text: str


@dataclass
class ReadReport:
    """What a log read found: counts, rejected lines with reasons, timing anomalies.

    ``bad_lines`` keeps the first ``max_examples`` rejections; ``bad_count`` and
    ``bad_by_reason`` count all of them.  ``error`` is set when the file as a whole could
    not be read (missing, binary garbage, a reader that stopped mid-file).
    """

    path: str = ""
    fmt: str = ""
    bytes_total: int = 0
    lines_read: int = 0
    frames: int = 0
    empty_lines: int = 0
    comment_lines: int = 0
    bad_count: int = 0
    bad_by_reason: Counter = field(default_factory=Counter)
    bad_lines: list[BadLine] = field(default_factory=list)
    out_of_order: int = 0
    repeated_timestamps: int = 0
    error: str | None = None
    notes: list[str] = field(default_factory=list)
    max_examples: int = 100

    def add_bad(self, line: int, reason: str, text: str | bytes) -> None:
        """Count a rejected line and keep it as an example while there is room."""
        self.bad_count += 1
        self.bad_by_reason[reason] += 1
        if len(self.bad_lines) < self.max_examples:
            self.bad_lines.append(BadLine(line, reason, excerpt(text)))

    def note_timing(self, frames: Frames) -> None:
        """Fill the frame count and the out-of-order / repeated-timestamp counts."""
        self.frames = len(frames)
        self.out_of_order = frames.out_of_order_count()
        self.repeated_timestamps = frames.repeated_timestamp_count()

    @property
    def ok(self) -> bool:
        """At least one frame and no file-level error."""
        return self.error is None and self.frames > 0

    def summary(self) -> str:
        """One paragraph for a log message or a CLI."""
        head = (
            f"{self.path}: {self.fmt or 'unknown format'}, {self.lines_read} lines, "
            f"{self.frames} frames, {self.bad_count} bad"
        )
        if self.bad_by_reason:
            head += " (" + ", ".join(f"{r}: {n}" for r, n in self.bad_by_reason.most_common()) + ")"
        if self.out_of_order:
            head += f", {self.out_of_order} out of time order"
        if self.repeated_timestamps:
            head += f", {self.repeated_timestamps} repeated timestamps"
        parts = [head] + ([f"error: {self.error}"] if self.error else []) + self.notes
        return "; ".join(parts)


def excerpt(text: str | bytes, limit: int = 80) -> str:
    """Printable excerpt of a line: non-ASCII bytes escaped, cut to ``limit`` characters."""
    if isinstance(text, bytes):
        text = text[: limit * 2].decode("ascii", "backslashreplace")
    text = text.rstrip("\r\n").encode("ascii", "backslashreplace").decode("ascii")
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."
