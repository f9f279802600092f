"""Read a CAN log of any supported format: pick the reader by magic bytes, suffix and
content, run it, and say plainly why a read gave no frames.

``read_log`` returns columnar :class:`~fpev_can.logio.frames.Frames` plus a
:class:`~fpev_can.logio.frames.ReadReport`; bad lines are counted and skipped, never raised.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fpev_can.errors import LogFormatError
from fpev_can.logio.candump import read_candump
from fpev_can.logio.frames import Frames, ReadReport
from fpev_can.logio.pycan import PYCAN_FORMATS, read_with_python_can

__all__ = ["FORMATS", "read_log", "sniff_format"]

#: Names ``read_log(fmt=...)`` accepts; "candump" covers ``-L`` and the default output.
FORMATS = ("candump", *PYCAN_FORMATS)
_SNIFF_BYTES = 64 << 10
_MAGIC = {b"LOGG": "blf", b"MDF     ": "mf4", b"SQLite format 3\0": "db"}


def read_log(
    path: str | Path, *, fmt: str | None = None, progress: Any = None, max_examples: int = 100
) -> tuple[Frames, ReadReport]:
    """Read a CAN log of any supported format into (frames in file order, report).

    ``fmt`` overrides detection (one of :data:`FORMATS`).  ``progress`` is a callable
    ``(bytes_done, bytes_total)`` or a tqdm-like object with ``update``; it is called at
    coarse intervals.  A missing, empty or frameless file gives empty frames and a report
    whose ``error`` says why; ``LogFormatError`` is raised only when the file exists but
    cannot be opened (a directory, no permission), for an unknown ``fmt``, or when a reader
    needs a missing package.
    """
    path = Path(path)
    try:
        with open(path, "rb") as file:
            head = file.read(_SNIFF_BYTES)
    except FileNotFoundError:
        return Frames.empty(), ReadReport(
            path=str(path), fmt=fmt or "", error=f"file not found: {path}"
        )
    except OSError as exc:
        raise LogFormatError(f"cannot open log {path}: {exc.strerror or exc}") from exc
    if fmt is not None and fmt not in FORMATS:
        raise LogFormatError(f"unknown log format {fmt!r}; known: {', '.join(FORMATS)}")
    fmt = fmt or sniff_format(path, head)
    hook = _progress_hook(progress)
    if fmt == "candump":
        frames, report = read_candump(path, progress=hook, max_examples=max_examples)
    else:
        frames, report = read_with_python_can(path, fmt, progress=hook, max_examples=max_examples)
    explain_unreadable(report, decompressed_head(path, head), fmt)
    return frames, report


def sniff_format(path: str | Path, head: bytes) -> str:
    """Format name from magic bytes, the suffix, or for .log/.txt/other the first lines."""
    path = Path(path)
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-1:] == [".gz"]:
        suffixes.pop()
    head = decompressed_head(path, head)
    for magic, name in _MAGIC.items():
        if head.startswith(magic):
            return name
    suffix = suffixes[-1][1:] if suffixes else ""
    if suffix in PYCAN_FORMATS:
        return suffix
    for raw_line in head.splitlines()[:50]:
        line = raw_line.strip()
        if not line:
            continue
        if line.startswith((b"date ", b"base hex", b"base dec")):
            return "asc"
        if line.startswith(b";$FILEVERSION"):
            return "trc"
        if line.startswith(b"timestamp,arbitration_id"):
            return "csv"
        if line.startswith(b"(") or b"[" in line:
            return "candump"
    return "candump"


def decompressed_head(path: Path, head: bytes) -> bytes:
    if path.suffix.lower() != ".gz":
        return head
    try:
        return zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(head, _SNIFF_BYTES)
    except zlib.error:
        return b""


def _looks_binary(head: bytes) -> bool:
    if not head:
        return False
    if b"\0" in head:
        return True
    text = sum(1 for c in head if 32 <= c < 127 or c in (9, 10, 13))
    return text < 0.9 * len(head)


def explain_unreadable(report: ReadReport, head: bytes, fmt: str) -> None:
    """Say plainly why a read gave no frames, and flag binary content."""
    binary = fmt in ("candump", "asc", "trc", "csv") and _looks_binary(head)
    if report.frames == 0 and report.error is None:
        if report.bytes_total == 0:
            report.error = "empty file"
        elif binary:
            report.error = f"no CAN frames: the file looks binary, not a {fmt} text log"
        else:
            report.error = f"no CAN frames in {report.lines_read} lines ({report.bad_count} bad)"
    elif binary:
        report.notes.append("the file contains binary data")


def _progress_hook(progress: Any) -> Callable[[int, int], None] | None:
    """A ``(done, total)`` callable from a callable or a tqdm-like ``update`` object."""
    if progress is None or not hasattr(progress, "update"):
        return progress
    done_so_far = 0

    def hook(done: int, total: int) -> None:
        nonlocal done_so_far
        if not getattr(progress, "total", None) and total:
            progress.total = total
        if done > done_so_far:
            progress.update(done - done_so_far)
            done_so_far = done

    return hook
