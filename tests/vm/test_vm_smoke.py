"""Real SocketCAN in the VM: vcan0 comes up, can-utils and python-can talk both ways.

Guest side: guest_smoke.sh. Files kept in ``<vm-out>/steps/smoke/``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from fpev_can.logio import read_log

PROJECT_LOG = Path(__file__).parents[1] / "data" / "demo_lockstep.log"

pytestmark = [pytest.mark.vm, pytest.mark.vm_step("smoke")]

# candump -L: "(1700000000.123456) vcan0 123#DEADBEEF"
_CANDUMP_L = re.compile(
    r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#([0-9A-Fa-f]*)$"
)


def parse_candump_l(text: str) -> list[tuple[str, int, bool, str]]:
    """(channel, id, extended, DATA) per frame; raises on a line that is not a frame."""
    frames = []
    for line in text.splitlines():
        if not line.strip():
            continue
        m = _CANDUMP_L.match(line.strip())
        assert m, f"not a candump -L line: {line!r}"
        _, chan, ident, data = m.groups()
        frames.append((chan, int(ident, 16), len(ident) == 8, data.upper()))
    return frames


@pytest.fixture(scope="module")
def smoke(vm_session):
    step = vm_session.step("smoke")
    step.check()
    return step


@pytest.fixture(scope="module")
def candump(smoke):
    frames = parse_candump_l((smoke.out / "candump.log").read_text())
    took = f" in {smoke.seconds:.0f} s" if smoke.seconds is not None else ""
    print(f"\nVM smoke: {len(frames)} frames captured{took}: {smoke.out / 'candump.log'}")
    return frames


@pytest.fixture(scope="module")
def python_can(smoke):
    return json.loads((smoke.out / "python_can.json").read_text())


def test_vcan0_is_a_vcan_link_and_up(smoke):
    link = (smoke.out / "link.txt").read_text()
    assert "vcan0" in link and "link/can" in link and ",UP" in link
    assert re.search(r"^\s*vcan\b", link, re.M), link


def test_candump_captures_cansend(candump):
    for frame in [
        ("vcan0", 0x123, False, "DEADBEEF"),
        ("vcan0", 0x1F334455, True, "1122334455667788"),
        ("vcan0", 0x7FF, False, ""),
    ]:
        assert frame in candump, f"{frame} missing from candump -L capture {candump}"


def test_candump_captures_python_can_sends(candump, python_can):
    assert python_can["sent"], python_can
    for sent in python_can["sent"]:
        assert ("vcan0", sent["id"], sent["ext"], sent["data"]) in candump, sent


def test_python_can_receives_cansend_and_python_can(python_can):
    assert python_can["errors"] == []
    got = {(f["id"], f["ext"], f["data"]) for f in python_can["received_from_cansend"]}
    assert got == {(0x456, False, "CAFE"), (0x1ABCDE00, True, "0011223344556677")}
    sent = {(f["id"], f["ext"], f["data"]) for f in python_can["sent"]}
    assert {(f["id"], f["ext"], f["data"]) for f in python_can["received_from_python"]} == sent


def test_capture_order_matches_send_order(candump):
    ids = [ident for _, ident, _, _ in candump]
    expected = [0x123, 0x1F334455, 0x7FF, 0x321, 0x18FF50E5, 0x0A0, 0x456, 0x1ABCDE00]
    assert ids == expected, f"candump order {[hex(i) for i in ids]}"


def test_canplayer_plays_a_log_the_project_wrote(smoke):
    """can-utils canplayer takes the project's candump log and puts every frame on vcan0,
    in order, with its payload, at the log's pace (it waits for each timestamp)."""
    ours, _ = read_log(PROJECT_LOG)
    played, report = read_log(smoke.out / "played.log")
    assert report.bad_count == 0 and len(played) == len(ours) > 1000
    assert played.can_id.tolist() == ours.can_id.tolist()
    assert played.payloads() == ours.payloads()
    assert played.t[-1] - played.t[0] >= 0.9 * (ours.t[-1] - ours.t[0])
