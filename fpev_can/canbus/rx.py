"""Receive checks on every E2E-protected input frame, where the frame is parsed.

As opendbc's ``CANParser`` checks checksum and counter while it decodes, :class:`RxCheck`
checks each message (AUTOSAR E2E style), in this order:

1. DLC: the payload length equals the DBC length, else the frame is dropped;
2. CRC-8 SAE J1850 over data ID and payload, else dropped;
3. rolling counter: repeated (delta 0, a stuck sender or a duplicate) is dropped; jumped
   (delta > 1) is taken and its lost frames counted. After a timeout the counter is
   forgotten and the next frame taken as it is, unless it is the very frame taken last
   (a sender stuck on one frame stays lost);
4. range and plausibility of the values (:class:`RangeCheck`): the station checks
   |ACC_X| at most ``service.accel_max_mps2``, |TORQUE_DEMAND| at most
   ``controller.torque_max_nm``, SLIP_TARGET in (0, :data:`~fpev_can.config.SLIP_TARGET_MAX`].
   An implausible frame's counter is taken (it is in sequence) but its values are not;
5. age, in control cycles (``age``, counted by the station): a message not accepted for
   ``service.timeout_cycles`` cycles (DRIVER_REQ: ``service.driver_timeout_s``) is lost.
   A dropped frame's signals keep their last good value until then.

:meth:`RxCheck.verify` returns a verdict (:data:`RX_OK` or one of the ``RX_*`` failures);
the fault bit each failure raises is :data:`fpev_can.safety.RX_FAULT_BIT`.
"""

from __future__ import annotations

from typing import Any

from fpev_can.canbus.codec import MessageCodec

#: Verdicts of :meth:`RxCheck.verify`: taken, or the check that failed.
RX_OK, RX_DLC, RX_CRC, RX_COUNTER, RX_RANGE = range(5)

NEVER = 1 << 30  # the age of a message never received (or invalidated)


class RxStats:
    """Counts of one message's receive path."""

    __slots__ = ("frames", "accepted", "dlc_errors", "crc_errors", "counter_repeated",
                 "counter_jumps", "counter_wrong", "frames_lost", "range_errors")

    def __init__(self) -> None:
        self.frames = self.accepted = self.dlc_errors = self.crc_errors = 0
        self.counter_repeated = self.counter_jumps = self.counter_wrong = self.frames_lost = 0
        self.range_errors = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}

    def __repr__(self) -> str:
        return f"RxStats({self.as_dict()})"


class RangeCheck:
    """Plausible range of one signal: ``lo <= value <= hi`` (``lo`` excluded if ``lo_open``)."""

    __slots__ = ("index", "lo", "hi", "lo_open", "name")

    def __init__(self, index: int, lo: float, hi: float, *, lo_open: bool = False,
                 name: str = "") -> None:
        self.index, self.lo, self.hi, self.lo_open, self.name = index, lo, hi, lo_open, name

    def ok(self, values: tuple) -> bool:
        v = values[self.index]
        if self.lo_open:
            return self.lo < v <= self.hi
        return self.lo <= v <= self.hi


class RxCheck:
    """DLC, CRC, rolling-counter and range check of one E2E-protected message."""

    __slots__ = ("mc", "i_counter", "last_counter", "stats", "age", "values", "ranges",
                 "jump", "max_delta")

    def __init__(self, mc: MessageCodec, ranges: tuple[RangeCheck, ...] = (),
                 max_delta: int = 5) -> None:
        self.mc = mc
        #: Largest accepted counter step (AUTOSAR MaxDeltaCounter): 2..max_delta means
        #: frames were lost; a larger step (e.g. 15: an old frame sent again) is rejected.
        self.max_delta = max_delta
        self.i_counter = mc.signal_index("COUNTER")
        self.last_counter: int | None = None
        self.stats = RxStats()
        self.age = NEVER  # cycles since the last accepted frame
        #: The latest accepted values; empty before the first (age NEVER).
        self.values: tuple[Any, ...] = ()
        self.ranges = ranges
        #: Frames lost before the last verified one (its counter jumped by jump + 1).
        self.jump = 0

    def verify(self, data: bytes) -> tuple[int, tuple[Any, ...] | None]:
        """Check one payload without taking it: ``(RX_OK, values)`` if good, else
        ``(verdict, None)`` naming the check that failed.

        A frame that passes DLC, CRC and counter but fails a range check advances the
        counter (it is in sequence) and returns ``(RX_RANGE, None)``.
        """
        st = self.stats
        st.frames += 1
        if len(data) != self.mc.length:
            st.dlc_errors += 1
            return RX_DLC, None
        values: tuple[Any, ...] | None = self.mc.decode_e2e(data)  # COUNTER is an int
        if values is None:
            st.crc_errors += 1
            return RX_CRC, None
        last = self.last_counter
        self.jump = 0
        if last is not None:
            delta = (values[self.i_counter] - last) & 0xF
            if delta == 0:
                st.counter_repeated += 1
                return RX_COUNTER, None
            if delta > self.max_delta:  # out of sequence: a stale copy, or far too many lost
                st.counter_wrong += 1
                return RX_COUNTER, None
            if delta > 1:
                st.counter_jumps += 1
                st.frames_lost += delta - 1
                self.jump = delta - 1
        elif values == self.values:  # after a timeout: the very frame taken last, again
            st.counter_repeated += 1
            return RX_COUNTER, None
        if self.ranges:
            for rc in self.ranges:
                if not rc.ok(values):
                    st.range_errors += 1
                    self.last_counter = values[self.i_counter]
                    return RX_RANGE, None
        return RX_OK, values

    def accept(self, values: tuple[Any, ...]) -> None:
        """Take verified values as this message's latest."""
        self.last_counter = values[self.i_counter]
        self.values = values
        self.age = 0
        self.stats.accepted += 1

    def resync(self) -> None:
        """Forget the counter (after a timeout): the next valid frame is taken as it is."""
        self.last_counter = None

    def invalidate(self) -> None:
        """Forget everything received (after a bus fault): lost until the next frame."""
        self.last_counter = None
        self.age = NEVER
