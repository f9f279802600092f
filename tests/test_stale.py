"""Issue 12 items 3, 11, 12: frame age by receive timestamp, stalls, floods, stale copies.

No test here asserts a duration: the node runs on a scripted bus, and the tests check
what it sent and counted.
"""

import queue
import threading
import time

import can
import pytest

from fpev_can.canbus.rx import FrameAge
from fpev_can.config import with_overrides
from fpev_can.core import MODE_SAFE_STOP
from fpev_can.nodes.controller import ControllerNode
from fpev_can.nodes.setup import Setup, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.nodes.vehicle import VehicleStation
from fpev_can.safety import STALL
from fpev_can.vehicles.vehicle_frames import VehicleFrames
from vehicle_side import torque_command


@pytest.fixture
def live_cfg(sawyer_cfg):
    """The drive of the fault matrix, with a deadline and timeout loose enough for a
    test thread on a busy machine (the stall below is far longer than both)."""
    return with_overrides(
        sawyer_cfg,
        {
            "scenario.initial_speed_mps": 10.0,
            "scenario.road": [{"surface": "dry", "from_s": 0.0}],
            "scenario.driver": [{"from_s": 0.0, "torque_nm": 300.0, "slip_control": True}],
            "service.deadline_s": 0.05,
            "service.timeout_cycles": 20,
            "service.driver_timeout_s": 0.02,
            "service.max_counter_delta": 15,
        },
    )


class ScriptedBus(can.BusABC):
    """Frames from a queue; ``hold_s`` makes the next recv block that long first (a stall
    of the receive path); ``flood`` makes every recv return a frame at once."""

    def __init__(self, **kwargs) -> None:
        self.rx: queue.Queue = queue.Queue()
        self.sent: list[can.Message] = []
        self.hold_s = 0.0
        self.holding = threading.Event()
        self.held = threading.Event()
        self.flood: can.Message | None = None
        super().__init__(channel="scripted", **kwargs)

    def _recv_internal(self, timeout):
        if self.hold_s:
            self.holding.set()
            time.sleep(self.hold_s)
            self.hold_s = 0.0
            self.held.set()
        if self.flood is not None:
            return can.Message(
                arbitration_id=self.flood.arbitration_id,
                data=self.flood.data,
                timestamp=time.time(),
                is_extended_id=False,
            ), False
        try:
            return self.rx.get(timeout=timeout if timeout is not None else 1.0), False
        except queue.Empty:
            return None, False

    def send(self, msg, timeout=None):
        self.sent.append(msg)


def put_frames(bus, frames, stamp):
    for cid, data in frames:
        bus.rx.put(
            can.Message(arbitration_id=cid, data=data, timestamp=stamp, is_extended_id=False)
        )


def torque_frames(bus, proto, start=0):
    return [
        torque_command(proto, bytes(m.data))
        for m in bus.sent[start:]
        if m.arbitration_id == proto.torque_message.frame_id
    ]


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.001)
    return cond()


def test_a_stall_never_turns_old_queued_frames_into_torque(live_cfg):
    """recv is held 300 ms while the sensors send for 100 ms and then go silent: the
    queued frames are 0.2-0.3 s old by their timestamps when the node sees them. They
    are counted and dropped, the stall is reported, and no torque comes from them
    (before: 105 torque frames of 300 Nm built from them)."""
    proto = load_protocol(live_cfg)
    bus = ScriptedBus()
    node = ControllerNode(ControllerStation(Setup(proto)), bus, lockstep=False)
    vs = VehicleStation(Setup(proto))
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        for _ in range(80):  # drive until the torque flows
            n = len(bus.sent)
            put_frames(bus, vs.sensor_frames(), time.time())
            assert wait_for(lambda n=n: len(torque_frames(bus, proto, n)) > 0)
            torques, _, _ = torque_frames(bus, proto, n)[-1]
            vs.torque = torques
            vs.advance()
        assert min(torque_frames(bus, proto)[-1][0]) > 200
        sent_before = len(bus.sent)
        bus.hold_s = 0.3  # the next recv blocks 0.3 s
        assert bus.holding.wait(5)
        sent_before = len(bus.sent)  # the node is held from here on
        t0 = time.time()
        queued = 0
        for k in range(100):  # 100 ms of sensor traffic while the receive path is held
            frames = vs.sensor_frames()
            put_frames(bus, frames, t0 + 0.001 * k)
            queued += len(frames)
            vs.advance()
        assert bus.held.wait(5)
        assert wait_for(lambda: node.station.error_counts()["stale_frames"] >= queued)
        assert wait_for(
            lambda: (
                torque_frames(bus, proto, sent_before)
                and torque_frames(bus, proto, sent_before)[-1][1] == MODE_SAFE_STOP
            )
        )
        after = torque_frames(bus, proto, sent_before)
        assert all(t == [0.0] * 4 for t, _, _ in after), after[:5]
        assert node.station.fault_word >> STALL & 1 or node.station.faults.active >> STALL & 1
        assert node.station.stats.stalls >= 1
    finally:
        node.stop.set()
        thread.join(5)
        bus.shutdown()
    assert node.summary().stale_frames >= queued


def test_the_cycle_clock_runs_through_a_flood(live_cfg):
    """Frames arrive back to back, faster than anything can be handled (an unknown ID):
    timer cycles still run, and with no sensor frame the node is in SAFE_STOP (before:
    no cycle at all while the flood lasted)."""
    proto = load_protocol(live_cfg)
    bus = ScriptedBus()
    bus.flood = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    node = ControllerNode(ControllerStation(Setup(proto)), bus, lockstep=False)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: len(torque_frames(bus, proto)) >= 30)
        assert torque_frames(bus, proto)[-1][:2] == ([0.0] * 4, MODE_SAFE_STOP)
        assert node.station.stats.unknown_frames > 30
    finally:
        node.stop.set()
        thread.join(5)
        bus.shutdown()


def accel_frames(proto, n=40):
    return [VehicleFrames(proto).encode_accel(0.01 * k, 0, 0, k & 0xF) for k in range(n)]


@pytest.mark.parametrize("old", [11, 12, 13, 14])
def test_stale_copy_passing_the_counter_is_caught_by_its_timestamp(sawyer_cfg, old):
    """A copy of the frame ``old`` frames before the last passes the 4-bit counter as a
    jump of 16 - old (5 .. 2); by the receive timestamps there was no time for the frames
    the jump says were lost: it is dropped, and every genuine frame after it is taken."""
    proto = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(proto))
    acc, fid = st.accel_check, proto.accel_message.frame_id
    frames = accel_frames(proto)
    for k in range(20):
        st.on_frame(fid, frames[k], 100.0 + 0.001 * k)
    st.on_frame(fid, frames[19 - old], 100.0195)  # between two genuine frames
    assert acc.values[proto.inputs.accel_x.index] == pytest.approx(0.19)  # not taken
    assert acc.stats.counter_wrong == 1
    before = acc.stats.accepted
    for k in range(20, 40):
        st.on_frame(fid, frames[k], 100.0 + 0.001 * k)
    assert acc.stats.accepted - before == 20
    # a genuine jump (frames really lost, and the time for them passed) is still taken
    st.on_frame(fid, accel_frames(proto, 44)[43], 100.0 + 0.043)
    assert acc.values[proto.inputs.accel_x.index] == pytest.approx(0.43) and acc.jump == 3


@pytest.mark.parametrize("old", [11, 12, 13, 14])
def test_stale_copy_without_timestamps_restores_the_sequence(sawyer_cfg, old):
    """Without timestamps (a log replayed without them) the stale copy passes as a jump,
    but the genuine frame after it continues the sequence from before that jump: it is
    taken, and so is every later one (before: dropped for up to 4 cycles)."""
    proto = load_protocol(sawyer_cfg)
    st = ControllerStation(Setup(proto))
    acc, fid = st.accel_check, proto.accel_message.frame_id
    frames = accel_frames(proto)
    for k in range(20):
        st.on_frame(fid, frames[k])
    st.on_frame(fid, frames[19 - old])
    before = acc.stats.accepted
    for k in range(20, 40):
        st.on_frame(fid, frames[k])
    assert acc.stats.accepted - before == 20
    assert acc.values[proto.inputs.accel_x.index] == pytest.approx(0.39)


def test_frame_age_on_the_host_clock_and_on_an_adapter_clock():
    host = FrameAge()
    assert host.age(1000.0, 1000.002) == pytest.approx(0.002)
    assert host.age(999.0, 1000.003) == pytest.approx(1.003)
    assert host.age(0.0, 1000.0) == 0.0  # no timestamp: no age
    adapter = FrameAge()  # timestamps in seconds since the adapter started
    assert adapter.age(5.0, 1000.0) == 0.0
    assert adapter.age(5.010, 1000.0105) == pytest.approx(0.0005, abs=1e-5)
    assert adapter.age(5.011, 1000.2) == pytest.approx(0.189, abs=1e-3)
