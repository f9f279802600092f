"""The car's own speed signal (profile ``inputs.reference_speed``), for comparison only.

A replay with a profile that binds a reference speed decodes its frames through the
message's receive check (length, checksum such as Toyota's, counter: errors counted),
holds the last valid value as each cycle's ``speed_ref_mps`` and compares the speed
estimate with it over the whole log, a block of cycles at a time:
``speed_ref_rmse_mps`` and ``speed_ref_max_err_mps`` in ``summary.json``. The profile's
``scale`` on the binding (e.g. a speedometer that reads 2 % high) is applied to the
reference and stated in the summary as ``speed_ref_scale``; ``speed_ref_rmse_raw_mps`` is
the same comparison against the unscaled signal.
"""

from __future__ import annotations

import math

import numpy as np

from fpev_can.canbus.rx import RxCheck
from fpev_can.vehicles.bound import Bound
from fpev_can.vehicles.protocol import Protocol


class ReferenceSpeed:
    """Decode the reference frames, hold the value, accumulate the error statistics."""

    def __init__(self, proto: Protocol) -> None:
        ref = proto.inputs.reference_speed
        assert isinstance(ref, Bound)
        self.frame_id = ref.mc.frame_id
        self.index, self.factor = ref.index, ref.factor
        self.scale = proto.profile.inputs.reference_speed.scale  # type: ignore[union-attr]
        self.check = RxCheck(ref.mc, guard=proto.guards[ref.mc.name])
        self.signal = f"{ref.mc.name}.{ref.signal}"
        self.value = math.nan  # m/s, the last valid frame's
        self.frames = 0
        self.errors = 0
        self.cycles = 0
        self.sq_sum = 0.0
        self.sq_sum_raw = 0.0
        self.max_err = 0.0

    def take(self, data: bytes) -> None:
        """One frame of the reference message."""
        self.frames += 1
        verdict, values = self.check.verify(data)
        if verdict or values is None:
            self.errors += 1
            return
        self.check.accept(values)
        self.value = values[self.index] * self.factor

    def accumulate(self, speed_est: np.ndarray, speed_ref: np.ndarray) -> None:
        """Add a block of cycles (estimate and reference in m/s) to the statistics."""
        ok = np.isfinite(speed_ref) & np.isfinite(speed_est)
        if not ok.any():
            return
        err = speed_est[ok] - speed_ref[ok]
        raw = speed_est[ok] - speed_ref[ok] / self.scale
        self.cycles += int(ok.sum())
        self.sq_sum += float(err @ err)
        self.sq_sum_raw += float(raw @ raw)
        self.max_err = max(self.max_err, float(np.abs(err).max()))

    def summary(self) -> dict:
        """The figures ``summary.json`` gets (rmse and max error None without cycles)."""
        n = self.cycles
        stats = self.check.stats
        return {
            "speed_ref_signal": self.signal,
            "speed_ref_scale": self.scale,
            "speed_ref_frames": self.frames,
            "speed_ref_errors": self.errors,
            "speed_ref_crc_errors": stats.crc_errors,
            "speed_ref_dlc_errors": stats.dlc_errors,
            "speed_ref_cycles": n,
            "speed_ref_rmse_mps": math.sqrt(self.sq_sum / n) if n else None,
            "speed_ref_max_err_mps": self.max_err if n else None,
            "speed_ref_rmse_raw_mps": math.sqrt(self.sq_sum_raw / n) if n else None,
        }
