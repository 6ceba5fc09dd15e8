"""Carrying the filter's state across a map update (§4.1: cells added, merged or removed)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .states import NUM_STATES


def carry_beliefs(beliefs: np.ndarray, clock: np.ndarray, correspondence: sp.spmatrix) -> tuple[np.ndarray, np.ndarray]:
    """Beliefs and clocks of the new map from the old one and ``A_{s-1,s}``.

    A new cell with one old counterpart inherits its belief and clock; a cell merged from
    several old cells takes the mean of their beliefs and the latest clock; a cell new to the
    map starts unobserved (uniform belief, NaN clock); old cells with no counterpart are dropped.

    Args:
        beliefs: ``(N_old, 43)``; clock: ``(N_old,)``; correspondence: ``(N_old, N_new)`` 0/1.

    Returns:
        ``(N_new, 43)`` beliefs and ``(N_new,)`` clocks.
    """
    a = sp.csc_matrix(correspondence, dtype=np.float64)
    n_new = a.shape[1]
    counts = np.asarray(a.sum(axis=0)).ravel()
    carried = np.asarray(a.T @ beliefs.astype(np.float64))
    out = np.full((n_new, NUM_STATES), 1.0 / NUM_STATES)
    has = counts > 0
    out[has] = carried[has] / counts[has, None]
    new_clock = np.full(n_new, np.nan)
    for j in np.flatnonzero(has):
        olds = a.indices[a.indptr[j]:a.indptr[j + 1]]
        c = clock[olds]
        if np.isfinite(c).any():
            new_clock[j] = np.nanmax(c)
    return out.astype(beliefs.dtype), new_clock
