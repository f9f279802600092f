"""The ``fpev-loopback`` python-can interface: frames between processes, filters, shutdown,
local addresses only."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from fpev_can.canbus.bus import BusOpenError, open_bus
from fpev_can.canbus.loopback import INTERFACE, ROOT_ENV, LoopbackBus, encode_frame, root_dir

READY_ID, STOP_ID = 0x700, 0x7FF

# A second process: opens the channel, says it is ready, answers every frame with its ID
# plus one and its data reversed, until STOP_ID.
ECHO = textwrap.dedent(f"""
    import sys, can
    bus = can.Bus(interface={INTERFACE!r}, channel=sys.argv[1])
    bus.send(can.Message(arbitration_id={READY_ID}, is_extended_id=False))
    while True:
        msg = bus.recv(10.0)
        if msg is None:
            sys.exit(3)
        if msg.arbitration_id == {STOP_ID}:
            break
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data[::-1],
                             is_extended_id=msg.is_extended_id))
    bus.shutdown()
""")


@pytest.fixture(autouse=True)
def loopback_root(monkeypatch) -> Iterator[Path]:
    # a short folder: a Unix socket's path has at most 107 bytes
    with tempfile.TemporaryDirectory(prefix="lb", dir="/tmp") as tmp:
        root = Path(tmp) / "lb"
        monkeypatch.setenv(ROOT_ENV, str(root))
        yield root


def _bus(channel: str = "t0", **kw) -> can.BusABC:
    return can.Bus(interface=INTERFACE, channel=channel, **kw)


def test_the_interface_is_registered_with_python_can():
    from can.interfaces import BACKENDS

    assert BACKENDS[INTERFACE] == ("fpev_can.canbus.loopback", "LoopbackBus")
    with _bus() as bus:
        assert isinstance(bus, LoopbackBus)


def test_two_processes_exchange_frames_both_ways():
    with _bus("echo") as bus:
        child = subprocess.Popen([sys.executable, "-c", ECHO, "echo"], env=os.environ.copy())
        try:
            ready = bus.recv(20.0)
            assert ready is not None and ready.arbitration_id == READY_ID
            sent = [(0x100 + k, bytes([k, k + 1, 255 - k]), k % 3 == 0) for k in range(200)]
            for can_id, data, ext in sent:
                bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=ext))
            got = [bus.recv(10.0) for _ in sent]
            bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
            assert child.wait(20) == 0
        finally:
            if child.poll() is None:
                child.kill()
    assert all(m is not None for m in got)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == [
        (i + 1, d[::-1], e) for i, d, e in sent
    ]
    assert all(m.channel == "echo" and m.is_rx for m in got)
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps) and stamps[0] > 1e9  # the sender's time.time()


def test_frames_reach_every_other_bus_and_not_the_sender():
    with _bus() as a, _bus() as b, _bus() as c:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        for rx in (b, c):
            m = rx.recv(2.0)
            assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x123, b"\x01")
        assert a.recv(0.05) is None
        assert b.recv(0.0) is None and c.recv(0.0) is None


def test_receive_own_messages():
    with _bus(receive_own_messages=True) as a, _bus() as b:
        a.send(can.Message(arbitration_id=0x42, data=b"\xaa", is_extended_id=False))
        own = a.recv(1.0)
        assert own is not None and own.arbitration_id == 0x42 and not own.is_rx
        assert b.recv(1.0).arbitration_id == 0x42


def test_filters_pass_only_the_matching_ids():
    flt = [{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}]
    with _bus() as tx, _bus(can_filters=flt) as rx:
        for can_id in (0x100, 0x200, 0x201, 0x200):
            tx.send(
                can.Message(
                    arbitration_id=can_id, data=bytes([can_id & 0xFF]), is_extended_id=False
                )
            )
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x200, 0x200]
        rx.set_filters(None)
        tx.send(can.Message(arbitration_id=0x100, is_extended_id=False))
        assert rx.recv(1.0).arbitration_id == 0x100


def test_fd_frames_need_an_fd_bus():
    with _bus(fd=True) as a, _bus(fd=True) as b, _bus() as classic:
        data = bytes(range(64))
        a.send(
            can.Message(
                arbitration_id=0x300,
                data=data,
                is_fd=True,
                bitrate_switch=True,
                is_extended_id=False,
            )
        )
        m = b.recv(1.0)
        assert m.is_fd and m.bitrate_switch and bytes(m.data) == data and m.dlc == 64
        assert classic.recv(1.0).is_fd
        with pytest.raises(can.CanOperationError, match="CAN FD frame"):
            classic.send(can.Message(arbitration_id=1, data=data, is_fd=True))


def test_shutdown_is_clean(loopback_root):
    a, b = _bus("sd"), _bus("sd")
    chan_dir = loopback_root / "sd"
    assert len(list(chan_dir.iterdir())) == 2
    assert a.peer_count == 1 and b.peer_count == 1
    b.shutdown()
    b.shutdown()  # twice is harmless
    assert len(list(chan_dir.iterdir())) == 1
    a.send(can.Message(arbitration_id=1, is_extended_id=False))  # b is gone: no error
    assert a.recv(0.01) is None
    assert a.peer_count == 0
    with pytest.raises(can.CanOperationError, match="shut down"):
        b.send(can.Message(arbitration_id=1))
    a.shutdown()
    assert not chan_dir.exists()  # the last bus removes the channel's folder


def test_a_killed_bus_leaves_nothing_that_blocks_the_channel(loopback_root):
    chan_dir = loopback_root / "st"
    loopback_root.mkdir(mode=0o700)
    chan_dir.mkdir(mode=0o700)
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stale.bind(str(chan_dir / "999-stale"))  # bound, never listening, file left behind
    stale.close()
    with _bus("st") as a, _bus("st") as b:
        assert not (chan_dir / "999-stale").exists()
        a.send(can.Message(arbitration_id=7, is_extended_id=False))
        assert b.recv(1.0).arbitration_id == 7


def test_a_peer_that_stops_reading_loses_frames_without_blocking_the_sender():
    with _bus() as tx, _bus() as stuck, _bus() as reader:
        n = 30_000
        for k in range(n):
            tx.send(
                can.Message(arbitration_id=0x10, data=k.to_bytes(2, "little"), is_extended_id=False)
            )
            assert reader.recv(1.0) is not None
        assert 0 < tx.frames_dropped < n
        assert stuck.recv(0.0) is not None  # what was queued is still there


def test_binds_unix_sockets_only(loopback_root):
    with _bus("addr") as bus:
        family, address = bus.local_address
        assert family == socket.AF_UNIX
        assert isinstance(address, str)
        assert Path(address).parent == loopback_root / "addr" == root_dir() / "addr"
        assert all(p.family == socket.AF_UNIX for p in bus._peers)
    assert oct((loopback_root).stat().st_mode & 0o777) == "0o700"


@pytest.mark.parametrize(
    "channel",
    [
        "192.168.1.20",
        "10.0.0.1:29536",
        "[::1]:5000",
        "::1",
        "127.0.0.1",
        "localhost:8080",
        "tcp://host:1",
    ],
)
def test_network_addresses_are_refused(channel):
    with pytest.raises(can.CanInitializationError, match="network address"):
        _bus(channel)
    with pytest.raises(BusOpenError, match=r"fpev-loopback.*network address"):
        open_bus(INTERFACE, channel)


@pytest.mark.parametrize("channel", ["", "a" * 33, "-x", "a b", "../up"])
def test_bad_channel_names_are_refused_naming_the_channel(channel):
    with pytest.raises(can.CanInitializationError) as exc:
        _bus(channel)
    assert repr(channel) in str(exc.value)


def test_a_folder_of_another_mode_is_refused(loopback_root):
    loopback_root.mkdir(mode=0o755)
    loopback_root.chmod(0o755)
    with pytest.raises(can.CanInitializationError, match="mode 0700"):
        _bus()


def test_available_configs_list_the_open_channels():
    with _bus("c1"), _bus("c2"):
        found = {c["channel"] for c in LoopbackBus._detect_available_configs()}
        assert found == {"c1", "c2"}


def test_a_notifier_thread_receives_while_peers_come_and_go():
    got: list[int] = []
    with _bus("nt") as rx, _bus("nt") as tx:
        listener = can.BufferedReader()
        notifier = can.Notifier(rx, [listener], timeout=0.05)
        try:
            for k in range(50):
                if k % 10 == 0:  # a bus joins and leaves while the thread is receiving
                    with _bus("nt") as passer_by:
                        passer_by.send(can.Message(arbitration_id=0x500, is_extended_id=False))
                tx.send(can.Message(arbitration_id=0x100 + k, is_extended_id=False))
            while len(got) < 55 and (m := listener.get_message(2.0)) is not None:
                got.append(m.arbitration_id)
        finally:
            notifier.stop()
    assert [i for i in got if i != 0x500] == [0x100 + k for k in range(50)]
    assert got.count(0x500) == 5


@pytest.mark.parametrize(
    "packet",
    [
        b"\x01" * 5,  # shorter than the header
        encode_frame(can.Message(arbitration_id=0x10, data=b"\x01\x02"), 1.0)[:-1],  # DLC 2, 1 byte
        encode_frame(can.Message(arbitration_id=0x800, is_extended_id=False), 1.0),  # 12 bits
        encode_frame(can.Message(arbitration_id=0x10, data=b""), float("nan")),
    ],
    ids=["short", "dlc", "id", "nan-time"],
)
def test_a_malformed_packet_is_counted_and_dropped(packet):
    """Whatever a peer writes into the channel's socket, the bus reads on: the packet is
    counted in frames_malformed, the next good frame comes through."""
    with _bus() as bus:
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        (path,) = [p for p in (root_dir() / "t0").iterdir() if not p.name.startswith(".")]
        raw.connect(str(path))  # as a peer joining the channel does
        try:
            raw.send(packet)
            raw.send(encode_frame(can.Message(arbitration_id=0x123, data=b"\x07"), 2.0))
            msg = bus.recv(2.0)
        finally:
            raw.close()
    assert msg is not None and msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x07"
    assert bus.frames_malformed == 1


def test_the_trace_probe_notes_each_hop_of_a_frame_and_is_off_by_default(tmp_path, monkeypatch):
    from fpev_can.canbus.loopback import TRACE_ENV, TRACE_FIELDS, read_trace

    trace = tmp_path / "trace.bin"
    with _bus("tr") as tx, _bus("tr") as rx:  # no probe: plain sockets, no file
        tx.send(can.Message(arbitration_id=0x10, is_extended_id=False))
        assert rx.recv(2.0) is not None
        assert all(type(p) is socket.socket for p in rx._peers)
    assert read_trace(trace) == {key: [] for key in TRACE_FIELDS}
    monkeypatch.setenv(TRACE_ENV, str(trace))
    got = []
    with _bus("tr") as tx, _bus("tr") as rx:
        for i in range(3):
            tx.send(can.Message(arbitration_id=0x100 + i, data=b"\x01", is_extended_id=False))
            got.append(rx.recv(2.0))
        assert rx.recv(0.001) is None  # a recv that returns nothing notes nothing
        later = threading.Timer(
            0.05, tx.send, (can.Message(arbitration_id=0x7F0, is_extended_id=False),)
        )
        later.start()  # sent while rx waits in recv
        got.append(rx.recv(2.0))
        later.join()
    rec = read_trace(trace)
    assert rec["can_id"] == [0x100, 0x101, 0x102, 0x7F0]
    # the sender's stamp, moved onto the monotonic clock
    wall = time.time() - time.perf_counter()
    assert rec["sent_s"] == pytest.approx([m.timestamp - wall for m in got], abs=1e-3)
    for sent, queued, called, read in zip(
        rec["sent_s"], rec["queued_s"], rec["called_s"], rec["read_s"], strict=True
    ):
        assert sent <= queued <= read  # the kernel's timestamp: queued at the receiver
        assert called <= read
    # the first three were in the socket before recv was called, the last was not
    assert all(c >= q for q, c in zip(rec["queued_s"][:3], rec["called_s"][:3], strict=True))
    assert rec["called_s"][3] < rec["queued_s"][3]
