"""Process replay: the recorded torque frames against the replayed ones, bit for bit.

Every torque message of the profile is compared (one frame for all wheels, or one per
inverter), in the order both sides sent them; a difference names the message and its
first differing signal (values first, then counter and checksum).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from fpev_can.canbus.codec import MessageCodec
from fpev_can.vehicles.integrity import FrameGuard


class ShadowCompare:
    """Recorded against replayed torque frames, in order, as both arrive: every torque
    message of the profile (one frame for all wheels, or one per inverter)."""

    def __init__(self, torque_msgs: Sequence[MessageCodec],
                 guards: dict[str, FrameGuard] | None = None) -> None:
        self.codecs = {mc.frame_id: mc for mc in torque_msgs}
        #: Per message, its counter and checksum signals: compared after the values.
        self.seals = {mc.frame_id: [n for n in mc.signal_names if n not in mc.payload_names
                                    or _is_seal(guards, mc, n)] for mc in torque_msgs}
        self.per_cycle = len(torque_msgs)     # torque frames the controller sends per cycle
        self.recorded: deque[tuple[int, int, bytes]] = deque()  # (line, CAN ID, payload)
        self.recorded_count = 0    # cycles: frames of the first torque message
        self.recorded_frames = 0
        self.matched = 0
        self.compared = 0
        self.first: dict | None = None

    def compare(self, replayed: deque[tuple[int, bytes]], keep: int = 0) -> None:
        """Compare the pairs both sides have, keeping ``keep`` recorded ones back."""
        rec = self.recorded
        while replayed and len(rec) > keep:
            line, cid, data = rec.popleft()
            self._pair(line, cid, data, replayed.popleft())

    def _pair(self, line: int, cid: int, data: bytes, mine: tuple[int, bytes] | None) -> None:
        if mine == (cid, data):
            self.matched += 1
        elif self.first is None:
            mine_id, mine_data = mine if mine is not None else (None, None)
            self.first = {"index": self.compared, "line": line,
                          "message": self.codecs[cid].name, "recorded": data.hex().upper(),
                          "replayed": mine_data.hex().upper() if mine_data is not None else None,
                          "signal": self._first_signal(cid, data, mine_data)
                          if mine_id == cid and mine_data is not None else None}
        self.compared += 1

    def _first_signal(self, cid: int, recorded: bytes, replayed: bytes) -> str | None:
        """The first payload signal of torque message ``cid`` whose value differs, else
        its counter or checksum."""
        mc = self.codecs[cid]
        try:
            a, b = mc.decode_dict(recorded), mc.decode_dict(replayed)
        except ValueError:
            return "DLC"
        seal = self.seals.get(cid, ())
        order = [*(n for n in mc.payload_names if n not in seal), *seal]
        return next((name for name in order if a[name] != b[name]), None)

    def finish(self, replayed: deque[tuple[int, bytes]], replayed_count: int) -> dict:
        """The comparison (in frames); the exit command (one cycle's frames more recorded
        than replayed) aside."""
        recorded, k = self.recorded_frames, self.per_cycle
        if recorded and recorded == replayed_count + k and len(self.recorded) >= k:
            for _ in range(k):    # the zero-torque command sent on exit has no cycle behind it
                self.recorded.pop()
            recorded -= k
        self.compare(replayed)
        while self.recorded:      # recorded frames the replay never produced
            line, cid, data = self.recorded.popleft()
            self._pair(line, cid, data, None)
        return {"recorded": recorded, "replayed": replayed_count, "matched": self.matched,
                "all_matched": bool(recorded) and self.matched == recorded == replayed_count,
                "first_mismatch": self.first}


def _is_seal(guards: dict[str, FrameGuard] | None, mc: MessageCodec, name: str) -> bool:
    """Whether signal ``name`` of ``mc`` is its profile's checksum or counter."""
    guard = guards.get(mc.name) if guards else None
    if guard is None:
        return False
    i = mc.signal_index(name)
    return i in (guard.i_checksum, guard.i_counter)
