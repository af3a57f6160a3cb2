"""The VS network (paper Fig. 2): axon terminals as a coupled chain of ten compartments.

Model used to derive the coupling matrix W (resources/coupling.json, written by
scripts/derive_coupling.py): each VS cell's axon terminal is one isopotential compartment with a
leak conductance g_leak, neighbouring cells are joined by gap junctions g_gap, and VS1 and VS10
inhibit each other with a graded synapse g_inh (an inhibitory current proportional to the
partner's potential). The dendritic signal d_k enters compartment k as a current g_leak * d_k. At
steady state (the network settles in well under a frame, so the ARM applies it per frame)

    g_leak V_k + g_gap sum_{j ~ k} (V_k - V_j) + g_inh [k in {1, 10}] V_partner(k) = g_leak d_k

so V = W d with W = g_leak A^-1. Without coupling W is the identity; with it, a cell is driven
strongly by its own dendrite, slightly less by its neighbours, little by distal cells, and
negatively by the most distal one, as in the paper's Fig. 2b.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .datafiles import read_json
from .geometry import N_VS

COUPLING_RESOURCE = "coupling.json"


def chain_coupling(g_gap: float, g_inh: float, g_leak: float = 1.0, n: int = N_VS) -> np.ndarray:
    """Steady-state coupling matrix W of the compartment model in the module docstring."""
    if g_leak <= 0 or g_gap < 0 or g_inh < 0:
        raise ValueError("coupling model needs g_leak > 0, g_gap >= 0 and g_inh >= 0")
    a = np.eye(n) * g_leak
    for k in range(n - 1):
        a[k, k] += g_gap
        a[k + 1, k + 1] += g_gap
        a[k, k + 1] -= g_gap
        a[k + 1, k] -= g_gap
    a[0, n - 1] += g_inh
    a[n - 1, 0] += g_inh
    return g_leak * np.linalg.inv(a)


def validate_coupling(w, what: str = "coupling matrix") -> np.ndarray:
    """A finite 10x10 matrix as a read-only float64 array, or one ValueError naming the problem."""
    try:
        arr = np.array(w, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not a numeric matrix ({exc})") from None
    if arr.shape != (N_VS, N_VS):
        raise ValueError(f"{what}: expected a {N_VS}x{N_VS} matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: contains NaN or infinite entries")
    arr.setflags(write=False)
    return arr


def load_coupling(path: str | Path | None = None) -> np.ndarray:
    """Load W from a coupling JSON ({"matrix": [[...]], "model": {...}}); None loads the default."""
    doc, where = read_json(path, COUPLING_RESOURCE, "coupling")
    if not isinstance(doc, dict) or "matrix" not in doc:
        raise ValueError(f"coupling file {where}: missing the 'matrix' entry")
    return validate_coupling(doc["matrix"], f"coupling file {where}")


class VSNetwork:
    """The ARM's network stage: axon = W d, with d the VS dendrites and d10 = VS10 + HSN."""

    def __init__(self, w: np.ndarray, hsn_into_vs10: bool = True):
        self.w = validate_coupling(w)
        self.hsn_into_vs10 = hsn_into_vs10

    def network_input(self, dendrites: np.ndarray) -> np.ndarray:
        d = np.array(dendrites[:N_VS], dtype=np.float64)
        if self.hsn_into_vs10:
            d[N_VS - 1] += dendrites[N_VS]          # HSN joins VS10's dendrite (paper Fig. 2a)
        return d

    def couple(self, dendrites: np.ndarray) -> np.ndarray:
        """Axon-terminal responses (10,) float64 from the 13 dendritic values."""
        return self.w @ self.network_input(dendrites)
