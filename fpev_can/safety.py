"""Receive checks on every input frame and the fault state that decides the safe reaction.

Receive checks, per message (AUTOSAR E2E style): DLC, CRC-8 over data ID and payload,
rolling counter (repeated: rejected; jumped: accepted, frames lost are counted) and age
in control cycles. A frame that fails a check is counted and dropped; its signals keep
their last good value only until the age limit.

Fault bits (the ``FAULTS`` signal of ``CTRL_STATUS``) and reactions:

====  =================  ====================================  =============================
bit   fault              detected when                         reaction
====  =================  ====================================  =============================
0-3   LOAD_ENC_<wheel>   load-side frame lost / load and       wheel runs on its motor-side
                         motor side implausible                encoder divided by the gear
4-7   WHEEL_LOST_<w>     no valid frame for timeout_cycles     that wheel's torque ramps to 0
8     ACCEL_LOST         no valid ACCEL for timeout_cycles     resistance estimate held;
                                                               after accel_hold_max_s torque
                                                               ramps to 0
9     DRIVER_LOST        DRIVER_REQ older than driver_timeout  zero torque on every wheel
10    CRC_ERROR          a frame failed its CRC                frame dropped
11    COUNTER_ERROR      repeated or jumped rolling counter    repeated: dropped
12    DLC_ERROR          payload length differs from the DBC   frame dropped
13    TX_ID_CONFLICT     another node sends on our TX IDs      zero torque on every wheel
14    DEADLINE_MISS      the cycle ran on its deadline         run with the last values
15    BUS_ERROR          error frame, bus-off, interface down  zero torque, reconnect
====  =================  ====================================  =============================

Every bit stays set until ``recovery_cycles`` clean cycles have passed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fpev_can.canbus.codec import MessageCodec

LOAD_ENC = 0
WHEEL_LOST = 4
ACCEL_LOST = 8
DRIVER_LOST = 9
CRC_ERROR = 10
COUNTER_ERROR = 11
DLC_ERROR = 12
TX_ID_CONFLICT = 13
DEADLINE_MISS = 14
BUS_ERROR = 15

FAULT_NAMES = {LOAD_ENC + i: f"LOAD_ENC_{w}" for i, w in enumerate(("FL", "FR", "RL", "RR"))}
FAULT_NAMES.update({WHEEL_LOST + i: f"WHEEL_LOST_{w}"
                    for i, w in enumerate(("FL", "FR", "RL", "RR"))})
FAULT_NAMES.update({ACCEL_LOST: "ACCEL_LOST", DRIVER_LOST: "DRIVER_LOST",
                    CRC_ERROR: "CRC_ERROR", COUNTER_ERROR: "COUNTER_ERROR",
                    DLC_ERROR: "DLC_ERROR", TX_ID_CONFLICT: "TX_ID_CONFLICT",
                    DEADLINE_MISS: "DEADLINE_MISS", BUS_ERROR: "BUS_ERROR"})

#: Bits whose presence stops all torque.
SAFE_STOP_BITS = (1 << DRIVER_LOST) | (1 << TX_ID_CONFLICT) | (1 << BUS_ERROR)


def fault_names(bits: int) -> list[str]:
    """Names of the set bits, lowest first."""
    return [name for bit, name in sorted(FAULT_NAMES.items()) if bits >> bit & 1]


@dataclass
class RxStats:
    """Counts of one message's receive path."""

    frames: int = 0
    accepted: int = 0
    dlc_errors: int = 0
    crc_errors: int = 0
    counter_repeated: int = 0
    counter_jumps: int = 0
    frames_lost: int = 0


class RxCheck:
    """DLC, CRC and rolling-counter check of one E2E-protected message."""

    __slots__ = ("mc", "i_counter", "last_counter", "stats", "age", "values")

    def __init__(self, mc: MessageCodec) -> None:
        self.mc = mc
        self.i_counter = mc.signal_index("COUNTER")
        self.last_counter: int | None = None
        self.stats = RxStats()
        self.age = 1 << 30  # cycles since the last accepted frame: never seen
        self.values: tuple | None = None

    def verify(self, data: bytes) -> tuple[int, tuple | None]:
        """Check one payload without taking it: (0, values) if good, else (fault bit, None)."""
        st = self.stats
        st.frames += 1
        if len(data) != self.mc.length:
            st.dlc_errors += 1
            return DLC_ERROR, None
        values = self.mc.decode_e2e(data)
        if values is None:
            st.crc_errors += 1
            return CRC_ERROR, None
        last = self.last_counter
        if last is not None:
            delta = (values[self.i_counter] - last) & 0xF
            if delta == 0:
                st.counter_repeated += 1
                return COUNTER_ERROR, None
            if delta > 1:
                st.counter_jumps += 1
                st.frames_lost += delta - 1
        return 0, values

    def accept(self, values: tuple) -> None:
        """Take verified values as this message's latest."""
        self.last_counter = values[self.i_counter]
        self.values = values
        self.age = 0
        self.stats.accepted += 1

    def check(self, data: bytes) -> int:
        """:meth:`verify` and :meth:`accept`: 0 if taken, else the fault bit."""
        bit, values = self.verify(data)
        if values is not None:
            self.accept(values)
        return bit

    def resync(self) -> None:
        """Forget the counter (after a timeout): the next valid frame is taken as it is."""
        self.last_counter = None


@dataclass
class FaultMonitor:
    """Latches fault bits and releases each after ``recovery_cycles`` clean cycles."""

    recovery_cycles: int
    active: int = 0
    clean: dict[int, int] = field(default_factory=dict)

    def update(self, raised: int) -> int:
        """Raise the bits in ``raised`` this cycle; return the latched fault word."""
        for bit in range(16):
            mask = 1 << bit
            if raised & mask:
                self.active |= mask
                self.clean[bit] = 0
            elif self.active & mask:
                n = self.clean.get(bit, 0) + 1
                if n >= self.recovery_cycles:
                    self.active &= ~mask
                    self.clean.pop(bit, None)
                else:
                    self.clean[bit] = n
        return self.active
