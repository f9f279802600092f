"""``fpev-loopback``: a python-can interface that carries CAN frames between the processes
of this machine, like SocketCAN's ``vcan``, where the kernel has no SocketCAN.

Registered through the ``can.interface`` entry point, so ``can.Bus(interface=
"fpev-loopback", channel="fpev0")`` and ``fpev-can run --interface fpev-loopback
--channel fpev0`` open it. There is no IP at all: every bus on a channel is a Unix-domain
``SOCK_SEQPACKET`` socket listening at a file in the channel's folder
(``$FPEV_LOOPBACK_DIR/<channel>/``, by default ``<tmp>/fpev-can-loopback-<uid>/``, mode
0700), and a bus that opens connects to every bus already there. Each frame is one
packet, sent straight to every other bus (no hub, one hop, no Nagle); the kernel queues
it at the receiver and charges it to the sender's send buffer (4 MB asked for), so a
receiver that stops reading loses frames only after thousands; such a loss is counted
in :attr:`LoopbackBus.frames_dropped` and never blocks the sender.

Semantics as on a CAN bus: a frame reaches every bus that was open when it was sent,
from one sender in the order sent; its timestamp is the sender's ``time.time()`` at
``send`` (when the frame was on the bus). Filters are python-can's (software).

A probe for benchmarks, off unless ``$FPEV_LOOPBACK_TRACE`` names a file: then each bus
of the process asks the kernel for a receive timestamp on its connections
(``SO_TIMESTAMPNS``: when the frame was queued at this socket, readable) and notes, per
frame read, the sender's stamp, that timestamp, when the ``recv`` that returned it was
called and when the packet was read (:data:`TRACE_FIELDS`, on ``time.perf_counter()``'s
clock), and appends them to the file when it shuts down (:func:`read_trace`). Off, no code of it
runs on the receive path.
"""

from __future__ import annotations

import array
import contextlib
import ipaddress
import itertools
import logging
import math
import os
import re
import select
import socket
import stat
import struct
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
from can import BusABC, CanInitializationError, CanOperationError, CanProtocol, Message

log = logging.getLogger(__name__)

#: The python-can interface name (pyproject.toml's ``can.interface`` entry point).
INTERFACE = "fpev-loopback"
#: Environment variable naming the folder that holds the channels' folders.
ROOT_ENV = "FPEV_LOOPBACK_DIR"
_CHANNEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,31}\Z")
# timestamp, arbitration ID, flags, DLC; then the data bytes
_HEADER = struct.Struct("<dIBB")
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_MAX_PACKET = _HEADER.size + 64
_SEND_BUFFER = 4 * 1024 * 1024
_SEND_FLAGS = socket.MSG_DONTWAIT | getattr(socket, "MSG_NOSIGNAL", 0)
_UNIX_PATH_MAX = 107
_SERIAL = itertools.count()
#: Environment variable naming the file of the receive-path probe (see the module's doc).
TRACE_ENV = "FPEV_LOOPBACK_TRACE"
#: A trace record, per frame read: the sender's stamp, the kernel's receive timestamp
#: (queued at this socket; NaN if the kernel gave none), when ``recv`` was called, when
#: the packet was read, the CAN ID. The times are ``time.perf_counter()`` seconds
#: (CLOCK_MONOTONIC, which the processes of a machine share); the two wall-clock ones
#: (the stamp and the kernel's) are moved onto it at the read, so a step or slew of the
#: wall clock during a run does not shift them against the others.
TRACE_FIELDS = ("sent_s", "queued_s", "called_s", "read_s", "can_id")
# Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS), which Python's socket module does not name
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("qq")
_STAMP_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def check_channel(channel: Any) -> str:
    """The channel name, or :class:`CanInitializationError` saying what is wrong with it.

    A channel is a name on this machine (letters, digits, ``_.-``, at most 32), never a
    network address: this transport has no way to reach another host.
    """
    name = str(channel) if channel is not None else ""
    host = name.rsplit(":", 1)[0].strip("[]") if ":" in name else name
    try:
        ipaddress.ip_address(host)
        is_address = True
    except ValueError:
        is_address = ":" in name or "/" in name
    if is_address:
        raise CanInitializationError(
            f"{INTERFACE} channel {name!r} looks like a network address: this interface "
            "connects processes on this machine only (Unix-domain sockets); give a "
            "channel name such as 'fpev0'"
        )
    if not _CHANNEL.match(name):
        raise CanInitializationError(
            f"{INTERFACE} channel {name!r}: a name of 1-32 letters, digits, '_', '.' or "
            "'-', starting with a letter or digit, e.g. 'fpev0'"
        )
    return name


def root_dir() -> Path:
    """The folder that holds one folder per channel (``$FPEV_LOOPBACK_DIR`` or the
    temporary directory's ``fpev-can-loopback-<uid>``)."""
    env = os.environ.get(ROOT_ENV)
    if env:
        return Path(env)
    return Path(tempfile.gettempdir()) / f"fpev-can-loopback-{os.getuid()}"


def _private_dir(path: Path) -> None:
    """Create ``path`` (mode 0700) or check that an existing one is ours and private."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.stat()
    if st.st_uid != os.getuid() or st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CanInitializationError(
            f"{INTERFACE}: folder {path} must belong to this user with mode 0700 "
            f"(owner uid {st.st_uid}, mode {stat.S_IMODE(st.st_mode):o}); remove it or set "
            f"{ROOT_ENV}"
        )


def encode_frame(msg: Message, timestamp: float) -> bytes:
    """One frame as a packet: timestamp, ID, flags, DLC, data."""
    flags = (
        (_EXT if msg.is_extended_id else 0)
        | (_RTR if msg.is_remote_frame else 0)
        | (_ERR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )
    return _HEADER.pack(timestamp, msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def decode_frame(packet: bytes, channel: str) -> Message | None:
    """The :class:`can.Message` of a packet made by :func:`encode_frame`; None for a
    malformed one (shorter than the header, a length that is not its DLC, more data
    than the frame kind carries, an ID out of range, a timestamp that is not finite)."""
    if len(packet) < _HEADER.size:
        return None
    ts, can_id, flags, dlc = _HEADER.unpack_from(packet)
    size = len(packet) - _HEADER.size
    if (
        size != dlc
        or dlc > (64 if flags & _FD else 8)
        or can_id > (0x1FFFFFFF if flags & _EXT else 0x7FF)
        or not math.isfinite(ts)
    ):
        return None
    return Message(
        timestamp=ts,
        arbitration_id=can_id,
        is_extended_id=bool(flags & _EXT),
        is_remote_frame=bool(flags & _RTR),
        is_error_frame=bool(flags & _ERR),
        is_fd=bool(flags & _FD),
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=dlc,
        data=packet[_HEADER.size :],
        channel=channel,
        is_rx=True,
        check=False,
    )


class LoopbackBus(BusABC):
    """One node on a loopback channel shared by the processes of this machine."""

    def __init__(
        self,
        channel: Any = "fpev0",
        can_filters: Any = None,
        *,
        receive_own_messages: bool = False,
        fd: bool = False,
        **kwargs: Any,
    ) -> None:
        name = check_channel(channel)
        self.channel = name
        self.channel_info = f"{INTERFACE} channel {name}"
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self.receive_own_messages = receive_own_messages
        #: Frames not delivered to a peer whose queue was full (it stopped reading).
        self.frames_dropped = 0
        #: Packets received that are no frame of :func:`encode_frame`'s: counted, dropped.
        self.frames_malformed = 0
        self._malformed_logged_at = -float("inf")
        self._dir = root_dir() / name
        self._peers: tuple[socket.socket, ...] = ()
        self._lock = threading.Lock()
        self._own: deque[Message] = deque()
        self._hot: socket.socket | None = None
        self._drop_logged_at = -float("inf")
        trace = os.environ.get(TRACE_ENV)
        self._trace_path = Path(trace) if trace else None
        self._trace = array.array("d")
        #: when (perf_counter) the current ``recv`` was called; noted only when tracing
        self._called = math.nan
        if self._trace_path is not None:  # the probe: shadow the method, nothing else
            self._recv_internal = self._traced_recv_internal  # type: ignore[method-assign]
        self._listener, self._path = self._listen()
        try:
            self._join()
            super().__init__(channel=name, can_filters=can_filters, **kwargs)
        except BaseException:
            self._close_all()
            raise
        log.debug("%s: %s, %d peers", self.channel_info, self._path, len(self._peers))

    @property
    def local_address(self) -> tuple[socket.AddressFamily, str]:
        """The address family and the address this bus's socket is bound to: ``AF_UNIX``
        and a (hidden) path in the channel's folder, never an IP address."""
        return self._listener.family, self._listener.getsockname()

    @property
    def peer_count(self) -> int:
        """How many other buses this one sends to (as of the last send or receive)."""
        self._accept()
        return len(self._peers)

    # ------------------------------------------------------------------ joining
    def _listen(self) -> tuple[socket.socket, Path]:
        """Listen at a hidden name, then rename it into place, so every visible name in
        the channel folder accepts connections."""
        root = root_dir()
        base = f"{os.getpid()}-{next(_SERIAL)}"  # unique among the live processes' buses
        for attempt in range(3):
            _private_dir(root)
            self._dir.mkdir(mode=0o700, exist_ok=True)
            tmp, final = self._dir / f".{base}", self._dir / base
            if len(str(tmp)) > _UNIX_PATH_MAX:
                raise CanInitializationError(
                    f"{INTERFACE}: socket path {tmp} is longer than {_UNIX_PATH_MAX} bytes; "
                    f"set {ROOT_ENV} to a shorter folder"
                )
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            _unlink(tmp)  # left by a process of the same ID that died while opening
            try:
                sock.bind(str(tmp))
                sock.listen(64)
                sock.setblocking(False)
                os.rename(tmp, final)
            except FileNotFoundError:  # the last bus removed the folder just now: again
                sock.close()
                if attempt == 2:
                    raise
                continue
            except BaseException:
                sock.close()
                raise
            return sock, final
        raise AssertionError("unreachable")

    def _join(self) -> None:
        """Connect to every bus already on the channel; remove what nobody listens at."""
        peers = []
        for entry in os.scandir(self._dir):
            if entry.name.startswith(".") or entry.path == str(self._path):
                continue
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            sock.settimeout(1.0)
            try:
                sock.connect(entry.path)
            except (ConnectionRefusedError, FileNotFoundError):
                sock.close()
                _unlink(entry.path)  # its bus ended without closing (killed)
                continue
            except OSError as exc:
                sock.close()
                log.warning("%s: cannot connect to %s: %s", self.channel_info, entry.path, exc)
                continue
            peers.append(self._ready(sock))
        self._peers = tuple(peers)

    def _ready(self, sock: socket.socket) -> socket.socket:
        sock.setblocking(False)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SEND_BUFFER)
        if self._trace_path is None:
            return sock
        traced = _TracedSocket(self, sock.detach())
        with contextlib.suppress(OSError):
            traced.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        return traced

    def _accept(self) -> None:
        """Take the connections of buses that joined since the last call."""
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if self._is_shutdown:
                    return
                raise CanOperationError(f"{self.channel_info}: accept failed: {exc}") from exc
            with self._lock:
                self._peers = (*self._peers, self._ready(sock))

    def _drop_peer(self, sock: socket.socket) -> None:
        with self._lock:
            self._peers = tuple(p for p in self._peers if p is not sock)
        if self._hot is sock:
            self._hot = None
        sock.close()

    # ------------------------------------------------------------------ traffic
    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the channel: every other bus open now receives it (``timeout``
        is not used: a send never waits)."""
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: the bus is shut down")
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise CanOperationError(
                f"{self.channel_info}: a CAN FD frame "
                f"(0x{msg.arbitration_id:X}) on a classic CAN bus "
                "(open it with fd=True)"
            )
        self._accept()
        ts = time.time()
        packet = encode_frame(msg, ts)
        for sock in self._peers:
            try:
                sock.send(packet, _SEND_FLAGS)
            except BlockingIOError:
                self._dropped(msg)
            except OSError:  # the peer closed (EPIPE, ECONNRESET): it left the channel
                self._drop_peer(sock)
        if self.receive_own_messages:
            own = decode_frame(packet, self.channel)
            if own is not None:
                own.is_rx = False
                self._own.append(own)

    def _dropped(self, msg: Message) -> None:
        self.frames_dropped += 1
        now = time.monotonic()
        if now - self._drop_logged_at >= 1.0:
            self._drop_logged_at = now
            log.warning(
                "%s: a peer's queue is full, frame 0x%X not delivered to it (%d dropped so far)",
                self.channel_info,
                msg.arbitration_id,
                self.frames_dropped,
            )

    def _frame(self, packet: bytes) -> Message | None:
        """The frame in ``packet``; None (counted, logged at most once a second) if it is
        malformed."""
        msg = decode_frame(packet, self.channel)
        if msg is None:
            self.frames_malformed += 1
            now = time.monotonic()
            if now - self._malformed_logged_at >= 1.0:
                self._malformed_logged_at = now
                log.warning(
                    "%s: a malformed packet of %d bytes dropped (%d so far)",
                    self.channel_info,
                    len(packet),
                    self.frames_malformed,
                )
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._own:
            return self._own.popleft(), False
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: the bus is shut down")
        hot = self._hot
        if hot is not None:  # in a burst the last socket read usually has the next frame
            try:
                packet = hot.recv(_MAX_PACKET)
            except BlockingIOError:
                pass
            except OSError:
                self._drop_peer(hot)
            else:
                if not packet:
                    self._drop_peer(hot)
                elif (msg := self._frame(packet)) is not None:
                    return msg, False
        end = None if timeout is None else time.monotonic() + timeout
        listener = self._listener
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            peers = self._peers
            try:
                ready, _, _ = select.select([listener, *peers], [], [], left)
            except (OSError, ValueError) as exc:
                if self._is_shutdown:
                    return None, False
                if peers is not self._peers:  # another thread dropped a peer meanwhile
                    continue
                raise CanOperationError(f"{self.channel_info}: select failed: {exc}") from exc
            for sock in ready:
                if sock is listener:
                    self._accept()
                    continue
                try:
                    packet = sock.recv(_MAX_PACKET)
                except BlockingIOError:
                    continue
                except OSError:
                    self._drop_peer(sock)
                    continue
                if not packet:  # the peer shut down
                    self._drop_peer(sock)
                    continue
                self._hot = sock
                msg = self._frame(packet)
                if msg is not None:
                    return msg, False
            if self._own:
                return self._own.popleft(), False
            if end is not None and time.monotonic() >= end:
                return None, False

    def _traced_recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        """:meth:`_recv_internal`, noting when it was called (the probe's ``called_s``)."""
        self._called = time.perf_counter()
        return LoopbackBus._recv_internal(self, timeout)

    # ------------------------------------------------------------------ life cycle
    def shutdown(self) -> None:
        """Leave the channel: close every connection, remove this bus's socket file (and
        the channel's folder when it was the last bus)."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._close_all()

    def _close_all(self) -> None:
        for sock in self._peers:
            sock.close()
        self._peers = ()
        self._listener.close()
        _unlink(self._path)
        if self._trace_path is not None and self._trace:
            try:
                with open(self._trace_path, "ab") as f:
                    self._trace.tofile(f)
            except OSError as exc:
                log.warning(
                    "%s: cannot write the trace %s: %s", self.channel_info, self._trace_path, exc
                )
            self._trace = array.array("d")
        with contextlib.suppress(OSError):  # other buses are still on the channel
            self._dir.rmdir()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """The channels that have a bus open on this machine now."""
        try:
            return [
                {"interface": INTERFACE, "channel": d.name}
                for d in os.scandir(root_dir())
                if d.is_dir()
            ]
        except OSError:
            return []


class _TracedSocket(socket.socket):
    """A connection of a traced bus: each packet read is noted in the bus's trace (see
    :data:`TRACE_FIELDS`), with the kernel's receive timestamp from ``recvmsg``."""

    def __init__(self, bus: LoopbackBus, fd: int) -> None:
        super().__init__(socket.AF_UNIX, socket.SOCK_SEQPACKET, fileno=fd)
        self._bus = bus

    def recv(self, bufsize: int, flags: int = 0) -> bytes:
        packet, ancillary, _, _ = self.recvmsg(bufsize, _STAMP_SPACE, flags)
        read = time.perf_counter()
        wall = time.time() - read  # the wall clock less the monotonic one, now
        queued = math.nan
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
                sec, ns = _TIMESPEC.unpack_from(data)
                queued = sec - wall + ns * 1e-9
        if len(packet) >= _HEADER.size:
            sent, can_id = struct.unpack_from("<dI", packet)
            self._bus._trace.extend((sent - wall, queued, self._bus._called, read, float(can_id)))
        return packet


def read_trace(path: str | Path) -> dict[str, list[float]]:
    """The records of a trace file (:data:`TRACE_FIELDS` to their values, in the order
    the frames were read); empty lists if there is no file."""
    values = array.array("d")
    with contextlib.suppress(FileNotFoundError), open(path, "rb") as f:
        values.frombytes(f.read())
    n = len(TRACE_FIELDS)
    del values[len(values) - len(values) % n :]  # a record cut short by a full disk
    return {name: values[i::n].tolist() for i, name in enumerate(TRACE_FIELDS)}


def _unlink(path: str | Path) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)
