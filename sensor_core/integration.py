"""Wide-field integration (paper 3.2.2, Fig. 1d): the FPGA's Boolean receptive-field maps.

VS_k sums the downward motion over image columns [24(k-1), 24k) inside the image circle; HSN, HSE
and HSS sum the rightward motion over rows [0, 80), [80, 160), [160, 240) inside the circle. The
dendritic vector is VS1..VS10, HSN, HSE, HSS. In fixed-point mode the Q10.7 flow values add up
exactly in 64-bit accumulators and each cell saturates to 32 bits (the CAN field width).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import HS_BAND_PX, IMAGE_SIZE, N_CELLS, N_VS, VS_BAND_PX, circle_mask


@njit(cache=True, nogil=True, fastmath=True)
def _integrate(flow, weight, col_acc, cells):
    """Masked column sums of flow[1] and row sums of flow[0], then the 10 + 3 band sums."""
    zero = col_acc[0] * 0
    rows, cols = weight.shape
    col_acc[:] = zero
    cells[:] = 0
    for v in range(rows):
        f0, f1, w = flow[0, v], flow[1, v], weight[v]
        acc = zero
        for u in range(cols):
            acc += f0[u] * w[u]
        for u in range(cols):
            col_acc[u] += f1[u] * w[u]
        cells[N_VS + v // HS_BAND_PX] += acc
    for u in range(cols):
        cells[u // VS_BAND_PX] += col_acc[u]


class WideFieldIntegrator:
    """Sums local motion into the 13 dendritic cell values."""

    def __init__(self, arithmetic: str = "float"):
        self.arithmetic = arithmetic
        inside = circle_mask()
        if arithmetic == "fixed":       # exact integer sums, saturated to 32 bits at the end
            self._weight = inside.astype(np.int64)
            self._col_acc = np.zeros(IMAGE_SIZE, np.int64)
            self._cells_dtype = np.int64
        else:                           # 240-term partial sums in float32, bands in float64
            self._weight = inside.astype(np.float32)
            self._col_acc = np.zeros(IMAGE_SIZE, np.float32)
            self._cells_dtype = np.float64

    def integrate(self, flow: np.ndarray) -> np.ndarray:
        """(13,) float64 dendritic values from a (2, 240, 240) flow array (fixed mode: Q10.7 raw)."""
        cells = np.empty(N_CELLS, self._cells_dtype)
        _integrate(flow, self._weight, self._col_acc, cells)
        if self.arithmetic == "fixed":
            return np.clip(cells, fx.ACC_MIN, fx.ACC_MAX) / fx.ONE
        return cells
