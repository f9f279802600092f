"""A live recording replays exactly: ``fpev-can run --log`` and ``fpev-can sim`` as two
processes on ``fpev-loopback``, on the wall clock, with a car whose wheels are measured
by wheel-speed signals (tests/data/ws_car.yaml, front-wheel drive). Its log replays with
the live run's cycle count, and the shadow replay reproduces every torque frame bit for
bit, whatever the machine's load did to the live loop (stalls, stale frames, deadline
cycles): the node decides on the times it logs, and the replay on the same times."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from fpev_can.canbus.loopback import INTERFACE, ROOT_ENV
from fpev_can.cli import main
from fpev_can.config import DEFAULT_CONFIG
from fpev_can.logio import read_log
from fpev_can.logio.frames import DIR_RX, DIR_TX

DATA = Path(__file__).parent / "data"
CAR = DATA / "ws_car.yaml"
BASE = [sys.executable, "-m", "fpev_can", "-q"]
TORQUE_CMD = 0x20


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """One live wall-clock run: (folder, config, the controller's summary)."""
    out = tmp_path_factory.mktemp("live")
    # The driver launches in pass-through and enables slip control after 0.6 s: the
    # controller comes out of its start-up safe stop only some 50 cycles (more on a busy
    # machine) after the car's first frames, and slip control engaged on wheels at rest
    # holds them there (see the README, "Replay"). Both nodes ask for SCHED_FIFO
    # (--realtime; a warning where it is not permitted) so the car is driven on a busy
    # machine too; the replay is exact either way.
    cfg = yaml.safe_load(DEFAULT_CONFIG.read_text())
    cfg["scenario"]["driver"] = [
        {"from_s": 0.0, "torque_nm": 300.0, "slip_control": False},
        {"from_s": 0.6, "torque_nm": 300.0, "slip_control": True},
    ]
    config = out / "launch.yaml"
    config.write_text(yaml.safe_dump(cfg))
    with tempfile.TemporaryDirectory(prefix="lb", dir="/tmp") as root:  # short socket paths
        env = {**os.environ, ROOT_ENV: str(Path(root) / "lb")}
        common = [*("-i", INTERFACE, "-c", f"rec-{time.time_ns() % 10**9}")]
        common += ["--config", str(config), "--vehicle", str(CAR), "--realtime"]
        log, err = out / "run.log", out / "controller.err"
        with err.open("w") as stderr:  # a file: a full pipe would block the controller
            ctrl = subprocess.Popen(
                [*BASE, "run", *common, "--log", str(log), "--summary", str(out / "summary.json")],
                env=env,
                stderr=stderr,
            )
            try:
                # up when its log has its first timer cycles (however slow the machine)
                end = time.monotonic() + 120
                while not (log.exists() and log.stat().st_size) and time.monotonic() < end:
                    assert ctrl.poll() is None, err.read_text()
                    time.sleep(0.05)
                sim = subprocess.run(
                    [*BASE, "sim", *common, "--duration", "1.2", "--out", str(out / "car")],
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=300,
                    check=False,
                )
                time.sleep(0.2)  # its last frames answered
            finally:
                ctrl.send_signal(signal.SIGTERM)  # zero torque, the summary, exit 0
                ctrl.wait(120)
    assert sim.returncode == 0, sim.stderr
    assert ctrl.returncode == 0, err.read_text()
    return out, config, json.loads((out / "summary.json").read_text())


def _replay(out: Path, config: Path, mode: str) -> dict:
    dest = out / mode
    argv = ["-q", "replay", str(out / "run.log"), "--config", str(config)]
    argv += ["--vehicle", str(CAR), "--mode", mode, "--out", str(dest), "--no-plot"]
    assert main(argv) == 0
    return json.loads((dest / "summary.json").read_text())


def test_the_car_was_driven_and_the_log_marks_the_controllers_frames(recording):
    out, _, live = recording
    trajectory = np.genfromtxt(out / "car" / "trajectory.csv", delimiter=",", names=True)
    # torque was commanded and moved the car (how far depends on the load on this machine:
    # a stalled loop stops torque)
    assert trajectory["torque_FL"].max() > 100.0 and trajectory["speed"].max() > 0.0
    assert not trajectory["torque_RL"].any()  # front-wheel drive: the rear rolls free
    car = json.loads((out / "car" / "vehicle_summary.json").read_text())
    assert car["vehicle"] == "ws-car" and car["driven"] == "FL,FR"
    frames, report = read_log(out / "run.log")
    assert report.bad_count == 0 and set(frames.direction.tolist()) == {DIR_RX, DIR_TX}
    own = frames.direction == DIR_TX
    assert np.all(frames.can_id[~own] != TORQUE_CMD)  # nobody else sends torque
    assert np.count_nonzero(frames.can_id[own] == TORQUE_CMD) == live["cycles"] + 1  # + exit
    # in the order the node took them, on its clock: back in time only where it dropped
    # a frame as stale (logged before the entry it followed)
    assert report.out_of_order <= live["stale_frames"]


def test_the_shadow_replay_reproduces_every_torque_frame(recording):
    out, config, live = recording
    s = _replay(out, config, "shadow")
    pr = s["process_replay"]
    assert pr["all_matched"], pr["first_mismatch"]
    assert pr["matched"] == pr["recorded"] == live["cycles"] > 200
    assert s["cycles"] == live["cycles"]
    assert s["stalls"] == live["stalls"]  # the live loop's stalls, found again in the log
    assert s["deadline_cycles"] == live["deadline_misses"]
    assert s["foreign_torque_frames"] == 0 and s["tx_id_conflicts"] == 0


def test_the_estimate_replay_cycles_on_the_log(recording):
    out, config, live = recording
    s = _replay(out, config, "estimate")
    assert s["cycles"] == live["cycles"]
    assert s["foreign_torque_frames"] == 0 and s["tx_id_conflicts"] == 0


class _HeldBus:
    """A bus whose reader is held now and then (a stall: 20 ms inside ``recv``) and
    hands over some frames 50 ms after their timestamp (stale): what a busy machine does,
    made certain, so the replay's stall and stale rules are tested on every machine."""

    def __init__(self, bus) -> None:
        self.bus, self.taken = bus, 0

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.taken += 1
            if self.taken % 400 == 0:
                time.sleep(0.02)
            elif self.taken % 97 == 0:
                msg.timestamp -= 0.05
        return msg

    def send(self, msg, timeout=None) -> None:
        self.bus.send(msg, timeout)


def test_stalls_and_stale_frames_replay_as_the_live_node_took_them(tmp_path, sawyer_cfg):
    from fpev_can.logio.writer import TrafficLog
    from fpev_can.nodes.controller import ControllerNode
    from fpev_can.nodes.setup import Setup, load_protocol
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.nodes.vehicle import VehicleStation, run_vehicle
    from fpev_can.sim.lockstep import virtual_bus_pair

    proto = load_protocol(sawyer_cfg)
    path = tmp_path / "held.log"
    with virtual_bus_pair() as (ctrl_bus, veh_bus), TrafficLog(path, "vcan0") as log:
        node = ControllerNode(
            ControllerStation(Setup(proto)), _HeldBus(ctrl_bus), lockstep=False, log_writer=log
        )
        thread = threading.Thread(target=node.run)
        thread.start()
        try:
            run_vehicle(VehicleStation(Setup(proto)), veh_bus, cycles=800, lockstep=False)
            time.sleep(0.05)
        finally:
            node.stop.set()
            thread.join(30)
    live = node.summary()
    assert live.stalls >= 5 and live.stale_frames >= 10
    out = tmp_path / "shadow"
    assert main(["-q", "replay", str(path), "--mode", "shadow", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["process_replay"]["all_matched"], s["process_replay"]["first_mismatch"]
    assert s["process_replay"]["matched"] == s["cycles"] == live.cycles
    assert s["stalls"] == live.stalls and s["out_of_order"] > 0
