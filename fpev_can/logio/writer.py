"""Buffered ``candump -L`` writer, usable as a python-can Listener on a hot path."""

from __future__ import annotations

import io
import threading
from pathlib import Path
from typing import IO

import can

from fpev_can.logio.frames import Frames

CAN_ERR_FLAG = 0x20000000


class CandumpWriter(can.Listener):
    """Write frames as ``(%.6f) CHANNEL ID#DATA`` lines, as canplayer/log2asc read them.

    Lines are buffered and written every ``max_lines`` lines, at least every
    ``flush_interval`` seconds (a background timer covers a silent bus), and on
    ``flush``/``close``.  Standard IDs take 3 hex digits, extended IDs 8, CAN FD frames
    ``##`` plus one flags digit, remote frames ``R`` plus a nonzero DLC, error frames
    CAN_ERR_FLAG in an 8-digit ID.  Thread-safe.
    """

    def __init__(self, path_or_file: str | Path | IO, channel: str = "vcan0", *,
                 max_lines: int = 1000, flush_interval: float = 0.5) -> None:
        self.channel = channel
        self._max_lines = max_lines
        self._owns_file = isinstance(path_or_file, (str, Path))
        if isinstance(path_or_file, (str, Path)):
            self._file: IO = open(  # noqa: SIM115 - the writer owns it until close()
                path_or_file, "w", encoding="ascii", newline="\n")
        else:
            self._file = path_or_file
        self._binary = not isinstance(self._file, io.TextIOBase)
        self._lines: list[str] = []
        self._lock = threading.Lock()
        self._closed = False
        self._stop = threading.Event()
        self._timer: threading.Thread | None = None
        if flush_interval > 0:
            self._timer = threading.Thread(target=self._flush_periodically,
                                           args=(flush_interval,), daemon=True,
                                           name="candump-writer-flush")
            self._timer.start()

    def write(self, timestamp: float, can_id: int, data: bytes, is_extended: bool = False,
              is_fd: bool = False, *, is_remote: bool = False, is_error: bool = False,
              fd_flags: int = 0, dlc: int | None = None, channel: str | None = None) -> None:
        """Queue one frame; ``dlc`` is only used for remote frames (default ``len(data)``)."""
        if is_fd or is_remote or is_error:
            frame = _special_frame(can_id, data, is_extended, is_fd, is_remote, is_error,
                                   fd_flags, dlc)
        elif is_extended:
            frame = f"{can_id:08X}#{data.hex().upper()}"
        else:
            frame = f"{can_id:03X}#{data.hex().upper()}"
        line = f"({timestamp:.6f}) {channel or self.channel} {frame}\n"
        with self._lock:
            if self._closed:
                raise ValueError("write to a closed CandumpWriter")
            self._lines.append(line)
            if len(self._lines) >= self._max_lines:
                self._write_out()

    def on_message_received(self, msg: can.Message) -> None:
        """python-can Listener hook: log ``msg`` (its channel, if set, names the line)."""
        channel = msg.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        elif not isinstance(channel, str):  # None, or a multi-channel tuple: no one name
            channel = None
        self.write(msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                   msg.is_fd, is_remote=msg.is_remote_frame, is_error=msg.is_error_frame,
                   fd_flags=int(msg.bitrate_switch) | int(msg.error_state_indicator) << 1,
                   dlc=msg.dlc, channel=channel)

    def write_frames(self, frames: Frames) -> None:
        """Queue every frame of a container, with its own channel names."""
        for i, (t, can_id, payload) in enumerate(frames.iter_frames()):
            self.write(t, can_id, payload, bool(frames.is_extended[i]), bool(frames.is_fd[i]),
                       is_remote=bool(frames.is_remote[i]), is_error=bool(frames.is_error[i]),
                       fd_flags=int(frames.fd_flags[i]), dlc=int(frames.dlc[i]),
                       channel=frames.channel_name(i) or None)

    def flush(self) -> None:
        """Write the buffered lines and flush the file."""
        with self._lock:
            self._write_out()

    def close(self) -> None:
        """Flush, stop the timer, and close the file if this writer opened it."""
        self._stop.set()
        if self._timer is not None and self._timer is not threading.current_thread():
            self._timer.join()
        with self._lock:
            if self._closed:
                return
            self._write_out()
            self._closed = True
            if self._owns_file:
                self._file.close()

    def stop(self) -> None:
        """python-can Listener hook, called when a Notifier stops."""
        self.close()

    def __enter__(self) -> CandumpWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _write_out(self) -> None:
        if self._closed:
            return
        if self._lines:
            text = "".join(self._lines)
            self._lines.clear()
            self._file.write(text.encode("ascii") if self._binary else text)
        self._file.flush()

    def _flush_periodically(self, interval: float) -> None:
        while not self._stop.wait(interval):
            with self._lock:
                if self._lines:
                    self._write_out()


def _special_frame(can_id: int, data: bytes, is_extended: bool, is_fd: bool, is_remote: bool,
                   is_error: bool, fd_flags: int, dlc: int | None) -> str:
    """``ID#...`` text of an error, remote or CAN FD frame."""
    if is_error:
        ident = f"{CAN_ERR_FLAG | can_id:08X}"
    else:
        ident = f"{can_id:08X}" if is_extended else f"{can_id:03X}"
    if is_remote:
        length = len(data) if dlc is None else dlc
        return f"{ident}#R{length}" if length else f"{ident}#R"
    if is_fd:
        return f"{ident}##{fd_flags:X}{data.hex().upper()}"
    return f"{ident}#{data.hex().upper()}"
