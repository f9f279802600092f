"""A CAN log read in chunks of frames, with the whole-file report built as it goes."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from fpev_can.errors import LogFormatError
from fpev_can.logio import FORMATS, sniff_format
from fpev_can.logio.candump import CHUNK_BYTES, iter_candump
from fpev_can.logio.frames import Frames, ReadReport
from fpev_can.logio.pycan import iter_python_can

_SNIFF_BYTES = 64 << 10


class LogChunks:
    """Iterate over a log's :class:`Frames` chunks; :attr:`report` is complete at the end.

    Like :func:`fpev_can.logio.read_log`, a missing or frameless file is no exception: it
    gives no chunks and a report whose ``error`` says why. ``LogFormatError`` is raised
    for a file that exists but cannot be opened, or an unknown ``fmt``.
    """

    def __init__(self, path: str | Path, *, fmt: str | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 max_examples: int = 100, chunk_bytes: int = CHUNK_BYTES,
                 chunk_frames: int = 1 << 16) -> None:
        self.path = Path(path)
        self.chunk_bytes, self.chunk_frames = chunk_bytes, chunk_frames
        self.report = ReadReport(path=str(self.path), fmt=fmt or "", max_examples=max_examples)
        self.progress = progress
        self.head = b""
        self.missing = False
        try:
            with open(self.path, "rb") as file:
                self.head = file.read(_SNIFF_BYTES)
        except FileNotFoundError:
            self.missing = True
            self.report.error = f"file not found: {self.path}"
        except OSError as exc:
            raise LogFormatError(f"cannot open log {self.path}: {exc.strerror or exc}") from exc
        if fmt is not None and fmt not in FORMATS:
            raise LogFormatError(f"unknown log format {fmt!r}; known: {', '.join(FORMATS)}")
        self.fmt = fmt or ("" if self.missing else sniff_format(self.path, self.head))
        self.report.fmt = self.fmt
        self._last_t: float | None = None

    def __iter__(self) -> Iterator[Frames]:
        if self.missing:
            return
        if self.fmt == "candump":
            chunks = iter_candump(self.path, self.report, progress=self.progress,
                                  chunk_bytes=self.chunk_bytes)
        else:
            chunks = iter_python_can(self.path, self.fmt, self.report, progress=self.progress,
                                     chunk_frames=self.chunk_frames)
        for frames in chunks:
            self._note_timing(frames)
            yield frames
        self.explain_unreadable()

    def _note_timing(self, frames: Frames) -> None:
        """Frame count and out-of-order / repeated timestamps, across chunk boundaries."""
        r = self.report
        r.frames += len(frames)
        t = frames.t[~np.isnan(frames.t)]
        if not len(t):
            return
        if self._last_t is not None:
            t = np.concatenate(([self._last_t], t))
        d = np.diff(t)
        r.out_of_order += int(np.count_nonzero(d < 0))
        r.repeated_timestamps += int(np.count_nonzero(d == 0))
        self._last_t = float(t[-1])

    def explain_unreadable(self) -> None:
        """Say why a read gave no frames (as ``read_log`` does)."""
        from fpev_can.logio.reader import decompressed_head, explain_unreadable

        explain_unreadable(self.report, decompressed_head(self.path, self.head), self.fmt)
