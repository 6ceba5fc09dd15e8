"""Days the robot was down: no queen tracking, so no E row could have seen a laying.

The generative model weighs each clock step that passes without an E row by ``1 - laying_seen``
on a laying in it (``generative.day_weights``, applied at the whole-day prediction that starts
the step; an E row in the step swaps the weight for ``laying_seen``): the robot follows the
queen, so a laying would have been seen with that probability.  When the robot is down
(maintenance, a re-tagged queen, §6) it neither tracks the queen nor scans the comb, and the
absence of an E row says nothing.  Weighed all the same, the days of a down-time count as
evidence that no laying happened: the filter expects too few unseen layings after one, and a fit
lowers ``laying_seen`` for the whole season to explain them (0.45-0.50 in the simulated worlds
with down-times, against 0.56-0.58 elsewhere; experiments/README.md).

A down-time is read from the season itself: a gap of more than ``UNTRACKED_GAP_DAYS`` between
consecutive rows of the whole comb, any sensor (the robot scans while the queen rests and
tracks her otherwise, so in operation the comb's rows are minutes apart).  A clock step (a
cell's whole day, from a prediction boundary ``b`` to ``b + 1``, ``schedule.day_steps``) whose
midpoint ``b + 0.5`` lies in such a gap is *untracked*: the prediction into it carries no day
weight, neither the laying's ``1 - laying_seen`` nor the other states' ``1 - false_candidate_rate``
(no false candidate could come either).  An E row can still fall in an untracked step, at the
edge of a down-time: it is a sighting, ``laying_seen`` on egg day 1 (``false_candidate_rate``
elsewhere) with no weight to swap (``UNTRACKED_STEP``, a bit of the row's code).  A cell's first
step keeps its weight (it starts at a row).  The rule is per step of a cell's own clock, so it
does not depend on how a prediction is split between events: every kernel that predicts days
reads it (the scan, the compiled replay, the smoother, Viterbi, the objectives, the model check's
draws).  A model without day weights (the paper's filter) is unaffected.
"""
from __future__ import annotations

import numpy as np

# Longer than any pause between rows of a comb in operation (the paper's robot scans the
# comb about three times a day between the queen's tracked bouts, and follows her laying in
# between), shorter than a down-time that costs a day of tracking (the simulated ones last
# 1.25 days).  A shorter down-time goes unnoticed: its days keep their weight.
UNTRACKED_GAP_DAYS = 0.75
# The bit of an E row's code (``schedule.row_codes``) that says its clock step is untracked.
UNTRACKED_STEP = 2


def untracked_windows(t: np.ndarray, gap: float = UNTRACKED_GAP_DAYS) -> np.ndarray:
    """``(G, 2)`` float64 ``(start, end)`` of every gap longer than ``gap`` days between
    consecutive rows of a season (``t`` ``(M,)`` the rows' times, sorted); ``gap`` ``inf``
    reads none.

    Raises:
        ValueError: when ``gap`` is not positive.
    """
    if not gap > 0:
        raise ValueError(f"down-time gap {gap!r}: expected a positive number of days (inf for none)")
    t = np.asarray(t, np.float64)
    if t.size < 2:
        return np.zeros((0, 2))
    wide = np.flatnonzero(np.diff(t) > gap)
    return np.stack([t[wide], t[wide + 1]], axis=1)


def in_windows(x: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """``x``'s shape, bool: the times that lie in a window ``start <= x < end``."""
    x = np.asarray(x, np.float64)
    if not len(windows):
        return np.zeros(x.shape, bool)
    i = np.searchsorted(windows[:, 0], x, side="right") - 1
    return (i >= 0) & (x < windows[np.maximum(i, 0), 1])


def untracked_days(grid_start: np.ndarray, days: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """``(K, U)`` bool: whether day ``j`` of each event's prediction starts an untracked step.

    Event ``i`` predicts ``days[i]`` whole days, the ``j``-th into the step from
    ``grid_start[i] + j + 1`` to ``+ 2`` (``schedule.day_steps``); it carries no weight where that
    step's midpoint, ``grid_start[i] + j + 1.5``, lies in a window.  ``U`` is the smallest width
    that holds every untracked day: 0 for a season without down-times, so that the kernels' loops
    over it vanish.
    """
    g, k = np.asarray(grid_start, np.float64), np.asarray(days, np.int64)
    if not len(windows) or not g.size:
        return np.zeros((g.size, 0), bool)
    bound = 0
    for start, end in windows:  # a day past the last j with a midpoint g + j + 1.5 in [start, end)
        first = np.maximum(np.ceil(start - g - 1.5) - 1, 0)  # a day early and late: rounding at
        last = np.minimum(np.ceil(end - g - 1.5) + 1, k) - 1  # the ends is the membership test's
        hit = last >= first
        if hit.any():
            bound = max(bound, int(last[hit].max()) + 1)
    j = np.arange(bound)
    flags = (j[None, :] < k[:, None]) & in_windows(g[:, None] + j[None, :] + 1.5, windows)
    used = np.flatnonzero(flags.any(axis=0))
    return flags[:, :used[-1] + 1 if used.size else 0]

