"""What a log of the car says about its vehicle profile (``fpev-can vehicle check LOG``).

:func:`check_log` reads a recording against a loaded protocol: which bound messages are
present, at what rate against the declared one and their gaps; the acceleration signal
fitted against the wheels' own acceleration (:func:`accel_fit`; a wrong sign or scale is
named with its key by :func:`accel_findings`, which ``replay`` runs too), the reference
speed against the wheels and the wheels against each other. The wheels' speeds are their
wheel-speed signals, or their positions unwrapped and differenced.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fpev_can.logio.frames import Frames
from fpev_can.nodes.profile_check import ERROR, WARNING, Finding
from fpev_can.vehicles.protocol import Protocol


@dataclass(frozen=True)
class MessagePresence:
    """One bound message in the log: frames, mean rate, declared rate, longest gap and
    the gaps longer than three declared periods."""

    name: str
    frame_id: int
    frames: int
    rate_hz: float
    declared_hz: float | None
    max_gap_s: float
    long_gaps: int


@dataclass(frozen=True)
class Fit:
    """``y = slope x + offset`` by least squares, the correlation and the sample count."""

    slope: float
    offset: float
    correlation: float
    samples: int


@dataclass
class LogCheck:
    """What :func:`check_log` found in a log."""

    messages: list[MessagePresence]
    accel: Fit | None = None
    reference_ratio: float | None = None
    wheel_ratios: dict[str, float] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)


def _series(p: Protocol, frames: Frames, key_bound: Any) -> tuple[np.ndarray, np.ndarray]:
    """(t, SI value) of one bound signal over the frames of its message that decode."""
    mc = key_bound.mc
    sel = np.flatnonzero((frames.can_id == mc.frame_id) & (frames.dlc == mc.length))
    guard = p.guards.get(mc.name)
    ts, vs = [], []
    for i in sel:
        data = bytes(frames.data[i, : mc.length])
        values = guard.decode(data) if guard is not None else mc.decode(data)
        if values is None:
            continue
        ts.append(float(frames.t[i]))
        vs.append(float(values[key_bound.index]) * key_bound.factor)
    return np.asarray(ts), np.asarray(vs)


def fit(x: np.ndarray, y: np.ndarray) -> Fit | None:
    """Least-squares ``y = slope x + offset``; None with fewer than 10 samples or no spread."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 10 or np.std(x) == 0 or np.std(y) == 0:
        return None
    slope, offset = np.polyfit(x, y, 1)
    return Fit(float(slope), float(offset), float(np.corrcoef(x, y)[0, 1]), len(x))


def wheel_speeds(p: Protocol, frames: Frames) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Per wheel, (t, wheel speed in rad/s): a wheel-speed signal as it is, an n-bit
    position unwrapped (modulo 2^n) and differenced over 20 ms. None if a wheel has no
    frame (or fewer than 10)."""
    out = []
    for i, source in enumerate(w.source for w in p.wheels):
        t, v = _series(p, frames, source)
        if len(t) < 10:
            return None
        if p.wheels[i].speed is None:  # a position in counts
            modulus = float(1 << source.mc.message.get_signal_by_name(source.signal).length)
            angle = np.unwrap(v, period=modulus) * (2 * np.pi / modulus)
            h = 0.01
            at = t[(t > t[0] + h) & (t < t[-1] - h)]
            v = (np.interp(at + h, t, angle) - np.interp(at - h, t, angle)) / (2 * h)
            t = at
        out.append((t, v))
    return out


def accel_fit(
    p: Protocol, frames: Frames, window_s: float = 1.0, step_s: float = 0.1
) -> Fit | None:
    """The wheels' own acceleration (the change of their mean surface speed over
    ``window_s``) fitted against the acceleration signal averaged over the same window:
    slope +1 and offset 0 when the profile reads it right. None without wheel frames."""
    radius = p.cfg.vehicle.tire_radius_m
    found = wheel_speeds(p, frames)
    if found is None:
        return None
    speeds = found
    ta, ax = _series(p, frames, p.inputs.accel_x)
    if len(ta) < 10 or any(len(t) < 10 for t, _ in speeds):
        return None
    lo = max(*(t[0] for t, _ in speeds), ta[0]) + window_s
    hi = min(*(t[-1] for t, _ in speeds), ta[-1]) - window_s
    if hi <= lo:
        return None
    grid = np.arange(lo, hi, step_s)
    v = np.mean([np.interp(grid, t, s) for t, s in speeds], axis=0) * radius
    half = window_s / 2
    wheel_acc = (
        np.mean([np.interp(grid + half, t, s) for t, s in speeds], axis=0)
        - np.mean([np.interp(grid - half, t, s) for t, s in speeds], axis=0)
    ) * (radius / window_s)
    cum = np.concatenate(([0.0], np.cumsum(ax)))
    i0, i1 = np.searchsorted(ta, grid - half), np.searchsorted(ta, grid + half)
    n = i1 - i0
    mean_ax = np.where(n > 0, (cum[i1] - cum[i0]) / np.maximum(n, 1), np.nan)
    moving = v > 0.5  # standing still says nothing about the scale
    return fit(mean_ax[moving], wheel_acc[moving])


def check_log(p: Protocol, frames: Frames) -> LogCheck:
    """Presence, rates and gaps of the bound messages; the acceleration, reference and
    wheels against each other (wheel speeds, or positions differenced)."""
    bound = [*(w.source for w in p.wheels), p.inputs.accel_x]
    if p.inputs.reference_speed is not None:
        bound.append(p.inputs.reference_speed)
    if p.inputs.driver_torque is not None:
        bound.append(p.inputs.driver_torque)
    mcs = list(dict.fromkeys(b.mc for b in bound))
    result = LogCheck([])
    duration = float(frames.t[-1] - frames.t[0]) if len(frames.t) > 1 else 0.0
    for mc in mcs:
        t = frames.t[frames.can_id == mc.frame_id]
        rate = p.profile.spec(mc.name)[1].rate_hz
        declared = rate or (1000.0 / mc.cycle_time_ms if mc.cycle_time_ms else None)
        gaps = np.diff(t) if len(t) > 1 else np.zeros(0)
        long_gaps = int(np.sum(gaps > 3.0 / declared)) if declared else 0
        mean = (len(t) - 1) / float(t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
        longest = float(gaps.max()) if len(gaps) else duration
        presence = MessagePresence(mc.name, mc.frame_id, len(t), mean, declared, longest, long_gaps)
        result.messages.append(presence)
        key = p.profile.spec(mc.name)[0]
        if not len(t):
            result.findings.append(
                Finding(ERROR, key, f"{mc.name} (0x{mc.frame_id:X}) is not in the log", "")
            )
        elif declared and mean < 0.8 * declared:
            result.findings.append(
                Finding(
                    WARNING,
                    f"messages.{mc.name}.rate_hz",
                    f"{mc.name} comes at {mean:.1f} Hz on average, {declared:g} Hz declared; "
                    f"{long_gaps} gaps longer than three periods, the longest {longest:.2f} s",
                    "a logger that drops frames, or declare the rate the bus has",
                )
            )
    accel = result.accel = accel_fit(p, frames)
    result.findings += accel_findings(p, accel)
    _compare_speeds(p, frames, result)
    return result


def _compare_speeds(p: Protocol, frames: Frames, result: LogCheck) -> None:
    """Each wheel against the wheels' mean, the wheels against the reference speed."""
    speeds = wheel_speeds(p, frames)
    if speeds is not None:
        radius = p.cfg.vehicle.tire_radius_m
        if all(len(t) > 1 for t, _ in speeds):
            grid = speeds[0][0]
            v = np.array([np.interp(grid, t, s) * radius for t, s in speeds])
            mean = v.mean(axis=0)
            moving = mean > 1.0
            if moving.any():
                for w, row in zip(p.wheel_names, v, strict=True):
                    result.wheel_ratios[w] = float(np.sum(row[moving]) / np.sum(mean[moving]))
                if p.inputs.reference_speed is not None:
                    tr, ref = _series(p, frames, p.inputs.reference_speed)
                    if len(tr) > 1:
                        at_ref = np.interp(tr, grid, mean)
                        ok = at_ref > 1.0
                        if ok.any():
                            result.reference_ratio = float(
                                np.sum(at_ref[ok] * ref[ok]) / np.sum(ref[ok] ** 2)
                            )
        for w, r in result.wheel_ratios.items():
            if abs(r - 1) > 0.03:
                result.findings.append(
                    Finding(
                        WARNING,
                        f"inputs.wheels.{w}.speed",
                        f"wheel {w} reads {r:.3f} of the wheels' mean while moving",
                        "a wheel that slipped throughout, another tyre, or a wrong signal",
                    )
                )
        if result.reference_ratio is not None and abs(result.reference_ratio - 1) > 0.05:
            result.findings.append(
                Finding(
                    WARNING,
                    "inputs.reference_speed.scale",
                    f"the wheels read {result.reference_ratio:.3f} of the reference speed",
                    f"scale: {result.reference_ratio:.4f} compares like with like",
                )
            )


def accel_findings(p: Protocol, accel: Fit | None) -> list[Finding]:
    """A wrong sign, scale or offset of ``inputs.accel_x`` from its fit against the wheels."""
    if accel is None or accel.samples < 20:
        return []
    key = "inputs.accel_x.scale"
    scale = p.profile.inputs.accel_x.scale if p.profile.inputs.accel_x else 1.0
    if accel.slope < 0 and accel.correlation < -0.5:
        return [
            Finding(
                WARNING,
                key,
                f"accel_x reads opposite to the wheels (slope {accel.slope:.2f}, correlation "
                f"{accel.correlation:.2f}): `scale: {-scale:g}`?",
                f"set {key}: {-scale:g}",
            )
        ]
    found = []
    if accel.correlation > 0.8 and not 0.7 < accel.slope < 1.4:
        found.append(
            Finding(
                WARNING,
                key,
                f"accel_x moves {1 / accel.slope:.2f} times as much as the wheels' "
                f"acceleration (slope {accel.slope:.2f})",
                f"check the unit (g or m/s^2) or set {key}: {scale * accel.slope:.3g}",
            )
        )
    if accel.correlation > 0.8 and abs(accel.offset) > 0.3:
        found.append(
            Finding(
                WARNING,
                "inputs.accel_x",
                f"accel_x is {-accel.offset:+.2f} m/s^2 off the wheels' acceleration",
                "a mounting tilt or an uncompensated signal: another signal may fit better",
            )
        )
    return found
