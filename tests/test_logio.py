"""CAN log reading and writing: candump parser, python-can formats, python-can writers."""

from __future__ import annotations

import gzip
import io
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fpev_can.errors import LogFormatError
from fpev_can.logio import Frames, TrafficLog, candump, open_log_writer, read_log, sniff_format
from fpev_can.logio.candump import parse_bytes, parse_line, parse_stream
from fpev_can.logio.candump_fast import fast_log_lines
from fpev_can.logio.frames import ReadReport

RAV4 = Path("/work/shared/data/comma2k19-rav4/rav4_2018-08-02_seg40_bus0.log")
needs_rav4 = pytest.mark.skipif(not RAV4.exists(), reason=f"{RAV4} not present")


def columns(frames: Frames) -> dict:
    """Every column as plain Python values, payloads cut to their length."""
    return {
        "t": frames.t.tolist(),
        "can_id": frames.can_id.tolist(),
        "is_extended": frames.is_extended.tolist(),
        "is_remote": frames.is_remote.tolist(),
        "is_error": frames.is_error.tolist(),
        "is_fd": frames.is_fd.tolist(),
        "fd_flags": frames.fd_flags.tolist(),
        "dlc": frames.dlc.tolist(),
        "payload": frames.payloads(),
        "channel": [frames.channel_name(i) for i in range(len(frames))],
    }


# --- the real RAV4 log ------------------------------------------------------------------


@needs_rav4
def test_rav4_log_matches_python_can_reader():
    frames, report = read_log(RAV4)
    messages = list(can.CanutilsLogReader(RAV4))
    assert len(frames) == len(messages) == 53800
    assert frames.t.tolist() == [m.timestamp for m in messages]  # bit-exact floats
    assert frames.can_id.tolist() == [m.arbitration_id for m in messages]
    assert frames.payloads() == [bytes(m.data) for m in messages]
    assert frames.dlc.tolist() == [m.dlc for m in messages]
    assert frames.is_extended.tolist() == [m.is_extended_id for m in messages]
    assert {frames.channel_name(i) for i in range(len(frames))} == {"can0"}
    assert frames.line.tolist() == list(range(1, 53801))
    t = np.array([m.timestamp for m in messages])
    assert report.ok and report.fmt == "candump-L"
    assert (report.lines_read, report.frames, report.bad_count) == (53800, 53800, 0)
    assert report.out_of_order == int((np.diff(t) < 0).sum())
    assert report.repeated_timestamps == int((np.diff(t) == 0).sum()) > 0


@needs_rav4
def test_rav4_wheel_speeds_select():
    frames, _ = read_log(RAV4)
    wheels = frames.select_ids([0xAA])
    assert 4800 < len(wheels) < 5200  # about 83 Hz for 60 s
    assert set(wheels.can_id.tolist()) == {0xAA}
    lengths = [len(payload) for _, _, payload in wheels.iter_frames()]
    assert lengths == wheels.dlc.tolist() and max(lengths) == 8  # trailing zeros dropped


# --- candump -L edge cases ---------------------------------------------------------------

SYNTHETIC = b"""\
(1436509052.249713) vcan0 044#2A366C2BBA
(1436509052.249800) vcan0 12345678#1122
(1436509052.249900) vcan0 123#R
(1436509052.250000) vcan0 123#R4

# a comment
(1436509052.250100) vcan0 123##1DEADBEEF
(1436509052.250200) vcan0 20000080#0000000000000000
(1436509052.2503
(1436509052.250400) vcan0 04
\x89PNG\x00\x1a garbage
(1436509052.250500) vcan0 044#2G
(1436509052.250600) vcan0 044#2A3
(1436509052.250700) vcan0 844#00
(1436509052.250800) vcan0 1FFFFFFFF#00
(1436509052.250900) vcan0 E0000000#00
(1436509052.240000) vcan0 055#01
(1436509052.240000) vcan0 056#02
(1436509052.241000) vcan0 123##30011223344556677889900112233
(1436509052.242000) vcan0 123#112233445566778899
(1436509052.243000) vcan0 123#11
"""

SYNTHETIC_BAD = {
    9: "truncated",
    10: "truncated",
    11: "garbage",
    12: "bad hex",
    13: "odd hex digits",
    14: "ID too large",
    15: "ID too large",
    16: "ID too large",
    20: "data too long",
}


def test_synthetic_log_frames_and_report(tmp_path):
    path = tmp_path / "synthetic.log"
    path.write_bytes(SYNTHETIC)
    frames, report = read_log(path)
    assert {b.line: b.reason for b in report.bad_lines} == SYNTHETIC_BAD
    assert report.bad_count == len(SYNTHETIC_BAD)
    assert report.bad_by_reason["ID too large"] == 3
    assert (report.lines_read, report.empty_lines, report.comment_lines) == (21, 1, 1)
    assert frames.line.tolist() == [1, 2, 3, 4, 7, 8, 17, 18, 19, 21]
    assert report.frames == len(frames) == 10
    assert report.out_of_order == 1 and report.repeated_timestamps == 1
    assert not frames.is_time_sorted()
    got = columns(frames)
    assert got["can_id"] == [0x044, 0x12345678, 0x123, 0x123, 0x123, 0x80, 0x55, 0x56, 0x123, 0x123]
    assert got["is_extended"] == [False, True] + [False] * 8
    assert got["is_remote"] == [False, False, True, True] + [False] * 6
    assert got["is_error"] == [False] * 5 + [True] + [False] * 4
    assert got["is_fd"] == [False] * 4 + [True] + [False] * 3 + [True, False]
    assert got["fd_flags"] == [0] * 4 + [1] + [0] * 3 + [3, 0]
    assert got["dlc"] == [5, 2, 0, 4, 4, 8, 1, 1, 14, 1]
    assert got["payload"][4] == bytes.fromhex("DEADBEEF")
    assert got["payload"][8] == bytes.fromhex("0011223344556677889900112233")
    assert got["payload"][2] == got["payload"][3] == b""
    assert frames.data.shape == (10, 64)
    assert report.bad_lines[4].text == "(1436509052.250600) vcan0 044#2A3"
    assert "\\x89" in report.bad_lines[2].text  # binary shown escaped


def test_sort_by_time_is_stable_and_reports_order():
    text = b"".join(
        f"({t:.6f}) can0 {i:03X}#\n".encode() for i, t in enumerate([3.0, 1.0, 2.0, 1.0, 1.0, 0.5])
    )
    frames, report = parse_bytes(text)
    assert report.out_of_order == 3 and frames.out_of_order_count() == 3
    ordered = frames.sort_by_time()
    assert ordered.is_time_sorted() and ordered.sort_by_time() is ordered
    assert ordered.can_id.tolist() == [5, 1, 3, 4, 2, 0]  # equal times keep file order
    assert ordered.line.tolist() == [6, 2, 4, 5, 3, 1]


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"(1436509052.249713) vcan0 123#R9", "bad DLC"),
        (b"(1436509052.249713) vcan0 123##G00", "bad FD flags"),
        (b"(1436509052.249713) vcan0 123##", "truncated"),
        (b"(1436509052.249713) vcan0 123###00", "CAN XL not supported"),
        (b"(1436509052.249713) vcan0 12#00", "bad ID"),
        (b"(1436509052.249713) vcan0 XYZ#00", "bad ID"),
        (b"(1436509052.249713) vcan0 #00", "bad ID"),
        (b"(abc) vcan0 123#00", "bad timestamp"),
        (b"(1e5) vcan0 123#00", "bad timestamp"),
        (b"(nan) vcan0 123#00", "bad timestamp"),
        (b"(1.0) 123#00", "garbage"),
        (b"(1.0) vcan0 123#00 extra words", "trailing garbage"),
        (b"(1.0) vcan0", "truncated"),
        (b"(1.0) vcan0 123#1122334455667788_3", "bad DLC"),
        (b"vcan0 123#00", "garbage"),
    ],
)
def test_bad_line_reasons(line, reason):
    with pytest.raises(candump.LineError) as caught:
        parse_line(line)
    assert caught.value.args[0] == reason
    frames, report = parse_bytes(b"(1.0) can0 001#00\n" + line + b"\n")
    assert len(frames) == 1 and report.bad_lines[0].line == 2
    assert report.bad_lines[0].reason == reason


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (b"(1.5) vcan0 123#1122 R", (0x123, b"\x11\x22")),  # python-can's direction column
        (b"(1.5) vcan0 123#1122 T", (0x123, b"\x11\x22")),
        (b"(1.5) vcan0 123#11.22.33", (0x123, b"\x11\x22\x33")),  # can-utils dot separators
        (b"(1.5) vcan0 123#1122334455667788_E", (0x123, bytes(range(0x11, 0x99, 0x11)))),
        (b"(1.5)\tvcan0\t123#aa", (0x123, b"\xaa")),
        (b"(0000000001.500000)  vcan0 7FF#", (0x7FF, b"")),
        (b"(1.5) vcan0 1FFFFFFF#FF", (0x1FFFFFFF, b"\xff")),
    ],
)
def test_accepted_log_variants(line, expected):
    frames, report = parse_bytes(line + b"\r\n")
    assert report.bad_count == 0, report.bad_lines
    assert (frames.t[0], frames.can_id[0], frames.payload(0)) == (1.5, *expected)


def test_timestamps_are_bit_exact_beyond_float_integer_range():
    # 63715520512183323 > 2**53: the vectorised path must hand this line to float().
    frames, _ = parse_bytes(b"(63715520512.183323) can0 123#00\n(1.5) can0 123#00\n")
    assert frames.t.tolist() == [float("63715520512.183323"), 1.5]


def test_chunk_boundaries_do_not_change_the_result():
    whole, report = parse_bytes(SYNTHETIC)
    small = ReadReport()
    pieces = parse_stream(io.BytesIO(SYNTHETIC), small, chunk_bytes=37)
    assert columns(pieces) == columns(whole)
    assert pieces.line.tolist() == whole.line.tolist()
    assert [(b.line, b.reason) for b in small.bad_lines] == [
        (b.line, b.reason) for b in report.bad_lines
    ]


def test_bad_line_examples_are_capped_but_all_counted():
    text = b"".join(b"(1.0) can0 12G#00\n" for _ in range(150)) + b"(2.0) can0 123#00\n"
    frames, report = parse_bytes(text)
    assert len(frames) == 1 and report.bad_count == 150
    assert len(report.bad_lines) == 100 and report.bad_by_reason == {"bad ID": 150}
    assert report.bad_lines[-1].line == 100


def test_file_without_trailing_newline_and_crlf():
    frames, report = parse_bytes(b"(1.0) can0 123#01\r\n(2.0) can0 124#02")
    assert frames.can_id.tolist() == [0x123, 0x124] and report.lines_read == 2
    assert frames.payloads() == [b"\x01", b"\x02"]


def fast_path_share(text: bytes) -> float:
    """Fraction of the lines the vectorised path decodes by itself."""
    a = np.frombuffer(text, np.uint8)
    ends = np.flatnonzero(a == 10)
    starts = np.r_[0, ends[:-1] + 1]
    done, _ = fast_log_lines(a, starts, ends)
    return float(done.mean())


def test_vectorised_path_takes_the_plain_lines():
    plain = (
        b"(1436509052.249713) vcan0 044#2A366C2BBA\n"
        b"(1436509052.249714) vcan0 12345678#\n"
        b"(1436509052.249715) can1 20000080#0000000000000000\n"
        b"(1436509052.249716)  can1 7FF#0102030405060708 R\n"
        b"(99.5) vcan0 001#01 T\n"
        b"(99.5) vcan0 001##100\n"
        b"(99.5) vcan0 001##3" + b"A5" * 64 + b"\n"
        b"(99.5) vcan0 001#R\n(99.5) vcan0 12345678#R8\n"
    )
    assert fast_path_share(plain) == 1.0
    frames, _report = parse_bytes(plain)
    assert frames.payload(6) == b"\xa5" * 64 and frames.fd_flags.tolist()[5:7] == [1, 3]
    assert frames.is_remote.tolist() == [False] * 7 + [True, True]
    assert frames.dlc.tolist()[-2:] == [0, 8] and frames.payloads()[-2:] == [b"", b""]
    odd = (
        b"(1.0) vcan0 123#R9\n(1.0) vcan0 123#1.2\n(1.0) c 1#\n(1.0) vcan0 123###00\n"
        b"(1.0) vcan0 123#1122334455667788_E\n(1.0) vcan0 123##" + b"00" * 65 + b"\n"
    )
    assert fast_path_share(odd) == 0.0
    if RAV4.exists():
        assert fast_path_share(RAV4.read_bytes()) == 1.0


# --- fast path against the line-by-line parser -----------------------------------------

frame_strategy = st.tuples(
    st.floats(0, 2e9, allow_nan=False).map(lambda t: round(t, 6)),
    st.sampled_from(["can0", "vcan0", "slcan12"]),
    st.booleans(),  # extended
    st.integers(0, 0x1FFFFFFF),
    st.binary(max_size=8),
    st.sampled_from(["", " R", " T"]),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(frame_strategy, min_size=1, max_size=40))
def test_vectorised_path_equals_line_parser(rows):
    lines = []
    for t, channel, extended, ident, data, direction in rows:
        ident_text = f"{ident:08X}" if extended else f"{ident & 0x7FF:03X}"
        lines.append(f"({t:.6f}) {channel} {ident_text}#{data.hex().upper()}{direction}")
    text = ("\n".join(lines) + "\n").encode()
    frames, report = parse_bytes(text)
    assert report.bad_count == 0 and len(frames) == len(rows)
    assert fast_path_share(text) > 0  # at least the first prefix shape is vectorised
    for i, line in enumerate(lines):
        t, channel, can_id, ext, _remote, error, _fd, _flags, dlc, data = parse_line(line.encode())
        assert (
            frames.t[i],
            frames.channel_name(i),
            frames.can_id[i],
            frames.is_extended[i],
            frames.is_error[i],
            frames.dlc[i],
            frames.payload(i),
        ) == (t, channel, can_id, ext, error, dlc, data)
        assert frames.t[i] == float(line[1 : line.index(")")])


@settings(max_examples=300, deadline=None)
@given(
    st.binary(max_size=60)
    | st.text("()#[]. 0123456789ABCDEFRrx-:_'vcan\t", max_size=60).map(str.encode)
)
def test_line_parser_never_raises_anything_but_line_error(line):
    try:
        parse_line(line.replace(b"\n", b""))
    except candump.LineError as bad:
        reason = bad.args[0]
    else:
        reason = None
    assert reason is None or reason in candump.REASONS
    frames, report = parse_bytes(line)  # the chunk parser never raises at all
    assert (
        report.bad_count + report.empty_lines + report.comment_lines + len(frames)
        == report.lines_read
    )


# --- writer -----------------------------------------------------------------------------


def random_messages(n: int, seed: int = 1) -> list[can.Message]:
    """Data frames of every kind python-can's writers carry (standard, extended, CAN FD)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = rng.choice(["std", "ext", "fd"], p=[0.6, 0.25, 0.15])
        fd = kind == "fd"
        length = int(rng.choice([0, 1, 8, 12, 16, 64])) if fd else int(rng.integers(0, 9))
        out.append(
            can.Message(
                timestamp=round(1_767_225_600 + i * 0.001 + rng.random() * 1e-4, 6),
                arbitration_id=int(rng.integers(0, 0x1FFFFFFF if kind == "ext" else 0x7FF)),
                data=rng.bytes(length),
                is_extended_id=kind == "ext",
                is_fd=fd,
                bitrate_switch=fd and bool(rng.integers(0, 2)),
                is_rx=bool(rng.integers(0, 2)),
            )
        )
    return out


@pytest.mark.parametrize(
    "suffix", [".log", ".log.gz", ".asc", ".blf", ".trc", ".csv", ".db", ".mf4"]
)
def test_every_writer_format_reads_back_with_ours_and_python_can(tmp_path, suffix):
    if suffix == ".mf4":
        pytest.importorskip("asammdf", reason="the mf4 extra (asammdf) is not installed")
    path = tmp_path / f"round{suffix}"
    written = random_messages(300)
    if suffix == ".trc":  # python-can's TRCWriter skips CAN FD frames (with a warning)
        written = [m for m in written if not m.is_fd]
    with TrafficLog(path, channel="vcan0") as log:
        for m in written:
            (log.received if m.is_rx else log.sent)(m, m.timestamp)
    frames, report = read_log(path)
    assert report.ok and report.bad_count == 0 and len(frames) == len(written)
    got = columns(frames)
    theirs = list(can.LogReader(path))
    offset = written[0].timestamp if suffix.startswith(".asc") else 0.0  # ASC: relative
    assert got["t"] == pytest.approx([m.timestamp - offset for m in written], abs=1e-6)
    assert got["t"] == pytest.approx([m.timestamp for m in theirs], abs=1e-6)
    for values in (
        got,
        {
            "can_id": [m.arbitration_id for m in theirs],
            "payload": [bytes(m.data) for m in theirs],
            "is_extended": [m.is_extended_id for m in theirs],
        },
    ):
        assert values["can_id"] == [m.arbitration_id for m in written]
        assert values["payload"] == [bytes(m.data) for m in written]
        assert values["is_extended"] == [m.is_extended_id for m in written]
    if suffix not in (".csv", ".db"):  # python-can's CSV and SQLite keep no FD flag
        assert got["is_fd"] == [m.is_fd for m in written]


def test_candump_log_lines_carry_the_direction_and_read_back(tmp_path):
    path = tmp_path / "dir.log"
    with TrafficLog(path, channel="vcan0") as log:
        log.received(
            can.Message(
                arbitration_id=0x12, data=b"\xde\xad", is_extended_id=False, channel="fpev-demo-1"
            ),
            1.5,
        )
        log.sent(can.Message(arbitration_id=0x1ABCDE, data=b"\x01", is_extended_id=True), 2.0)
    assert path.read_text().splitlines() == [
        "(1.500000) vcan0 012#DEAD R",
        "(2.000000) vcan0 001ABCDE#01 T",
    ]
    frames, report = read_log(path)
    assert report.bad_count == 0 and frames.can_id.tolist() == [0x12, 0x1ABCDE]
    assert frames.payloads() == [b"\xde\xad", b"\x01"]


def test_unknown_or_missing_suffix_is_a_clear_error(tmp_path):
    with pytest.raises(LogFormatError, match=r"x\.foo: unknown log format '\.foo'.*\.asc"):
        open_log_writer(tmp_path / "x.foo")
    with pytest.raises(LogFormatError, match="no suffix"):
        open_log_writer(tmp_path / "x")


# --- default candump output ---------------------------------------------------------------

DEFAULT_TEXT = b"""\
  vcan0  123   [4]  DE AD BE EF
  vcan0  12345678   [2]  01 02
  vcan0  123   [2]  remote request
  vcan0  123  [12]  00 11 22 33 44 55 66 77 88 99 AA BB
  vcan0  123   [4]  DE AD BE
  vcan0  123   [4]  DE AD BE EF   '....'
  can0  20000080   [8]  00 00 00 00 00 00 00 00   ERRORFRAME
\tcontroller-problem{rx-error-warning}
  vcan0  TX B -  456  [08]  01 02 03 04 05 06 07 08
  vcan0  123   [9]  00
  vcan0  123   [2]  ZZ 00
"""


def test_default_candump_format_untimed(tmp_path):
    path = tmp_path / "screen.txt"
    path.write_bytes(DEFAULT_TEXT)
    frames, report = read_log(path)
    assert report.fmt == "candump"
    assert {b.line: b.reason for b in report.bad_lines} == {
        5: "DLC mismatch",
        10: "bad DLC",
        11: "bad hex",
    }
    assert report.comment_lines == 1
    got = columns(frames)
    assert frames.line.tolist() == [1, 2, 3, 4, 6, 7, 9]
    assert got["can_id"] == [0x123, 0x12345678, 0x123, 0x123, 0x123, 0x80, 0x456]
    assert got["is_extended"] == [False, True, False, False, False, False, False]
    assert got["is_remote"] == [False, False, True, False, False, False, False]
    assert got["is_error"] == [False] * 5 + [True, False]
    assert got["is_fd"] == [False, False, False, True, False, False, True]
    assert got["fd_flags"][-1] == 1
    assert got["dlc"] == [4, 2, 2, 12, 4, 8, 8]
    assert got["payload"][3] == bytes.fromhex("00112233445566778899AABB")
    assert np.isnan(frames.t).all() and any("NaN" in n for n in report.notes)


def test_default_candump_format_with_absolute_timestamps():
    text = (
        b"(1436509052.249713)  vcan0  123   [4]  DE AD BE EF\n"
        b"(1436509052.249813)  vcan0  124   [0] \n"
        b"(2015-07-10 08:17:32.249713)  vcan0  125   [1]  01\n"
    )
    frames, report = parse_bytes(text)
    assert report.bad_count == 0
    assert frames.t[:2].tolist() == [1436509052.249713, 1436509052.249813]
    assert frames.payloads()[:2] == [b"\xde\xad\xbe\xef", b""]
    assert frames.can_id[2] == 0x125 and np.isfinite(frames.t[2])


# --- whole-file conditions ------------------------------------------------------------------


def test_empty_file(tmp_path):
    path = tmp_path / "empty.log"
    path.write_bytes(b"")
    frames, report = read_log(path)
    assert len(frames) == 0 and not report.ok and report.error == "empty file"


def test_binary_garbage_file(tmp_path):
    path = tmp_path / "garbage.log"
    path.write_bytes(np.random.default_rng(3).bytes(20000))
    frames, report = read_log(path)
    assert len(frames) == 0 and not report.ok
    assert "binary" in report.error and report.bad_count > 0
    assert all(b.text.isprintable() for b in report.bad_lines)


def test_missing_file_and_unopenable_path(tmp_path):
    frames, report = read_log(tmp_path / "nope.log")
    assert len(frames) == 0 and "file not found" in report.error
    with pytest.raises(LogFormatError):
        read_log(tmp_path)  # a directory
    (tmp_path / "x.log").write_bytes(b"(1.0) can0 123#00\n")
    with pytest.raises(LogFormatError):
        read_log(tmp_path / "x.log", fmt="pcap")


def test_gzip_and_progress(tmp_path):
    path = tmp_path / "trace.log.gz"
    body = b"".join(f"({i / 1000:.6f}) can0 0AA#{i % 256:02X}\n".encode() for i in range(5000))
    path.write_bytes(gzip.compress(body))
    calls = []
    frames, report = read_log(path, progress=lambda done, total: calls.append((done, total)))
    assert len(frames) == 5000 and report.ok
    assert calls and calls[-1] == (path.stat().st_size, path.stat().st_size)

    class Bar:  # the tqdm interface that read_log uses
        total, n = None, 0

        def update(self, k):
            self.n += k

    bar = Bar()
    read_log(path, progress=bar)
    assert bar.total == bar.n == path.stat().st_size


def test_format_sniffing(tmp_path):
    assert sniff_format("x.log", b"(1.0) can0 123#00\n") == "candump"
    assert sniff_format("x.txt", b"\n  vcan0  123   [1]  00\n") == "candump"
    assert sniff_format("x.dump", b"(1.0)  vcan0  123   [1]  00\n") == "candump"
    assert sniff_format("x.log", b"date Mon Jan 1 00:00:00.000 2024\nbase hex\n") == "asc"
    assert sniff_format("x.bin", b"LOGG\x90\x00") == "blf"
    assert sniff_format("x.asc", b"") == "asc"
    assert sniff_format("x.trc", b";$FILEVERSION=2.1\n") == "trc"


# --- python-can formats -------------------------------------------------------------------


def python_can_messages() -> list[can.Message]:
    return [
        can.Message(
            timestamp=100.0 + i * 0.01,
            arbitration_id=0x100 + i,
            is_extended_id=i % 3 == 0,
            data=bytes(range(i % 9)),
            channel=0,
        )
        for i in range(30)
    ] + [
        can.Message(
            timestamp=100.5,
            arbitration_id=0x7AB,
            is_remote_frame=True,
            dlc=3,
            is_extended_id=False,
            channel=0,
        ),
        can.Message(
            timestamp=100.6,
            arbitration_id=0x123,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(24)),
            is_extended_id=False,
            channel=0,
        ),
    ]


@pytest.mark.parametrize(
    ("suffix", "writer_class"), [(".asc", can.ASCWriter), (".blf", can.BLFWriter)]
)
def test_python_can_formats_via_read_log(tmp_path, suffix, writer_class):
    path = tmp_path / f"trace{suffix}"
    sent = python_can_messages()
    writer = writer_class(path)
    for m in sent:
        writer.on_message_received(m)
    writer.stop()
    frames, report = read_log(path)
    assert report.ok and report.fmt == suffix[1:] and len(frames) == len(sent)
    got = columns(frames)
    assert got["can_id"] == [m.arbitration_id for m in sent]
    assert got["is_extended"] == [m.is_extended_id for m in sent]
    assert got["is_remote"] == [m.is_remote_frame for m in sent]
    assert got["is_fd"] == [m.is_fd for m in sent]
    assert got["payload"] == [b"" if m.is_remote_frame else bytes(m.data) for m in sent]
    assert got["dlc"][-2:] == [3, 24] and got["fd_flags"][-1] == 1
    assert frames.data.shape[1] == 64
    assert frames.line.tolist() == list(range(1, len(sent) + 1))
    dt = np.diff(frames.t)  # ASC stores times relative to the first frame
    assert np.allclose(dt, np.diff([m.timestamp for m in sent]), atol=2e-5)


def test_python_can_reader_failing_mid_file_keeps_frames(tmp_path):
    path = tmp_path / "broken.csv"
    rows = ["timestamp,arbitration_id,extended,remote,error,dlc,data"]
    rows += [f"{i}.5,0x{0x100 + i:x},0,0,0,1,AQ==" for i in range(4)]
    rows += ["this,is,not,a,csv,row", "9.5,0x200,0,0,0,1,AQ=="]
    path.write_text("\n".join(rows) + "\n")
    frames, report = read_log(path)
    assert frames.can_id.tolist() == [0x100, 0x101, 0x102, 0x103]
    assert frames.payloads() == [b"\x01"] * 4
    assert "record 5" in report.error and not report.ok
    assert report.bad_lines[0].line == 5 and report.bad_lines[0].reason == "reader error"


def test_garbage_blf_is_reported_not_raised(tmp_path):
    path = tmp_path / "garbage.blf"
    path.write_bytes(b"LOGG" + bytes(10))
    frames, report = read_log(path)
    assert len(frames) == 0 and "BLFReader" in report.error


# --- container ----------------------------------------------------------------------------


def test_frames_container_helpers():
    a, _ = parse_bytes(b"(1.0) can0 0AA#0102\n(2.0) can1 0B4#03\n(3.0) can0 0AA#R\n")
    b, _ = parse_bytes(b"(4.0) can1 123##0" + b"00" * 20 + b"\n")
    both = Frames.concat([a, Frames.empty(), b])
    assert len(both) == 4 and both.data.shape == (4, 64)
    assert [both.channel_name(i) for i in range(4)] == ["can0", "can1", "can0", "can1"]
    assert both.select_ids([0xAA]).t.tolist() == [1.0]  # the remote frame is left out
    assert both.select_ids([0xAA], data_only=False).t.tolist() == [1.0, 3.0]
    assert both.select_ids([0xAA], extended=True).t.tolist() == []
    assert list(both.iter_frames())[:2] == [(1.0, 0xAA, b"\x01\x02"), (2.0, 0xB4, b"\x03")]
    assert both.payload(3) == bytes(20) and both.payload(2) == b""
    assert len(Frames.empty()) == 0 and Frames.empty().is_time_sorted()


@pytest.mark.parametrize("name", ["rav4_2018-08-02_seg40_20-32s.log", "demo_lockstep.log"])
def test_payloads_in_one_pass_equal_each_frame_cut_to_its_length(repo, name):
    """All payloads at once (the replay's way) are each frame's own bytes: a real car's
    log whose frames are shorter than their DBC length, and remote and FD frames."""
    frames, _ = read_log(repo / "tests" / "data" / name)
    payloads = frames.payloads()
    assert payloads == [frames.payload(i) for i in range(len(frames))]
    assert any(len(p) < frames.data.shape[1] for p in payloads)
    mixed = Frames.concat([frames.take(slice(0, 50)), frames.take(slice(0, 3))])
    mixed.is_remote[[1, 51]] = True
    wide = np.zeros((len(mixed), 64), np.uint8)
    wide[:, :8] = mixed.data
    wide[2, 8:] = 0xA5
    mixed.data, mixed.dlc[2], mixed.is_fd[2] = wide, 64, True
    got = mixed.payloads()
    assert got == [mixed.payload(i) for i in range(len(mixed))]
    assert got[1] == got[51] == b"" and got[2] == bytes(wide[2]) and len(got[2]) == 64
    assert all(type(p) is bytes for p in got)
