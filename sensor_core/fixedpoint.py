"""The FPGA's number format: 18-bit signed Q10.7 with saturation (paper 3.3.2).

A Q10.7 value is an integer `raw` standing for raw / 128, with 1 sign, 10 integer and 7 fraction
bits, so raw lies in [-2**17, 2**17 - 1], that is [-1024, 1024 - 1/128]. The Spartan-3's 18x18
hardware multipliers take exactly such operands.

Rounding and guard bits, as emulated by the fixed-point kernels:
- Every result written back to an 18-bit register saturates to [Q_MIN, Q_MAX].
- Products: 18x18 -> 36-bit Q20.14, rounded half-up to Q10.7 (add 2**6, arithmetic shift by 7),
  then saturated.
- Filter coefficients: alpha is held in units of 1/128 (7 fraction bits), rounded to nearest.
- Filter states carry STATE_GUARD_BITS extra fraction bits (Q10.15, 26 bits, two 16-bit SDRAM
  words). Without them alpha*(x - y) rounds to zero for |x - y| below ~1/(2 alpha) LSB and the filter
  sticks short of its input (docs/conventions.md section 12); with 8 guard bits the update stops
  within 64/alpha_q units of 2**-15 (1/32 LSB for alpha_q = 8) and the output still reaches its input.
  The state is rounded to Q10.7 (half-up) before it leaves the filter.
- Wide-field sums accumulate Q10.7 flow values exactly in wide registers and saturate to 32 bits,
  the width of the CAN cell fields.
"""

from __future__ import annotations

import numpy as np

TOTAL_BITS = 18
FRAC_BITS = 7
ONE = 1 << FRAC_BITS                      # 128: raw value of 1.0
Q_MAX = (1 << (TOTAL_BITS - 1)) - 1       # 131071 ->  1023.9921875
Q_MIN = -(1 << (TOTAL_BITS - 1))          # -131072 -> -1024.0
STATE_GUARD_BITS = 8
ACC_MAX = (1 << 31) - 1
ACC_MIN = -(1 << 31)


def quantise(x) -> np.ndarray:
    """Real values to saturated Q10.7 raw integers (round half to even, as numpy rounds), int32."""
    raw = np.round(np.asarray(x, dtype=np.float64) * ONE)
    return np.clip(raw, Q_MIN, Q_MAX).astype(np.int32)


def to_real(raw) -> np.ndarray:
    """Q10.7 raw integers to float64 values."""
    return np.asarray(raw, dtype=np.float64) / ONE


def quantise_alpha(alpha: float) -> int:
    """A filter coefficient in (0, 1] as an integer count of 1/128 (at least 1)."""
    return int(min(ONE, max(1, round(alpha * ONE))))


def alpha_time_constant(alpha_q: int, fps: float) -> float:
    """Time constant (s) that a quantised coefficient alpha_q/128 realises at the frame rate."""
    return -1.0 / (fps * np.log1p(-alpha_q / ONE)) if alpha_q < ONE else 0.0
