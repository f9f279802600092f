"""Receive checks on every E2E-protected input frame, where the frame is parsed.

As opendbc's ``CANParser`` checks checksum and counter while it decodes, :class:`RxCheck`
checks each message (AUTOSAR E2E style), in this order:

1. DLC: the payload length equals the DBC length, else the frame is dropped;
2. CRC-8 SAE J1850 over data ID and payload, else dropped (or the checksum and counter
   the message's vehicle profile names, :mod:`fpev_can.vehicles.integrity`; a message
   without a counter skips step 3);
3. rolling counter (of its DBC signal's width: 2 bits for Honda, 4 for E2E): repeated
   (delta 0, a stuck sender or a duplicate) is dropped; jumped (delta > 1) is taken and its
   lost frames counted. After a timeout the counter is forgotten and the next frame taken
   as it is, unless it is the very frame taken last (a sender stuck on one frame stays
   lost). A 4-bit counter cannot tell some stale copies from a jump (which ones:
   docs/safety.md, "What a 4-bit counter can and cannot catch", held to this code by
   tests/test_rx.py), so with receive timestamps (``t``) a jump of d is taken only if
   about d periods passed since the last frame taken (at least d - 1.5 of the message's
   cycle time); and when a frame out of sequence continues the sequence from before the
   last jump, that jump was a stale copy: the frame is taken, the sequence restored;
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

from typing import TYPE_CHECKING, Any, Final

from fpev_can.canbus.codec import MessageCodec
from fpev_can.canbus.frame_table import FrameTable

if TYPE_CHECKING:
    from fpev_can.vehicles.integrity import FrameGuard

#: Verdicts of :meth:`RxCheck.verify`: taken, or the check that failed.
RX_OK: Final = 0
RX_DLC: Final = 1
RX_CRC: Final = 2
RX_COUNTER: Final = 3
RX_RANGE: Final = 4

NEVER: Final = 1 << 30  # the age of a message never received (or invalidated)


#: The counts of :class:`RxStats` that are receive errors.
ERROR_COUNTS = (
    "dlc_errors",
    "crc_errors",
    "counter_repeated",
    "counter_jumps",
    "counter_wrong",
    "frames_lost",
    "range_errors",
    "stale_frames",
)


#: Every count of :class:`RxStats`.
RX_COUNTS = ("frames", "accepted", *ERROR_COUNTS)


class RxStats:
    """Counts of one message's receive path."""

    __slots__ = ("frames", "accepted", *ERROR_COUNTS)

    def __init__(self) -> None:
        self.frames = self.accepted = self.dlc_errors = self.crc_errors = 0
        self.counter_repeated = self.counter_jumps = self.counter_wrong = self.frames_lost = 0
        self.range_errors = 0
        #: Frames dropped as older than the timeout by their receive timestamp.
        self.stale_frames = 0

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in RX_COUNTS}

    def __repr__(self) -> str:
        return f"RxStats({self.as_dict()})"


class RangeCheck:
    """Plausible range of one signal: ``lo <= value <= hi`` (``lo`` excluded if ``lo_open``)."""

    __slots__ = ("index", "lo", "hi", "lo_open", "name")

    def __init__(
        self, index: int, lo: float, hi: float, *, lo_open: bool = False, name: str = ""
    ) -> None:
        self.index, self.lo, self.hi, self.lo_open, self.name = index, lo, hi, lo_open, name

    def ok(self, values: tuple) -> bool:
        v = values[self.index]
        if self.lo_open:
            return self.lo < v <= self.hi
        return self.lo <= v <= self.hi


class RxCheck:
    """DLC, CRC, rolling-counter and range check of one E2E-protected message."""

    __slots__ = (
        "length",
        "table",
        "i_counter",
        "counter_mask",
        "last_counter",
        "stats",
        "age",
        "values",
        "ranges",
        "jump",
        "max_delta",
        "decode",
        "period_s",
        "last_t",
        "before_jump",
        "step",
    )

    def __init__(
        self,
        mc: MessageCodec,
        ranges: tuple[RangeCheck, ...] = (),
        max_delta: int = 5,
        guard: FrameGuard | None = None,
        period_s: float | None = None,
    ) -> None:
        self.length: int = mc.length  #: the DBC length (the DLC check)
        #: Checksum check and decoding: the message's guard (its profile's checker and
        #: counter), or this project's E2E CRC and COUNTER.
        self.decode = guard.decode if guard is not None else mc.decode_e2e
        #: The codec table when ``decode`` is its E2E decode, called directly (compiled:
        #: a native call) instead of through the bound method; else None.
        self.table: FrameTable | None = (
            mc.table if mc.has_e2e and self.decode == mc.decode_e2e else None
        )
        #: Largest accepted counter step (AUTOSAR MaxDeltaCounter): 2..max_delta means
        #: frames were lost; a larger step (e.g. 15: an old frame sent again) is rejected.
        self.max_delta = max_delta
        self.i_counter = guard.i_counter if guard is not None else mc.signal_index("COUNTER")
        #: The counter's modulus minus one: 2**bits - 1 of its DBC signal (E2E: 15).
        self.counter_mask: int = guard.counter_mask if guard is not None else 0xF
        self.last_counter: int | None = None
        self.stats = RxStats()
        self.age = NEVER  # cycles since the last accepted frame
        #: The latest accepted values; empty before the first (age NEVER).
        self.values: tuple[Any, ...] = ()
        self.ranges = ranges
        #: Frames lost before the last verified one (its counter jumped by jump + 1).
        self.jump = 0
        #: The message's cycle time (the DBC's, else None: no timestamp check of jumps).
        self.period_s = (
            period_s
            if period_s is not None
            else (mc.cycle_time_ms * 1e-3 if mc.cycle_time_ms else None)
        )
        self.last_t: float | None = None  # receive time of the last frame taken
        self.before_jump: int | None = None  # the counter before the last jump taken
        #: Sender periods between the last two frames taken (the counter's step), None
        #: when the one before is unknown (the first frame, or after a timeout).
        self.step: int | None = None

    def verify(self, data: bytes, t: float | None = None) -> tuple[int, tuple[Any, ...] | None]:
        """Check one payload without taking it: ``(RX_OK, values)`` if good, else
        ``(verdict, None)`` naming the check that failed. ``t`` is the receive timestamp
        (seconds, any clock base), None where there is none.

        A frame that passes DLC, CRC and counter but fails a range check advances the
        counter (it is in sequence) and returns ``(RX_RANGE, None)``.
        """
        st = self.stats
        st.frames += 1
        if len(data) != self.length:
            st.dlc_errors += 1
            return RX_DLC, None
        table = self.table
        values: tuple[Any, ...] | None = (
            table.decode_e2e(data) if table is not None else self.decode(data)
        )
        if values is None:
            st.crc_errors += 1
            return RX_CRC, None
        last = self.last_counter
        self.jump = 0
        i_counter = self.i_counter
        if i_counter is None:  # no counter: nothing to check in sequence
            pass
        elif last is not None:
            counter: int = values[i_counter]  # (an int: the counter's raw value)
            mask = self.counter_mask
            delta = (counter - last) & mask
            if delta == 0:
                st.counter_repeated += 1
                return RX_COUNTER, None
            if delta > self.max_delta:  # out of sequence: a stale copy, or far too many lost
                st.counter_wrong += 1
                prior = self.before_jump
                if prior is None or not 0 < (counter - prior) & mask <= self.max_delta:
                    return RX_COUNTER, None
                # it continues the sequence from before the last jump: that jump was a
                # stale copy; take this frame in the restored sequence
                last, delta = prior, (counter - prior) & mask
            elif (
                delta > 1
                and t is not None
                and self.last_t is not None
                and self.period_s is not None
                and t - self.last_t < (delta - 1.5) * self.period_s
            ):
                st.counter_wrong += 1  # a jump with no time for the frames it says were lost
                return RX_COUNTER, None
            if delta > 1:
                st.counter_jumps += 1
                st.frames_lost += delta - 1
                self.jump = delta - 1
                self.before_jump = last
        elif values == self.values:  # after a timeout: the very frame taken last, again
            st.counter_repeated += 1
            return RX_COUNTER, None
        if self.ranges:
            for rc in self.ranges:
                if not rc.ok(values):
                    st.range_errors += 1
                    if i_counter is not None:
                        self.last_counter = values[i_counter]
                    return RX_RANGE, None
        return RX_OK, values

    def accept(self, values: tuple[Any, ...], t: float | None = None) -> None:
        """Take verified values (received at ``t``) as this message's latest."""
        if not self.jump:
            self.before_jump = None  # in sequence: the last jump (if any) was genuine
        # without a counter the sender's periods in between are not known (None)
        self.step = self.jump + 1 if self.last_counter is not None else None
        if self.i_counter is not None:
            self.last_counter = values[self.i_counter]
        self.last_t = t
        self.values = values
        self.age = 0
        self.stats.accepted += 1

    def drop_stale(self) -> None:
        """Count a frame dropped as older than the timeout by its receive timestamp."""
        self.stats.frames += 1
        self.stats.stale_frames += 1

    def resync(self) -> None:
        """Forget the counter (after a timeout): the next valid frame is taken as it is."""
        self.last_counter = None
        self.before_jump = None

    def invalidate(self) -> None:
        """Forget everything received (after a bus fault): lost until the next frame."""
        self.last_counter = None
        self.before_jump = None
        self.age = NEVER


class FrameAge:
    """Age of received frames by their receive timestamps, on any interface's clock.

    SocketCAN and python-can's virtual bus stamp frames with the host's wall clock; other
    interfaces use their own (time since the adapter started). The first frame tells
    which: a timestamp within a second before ``now`` means the host clock, and the age
    is ``now - timestamp``; otherwise the offset between the clocks is the smallest
    ``now - timestamp`` seen, let creep by ``drift_per_s`` (100 ppm) so that two clocks
    drifting apart do not age every frame.
    """

    __slots__ = ("host_clock", "offset", "since", "drift")

    def __init__(self, drift_per_s: float = 1e-4) -> None:
        self.host_clock: bool | None = None
        self.offset = 0.0
        self.since = 0.0
        self.drift = drift_per_s

    def age(self, timestamp: float, now: float) -> float:
        """Seconds the frame stamped ``timestamp`` has waited by ``now`` (wall clock)."""
        if not timestamp:  # the interface gives no timestamps
            return 0.0
        lag = now - timestamp
        if self.host_clock is None:
            self.host_clock = 0.0 <= lag < 1.0
            self.offset, self.since = lag, now
        if self.host_clock:
            return lag if lag > 0.0 else 0.0
        offset = self.offset + self.drift * (now - self.since)
        if lag < offset:
            self.offset, self.since = lag, now
            return 0.0
        return lag - offset
