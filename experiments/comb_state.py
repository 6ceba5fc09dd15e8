"""Comb-level analyses (§5.7.2, Fig. 14, Fig. 16) and two the paper names but does not do:
the egg-laying rate per day and the compactness of the brood nest."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from beefilter import states as S
from beefilter.observations import Observations
from beefilter.sensors import SENSOR_E


def totals_error(est_counts: np.ndarray, true_counts: np.ndarray, last_days: int | None = None) -> np.ndarray:
    """Mean absolute error per class between expected and true daily totals ``(D, 4)``
    (over the last ``last_days`` days when given, once the map has filled)."""
    est, true = est_counts, true_counts
    if last_days:
        est, true = est[-last_days:], true[-last_days:]
    return np.abs(est - true).mean(axis=0)


def laying_rate(obs: Observations, days: np.ndarray) -> np.ndarray:
    """Integrated egg-laying events per day: ``(len(days) - 1,)`` counts in ``[days[i], days[i+1])``."""
    e = obs.t[(obs.sensor == SENSOR_E) & (obs.score > np.float32(0.5))]
    return np.histogram(e, bins=days)[0].astype(float)


def brood_compactness(xy: np.ndarray, cls: np.ndarray, pitch_mm: float = 5.3) -> float:
    """Mean share of brood neighbours around brood cells: 1 for a solid brood nest, near the
    brood share of the comb for a scattered ("pepper-pot") pattern, the irregularity §5.7 names.

    Args:
        xy: ``(N, 2)`` cell centres in mm; cls: ``(N,)`` class per cell (0-3).
    """
    brood = cls != S.OTHER
    if brood.sum() < 2:
        return float("nan")
    tree = cKDTree(xy)
    pairs = tree.query_ball_point(xy[brood], r=1.3 * pitch_mm)
    shares = []
    for i, nb in zip(np.flatnonzero(brood), pairs):
        nb = [j for j in nb if j != i]
        if nb:
            shares.append(brood[nb].mean())
    return float(np.mean(shares))
