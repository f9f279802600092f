"""Issue 12 item 6: error frames reach the fault monitor on every interface, whatever the
acceptance filters (python-can's software filter used to drop them)."""

import threading
import time

import can
import pytest

from fpev_can.nodes.controller import ControllerNode
from fpev_can.nodes.setup import Setup, bus_factory, load_protocol
from fpev_can.nodes.station import ControllerStation
from fpev_can.safety import BUS_ERROR

#: SocketCAN error classes: lost arbitration, controller problems, protocol violation,
#: bus error. (No-ACK 0x20 and bus-off 0x40 equal TORQUE_CMD's and DRIVER_REQ's IDs: they
#: passed the filters by that coincidence alone.)
CAN_ERR_LOSTARB, CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSERROR = 0x2, 0x4, 0x8, 0x80


@pytest.mark.parametrize(
    "err_class", [CAN_ERR_LOSTARB, CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSERROR]
)
def test_filtered_bus_passes_error_frames(sawyer_cfg, err_class):
    assert sawyer_cfg.bus.kernel_filters
    proto = load_protocol(sawyer_cfg)
    channel = f"err-frames-{err_class}"
    bus = bus_factory(
        sawyer_cfg, proto.rx_ids + proto.tx_ids, interface="virtual", channel=channel
    )()
    other = can.Bus(interface="virtual", channel=channel)
    try:
        other.send(can.Message(arbitration_id=0x7AB, data=bytes(8), is_extended_id=False))
        other.send(
            can.Message(
                arbitration_id=err_class, is_error_frame=True, data=bytes(8), is_extended_id=False
            )
        )
        msg = bus.recv(timeout=2.0)
        assert msg is not None and msg.is_error_frame and msg.arbitration_id == err_class
        assert bus.recv(timeout=0.05) is None  # an unknown ID is still filtered out
    finally:
        bus.shutdown()
        other.shutdown()


def test_error_frame_raises_bus_error_in_the_status(sawyer_cfg):
    """A bus-error error frame (class 0x80, no ID of the DBC) on a filtered virtual bus
    sets BUS_ERROR in the fault word and is counted."""
    proto = load_protocol(sawyer_cfg)
    channel = "err-frames-node"
    factory = bus_factory(
        sawyer_cfg, proto.rx_ids + proto.tx_ids, interface="virtual", channel=channel
    )
    node = ControllerNode(ControllerStation(Setup(proto)), factory(), lockstep=False)
    other = can.Bus(interface="virtual", channel=channel)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    try:
        assert node.started.wait(5)
        other.send(
            can.Message(
                arbitration_id=CAN_ERR_BUSERROR,
                is_error_frame=True,
                data=bytes(8),
                is_extended_id=False,
            )
        )
        end = time.monotonic() + 5
        while not node.station.fault_word >> BUS_ERROR & 1 and time.monotonic() < end:
            time.sleep(0.002)
        assert node.station.fault_word >> BUS_ERROR & 1
        assert node.error_frames == 1
    finally:
        node.stop.set()
        thread.join(5)
        node.bus.shutdown()
        other.shutdown()
