"""Wide-field integration (paper 3.2.2, Fig. 1d): the FPGA's Boolean receptive-field maps.

VS_k sums the downward motion over image columns [24(k-1), 24k) inside the image circle; HSN, HSE
and HSS sum the rightward motion over rows [0, 80), [80, 160), [160, 240) inside the circle. The
dendritic vector is VS1..VS10, HSN, HSE, HSS. In fixed-point mode the Q10.7 flow values add up
exactly (float64 accumulators hold sums of up to 2**53 / 128, far beyond a frame's) and each cell
saturates to 32 bits (the CAN field width).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import HS_BAND_PX, IMAGE_SIZE, N_CELLS, N_VS, VS_BAND_PX, circle_mask


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def integrate_row(flow, weight, col_acc, cells, v):
    """Row v's part of `_integrate`: its masked row sum of flow[0] into its HS band, its masked
    flow[1] into the column sums (`finish_columns` makes the VS cells of them). The motion
    detector calls it on each row it has just made (emd.MotionDetector.step_integrated)."""
    f0, f1, w = flow[0, v], flow[1, v], weight[v]
    acc = col_acc[0] * 0
    for u in range(weight.shape[1]):
        acc += f0[u] * w[u]
    for u in range(weight.shape[1]):
        col_acc[u] += f1[u] * w[u]
    cells[N_VS + v // HS_BAND_PX] += acc


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def finish_columns(col_acc, cells):
    """The VS cells of the column sums, once every row is in."""
    for u in range(col_acc.shape[0]):
        cells[u // VS_BAND_PX] += col_acc[u]


@njit(cache=True, nogil=True, fastmath=True)
def _integrate(flow, weight, col_acc, cells):
    """Masked column sums of flow[1] and row sums of flow[0], then the 10 + 3 band sums."""
    col_acc[:] = col_acc[0] * 0
    cells[:] = 0
    for v in range(weight.shape[0]):
        integrate_row(flow, weight, col_acc, cells, v)
    finish_columns(col_acc, cells)


class WideFieldIntegrator:
    """Sums local motion into the 13 dendritic cell values."""

    def __init__(self, arithmetic: str = "float"):
        self.arithmetic = arithmetic
        inside = circle_mask()
        self._weight = inside.astype(np.float32)
        # float: 240-term partial sums in float32; fixed: exact sums of multiples of 1/128 in float64
        self._col_acc = np.zeros(IMAGE_SIZE, np.float64 if arithmetic == "fixed" else np.float32)

    def integrate(self, flow: np.ndarray) -> np.ndarray:
        """(13,) float64 dendritic values from a (2, 240, 240) float32 flow array."""
        cells = np.empty(N_CELLS, np.float64)
        _integrate(flow, self._weight, self._col_acc, cells)
        return self.saturated(cells)

    def saturated(self, cells: np.ndarray) -> np.ndarray:
        """The cells as the FPGA sends them: saturated to 32 bits in fixed point."""
        if self.arithmetic == "fixed":
            return np.clip(cells, fx.ACC_MIN / fx.ONE, fx.ACC_MAX / fx.ONE)
        return cells
