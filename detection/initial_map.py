"""The initial map from the first ``n_init`` scans (§4.3.3): Algorithms 2 and 3.

Algorithm 2 builds one map per tile location from the ``n_init`` images taken there: the
images are registered pairwise (Algorithm 1), the pairwise translations fix every image's
correction by the least squares of Eq. 1, and the corrected detections are clustered
within ``G / 2``.  Algorithm 3 registers overlapping per-tile maps, joins the cells they
pair into clusters (connected components: the union-find reading of lines 4-14), and
recomputes every cluster's position and radius as the mean of all its detections.
Both end with NMS at IoU 0.3 keeping the cell with more detections.

Conventions: ``register(D_i, D_j).translation`` is ``T_ij`` = (detections of image i) -
(the same cells in image j) = ``e_i - e_j``, the difference of the two images' odometry
errors.  The correction ``c_s`` (subtracted from image s's detections; ``p'_s = p_s - c_s``
in Eq. 1's terms) solves ``min sum (c_i - c_j - T_ij)^2`` with the gauge of
``MapConfig.anchor``.  The paper sums over ordered pairs ``i != j``; ``T_ji = -T_ij`` gives
the same minimiser, so each unordered pair is registered once.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .cellmap import CellMap, MapConfig, remap, suppress
from .registration import register
from .scans import ScanDetections, TileGrid

MIN_PAIRS = 3  # correspondences for a pairwise translation to count


@dataclasses.dataclass(frozen=True)
class TileMap:
    """Algorithm 2's output for one tile location.

    Attributes:
        cells: the per-tile map.
        corrections: ``(n, 2)`` each image's correction (NaN for an image that registered
            with no other).
        member: per image, ``(D_s,)`` the cell of each detection (-1: dropped).
    """

    cells: CellMap
    corrections: np.ndarray
    member: list[np.ndarray]


def solve_corrections(n: int, pairs: np.ndarray, translations: np.ndarray, anchor: str = "first",
                      reference: int = 0) -> np.ndarray:
    """Eq. 1: ``(n, 2)`` image corrections from pairwise translations.

    Args:
        pairs: ``(P, 2)`` image pairs ``(i, j)`` that registered; translations: ``(P, 2)`` ``T_ij``.
        anchor: ``"first"``: the reference image has correction 0; ``"mean"``: the connected
            images' corrections average to 0.
        reference: the image the others are tied to (a tile's first image with detections).

    Returns:
        corrections, NaN for images not connected to the reference through ``pairs``.
    """
    out = np.full((n, 2), np.nan)
    out[reference] = 0.0
    if not len(pairs):
        return out
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    reached = np.flatnonzero(label == label[reference])
    if reached.size == 1:
        return out
    others = reached[reached != reference]
    col = {int(s): c for c, s in enumerate(others)}
    use = np.isin(pairs[:, 0], reached) & np.isin(pairs[:, 1], reached)
    rows = np.zeros((int(use.sum()), others.size))
    for r, (i, j) in enumerate(pairs[use]):
        if i in col:
            rows[r, col[i]] += 1.0
        if j in col:
            rows[r, col[j]] -= 1.0
    solution = np.linalg.lstsq(rows, translations[use], rcond=None)[0]
    out[others] = solution
    if anchor == "mean":
        out[reached] -= out[reached].mean(0)
    return out


def per_tile_map(images: Sequence[tuple[np.ndarray, np.ndarray]], config: MapConfig = MapConfig()) -> TileMap:
    """Algorithm 2: one tile location's map from its images' detections.

    Args:
        images: per image (scan), ``(xy (D_s, 2), radius (D_s,))`` in the hive frame (mm).
    """
    n, g = len(images), config.cell_size
    pairs, shifts = [], []
    for i in range(n):
        for j in range(i + 1, n):
            reg = register(images[i][0], images[j][0], g, config.max_iterations, config.seed + i * n + j,
                           config.shift_resolution, pair_share=config.pair_share)
            if len(reg.pairs) >= MIN_PAIRS:
                pairs.append((i, j))
                shifts.append(reg.translation)
    # the first image with detections is the reference (a skipped or empty image cannot be one)
    reference = next((s for s, (xy, _) in enumerate(images) if len(xy)), 0)
    corrections = solve_corrections(n, np.asarray(pairs, np.int64).reshape(-1, 2),
                                    np.asarray(shifts, float).reshape(-1, 2), config.anchor, reference)
    sum_xy, sum_r, count, support = np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64)
    member = []
    for s, (xy, radius) in enumerate(images):
        m = np.full(len(xy), -1, np.int64)
        if np.isfinite(corrections[s, 0]) and len(xy):
            pts = xy - corrections[s]
            hit = np.zeros(len(pts), bool)
            if len(count):
                d, k = cKDTree(sum_xy / count[:, None]).query(pts, distance_upper_bound=g / 2)
                hit = np.isfinite(d)
                m[hit] = k[hit]
                np.add.at(sum_xy, k[hit], pts[hit])
                np.add.at(sum_r, k[hit], radius[hit])
                np.add.at(count, k[hit], 1)
                support[np.unique(k[hit])] += 1
            new = np.flatnonzero(~hit)
            m[new] = len(count) + np.arange(new.size)
            sum_xy, sum_r = np.vstack([sum_xy, pts[new]]), np.concatenate([sum_r, radius[new]])
            count = np.concatenate([count, np.ones(new.size, np.int64)])
            support = np.concatenate([support, np.ones(new.size, np.int64)])
        member.append(m)
    cells = CellMap(sum_xy, sum_r, count, np.zeros(len(count), np.int64))
    kept = np.flatnonzero(support >= min(n, max(config.min_support, config.min_image_share * n)))
    index = np.full(len(count), -1, np.int64)
    index[kept] = np.arange(kept.size)
    cells, after = suppress(cells.take(kept), config.nms_iou)
    index[kept] = after
    # a tile whose images could not be tied to its anchor keeps none of their cells
    return TileMap(cells, corrections, [remap(index, m) for m in member])


def combine_tile_maps(tiles: Sequence[TileMap], grid: TileGrid, config: MapConfig = MapConfig()
                      ) -> tuple[CellMap, list[np.ndarray]]:
    """Algorithm 3: the initial map from the per-tile maps.

    Returns:
        the map and, per tile, ``(N_k,)`` the map cell of each per-tile cell (-1: none).
    """
    offsets = np.concatenate([[0], np.cumsum([len(t.cells) for t in tiles])])
    edges = []
    for i, j in grid.overlapping_pairs(config.min_overlap):
        a, b = tiles[i].cells, tiles[j].cells
        reg = register(a.xy, b.xy, config.cell_size, config.max_iterations, config.seed + i, config.shift_resolution,
                       pair_share=config.pair_share)
        edges.append(reg.pairs + [offsets[i], offsets[j]])
    edges = np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)
    total = int(offsets[-1])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(total, total))
    n_clusters, label = connected_components(graph, directed=False)
    # Each detection belongs to one image of one tile, so cluster sums count it once.
    sum_xy, sum_r, count = np.zeros((n_clusters, 2)), np.zeros(n_clusters), np.zeros(n_clusters, np.int64)
    np.add.at(sum_xy, label, np.concatenate([t.cells.sum_xy for t in tiles]))
    np.add.at(sum_r, label, np.concatenate([t.cells.sum_radius for t in tiles]))
    np.add.at(count, label, np.concatenate([t.cells.count for t in tiles]))
    cells, index = suppress(CellMap(sum_xy, sum_r, count, np.zeros(n_clusters, np.int64)), config.nms_iou)
    final = index[label]
    return cells, [final[offsets[k]:offsets[k + 1]] for k in range(len(tiles))]


def build_initial_map(scans: Sequence[ScanDetections], grid: TileGrid, config: MapConfig = MapConfig(),
                      progress: Callable[[int, int], None] | None = None) -> tuple[CellMap, list[np.ndarray]]:
    """Algorithms 2 and 3 over ``scans`` (the first ``n_init``).

    Returns:
        the initial map and, per scan, ``(D_s,)`` the map cell of each detection (-1: none).
    """
    assignment = [np.full(len(s), -1, np.int64) for s in scans]
    tiles, rows = [], []
    for k in range(grid.num_tiles):
        idx = [s.of_tile(k) for s in scans]
        tiles.append(per_tile_map([(s.xy[i], s.radius[i]) for s, i in zip(scans, idx)], config))
        rows.append(idx)
        if progress:
            progress(k + 1, grid.num_tiles)
    cells, cell_of_tile_cell = combine_tile_maps(tiles, grid, config)
    for k, (tile, idx) in enumerate(zip(tiles, rows)):
        for s, (i, m) in enumerate(zip(idx, tile.member)):
            assignment[s][i] = remap(cell_of_tile_cell[k], m)
    cells = dataclasses.replace(cells, born=np.full(len(cells), len(scans) - 1, np.int64))
    return cells, assignment
