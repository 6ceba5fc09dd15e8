"""Updating the map with a later scan (§4.3.4, Algorithm 4) and the correspondence it implies.

Tile by tile, in scan order, the tile's detections are registered (Algorithm 1) against the
map cells in and around its footprint, including cells added earlier in the same scan;
matched cells average the detection in, unmatched detections become new cells.  After the
scan, new cells detected in less than ``min_hit_rate`` of the tile images that had them in
view during their first ``grace_scans`` scans are removed, NMS at IoU 0.3 merges overlapping
cells into the one with more detections, and ``new_of_old`` records where every old cell
went: ``A_{s-1,s}`` (§4.1), so beliefs follow.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from .cellmap import CellMap, MapConfig, remap, suppress
from .registration import correspondence_from_new_of_old, register
from .scans import ScanDetections


@dataclasses.dataclass(frozen=True)
class MapUpdate:
    """Result of ``update_map``.

    Attributes:
        cells: the map ``M_s``.
        new_of_old: ``(N_{s-1},)`` index in ``M_s`` of every old cell (-1: removed).
        assignment: ``(D,)`` the cell of ``M_s`` each detection went to (-1: a removed cell).
        distance: ``(D,)`` distance from each detection's odometry position to the cell it
            matched, before the update (NaN for detections that started a cell): Fig. A.18.
        translation: ``(K, 2)`` each tile's registration translation (NaN: no correspondence).
    """

    cells: CellMap
    new_of_old: np.ndarray
    assignment: np.ndarray
    distance: np.ndarray
    translation: np.ndarray

    def correspondence(self):
        """``A_{s-1,s}`` as a sparse ``(N_{s-1}, N_s)`` 0/1 matrix."""
        return correspondence_from_new_of_old(self.new_of_old, len(self.cells))


def update_map(cells: CellMap, scan: ScanDetections, scan_index: int, footprint: np.ndarray,
               config: MapConfig = MapConfig()) -> MapUpdate:
    """Algorithm 4: ``M_s`` from ``M_{s-1}`` = ``cells`` and the scan's detections.

    Args:
        scan_index: ``s``, recorded as the birth of new cells (for ``grace_scans``).
        footprint: ``(2,)`` a tile's field of view in mm.
    """
    n_old, n_det, g = len(cells), len(scan), config.cell_size
    cap = n_old + n_det
    sum_xy = np.zeros((cap, 2))
    sum_r = np.zeros(cap)
    count = np.zeros(cap, np.int64)
    born = np.zeros(cap, np.int64)
    views = np.zeros(cap, np.int64)
    sum_xy[:n_old], sum_r[:n_old], count[:n_old] = cells.sum_xy, cells.sum_radius, cells.count
    born[:n_old], views[:n_old] = cells.born, cells.views
    n = n_old
    tree = cKDTree(cells.xy) if n_old else None
    reach = float(np.hypot(*(np.asarray(footprint) / 2))) + g
    box = np.asarray(footprint) / 2 + g
    assignment = np.full(n_det, -1, np.int64)
    distance = np.full(n_det, np.nan)
    translation = np.full((scan.camera.shape[0], 2), np.nan)
    for k in np.unique(scan.tile):
        idx = scan.of_tile(int(k))
        cam = scan.camera[k]
        local = np.asarray(tree.query_ball_point(cam, reach), np.int64) if tree is not None else np.zeros(0, np.int64)
        local = np.concatenate([local, np.arange(n_old, n)])
        xy = sum_xy[local] / count[local, None]
        inside = np.all(np.abs(xy - cam) < box, axis=1)
        local, xy = local[inside], xy[inside]
        det = scan.xy[idx]
        reg = register(det, xy, g, config.max_iterations, config.seed + int(k), config.shift_resolution,
                       pair_share=config.pair_share)
        shift = reg.translation if len(reg.pairs) else np.zeros(2)
        if len(reg.pairs):
            translation[k] = shift
        pos = det - shift if config.correct_odometry else det
        d_i, c_i = reg.pairs[:, 0], local[reg.pairs[:, 1]]
        distance[idx[d_i]] = np.linalg.norm(det[d_i] - xy[reg.pairs[:, 1]], axis=1)
        np.add.at(sum_xy, c_i, pos[d_i])
        np.add.at(sum_r, c_i, scan.radius[idx[d_i]])
        np.add.at(count, c_i, 1)
        assignment[idx[d_i]] = c_i
        new = np.setdiff1d(np.arange(len(idx)), d_i)
        sum_xy[n:n + new.size], sum_r[n:n + new.size] = pos[new], scan.radius[idx[new]]
        count[n:n + new.size], born[n:n + new.size] = 1, scan_index
        assignment[idx[new]] = n + np.arange(new.size)
        # Views: cells whose whole circle was in the image (the shift moves map onto image).
        views[local[np.all(np.abs(xy + shift - cam) < np.asarray(footprint) / 2 - g / 2, axis=1)]] += 1
        views[n:n + new.size] = 1
        n += new.size
    grown = CellMap(sum_xy[:n], sum_r[:n], count[:n], born[:n], views[:n])
    judged = (grown.born >= config.n_init) & (scan_index - grown.born + 1 == config.grace_scans)
    keep = np.flatnonzero(~(judged & _weak(grown, config)))
    after_prune = np.full(n, -1, np.int64)
    after_prune[keep] = np.arange(keep.size)
    merged, after_nms = suppress(grown.take(keep), config.nms_iou)
    index = remap(after_nms, after_prune)
    return MapUpdate(merged, index[:n_old], remap(index, assignment),
                     distance, translation)


def judge_young(cells: CellMap, scan_index: int, config: MapConfig = MapConfig()) -> tuple[np.ndarray, CellMap]:
    """At the end of a season: judge the cells still inside their grace period now, by the
    same rule as ``update_map``.  Returns ``new_of_old`` and the kept cells."""
    young = (cells.born >= config.n_init) & (scan_index - cells.born + 1 < config.grace_scans)
    keep = np.flatnonzero(~(young & _weak(cells, config)))
    new_of_old = np.full(len(cells), -1, np.int64)
    new_of_old[keep] = np.arange(keep.size)
    return new_of_old, cells.take(keep)


def _weak(cells: CellMap, config: MapConfig) -> np.ndarray:
    """Cells detected in less than ``min_hit_rate`` of the tile images that had them in view."""
    return cells.count < config.min_hit_rate * cells.views
