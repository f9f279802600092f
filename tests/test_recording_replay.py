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
from simulated_time import SimulatedTime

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
    hands over some frames 50 ms after their timestamp (stale), every other stall on a
    stale frame: what a busy machine does, made certain, so the replay's stall and stale
    rules are tested on every machine."""

    def __init__(self, bus) -> None:
        self.bus, self.taken = bus, 0

    def recv(self, timeout=None):
        msg = self.bus.recv(timeout)
        if msg is not None:
            self.taken += 1
            if self.taken % 400 == 0:
                time.sleep(0.02)
            if self.taken % 97 == 0 or self.taken % 800 == 0:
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


class _ScriptedBus:
    """The simulated car's frames every period on simulated time, read by a node that is
    woken on time, a fraction of a microsecond early, late, or held for up to 6 ms, and
    given a stale frame now and then (some stamped just before its last entry), while
    the car's sender is held now and then too: a busy machine's every timing, from a
    seed."""

    def __init__(self, clock: SimulatedTime, vehicle, seed: int) -> None:
        import collections
        import random

        self.clock, self.vehicle, self.rng = clock, vehicle, random.Random(seed)
        self.queue: collections.deque = collections.deque()
        self.next_cycle = clock.t
        self.first = True  # the first frame stale too: it queued before the node started
        self.returned = clock.t

    def _run_vehicle_until(self, t: float) -> None:
        while self.next_cycle <= t:
            for can_id, data in self.vehicle.sensor_frames():
                self.queue.append((self.next_cycle, can_id, data))
            self.vehicle.advance()
            self.next_cycle += self.vehicle.ts
            if self.rng.random() < 0.01:
                self.next_cycle += self.rng.uniform(0.0, 0.004)  # the car's sender held

    def recv(self, timeout=None):
        import can

        clock, rng = self.clock, self.rng
        if rng.random() < 0.01:
            clock.t += rng.uniform(0.0, 0.006)  # held before it returns
        until = clock.t + (timeout or 0.0)
        self._run_vehicle_until(until)
        if self.queue and self.queue[0][0] <= until:
            arrival, can_id, data = self.queue.popleft()
            clock.t = max(clock.t, arrival) + rng.uniform(0.0, 2e-5)
            stale = self.first or rng.random() < 0.005
            self.first = False
            stamp = clock.EPOCH + arrival - (0.05 if stale else 0.0)
            if rng.random() < 0.01:  # stamped a fraction of a microsecond before the last
                stamp = clock.EPOCH + self.returned - 3e-7  # return, taken 6 ms late
                clock.t += 0.006
            self.returned = clock.t
            return can.Message(
                timestamp=stamp, arbitration_id=can_id, data=data, is_extended_id=False
            )
        clock.t = until + rng.choice((-4e-7, -1e-7, 0.0, 3e-7, rng.uniform(0.0, 3e-3)))
        self.returned = clock.t
        return None

    def send(self, msg, timeout=None) -> None:
        self.vehicle.on_frame(msg.arbitration_id, bytes(msg.data))


@pytest.mark.parametrize("seed", range(6))
def test_a_replay_finds_every_stall_the_live_node_counted(tmp_path, sawyer_cfg, monkeypatch, seed):
    """Whatever the timing (a wake a fraction of a microsecond before the timer, a hold
    on a stale frame), the stalls a replay of the node's log finds are the live node's."""
    import fpev_can.nodes.controller as controller
    from fpev_can.logio.writer import TrafficLog
    from fpev_can.nodes.setup import Setup, load_protocol
    from fpev_can.nodes.station import ControllerStation
    from fpev_can.nodes.vehicle import VehicleStation

    clock = SimulatedTime()
    monkeypatch.setattr(controller, "time", clock)
    proto = load_protocol(sawyer_cfg)
    bus = _ScriptedBus(clock, VehicleStation(Setup(proto)), seed)
    path = tmp_path / "scripted.log"
    with TrafficLog(path, "vcan0") as log:
        node = controller.ControllerNode(
            ControllerStation(Setup(proto)), bus, lockstep=False, log_writer=log
        )
        live = node.run(duration_s=1.0)
    monkeypatch.undo()
    assert live.cycles > 500 and live.stalls >= 5 and live.stale_frames >= 10
    out = tmp_path / "shadow"
    assert main(["-q", "replay", str(path), "--mode", "shadow", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["process_replay"]["all_matched"], s["process_replay"]["first_mismatch"]
    assert s["cycles"] == live.cycles and s["stalls"] == live.stalls
