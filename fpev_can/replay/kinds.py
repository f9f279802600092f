"""Which recorded frames a replay may use: one channel, data frames in the DBC's format.

Error frames (their ``can_id`` holds error class bits, not an identifier), remote frames,
and copies of the DBC's identifiers in another frame format (a 29-bit or CAN FD frame
where the DBC defines an 11-bit classical one) are counted, never fed to a station.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from fpev_can.errors import FpevError
from fpev_can.logio.frames import Frames
from fpev_can.vehicles.protocol import Protocol

#: Linux CAN error class bits (``can/error.h``), as found in an error frame's ``can_id``.
ERROR_CLASSES = {
    0x001: "tx_timeout",
    0x002: "lost_arbitration",
    0x004: "controller",
    0x008: "protocol",
    0x010: "transceiver",
    0x020: "no_ack",
    0x040: "bus_off",
    0x080: "bus_error",
    0x100: "restarted",
}


class FrameSelect:
    """Counts every frame by kind and channel and keeps the ones a station may take.

    ``channel`` names the one channel to replay; without it a log whose frames come from
    more than one channel is refused (:class:`~fpev_can.errors.FpevError`) as soon as the
    second channel shows up.
    """

    def __init__(self, proto: Protocol, channel: str | None = None) -> None:
        self.channel = channel
        by_id = proto.codec.by_id
        self.ids = np.asarray(sorted(by_id), np.uint32)
        self.want_extended = np.asarray([by_id[i].is_extended_frame for i in sorted(by_id)])
        self.want_fd = np.asarray([by_id[i].is_fd for i in sorted(by_id)])
        self.channels: Counter[str] = Counter()
        self.kinds: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.error_classes: Counter[str] = Counter()

    def select(self, frames: Frames) -> Frames:
        """The frames of the chosen channel that are data frames in the DBC's format."""
        keep = self._on_channel(frames)
        error, remote = frames.is_error & keep, frames.is_remote & keep & ~frames.is_error
        data = keep & ~error & ~remote
        self.kinds.update(
            {
                "data": int(np.count_nonzero(data)),
                "extended": int(np.count_nonzero(data & frames.is_extended)),
                "fd": int(np.count_nonzero(data & frames.is_fd)),
                "remote": int(np.count_nonzero(remote)),
                "error": int(np.count_nonzero(error)),
            }
        )
        for cls in frames.can_id[error].tolist():
            for bit, name in ERROR_CLASSES.items():
                if cls & bit:
                    self.error_classes[name] += 1
        pos = np.searchsorted(self.ids, frames.can_id).clip(0, max(len(self.ids) - 1, 0))
        known = self.ids[pos] == frames.can_id if len(self.ids) else np.zeros(len(frames), bool)
        wrong = (
            data
            & known
            & (
                (frames.is_extended != self.want_extended[pos])
                | (frames.is_fd != self.want_fd[pos])
            )
        )
        self.ignored.update(
            {
                "error": int(np.count_nonzero(error)),
                "remote": int(np.count_nonzero(remote)),
                "wrong_format": int(np.count_nonzero(wrong)),
                "other_channel": int(np.count_nonzero(~keep)),
            }
        )
        return frames.take(data & ~wrong)

    def _on_channel(self, frames: Frames) -> np.ndarray:
        names = frames.channel_names or ("",)
        counts = np.bincount(frames.channel, minlength=len(names))
        self.channels.update({names[i]: int(c) for i, c in enumerate(counts.tolist()) if c})
        if self.channel is None:
            if len(self.channels) > 1:
                raise FpevError(
                    f"the log has frames on {len(self.channels)} channels "
                    f"({self._found()}): choose one with --channel"
                )
            return np.ones(len(frames), bool)
        if self.channel not in names:
            return np.zeros(len(frames), bool)
        return frames.channel == names.index(self.channel)

    def check_channel_found(self) -> None:
        """At the end: the chosen channel must have had frames."""
        if self.channel is not None and self.channels and not self.channels[self.channel]:
            raise FpevError(
                f"--channel {self.channel}: no frame on this channel; the log has {self._found()}"
            )

    def _found(self) -> str:
        return ", ".join(
            f"{name or '(unnamed)'}: {n} frames" for name, n in self.channels.most_common()
        )

    def summary(self) -> dict:
        """Counts for the replay summary."""
        return {
            "channels": dict(self.channels),
            "frames_by_kind": {
                k: self.kinds[k] for k in ("data", "extended", "fd", "remote", "error")
            },
            "ignored_frames": {k: v for k, v in self.ignored.items() if v},
            "error_classes": dict(self.error_classes),
        }
