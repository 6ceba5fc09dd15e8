"""Scoring detected cell centres against marked ones (the real-comb convention)."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def matched_pairs(detected: np.ndarray, marked: np.ndarray, tolerance: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """The one-to-one Hungarian matching of centres, pairs within ``tolerance`` px only.

    Args:
        detected: ``(D, 2)``; marked: ``(G, 2)`` pixel centres.

    Returns:
        ``(T,)`` indices into ``detected`` and ``(T,)`` into ``marked`` of the matched pairs.
    """
    detected, marked = np.asarray(detected, float).reshape(-1, 2), np.asarray(marked, float).reshape(-1, 2)
    if not (len(detected) and len(marked)):
        return np.zeros(0, int), np.zeros(0, int)
    d = np.linalg.norm(detected[:, None] - marked[None], axis=2)
    rows, cols = linear_sum_assignment(np.where(d <= tolerance, d, 1e9))
    ok = d[rows, cols] <= tolerance
    return rows[ok], cols[ok]


def match_centres(detected: np.ndarray, marked: np.ndarray, tolerance: float = 15.0) -> dict[str, float]:
    """One-to-one Hungarian matching of centres; a pair within ``tolerance`` px is a true positive.

    Args:
        detected: ``(D, 2)``; marked: ``(G, 2)`` pixel centres.

    Returns:
        recall, precision, f1, mean localisation error of true positives (px), and the counts.
    """
    detected, marked = np.asarray(detected, float).reshape(-1, 2), np.asarray(marked, float).reshape(-1, 2)
    rows, cols = matched_pairs(detected, marked, tolerance)
    tp = len(rows)
    err = float(np.linalg.norm(detected[rows] - marked[cols], axis=1).mean()) if tp else float("nan")
    recall = tp / len(marked) if len(marked) else float("nan")
    precision = tp / len(detected) if len(detected) else float("nan")
    f1 = 2 * recall * precision / (recall + precision) if tp else 0.0
    return {"recall": recall, "precision": precision, "f1": f1, "mean_error_px": err,
            "true_positives": tp, "detected": len(detected), "marked": len(marked)}
