"""Write a node's traffic in the format the file's suffix names, through python-can's writers.

``.log`` (candump -L), ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4`` (needs asammdf:
``pip install fpev-can[mf4]``), ``.db``, ``.txt``, each optionally ``.gz`` where python-can
can compress it. python-can's writers are used for every format: the project's own candump
writer was slower per frame (2.85 against 2.05 us through the Listener call, 200,000 frames,
``tools/bench_logio.py``) and wrote different lines (no ``R``/``T`` direction marker).

A node's log is kept (:class:`TrafficLog`): a file that exists is never overwritten; the
log goes to a numbered sibling (``run.log`` -> ``run.1.log``), or is appended to where the
format allows it, and ``max_bytes`` rotates it through python-can's ``SizedRotatingLogger``.
"""

from __future__ import annotations

import os
from pathlib import Path

import can
from can.io.generic import MessageWriter
from can.io.logger import MESSAGE_WRITERS, SizedRotatingLogger

from fpev_can.errors import LogFormatError

#: Suffixes ``--log`` takes (python-can's writers), in the order the help lists them.
LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db", ".txt")
#: Formats python-can's writers can append to (SQLite always appends).
APPENDABLE = (".log", ".blf", ".csv", ".txt", ".db")
#: Formats python-can's ``SizedRotatingLogger`` rotates.
ROTATABLE = tuple(sorted(SizedRotatingLogger._supported_formats))
#: What ``TrafficLog`` does with a file that exists: write a numbered sibling, append, or
#: (for outputs that are rebuilt each time, like a demo's) overwrite it.
EXISTING = ("sibling", "append", "overwrite")


def log_suffix(path: str | Path) -> str:
    """The format suffix of ``path``: ``.log`` for ``run.log`` and ``run.log.gz``."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes[-1:] == [".gz"] and len(suffixes) > 1:
        return suffixes[-2]
    return suffixes[-1] if suffixes else ""


def free_sibling(path: str | Path) -> Path:
    """``path`` if no file is there, else the first numbered sibling that is free:
    ``run.log`` -> ``run.1.log``, ``run.log.gz`` -> ``run.1.log.gz``."""
    path = Path(path)
    if not path.exists():
        return path
    tail = 2 if path.name.lower().endswith(".gz") and len(path.suffixes) > 1 else 1
    tail = min(tail, len(path.suffixes))
    ext = "".join(path.suffixes[-tail:]) if tail else ""
    stem = path.name[: len(path.name) - len(ext)]
    n = 1
    while (candidate := path.with_name(f"{stem}.{n}{ext}")).exists():
        n += 1
    return candidate


def open_log_writer(
    path: str | Path, channel: str = "can0", *, append: bool = False, max_bytes: int = 0
) -> MessageWriter:
    """python-can's writer for ``path``'s suffix (``can.Logger``), its folder created;
    ``append`` to an existing file, ``max_bytes`` > 0: rotate (``SizedRotatingLogger``).

    ``channel`` names frames without a channel in a candump ``.log``. Raises
    :class:`LogFormatError` naming the file for an unknown suffix, a missing package, a
    format that cannot be appended to or rotated.
    """
    path = Path(path)
    suffix = log_suffix(path)
    if suffix not in MESSAGE_WRITERS:
        raise LogFormatError(
            f"--log {path}: unknown log format {suffix or '(no suffix)'!r}; "
            f"give one of {', '.join(LOG_SUFFIXES)} (optionally + .gz)"
        )
    if append and suffix not in APPENDABLE:
        raise LogFormatError(
            f"--log {path}: --log-append: python-can cannot append to {suffix} "
            f"(it can to {', '.join(APPENDABLE)}); leave it out and the log goes to a "
            "numbered sibling"
        )
    if max_bytes and suffix not in ROTATABLE:
        raise LogFormatError(
            f"--log {path}: --log-max-bytes: python-can rotates only {', '.join(ROTATABLE)}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    kwargs: dict = {"channel": channel} if suffix == ".log" else {}
    if append and suffix != ".db":  # python-can's SQLite writer always appends
        kwargs["append"] = True
    try:
        if max_bytes:
            rotating = SizedRotatingLogger(path, max_bytes=max_bytes, **kwargs)
            rotating.namer = _free_rotation_name
            return rotating
        return can.Logger(path, **kwargs)
    except (ImportError, NotImplementedError) as exc:
        extra = " (pip install 'fpev-can[mf4]')" if suffix == ".mf4" else ""
        raise LogFormatError(f"--log {path}: cannot write {suffix}: {exc}{extra}") from exc
    except ValueError as exc:  # e.g. a .blf.gz: python-can cannot compress that format
        raise LogFormatError(f"--log {path}: {exc}") from exc


def _free_rotation_name(default_name: str | os.PathLike[str]) -> str:
    """python-can's name for a rotated file (``run_<time>_#000.log``), or a numbered
    sibling of it when a run before this one left a file of that name."""
    return str(free_sibling(Path(default_name)))


class TrafficLog:
    """Every frame a node receives and sends, stamped by the node, in one log file.

    ``received`` takes the message from ``bus.recv`` (its channel and timestamp are
    replaced in place: the node owns it), ``sent`` the message just sent. ``existing``
    says what happens to a file already at ``path`` (:data:`EXISTING`): by default the
    log goes to a free numbered sibling (:attr:`path` is the file written, :attr:`moved`
    tells whether it differs from the one asked for). ``max_bytes`` > 0 rotates the file
    at that size through python-can's ``SizedRotatingLogger`` (rotated files are named
    ``<stem>_<time>_#<n><suffix>``, and never overwrite one of an earlier run).
    """

    def __init__(
        self,
        path: str | Path,
        channel: str = "can0",
        *,
        existing: str = "sibling",
        max_bytes: int = 0,
    ) -> None:
        if existing not in EXISTING:
            raise ValueError(f"existing={existing!r}: one of {', '.join(EXISTING)}")
        if max_bytes < 0:
            raise LogFormatError(f"--log-max-bytes {max_bytes}: give a size > 0 in bytes")
        self.requested = Path(path)
        self.path = free_sibling(path) if existing == "sibling" else Path(path)
        self.moved = self.path != self.requested
        self.channel = channel
        self._writer = open_log_writer(
            self.path, channel, append=existing == "append", max_bytes=max_bytes
        )

    def received(self, msg: can.Message, timestamp: float) -> None:
        """Log a received frame at ``timestamp`` (seconds since the epoch)."""
        msg.timestamp = timestamp
        msg.channel = self.channel
        msg.is_rx = True
        self._write(msg)

    def sent(self, msg: can.Message, timestamp: float) -> None:
        """Log a frame this node sent, at ``timestamp``."""
        msg.timestamp = timestamp
        msg.channel = self.channel
        msg.is_rx = False
        self._write(msg)

    def _write(self, msg: can.Message) -> None:
        """Write ``msg`` at its own time, whatever the file's first frame's.

        python-can's candump writer writes a frame stamped before the file's first frame
        at the first frame's time (its ``last_timestamp`` is the first frame's and never
        moves on). A node that drops a frame as stale logs it back in time, and so a
        stale frame in the first microsecond of a run would read as in order: a replay
        took it. Starting its clamp at 0 keeps every time as given."""
        writer = self._writer
        current = getattr(writer, "writer", writer)  # (a rotating logger's current file)
        if isinstance(current, can.CanutilsLogWriter) and current.last_timestamp is None:
            current.last_timestamp = 0.0
        writer.on_message_received(msg)

    def close(self) -> None:
        """Flush and close the file (python-can writes headers and trailers here)."""
        self._writer.stop()

    def __enter__(self) -> TrafficLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
