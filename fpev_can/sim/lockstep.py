"""Both nodes in one process on python-can's virtual bus, in lockstep.

The controller node runs in a thread and reads its own bus; the vehicle node runs in the
caller's thread (:func:`run_node_pair`, which the benchmark's wall-clock loop uses too).
Every number crosses the bus as a DBC-encoded frame with CRC and counter.
"""

from __future__ import annotations

import itertools
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from fpev_can.logio.writer import TrafficLog
from fpev_can.nodes.controller import ControllerNode, ControllerSummary
from fpev_can.nodes.setup import Setup, check_lockstep
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation, VehicleStats, run_vehicle
from fpev_can.sim.closed_loop import Trajectory

Frame = tuple[int, bytes]
#: ``tamper(cycle, frames)`` returns the sensor frames the vehicle sends in that cycle.
FrameTamper = Callable[[int, list[Frame]], list[Frame]]


@dataclass
class LoopResult:
    controller: ControllerSummary
    vehicle: VehicleStats
    trajectory: Trajectory


_channels = itertools.count()


class _EstimateRecorder:
    """Keeps the controller's estimates of every cycle (the station's core output)."""

    def __init__(self) -> None:
        self.slip: list[list[float]] = []
        self.omega: list[list[float]] = []
        self.omega_dot: list[list[float]] = []
        self.speed: list[float] = []
        self.torque: list[list[float]] = []
        self.friction: list[list[float]] = []
        self.slip_target: list[list[float]] = []
        self.mode: list[int] = []
        self.driver_request: list[float] = []

    def __call__(self, st: ControllerStation) -> None:
        out = st.core.out
        self.slip.append(list(out.slip))
        self.omega.append(list(out.omega))
        self.omega_dot.append(list(out.omega_dot))
        self.speed.append(out.speed_est)
        self.torque.append(list(out.torque))
        self.friction.append(list(out.friction_torque))
        self.slip_target.append(list(out.slip_target))
        self.mode.append(out.mode)
        self.driver_request.append(out.driver_request)


class _TamperedVehicle(VehicleStation):
    """A vehicle whose sensor frames pass through ``tamper`` before they are sent."""

    def __init__(self, setup: Setup, tamper: FrameTamper) -> None:
        super().__init__(setup)
        self.tamper = tamper

    def sensor_frames(self) -> list[Frame]:
        return self.tamper(self.cycle, super().sensor_frames())


def run_lockstep_loop(
    setup: Setup,
    *,
    cycles: int | None = None,
    log_path: Path | None = None,
    channel: str | None = None,
    tamper: FrameTamper | None = None,
    on_vehicle_cycle: Callable[[VehicleStation], None] | None = None,
    until: Callable[[VehicleStation], bool] | None = None,
) -> LoopResult:
    """Run the closed loop of ``setup`` (the controller and the simulated car on its
    protocol) over a virtual bus; return summaries and the joint trajectory.

    ``tamper``, if given, rewrites the vehicle's sensor frames of each cycle (fault
    injection: glitches, stale copies, drops); ``on_vehicle_cycle`` is called after each
    vehicle cycle (e.g. to move a progress bar); the run ends early after the first
    vehicle cycle for which ``until`` is true (e.g. the car stopped).
    """
    cfg, protocol = setup.cfg, setup.protocol
    check_lockstep(protocol, "the lockstep loop (demo)")
    ts = cfg.estimator.sample_time_s
    n_cycles = cycles if cycles is not None else int(round(cfg.scenario.duration_s / ts))
    with virtual_bus_pair(channel) as (ctrl_bus, veh_bus):
        writer = (  # the demo's outputs are rebuilt each run: its log too
            TrafficLog(log_path, channel="vcan0", existing="overwrite") if log_path else None
        )
        recorder = _EstimateRecorder()
        node = ControllerNode(
            ControllerStation(setup),
            ctrl_bus,
            lockstep=True,
            log_writer=writer,
            on_cycle=recorder,
        )
        vehicle = VehicleStation(setup) if tamper is None else _TamperedVehicle(setup, tamper)
        stop = threading.Event()

        def after_cycle(v: VehicleStation) -> None:
            if on_vehicle_cycle is not None:
                on_vehicle_cycle(v)
            if until is not None and until(v):
                stop.set()

        try:
            summary, vstats = run_node_pair(
                node,
                vehicle,
                veh_bus,
                cycles=n_cycles,
                lockstep=True,
                on_vehicle_cycle=after_cycle,
                stop=stop,
            )
        finally:
            if writer is not None:
                writer.close()
    return LoopResult(summary, vstats, _joint_trajectory(vehicle, recorder, n_cycles))


@contextmanager
def virtual_bus_pair(channel: str | None = None) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """The controller's and the vehicle's end of one python-can virtual channel (a fresh
    one by default), shut down on exit."""
    channel = channel or f"fpev-demo-{os.getpid()}-{threading.get_ident()}-{next(_channels)}"
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    veh_bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield ctrl_bus, veh_bus
    finally:
        ctrl_bus.shutdown()
        veh_bus.shutdown()


def run_node_pair(
    node: ControllerNode,
    vehicle: VehicleStation,
    vehicle_bus: can.BusABC,
    *,
    cycles: int,
    lockstep: bool,
    on_vehicle_cycle: Callable[[VehicleStation], None] | None = None,
    thread_scope: Callable[[str], AbstractContextManager[object]] | None = None,
    stop: threading.Event | None = None,
) -> tuple[ControllerSummary, VehicleStats]:
    """Serve ``node`` in a thread while ``vehicle`` runs ``cycles`` cycles on
    ``vehicle_bus`` in the caller's thread; then stop the node and return both summaries.

    ``thread_scope(name)``, if given, is entered in each node's thread around its run
    (``"controller"``, ``"vehicle"``): for scheduling and per-thread accounting; once
    ``stop`` is set the vehicle runs no further cycle.
    """
    scope = thread_scope or (lambda _name: nullcontext())
    summary: list[ControllerSummary] = []
    errors: list[BaseException] = []

    def serve() -> None:
        with scope("controller"):
            try:
                summary.append(node.run())
            except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread
                errors.append(exc)

    thread = threading.Thread(target=serve, name="controller", daemon=True)
    thread.start()
    node.started.wait(timeout=5)  # the node is in its receive loop before the first frame
    try:
        with scope("vehicle"):
            vstats = run_vehicle(
                vehicle,
                vehicle_bus,
                cycles=cycles,
                lockstep=lockstep,
                stop=stop,
                on_cycle=on_vehicle_cycle,
            )
    finally:
        node.stop.set()
        thread.join(timeout=10)
    if errors:
        raise errors[0]
    return summary[0], vstats


def _joint_trajectory(vehicle: VehicleStation, rec: _EstimateRecorder, n: int) -> Trajectory:
    truth = vehicle.truth
    k = min(len(truth), len(rec.slip), n)
    tab = truth.table()[:k]
    col = {name: i for i, name in enumerate(truth.header)}
    wheels = vehicle.proto.wheel_names

    def per_wheel(q: str) -> np.ndarray:
        return tab[:, [col[f"{q}_{w}"] for w in wheels]]

    omega = per_wheel("omega")
    cols = {
        "t": tab[:, col["t"]],
        "speed_true": tab[:, col["speed"]],
        "accel_true": tab[:, col["accel"]],
        "omega_true": omega,
        "slip_true": per_wheel("slip"),
        "omega_dot_true": np.gradient(omega, vehicle.ts, axis=0),
        "slip_est": np.array(rec.slip[:k]),
        "omega_est": np.array(rec.omega[:k]),
        "omega_dot_est": np.array(rec.omega_dot[:k]),
        "speed_est": np.array(rec.speed[:k]),
        "torque": np.array(rec.torque[:k]),
        "driver_torque": tab[:, col["driver_torque"]],
        "surface": tab[:, col["surface"]],
        "distance_true": tab[:, col["distance"]],
        "motor_true": per_wheel("motor"),
        "friction_true": per_wheel("friction"),
        "friction_cmd": np.array(rec.friction[:k]),
        "slip_target": np.array(rec.slip_target[:k]),
        "mode": np.array(rec.mode[:k], dtype=float),
        "driver_request": np.array(rec.driver_request[:k]),
    }
    return Trajectory(cols, list(truth.surfaces))
