"""Start-up checks of a DBC's frame layer, before any signal is bound.

:func:`check_frames` runs first in :class:`~fpev_can.vehicles.protocol.Protocol`, so a
broken DBC stops with a :class:`~fpev_can.errors.DbcError` naming the real reason, not a
traceback or a misleading "missing message":

* a message the service needs that the codec had to skip (a CRC that is not one whole
  byte, float signals, multiplexing): the codec's reason;
* a message the service needs on the frame ID of another message (their frames could
  not be told apart);
* a message the service needs with a 29-bit (extended) ID or an ID above 0x7FF: the
  nodes send and filter 11-bit frames;
* a message the service needs longer than 8 bytes or marked CAN FD: the nodes send
  classic CAN frames;
* a signal whose scale or offset is not finite, or whose scale is 0.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable

from fpev_can.canbus.codec import Codec
from fpev_can.errors import DbcError

#: Largest payload of a classic CAN frame, in bytes.
CLASSIC_MAX_LENGTH = 8
STANDARD_ID_MAX = 0x7FF


def check_frames(codec: Codec, required: Iterable[str], source: str) -> None:
    """Raise :class:`DbcError` (naming ``source``) if the frame layer cannot work."""
    required = list(required)

    def fail(msg: str) -> None:
        raise DbcError(f"{source}: {msg}")

    for name in required:
        if name in codec.skipped:
            fail(f"message {name} cannot be used: {codec.skipped[name].split(': ', 1)[-1]}")
    by_id: dict[tuple[int, bool], list[str]] = defaultdict(list)
    for message in codec.db.messages:
        by_id[(message.frame_id, bool(message.is_extended_frame))].append(message.name)
    needed = set(required)
    for (frame_id, _ext), names in sorted(by_id.items()):
        if len(names) > 1 and needed.intersection(names):
            fail(
                f"messages {' and '.join(names)} share frame ID 0x{frame_id:X}: their "
                "frames could not be told apart"
            )
    messages = {m.name: m for m in codec.db.messages}
    for name in required:
        message = messages.get(name)
        if message is None:
            continue  # reported with the other missing names by the protocol
        fid = message.frame_id
        if message.is_extended_frame or fid > STANDARD_ID_MAX:
            kind = "29-bit (extended)" if message.is_extended_frame else "out-of-range"
            fail(
                f"message {name} has the {kind} ID 0x{fid:X}, but the nodes send and "
                "filter 11-bit IDs (0 to 0x7FF)"
            )
        if message.length > CLASSIC_MAX_LENGTH or message.is_fd:
            fail(
                f"message {name} is {message.length} bytes"
                f"{' (CAN FD)' if message.is_fd else ''}, but the nodes send classic CAN "
                f"frames of at most {CLASSIC_MAX_LENGTH} bytes"
            )
        for sig in message.signals:
            scale, offset = sig.scale, sig.offset
            if not (math.isfinite(scale) and math.isfinite(offset)) or scale == 0:
                fail(
                    f"{name}.{sig.name} has scale {scale!r} and offset {offset!r}: both "
                    "must be finite and the scale not 0"
                )
