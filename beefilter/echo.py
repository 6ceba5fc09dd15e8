"""A classifier's verdict repeated within one scan: a cell's rows that are not independent.

The overlapping tiles of one scan (§3.2) image a cell two to four times, minutes apart, under
the same light and the same bees; a classifier that errs on the cell's look in one image is
likely to err the same way in the next.  A model that takes those rows as independent given
the cell's state counts one error two to four times (experiments/README.md, the ``correlated``
world), and a fit then explains the repeated errors as brood.

The generative model (``beefilter.generative``) can take a B or C row that follows a row of the
same sensor on the same cell less than ``SCAN_DAYS`` earlier as an *echo*: with probability
``ModelParams.scan_echo`` the classifier repeats that row's outcome, otherwise the outcome is
drawn afresh from Tables 6-7 (a copy mixture, as in the mixture models of repeated ratings):

    p(z | z_prev, s) = scan_echo [z = z_prev] d(s) + (1 - scan_echo) p(z | s),

``d(s) = p(+ | s) + p(- | s)`` the sensor's own probability in state ``s`` (B: detected open;
C: missed).  So an echo that agrees with the row before scores ``(1 - e) row(z) + e d``, one
that differs ``(1 - e) row(z)``: summed over its outcomes each is an independent row's ``d(s)``,
so the product of a season's rows stays a likelihood and the unsupervised fit learns
``scan_echo`` from how much more often a scan's rows agree than the states explain.  At 0 (the
default) every row is independent: the replays give what they gave before, bit for bit.  Only the outcome is
echoed: whether the cell is detected in each image (B or C) stays the detection model's.

Each row carries a code (``repeat`` in ``schedule.Chunks`` and ``sequences``): ``FRESH``, or for a
B or C row ``AGREES`` / ``DIFFERS`` with the previous row of its sensor in the scan (for a
positive E row, ``REPEATED_LAYING`` is a repeated laying of its clock step,
``schedule.repeated_layings``).
"""
from __future__ import annotations

from typing import Final

import numpy as np

SCAN_DAYS: Final = 0.05  # 72 minutes: a scan's overlapping tiles are minutes apart, its scans hours
FRESH: Final = 0
AGREES: Final = 1
DIFFERS: Final = 2
REPEATED_LAYING: Final = 1  # the code of a positive E row after another in its clock step


def previous_in_scan(starts: np.ndarray, t: np.ndarray, sensor: np.ndarray,
                     is_row: np.ndarray | None = None) -> np.ndarray:
    """``(K,)`` int64, over events sorted by cell, then time: for each B or C row, the index of
    its cell's previous row of the same sensor if that came less than ``SCAN_DAYS`` before, else -1.

    Args:
        starts: ``(K,)`` bool, the event starts its cell's events.
        t: ``(K,)`` times.
        sensor: ``(K,)`` sensor codes (B 0, C 1, E 2).
        is_row: ``(K,)`` bool, which events are rows (the replay's plan mixes in snapshots);
            None: all.
    """
    k = t.size
    index = np.arange(k)
    row = np.ones(k, bool) if is_row is None else np.asarray(is_row, bool)
    group_start = np.maximum.accumulate(np.where(starts, index, 0)) if k else index
    prev = np.full(k, -1, np.int64)
    for s in (0, 1):
        mine = row & (sensor == s)
        # the last row of this sensor strictly before each event
        last = np.r_[-1, np.maximum.accumulate(np.where(mine, index, -1))[:-1]] if k else index
        near = mine & (last >= group_start) & (t - t[np.maximum(last, 0)] < SCAN_DAYS)
        prev[near] = last[near]
    return prev


def echo_codes(starts: np.ndarray, t: np.ndarray, sensor: np.ndarray, positive: np.ndarray,
               is_row: np.ndarray | None = None) -> np.ndarray:
    """``(K,)`` int8 echo code of every event, over events sorted by cell, then time: ``AGREES``
    or ``DIFFERS`` for a B or C row with a ``previous_in_scan`` row of the same or the other
    outcome (``positive``: ``(K,)`` bool, each row's thresholded outcome,
    ``sensors.positive_outcome``), else ``FRESH``; the other arguments as ``previous_in_scan``'s."""
    prev = previous_in_scan(starts, t, sensor, is_row)
    echo = prev >= 0
    code = np.zeros(t.size, np.int8)
    code[echo] = np.where(positive[echo] == positive[prev[echo]], AGREES, DIFFERS)
    return code


def echo_rows(rows: np.ndarray, total: np.ndarray, code: np.ndarray, echo, xp=np) -> np.ndarray:
    """Likelihood rows ``(K, L)`` with each echo scored as one (module docstring).

    Args:
        rows: ``(K, L)`` each row's likelihood as an independent row.
        total: ``(K, L)`` the sum of the likelihoods of both outcomes of the row's sensor, ``d(s)``.
        code: ``(K,)`` echo codes (``echo_codes``; the caller gives E rows ``FRESH``).
        echo: ``scan_echo``.
    """
    code = xp.asarray(code)[:, None]
    keep = 1.0 - echo
    agrees = keep * rows + echo * total
    return xp.where(code == AGREES, agrees, xp.where(code == DIFFERS, keep * rows, rows))
