"""Cell-detection-based registration (Algorithm 1), circle NMS, and map correspondences.

``register`` finds the translation between two point sets of cell centres (a detection set
and the map, or two images of the same tile): every candidate translation pairs one point
of ``moving`` with one of ``fixed`` within ``G`` (the typical cell size, §4.3.2); under each,
the correspondences are the pairs closer than ``G / 2`` and their mean offset is the refined
translation.  The comb is a lattice, so every lattice vector aligns the sets about as well:
like Algorithm 1 (``V = ||T||``) the search keeps the *smallest* refined translation, which
is right whenever the odometry error is below half a cell (§4.3.2).  The search is seeded and
capped at ``max_iterations`` candidate points; neighbours come from a KD-tree.

``correspondence_matrix`` builds the paper's ``A_{s-1,s}`` (§4.1) as a sparse matrix, and
``beefilter.mapping.carry_beliefs`` moves the filter's beliefs across a map update with it.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


class Registration(NamedTuple):
    """Result of ``register``.

    Attributes:
        translation: ``(2,)`` mean offset ``moving - fixed`` over the correspondences
            (subtract it from ``moving`` to bring it onto ``fixed``).
        pairs: ``(C, 2)`` indices ``(moving_index, fixed_index)``.
        residual: Algorithm 1's ``V``, the norm of the chosen translation.
    """

    translation: np.ndarray
    pairs: np.ndarray
    residual: float


def register(moving: np.ndarray, fixed: np.ndarray, cell_size: float, max_iterations: int = 200,
             seed: int = 0) -> Registration:
    """Algorithm 1 between ``moving`` ``(m, 2)`` and ``fixed`` ``(n, 2)`` point sets (same units)."""
    moving, fixed = np.asarray(moving, float).reshape(-1, 2), np.asarray(fixed, float).reshape(-1, 2)
    empty = Registration(np.zeros(2), np.zeros((0, 2), np.int64), float("inf"))
    if not len(moving) or not len(fixed):
        return empty
    tree = cKDTree(fixed)
    near = tree.query_ball_point(moving, cell_size)
    candidates = np.flatnonzero([len(n) > 0 for n in near])
    rng = np.random.default_rng(seed)
    candidates = candidates[rng.permutation(len(candidates))][:max_iterations]
    best = empty
    for i in candidates:
        for j in near[i]:
            shift = moving[i] - fixed[j]
            d, k = tree.query(moving - shift, distance_upper_bound=cell_size / 2)
            ok = np.isfinite(d)
            if not ok.any():
                continue
            pairs = np.stack([np.flatnonzero(ok), k[ok]], 1)
            mean = (moving[pairs[:, 0]] - fixed[pairs[:, 1]]).mean(0)
            v = float(np.linalg.norm(mean))
            # Algorithm 1 keeps the candidate with the smallest V; ties go to more correspondences.
            if v < best.residual - 1e-9 or (abs(v - best.residual) <= 1e-9 and len(pairs) > len(best.pairs)):
                best = Registration(mean, pairs, v)
    # Beyond Algorithm 1: a few fixed-point refinements (recompute the pairs under the refined
    # translation, re-average), which removes the bias of a candidate's partial pair set.
    for _ in range(5):
        if not len(best.pairs):
            break
        d, k = tree.query(moving - best.translation, distance_upper_bound=cell_size / 2)
        ok = np.isfinite(d)
        pairs = np.stack([np.flatnonzero(ok), k[ok]], 1)
        mean = (moving[pairs[:, 0]] - fixed[pairs[:, 1]]).mean(0)
        done = np.allclose(mean, best.translation, atol=1e-9)
        best = Registration(mean, pairs, float(np.linalg.norm(mean)))
        if done:
            break
    return best


def circle_iou(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> float:
    """Intersection over union of two circles."""
    d = float(np.linalg.norm(np.asarray(c1) - np.asarray(c2)))
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        inter = np.pi * min(r1, r2) ** 2
    else:
        a1 = r1 ** 2 * np.arccos((d ** 2 + r1 ** 2 - r2 ** 2) / (2 * d * r1))
        a2 = r2 ** 2 * np.arccos((d ** 2 + r2 ** 2 - r1 ** 2) / (2 * d * r2))
        a3 = 0.5 * np.sqrt(max((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2), 0.0))
        inter = a1 + a2 - a3
    return float(inter / (np.pi * r1 ** 2 + np.pi * r2 ** 2 - inter))


def nms_cells(centres: np.ndarray, radii: np.ndarray, counts: np.ndarray, iou: float = 0.3) -> np.ndarray:
    """Non-maximum suppression of overlapping map cells (IoU > ``iou``), keeping the cell with
    more detections (§4.3.3).  Returns the indices kept, in input order."""
    centres = np.asarray(centres, float)
    order = np.lexsort((np.arange(len(counts)), -np.asarray(counts)))
    tree = cKDTree(centres)
    suppressed = np.zeros(len(centres), bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        for j in tree.query_ball_point(centres[i], 2 * float(np.max(radii))):
            if j != i and not suppressed[j] and circle_iou(centres[i], radii[i], centres[j], radii[j]) > iou:
                suppressed[j] = True
    return np.sort(np.asarray(keep, np.int64))


def correspondence_matrix(old_of_new: np.ndarray, num_old: int) -> sp.csr_matrix:
    """``A_{s-1,s}`` (§4.1): ``A[i, j] = 1`` iff old cell ``i`` corresponds to new cell ``j``.

    Args:
        old_of_new: ``(N_new,)`` the old index of each new cell, -1 for a cell new to the map.
    """
    old_of_new = np.asarray(old_of_new)
    j = np.flatnonzero(old_of_new >= 0)
    return sp.csr_matrix((np.ones(j.size), (old_of_new[j], j)), shape=(num_old, old_of_new.size))
