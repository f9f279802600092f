"""Discrete pseudo-differentiator s / (1 + tau s) and its first-order low-pass twin.

Both discretizations reduce to ``y[k] = p y[k-1] + g (x[k] - x[k-1])``:

* backward Euler, s = (1 - z^-1) / Ts: p = tau / (tau + Ts), g = 1 / (tau + Ts). The pole
  lies in (0, 1) for every cutoff: always stable, never ringing. Its gain error grows as
  w Ts / 2 towards Nyquist (about 6 % at 20 Hz, 1 kHz).
* Tustin, s = (2 / Ts) (1 - z^-1) / (1 + z^-1): p = (2 tau - Ts) / (2 tau + Ts),
  g = 2 / (2 tau + Ts). Closer to the continuous response, but p < 0 once fc > 1 / (pi Ts)
  (318 Hz at 1 kHz): the output then rings at Nyquist on quantization steps.

The filter is fed the *increment* x[k] - x[k-1] (for an encoder: the unwrapped count
difference times the angle per count), so large accumulated angles never lose precision.

The cutoff follows the encoder's resolution (:data:`CUTOFF_HZ`, :func:`cutoff_for_bits`):
a coarser encoder needs a lower one to keep its quantization noise out.
"""

from __future__ import annotations

import cmath
import math

#: Cutoffs per resolution. 12 and 20 bit are the paper's (section V-A); 16 bit takes the
#: geometric mean, the paper's rule of "similar quantization noise" (fc ~ 2^(n/2)).
CUTOFF_HZ = {12: 12.0, 16: round(math.sqrt(12.0 * 240.0), 1), 20: 240.0}


def cutoff_for_bits(bits: int, native_bits: int, native_cutoff_hz: float) -> float:
    """The cutoff for a ``bits`` encoder: the paper's if it has one (:data:`CUTOFF_HZ`),
    else the ``native_bits`` encoder's cutoff scaled as fc ~ 2^(n/2)."""
    if bits in CUTOFF_HZ:
        return CUTOFF_HZ[bits]
    scale: float = 2.0 ** ((bits - native_bits) / 2.0)
    return native_cutoff_hz * scale


def tau_from_cutoff(cutoff_hz: float) -> float:
    """tau = 1 / (2 pi fc)."""
    return 1.0 / (math.tau * cutoff_hz)


def coefficients(sample_time_s: float, cutoff_hz: float, method: str) -> tuple[float, float]:
    """(p, g) of ``y[k] = p y[k-1] + g dx[k]`` for the chosen discretization."""
    tau, ts = tau_from_cutoff(cutoff_hz), sample_time_s
    if method == "backward_euler":
        return tau / (tau + ts), 1.0 / (tau + ts)
    if method == "tustin":
        return (2.0 * tau - ts) / (2.0 * tau + ts), 2.0 / (2.0 * tau + ts)
    raise ValueError(f"unknown discretization {method!r} (backward_euler or tustin)")


def frequency_response(
    freq_hz: float, sample_time_s: float, cutoff_hz: float, method: str
) -> complex:
    """The discrete filter's response at ``freq_hz``: g (1 - z^-1) / (1 - p z^-1)."""
    p, g = coefficients(sample_time_s, cutoff_hz, method)
    zinv = cmath.exp(-1j * math.tau * freq_hz * sample_time_s)
    return g * (1 - zinv) / (1 - p * zinv)


class PseudoDifferentiator:
    """y = s / (1 + tau s) x, stepped with the input increment.

    The reference form of the recurrence: the wheel estimator runs the same two stages
    inline, and a test holds the two equal bit for bit.
    """

    __slots__ = ("p", "g", "y")

    def __init__(
        self, sample_time_s: float, cutoff_hz: float, method: str = "backward_euler"
    ) -> None:
        self.p, self.g = coefficients(sample_time_s, cutoff_hz, method)
        self.y = 0.0

    def reset(self, value: float = 0.0) -> None:
        self.y = value

    def step(self, dx: float) -> float:
        """Feed x[k] - x[k-1]; return the derivative estimate y[k]."""
        self.y = self.p * self.y + self.g * dx
        return self.y


class LowPass:
    """First-order low-pass 1 / (1 + tau s), backward Euler: always stable."""

    __slots__ = ("a", "y")

    def __init__(self, sample_time_s: float, cutoff_hz: float, initial: float = 0.0) -> None:
        tau = tau_from_cutoff(cutoff_hz)
        self.a = sample_time_s / (tau + sample_time_s)
        self.y = initial

    def reset(self, value: float = 0.0) -> None:
        self.y = value

    def step(self, x: float) -> float:
        self.y += self.a * (x - self.y)
        return self.y
