"""Two fpev-can processes on real SocketCAN vcan0, in lockstep, checked from a candump capture.

Guest side: guest_lockstep.sh. The capture and everything else stays in
``<vm-out>/steps/lockstep/`` (``vm-out/`` in the repository unless FPEV_VM_OUT says
otherwise) for a person to look at.
"""

from __future__ import annotations

import csv
import itertools
import json

import cantools
import numpy as np
import pytest

from fpev_can.canbus import DEFAULT_DBC
from fpev_can.canbus.e2e import e2e_crc
from fpev_can.logio import read_log
from fpev_can.safety import fault_names

pytestmark = [pytest.mark.vm, pytest.mark.vm_step("lockstep")]

CYCLES = 1000
TORQUE, STATUS, SLIP, WHEEL_FL = 0x020, 0x100, 0x101, 0x010
SPOOF = bytes(8)
MODE_SAFE_STOP = 4


@pytest.fixture(scope="module")
def run(vm_session):
    step = vm_session.step("lockstep")
    step.check()
    frames, report = read_log(step.out / "candump.log")
    assert report.ok and report.bad_count == 0, report
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    with open(step.out / "sim" / "trajectory.csv") as f:
        truth = list(csv.DictReader(f))
    injections = [line.split() for line in (step.out / "injections.txt").read_text().splitlines()]
    return {
        "step": step,
        "frames": list(frames.iter_frames()),
        "db": db,
        "truth": truth,
        "ctrl": json.loads((step.out / "ctrl_summary.json").read_text()),
        "sim": json.loads((step.out / "sim" / "vehicle_summary.json").read_text()),
        "injections": injections,
    }


def _controller_torque(run):
    return [(i, d) for i, (_, cid, d) in enumerate(run["frames"]) if cid == TORQUE and d != SPOOF]


def test_every_torque_frame_has_right_crc_and_counter_and_no_cycle_lost(run):
    db = run["db"]
    torque = _controller_torque(run)
    assert len(torque) == CYCLES + 1  # one per cycle, and zero torque on exit
    counters = []
    for _, data in torque:
        sig = db.decode_message(TORQUE, data, decode_choices=False)
        assert sig["CRC"] == e2e_crc(TORQUE, data[1:])
        counters.append(sig["COUNTER"])
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    last = db.decode_message(TORQUE, torque[-1][1], decode_choices=False)
    assert [last[f"TQ_{w}"] for w in ("FL", "FR", "RL", "RR")] == [0, 0, 0, 0]
    assert run["sim"]["cycles"] == CYCLES and run["sim"]["lockstep_timeouts"] == 0
    assert run["sim"]["torque_frames"] == CYCLES


def test_slip_reached_and_held_its_target(run):
    t = np.array([float(r["t"]) for r in run["truth"]])
    slip = np.array([float(r["slip_FL"]) for r in run["truth"]])
    held = (t >= 0.3) & (t < 0.74)  # before the spoofed frame forces zero torque
    assert abs(slip[held].mean() - 0.2) < 0.05 and slip[held].max() < 0.3
    # the controller's own estimate, as CTRL_SLIP carried it on the bus
    db = run["db"]
    est = [db.decode_message(SLIP, d)["SLIP_FL"] for _, cid, d in run["frames"] if cid == SLIP]
    assert len(est) >= CYCLES // 10
    assert abs(np.mean(est[30:74]) - 0.2) < 0.03


def _status_after(run, index, within_cycles=20):
    """Fault names of the CTRL_STATUS frames in the next ``within_cycles`` torque frames."""
    db, seen, torques = run["db"], set(), 0
    for _, cid, d in run["frames"][index + 1 :]:
        if cid == TORQUE:
            torques += 1
            if torques > within_cycles:
                break
        elif cid == STATUS:
            seen |= set(fault_names(db.decode_message(STATUS, d)["FAULTS"]))
    return seen


@pytest.mark.parametrize(
    ("name", "fault", "counter"),
    [
        ("bad_crc", "CRC_ERROR", "crc_errors"),
        ("stale_counter", "COUNTER_ERROR", "counter_errors"),
        ("wrong_dlc", "DLC_ERROR", "dlc_errors"),
        ("tx_id_spoof", "TX_ID_CONFLICT", "tx_id_conflicts"),
    ],
)
def test_injected_fault_is_counted_reported_and_survived(run, name, fault, counter):
    frames = run["frames"]
    line = next(x for x in run["injections"] if x[0] == name)
    cid, data = int(line[1].split("#")[0], 16), bytes.fromhex(line[1].split("#")[1])
    index = next(
        i
        for i, (_, c, d) in enumerate(frames)
        if c == cid and d == data and (name != "stale_counter" or i > 0.4 * len(frames))
    )
    assert fault in _status_after(run, index)
    assert run["ctrl"][counter] >= 1
    # it kept running: torque commands continue to the end of the run
    assert sum(1 for _, c, d in frames[index:] if c == TORQUE and d != SPOOF) > 100


def test_spoofed_torque_id_gives_safe_torque_then_recovers(run):
    db, frames = run["db"], run["frames"]
    index = next(i for i, (_, c, d) in enumerate(frames) if c == TORQUE and d == SPOOF)
    after = [
        db.decode_message(TORQUE, d, decode_choices=False)
        for _, c, d in frames[index + 1 :]
        if c == TORQUE
    ][:200]
    modes = [m["MODE"] for m in after]
    assert modes[1] == MODE_SAFE_STOP
    assert all(m["TQ_FL"] == 0 for m in after[1:40])
    assert MODE_SAFE_STOP not in modes[120:]  # back in control after the clean cycles


def test_summary_table(run, capsys):
    c, s = run["ctrl"], run["sim"]
    torque = _controller_torque(run)
    t = np.array([float(r["t"]) for r in run["truth"]])
    slip = np.array([float(r["slip_FL"]) for r in run["truth"]])
    held = (t >= 0.3) & (t < 0.74)
    rows = [
        ("frames captured", len(run["frames"])),
        ("torque commands", len(torque)),
        ("controller cycles", c["cycles"]),
        ("deadline misses", c["deadline_misses"]),
        ("CRC errors", c["crc_errors"]),
        ("counter errors", c["counter_errors"]),
        ("DLC errors", c["dlc_errors"]),
        ("TX ID conflicts", c["tx_id_conflicts"]),
        ("lockstep timeouts", s["lockstep_timeouts"]),
        ("slip FL mean 0.3-0.74 s", round(float(slip[held].mean()), 4)),
        ("capture", str(run["step"].out / "candump.log")),
    ]
    with capsys.disabled():
        print("\nvcan0 lockstep run (fpev-can run + fpev-can sim, candump -L):")
        for k, v in rows:
            print(f"  {k:<26} {v}")


def test_controller_log_reads_back_and_replays_bit_for_bit(run, tmp_path):
    """The controller's own --log (.blf, python-can's writer) in the VM run: python-can reads
    it, and fpev-can replay in shadow mode reproduces every torque frame it sent."""
    import can

    from fpev_can.cli import main

    blf = run["step"].out / "ctrl.blf"
    with can.BLFReader(str(blf)) as reader:
        messages = list(reader)
    sent = [m for m in messages if m.arbitration_id == TORQUE and not m.is_rx]
    assert len(sent) >= CYCLES
    rc = main(["-q", "replay", str(blf), "--mode", "shadow", "--no-plot", "--out", str(tmp_path)])
    summary = json.loads((tmp_path / "summary.json").read_text())
    replay = summary["process_replay"]
    assert rc == 0 and replay["all_matched"], replay
    assert summary["crc_errors"] >= 1 and summary["dlc_errors"] >= 1  # the injected frames
