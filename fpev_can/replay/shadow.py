"""Process replay: the recorded torque frames against the replayed ones, bit for bit.

Every torque message of the profile is compared (one frame for all wheels, or one per
inverter), cycle by cycle, not by position: each recorded frame the live controller sent
belongs to the replay cycle it follows in the log (or, for a deadline cycle, the next one),
and its rolling counter must continue that message's own sequence by as many cycles. A
frame that fails this (a bad checksum, a counter out of sequence) is another node's frame
on our ID: counted as foreign and not compared. A difference names the message, the cycle
and its first differing signal (values first, then counter and checksum).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from fpev_can.canbus.codec import MessageCodec
from fpev_can.vehicles.integrity import FrameGuard


class ShadowCompare:
    """Recorded against replayed torque frames, per message and cycle, as both arrive."""

    def __init__(
        self, torque_msgs: Sequence[MessageCodec], guards: dict[str, FrameGuard] | None = None
    ) -> None:
        self.codecs = {mc.frame_id: mc for mc in torque_msgs}
        #: Per message, its counter and checksum signals: compared after the values.
        self.seals = {
            mc.frame_id: [
                n for n in mc.signal_names if n not in mc.payload_names or _is_seal(guards, mc, n)
            ]
            for mc in torque_msgs
        }
        self.modulus = {mc.frame_id: _counter_modulus(guards, mc) for mc in torque_msgs}
        #: per message: (cycle, line, payload) recorded, (cycle, payload) replayed
        self.recorded: dict[int, deque[tuple[int, int, bytes]]] = {
            cid: deque() for cid in self.codecs
        }
        self.mine: dict[int, deque[tuple[int, bytes]]] = {cid: deque() for cid in self.codecs}
        self.last_cycle = dict.fromkeys(self.codecs, -1)
        self.last_counter: dict[int, int | None] = dict.fromkeys(self.codecs)
        self.recorded_frames = 0  # own recorded frames
        self.foreign = 0  # frames on a torque ID the live controller did not send
        self.unrecorded = 0  # replayed frames whose recorded frame is not in the log
        self.matched = 0
        self.first: dict | None = None

    def own_cycle(
        self,
        cid: int,
        valid: bool,
        counter: int | None,
        cycles_done: int,
        marked: bool = False,
    ) -> int | None:
        """The cycle of a recorded frame of torque message ``cid`` (``valid``: its length
        and checksum are; ``counter``: its counter, None if it has none or is not valid)
        that the live controller sent, after the replay ran ``cycles_done`` cycles; None
        for a foreign frame. The frame belongs to the latest replayed cycle this message has not
        claimed yet, or to the next cycle (a deadline cycle the replay has not run).
        ``marked``: the log marks it as the controller's own (``T``, ``Tx``), so it is,
        whatever its checksum and counter; otherwise those decide."""
        if not valid and not marked:
            self.foreign += 1
            return None
        last = self.last_cycle[cid]
        cycle = cycles_done - 1 if cycles_done - 1 > last else last + 1
        before, modulus = self.last_counter[cid], self.modulus[cid]
        if (
            not marked
            and counter is not None
            and before is not None
            and modulus
            and counter != (before + cycle - last) % modulus
        ):
            self.foreign += 1
            return None
        self.last_cycle[cid], self.last_counter[cid] = cycle, counter
        return cycle

    def record(self, cycle: int, line: int, cid: int, data: bytes) -> None:
        """Keep an own recorded frame of ``cycle`` (from :meth:`own_cycle`) to compare."""
        self.recorded[cid].append((cycle, line, data))
        self.recorded_frames += 1

    def compare(self, replayed: deque[tuple[int, int, bytes]], keep: int = 0) -> None:
        """Compare the cycles both sides have; ``replayed`` holds (cycle, CAN ID, payload)
        and is emptied; ``keep`` recorded frames of each message are held back."""
        while replayed:
            cycle, cid, data = replayed.popleft()
            self.mine[cid].append((cycle, data))
        for cid, rec in self.recorded.items():
            mine = self.mine[cid]
            while mine and len(rec) > keep:
                cycle, line, data = rec[0]
                mine_cycle, ours = mine[0]
                if mine_cycle < cycle:  # the recording lost this cycle's frame
                    mine.popleft()
                    self.unrecorded += 1
                    continue
                rec.popleft()
                if mine_cycle == cycle:
                    mine.popleft()
                    self._pair(cycle, line, cid, data, ours)
                else:
                    self._pair(cycle, line, cid, data, None)

    def _pair(self, cycle: int, line: int, cid: int, data: bytes, mine: bytes | None) -> None:
        if mine == data:
            self.matched += 1
        elif self.first is None:
            self.first = {
                "index": cycle,
                "line": line,
                "message": self.codecs[cid].name,
                "recorded": data.hex().upper(),
                "replayed": mine.hex().upper() if mine is not None else None,
                "signal": self._first_signal(cid, data, mine),
            }

    def _first_signal(self, cid: int, recorded: bytes, replayed: bytes | None) -> str | None:
        """The first payload signal of torque message ``cid`` whose value differs, else
        its counter or checksum (None: no replayed frame)."""
        if replayed is None:
            return None
        mc = self.codecs[cid]
        try:
            a, b = mc.decode_dict(recorded), mc.decode_dict(replayed)
        except ValueError:
            return "DLC"
        seal = self.seals.get(cid, ())
        order = [*(n for n in mc.payload_names if n not in seal), *seal]
        return next((name for name in order if a[name] != b[name]), None)

    def finish(
        self, replayed: deque[tuple[int, int, bytes]], replayed_frames: int, cycles: int
    ) -> dict:
        """The comparison, in frames, after ``cycles`` replayed cycles; the exit command (a
        recorded frame of each message after the last cycle) aside."""
        recorded = self.recorded_frames
        for rec in self.recorded.values():
            if rec and rec[-1][0] == cycles:  # the zero torque sent on exit: no cycle behind it
                rec.pop()
                recorded -= 1
        self.compare(replayed)
        for mine in self.mine.values():
            self.unrecorded += len(mine)
            mine.clear()
        for cid, rec in self.recorded.items():  # recorded frames the replay never produced
            while rec:
                cycle, line, data = rec.popleft()
                self._pair(cycle, line, cid, data, None)
        return {
            "recorded": recorded,
            "replayed": replayed_frames,
            "matched": self.matched,
            "all_matched": bool(recorded) and self.matched == recorded == replayed_frames,
            "foreign_frames": self.foreign,
            "unrecorded_cycles": self.unrecorded,
            "first_mismatch": self.first,
        }


def _is_seal(guards: dict[str, FrameGuard] | None, mc: MessageCodec, name: str) -> bool:
    """Whether signal ``name`` of ``mc`` is its profile's checksum or counter."""
    guard = guards.get(mc.name) if guards else None
    if guard is None:
        return False
    i = mc.signal_index(name)
    return i in (guard.i_checksum, guard.i_counter)


def _counter_modulus(guards: dict[str, FrameGuard] | None, mc: MessageCodec) -> int:
    """2^bits of the message's rolling counter, 0 if it has none."""
    guard = guards.get(mc.name) if guards else None
    if guard is None or guard.i_counter is None:
        return 0
    return 1 << mc.message.get_signal_by_name(mc.signal_names[guard.i_counter]).length
