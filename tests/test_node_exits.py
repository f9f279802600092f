"""Every way out of the controller node sends zero torque; an observe-only node cycles on
its clock; the watchdog is fed while the node waits to reopen a failed bus."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import can
import pytest

from fpev_can.config import with_overrides
from fpev_can.core import MODE_OFF
from fpev_can.nodes.controller import IDLE_EVERY_S, ControllerNode
from fpev_can.nodes.events import ServiceReport
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import WHEEL_LOST
from fpev_can.vehicles.vehicle_frames import VehicleFrames
from vehicle_side import torque_command

RAV4 = Path(__file__).resolve().parents[1] / "configs" / "vehicles" / "rav4_2018.yaml"


class BrokenBus(can.BusABC):
    """A bus whose ``recv`` raises ``error`` (any exception) from its ``after``-th call."""

    def __init__(self, error: BaseException, after: int = 0, **kwargs) -> None:
        self.error, self.after, self.calls = error, after, 0
        self.sent: list[can.Message] = []
        super().__init__(channel="broken", **kwargs)

    def _recv_internal(self, timeout):
        self.calls += 1
        if self.calls > self.after:
            raise self.error
        time.sleep(min(timeout or 0.0, 0.001))
        return None, False

    def send(self, msg, timeout=None):
        self.sent.append(msg)


@pytest.mark.parametrize(
    "error",
    [RuntimeError("boom"), KeyError("x"), KeyboardInterrupt()],
    ids=lambda e: type(e).__name__,
)
def test_any_exception_in_the_loop_ends_with_zero_torque(error, sawyer_cfg, caplog):
    proto = load_protocol(sawyer_cfg)
    bus = BrokenBus(error, after=20)
    node = ControllerNode(ControllerStation(Setup(proto)), bus, lockstep=False)
    with caplog.at_level(logging.INFO, logger="fpev_can.controller"), pytest.raises(type(error)):
        node.run(5.0)
    torque = [m for m in bus.sent if m.arbitration_id == proto.torque_message.frame_id]
    assert torque, "no zero-torque frame on the way out"
    torques, mode, _ = torque_command(proto, bytes(torque[-1].data))
    assert torques == [0.0] * 4 and mode == MODE_OFF
    messages = [r.getMessage() for r in caplog.records]
    assert "sent zero torque on exit" in messages
    if not isinstance(error, KeyboardInterrupt):
        assert f"controller failed: {type(error).__name__}: {error}" in messages


def test_an_observe_only_node_cycles_on_its_clock(sawyer_cfg):
    """The RAV4 profile (no torque, status only every 10th cycle) at 1 kHz, not as fast
    as the loop can spin; its wheels, whose frames come every 12 ms, are not lost."""
    proto = load_protocol(sawyer_cfg, vehicle=RAV4)
    chan = f"observe-{time.time_ns()}"
    ctrl, car = (can.Bus(interface="virtual", channel=chan) for _ in range(2))
    node = ControllerNode(ControllerStation(Setup(proto)), ctrl, lockstep=False)
    done = threading.Event()

    def send() -> None:
        counter = 0
        while not done.is_set():
            for mc in dict.fromkeys([*proto.wheel_messages, proto.accel_message]):
                data = VehicleFrames(proto).encode_sensor_message(
                    mc, [0] * 4, [0] * 4, [10.0] * 4, [0.0] * 3, counter
                )
                car.send(can.Message(arbitration_id=mc.frame_id, data=data, is_extended_id=False))
            counter = (counter + 1) & 0xF
            time.sleep(0.012)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    t0 = time.perf_counter()
    try:
        node.run(0.6)
    finally:
        elapsed = time.perf_counter() - t0
        done.set()
        sender.join(2)
        ctrl.shutdown(), car.shutdown()
    cycles = node.station.stats.cycles
    assert cycles <= elapsed / proto.cfg.estimator.sample_time_s * 1.2 + 20, (
        cycles,
        elapsed,
    )  # no spinning
    assert cycles >= 50  # and it does cycle
    lost = [
        w
        for i, w in enumerate(proto.wheel_names)
        if node.station.fault_word >> (WHEEL_LOST + i) & 1
    ]
    assert not lost, lost


class FailingBus(can.BusABC):
    """Every ``recv`` fails, as an interface gone down does."""

    def __init__(self, **kwargs) -> None:
        super().__init__(channel="down", **kwargs)

    def _recv_internal(self, timeout):
        raise can.CanOperationError("interface down")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("interface down")


def test_the_watchdog_is_fed_during_the_reconnect_back_off(sawyer_cfg):
    cfg = with_overrides(sawyer_cfg, {"service.reconnect_min_s": 0.2, "service.reconnect_max_s": 2})
    proto = load_protocol(cfg)
    station = ControllerStation(Setup(proto))
    pets: list[float] = []
    opened = threading.Event()
    failures = [3]

    def factory() -> can.BusABC:
        if failures[0]:
            failures[0] -= 1
            raise can.CanOperationError("no such device")
        opened.set()
        return FailingBus()

    report = ServiceReport(
        station, watchdog=lambda: pets.append(time.monotonic()), watchdog_every_s=0.1
    )
    node = ControllerNode(
        station,
        FailingBus(),
        lockstep=False,
        bus_factory=factory,
        on_idle=report.idle,
    )
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    opened.wait(10)
    node.stop.set()
    thread.join(10)
    assert node.reconnects >= 1
    waited = sum(node.backoff_waits[:4])  # 0.2, 0.4, 0.8, 1.6 s before the bus opened
    assert waited >= 3.0
    # at least a pet every 0.1 s of back-off would be 30; a third of that is plenty
    assert len(pets) >= waited / 0.1 / 3, (len(pets), waited)
    assert IDLE_EVERY_S <= 0.1
