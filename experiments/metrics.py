"""Per-class classification metrics (Table 9 style)."""
from __future__ import annotations

import numpy as np

from beefilter.states import CLASS_NAMES


def per_class_metrics(true: np.ndarray, prob: np.ndarray) -> dict[str, np.ndarray]:
    """Precision, recall and F1 of ``argmax(prob)`` against ``true`` per class.

    Args:
        true: ``(K,)`` true class 0-3.
        prob: ``(K, 4)`` class probabilities.

    Returns:
        ``{"precision", "recall", "f1", "support"}``, each ``(4,)`` (NaN where undefined).
    """
    pred = np.argmax(prob, axis=1)
    out = {k: np.full(len(CLASS_NAMES), np.nan) for k in ("precision", "recall", "f1", "support")}
    for c in range(len(CLASS_NAMES)):
        tp = np.sum((pred == c) & (true == c))
        npred, ntrue = np.sum(pred == c), np.sum(true == c)
        p = tp / npred if npred else np.nan
        r = tp / ntrue if ntrue else np.nan
        out["precision"][c], out["recall"][c], out["support"][c] = p, r, ntrue
        out["f1"][c] = 2 * p * r / (p + r) if npred and ntrue and (p + r) > 0 else np.nan
    return out
