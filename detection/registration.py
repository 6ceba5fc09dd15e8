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


PRESCREEN = 16  # sample size of the pair-count prescreen (only with pair_share > 0)
NEAR = 4  # candidate partners per point (Algorithm 1 line 8), nearest first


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
             seed: int = 0, shift_resolution: float | None = None, fixed_tree: cKDTree | None = None,
             refinements: int = 5, pair_share: float = 0.0) -> Registration:
    """Algorithm 1 between ``moving`` ``(m, 2)`` and ``fixed`` ``(n, 2)`` point sets (same units).

    Args:
        cell_size: ``G``; candidates pair points closer than ``G``, correspondences ``G / 2``.
        max_iterations: cap on the candidate points of ``moving`` tried (in a seeded shuffle).
        shift_resolution: when set, candidate translations that fall in the same square bin
            of this size are tried once (the first of them): candidates a detection-noise
            apart give the same correspondences, and the mapping tries thousands of pairs.
            ``None`` tries every candidate, as Algorithm 1 does.
        fixed_tree: a KD-tree of ``fixed`` when the caller already has one.
        refinements: fixed-point refinements after the search (0: Algorithm 1 exactly).
        pair_share: beyond Algorithm 1: only candidates pairing at least this share of the
            best-supported candidate's pairs compete on ``V``.  With 0 (Algorithm 1) a
            candidate that pairs a few detections with stray map cells between true ones
            can win on a small ``V`` when the true translation is over a third of a cell.

    Line 8 of Algorithm 1 pairs a point with every point of ``fixed`` within ``G``; here with
    the ``NEAR`` = 4 nearest of them (a hexagonal lattice with pitch above ``G`` has one).
    """
    moving, fixed = np.asarray(moving, float).reshape(-1, 2), np.asarray(fixed, float).reshape(-1, 2)
    empty = Registration(np.zeros(2), np.zeros((0, 2), np.int64), float("inf"))
    if not len(moving) or not len(fixed):
        return empty
    tree = fixed_tree if fixed_tree is not None else cKDTree(fixed)
    # The (up to) NEAR nearest points of ``fixed`` within G of each point: with the lattice
    # pitch above G only one true cell is in range, the rest are false detections.
    d, near = tree.query(moving, k=min(NEAR, len(fixed)), distance_upper_bound=cell_size)
    d, near = d.reshape(len(moving), -1), near.reshape(len(moving), -1)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(moving))
    order = order[np.isfinite(d[order, 0])][:max_iterations]
    if not len(order):
        return empty
    ok = np.isfinite(d[order])
    shifts = (moving[order][:, None] - fixed[np.where(ok, near[order], 0)])[ok]
    if shift_resolution:
        key = np.floor(shifts / shift_resolution).astype(np.int64)
        _, first = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_index=True)
        shifts = shifts[np.sort(first)]
    if pair_share > 0 and len(shifts) > 4 and len(moving) > 2 * PRESCREEN:
        # Pair counts on a sample of ``moving`` first: candidates far below the best cannot
        # reach ``pair_share`` of it, and the full (K, m) evaluation is the expensive part.
        sample = moving[rng.choice(len(moving), PRESCREEN, replace=False)]
        d = tree.query((sample[None] - shifts[:, None]).reshape(-1, 2), distance_upper_bound=cell_size / 2)[0]
        hits = np.isfinite(d).reshape(len(shifts), PRESCREEN).sum(1)
        shifts = shifts[hits >= 0.5 * pair_share * hits.max()]
    # Every candidate translation at once: (K, m) nearest neighbours within G / 2.
    d, k = tree.query((moving[None] - shifts[:, None]).reshape(-1, 2), distance_upper_bound=cell_size / 2)
    ok = np.isfinite(d).reshape(len(shifts), len(moving))
    k = np.where(ok, k.reshape(ok.shape), 0)
    n_pairs = ok.sum(1)
    offsets = np.where(ok[..., None], moving[None] - fixed[k], 0.0).sum(1) / np.maximum(n_pairs, 1)[:, None]
    v = np.where((n_pairs > 0) & (n_pairs >= pair_share * n_pairs.max()), np.linalg.norm(offsets, axis=1), np.inf)
    if not np.isfinite(v).any():
        return empty
    # Algorithm 1 keeps the candidate with the smallest V; ties go to more correspondences.
    tied = np.flatnonzero(v <= v.min() + 1e-9)
    c = tied[np.argmax(n_pairs[tied])]
    best = Registration(offsets[c], np.stack([np.flatnonzero(ok[c]), k[c][ok[c]]], 1), float(v[c]))
    # Beyond Algorithm 1: a few fixed-point refinements (recompute the pairs under the refined
    # translation, re-average), which removes the bias of a candidate's partial pair set.
    for _ in range(refinements):
        d, k = tree.query(moving - best.translation, distance_upper_bound=cell_size / 2)
        ok = np.isfinite(d)
        pairs = np.stack([np.flatnonzero(ok), k[ok]], 1)
        mean = (moving[pairs[:, 0]] - fixed[pairs[:, 1]]).mean(0)
        done = len(pairs) == len(best.pairs) and np.array_equal(pairs, best.pairs)
        best = Registration(mean, pairs, float(np.linalg.norm(mean)))
        if done:
            break
    return best


def circle_iou(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> float:
    """Intersection over union of two circles (one pair of ``circle_ious``)."""
    return float(circle_ious(np.asarray(c1, float)[None], r1, np.asarray(c2, float)[None], r2)[0])


def circle_ious(c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Intersection over union of circle pairs: ``(K, 2)`` centres and ``(K,)`` radii per side -> ``(K,)``."""
    d = np.linalg.norm(np.asarray(c1, float) - np.asarray(c2, float), axis=-1)
    r1, r2 = np.broadcast_to(np.asarray(r1, float), d.shape), np.broadcast_to(np.asarray(r2, float), d.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        a1 = r1 ** 2 * np.arccos(np.clip((d ** 2 + r1 ** 2 - r2 ** 2) / (2 * d * r1), -1, 1))
        a2 = r2 ** 2 * np.arccos(np.clip((d ** 2 + r2 ** 2 - r1 ** 2) / (2 * d * r2), -1, 1))
        a3 = 0.5 * np.sqrt(np.maximum((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2), 0.0))
    inter = np.where(d >= r1 + r2, 0.0, np.where(d <= np.abs(r1 - r2), np.pi * np.minimum(r1, r2) ** 2, a1 + a2 - a3))
    return inter / (np.pi * r1 ** 2 + np.pi * r2 ** 2 - inter)


def nms_cells(centres: np.ndarray, radii: np.ndarray, counts: np.ndarray, iou: float = 0.3,
              return_winner: bool = False):
    """Non-maximum suppression of overlapping map cells (IoU > ``iou``), keeping the cell with
    more detections (§4.3.3).

    Returns:
        the indices kept, in input order; with ``return_winner`` also ``(N,)`` the index of
        the kept cell that suppressed each cell (itself for a kept cell).
    """
    centres, radii = np.asarray(centres, float).reshape(-1, 2), np.asarray(radii, float)
    winner = np.arange(len(centres))
    if not len(centres):
        keep = np.zeros(0, np.int64)
        return (keep, winner) if return_winner else keep
    order = np.lexsort((np.arange(len(counts)), -np.asarray(counts)))
    # Only pairs closer than r1 + r2 can overlap: their IoU, vectorised, then a greedy pass.
    pairs = cKDTree(centres).query_pairs(2 * float(np.max(radii)), output_type="ndarray")
    over = pairs[circle_ious(centres[pairs[:, 0]], radii[pairs[:, 0]], centres[pairs[:, 1]], radii[pairs[:, 1]]) > iou]
    neighbours: list[list[int]] = [[] for _ in range(len(centres))]
    for a, b in over.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    suppressed = np.zeros(len(centres), bool)
    for i in order.tolist():
        if suppressed[i]:
            continue
        # A kept neighbour earlier in the order would have suppressed i already.
        for j in neighbours[i]:
            if not suppressed[j]:
                suppressed[j] = True
                winner[j] = i
    keep = np.flatnonzero(~suppressed)
    return (keep, winner) if return_winner else keep


def correspondence_from_new_of_old(new_of_old: np.ndarray, num_new: int) -> sp.csr_matrix:
    """``A_{s-1,s}`` from ``(N_old,)`` the new index of each old cell (-1: removed); several old
    cells may share a new one (merged)."""
    new_of_old = np.asarray(new_of_old)
    i = np.flatnonzero(new_of_old >= 0)
    return sp.csr_matrix((np.ones(i.size), (i, new_of_old[i])), shape=(new_of_old.size, num_new))


def correspondence_matrix(old_of_new: np.ndarray, num_old: int) -> sp.csr_matrix:
    """``A_{s-1,s}`` (§4.1): ``A[i, j] = 1`` iff old cell ``i`` corresponds to new cell ``j``.

    Args:
        old_of_new: ``(N_new,)`` the old index of each new cell, -1 for a cell new to the map.
    """
    old_of_new = np.asarray(old_of_new)
    j = np.flatnonzero(old_of_new >= 0)
    return sp.csr_matrix((np.ones(j.size), (old_of_new[j], j)), shape=(num_old, old_of_new.size))
