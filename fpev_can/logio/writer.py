"""Write a node's traffic in the format the file's suffix names, through python-can's writers.

``.log`` (candump -L), ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4`` (needs asammdf:
``pip install fpev-can[mf4]``), ``.db``, ``.txt``, each optionally ``.gz`` where python-can
can compress it. python-can's writers are used for every format: the project's own candump
writer was slower per frame (2.85 against 2.05 us through the Listener call, 200,000 frames,
``tools/bench_logio.py``) and wrote different lines (no ``R``/``T`` direction marker).
"""

from __future__ import annotations

from pathlib import Path

import can
from can.io.generic import MessageWriter
from can.io.logger import MESSAGE_WRITERS

from fpev_can.errors import LogFormatError

#: Suffixes ``--log`` takes (python-can's writers), in the order the help lists them.
LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db", ".txt")


def open_log_writer(path: str | Path, channel: str = "can0") -> MessageWriter:
    """python-can's writer for ``path``'s suffix (``can.Logger``), its folder created.

    ``channel`` names frames without a channel in a candump ``.log``. Raises
    :class:`LogFormatError` naming the file for an unknown suffix or a missing package.
    """
    path = Path(path)
    suffixes = [s.lower() for s in path.suffixes]
    suffix = (
        suffixes[-2]
        if suffixes[-1:] == [".gz"] and len(suffixes) > 1
        else (suffixes[-1] if suffixes else "")
    )
    if suffix not in MESSAGE_WRITERS:
        raise LogFormatError(
            f"--log {path}: unknown log format {suffix or '(no suffix)'!r}; "
            f"give one of {', '.join(LOG_SUFFIXES)} (optionally + .gz)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    kwargs = {"channel": channel} if suffix == ".log" else {}
    try:
        return can.Logger(path, **kwargs)
    except (ImportError, NotImplementedError) as exc:
        extra = " (pip install 'fpev-can[mf4]')" if suffix == ".mf4" else ""
        raise LogFormatError(f"--log {path}: cannot write {suffix}: {exc}{extra}") from exc
    except ValueError as exc:  # e.g. a .blf.gz: python-can cannot compress that format
        raise LogFormatError(f"--log {path}: {exc}") from exc


class TrafficLog:
    """Every frame a node receives and sends, stamped by the node, in one log file.

    ``received`` takes the message from ``bus.recv`` (its channel and timestamp are
    replaced in place: the node owns it), ``sent`` the message just sent.
    """

    def __init__(self, path: str | Path, channel: str = "can0") -> None:
        self.path = Path(path)
        self.channel = channel
        self._writer = open_log_writer(self.path, channel)

    def received(self, msg: can.Message, timestamp: float) -> None:
        """Log a received frame at ``timestamp`` (seconds since the epoch)."""
        msg.timestamp = timestamp
        msg.channel = self.channel
        msg.is_rx = True
        self._writer.on_message_received(msg)

    def sent(self, msg: can.Message, timestamp: float) -> None:
        """Log a frame this node sent, at ``timestamp``."""
        msg.timestamp = timestamp
        msg.channel = self.channel
        msg.is_rx = False
        self._writer.on_message_received(msg)

    def close(self) -> None:
        """Flush and close the file (python-can writes headers and trailers here)."""
        self._writer.stop()

    def __enter__(self) -> TrafficLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
