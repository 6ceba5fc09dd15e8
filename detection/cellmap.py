"""The spatial map (§4.1, §4.3): cells with a position, a radius and a detection count.

Positions are kept as running sums, so the incremental means of Algorithms 2 and 4
(``p <- p + (p_d - p) / o``) and the cluster means of Algorithm 3 are the same arithmetic.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .registration import nms_cells


@dataclasses.dataclass(frozen=True)
class MapConfig:
    """Parameters of map building (mm where lengths).

    Attributes:
        cell_size: ``G``, the typical cell size (4.4 mm, §4.3.2): candidate radius of
            registration; ``G / 2`` is the correspondence and clustering radius.
        nms_iou: overlap above which the cell with fewer detections is suppressed (0.3).
        n_init: scans that build the initial map (20, §4.3.3).
        anchor: the gauge of Eq. 1: ``"first"`` fixes the first image of each tile at its
            odometry position (the paper); ``"mean"`` (default) fixes the mean of the tile's
            corrections at zero, i.e. trusts the average odometry of its ``n_init`` images.
            With ``"first"`` a tile map inherits one image's odometry error (0.5 mm per axis in
            the acceptance data), two overlapping tile maps then differ by up to half a cell
            now and then, and Algorithm 1's smallest translation pairs neighbouring cells,
            merging rows of cells (experiments/mapping.py measures both).
        min_image_share, min_support: beyond the paper: a per-tile cluster (Algorithm 2) needs
            detections in at least ``max(min_support, min_image_share * n)`` of the tile's ``n``
            images, else it is dropped.  False detections are not repeated, so without this
            every few that fall together become a cell.
        min_hit_rate, grace_scans: beyond the paper: a cell added by an update (Algorithm 4) is
            judged once, after ``grace_scans`` scans: it stays if it was detected in at least
            ``min_hit_rate`` of the tile images that had it fully in view, else it is removed
            (``A_{s-1,s}`` says so).  A real cell is detected in most views, a false detection
            is rarely repeated.  Cells are never judged again, so capped cells (no longer
            detected) stay.
        pair_share: see ``registration.register``: only candidates pairing at least this
            share of the best candidate's pairs compete on Algorithm 1's ``V``.
        min_overlap: per-tile maps are registered (Algorithm 3) when their footprints overlap by
            at least this share of a tile.
        correct_odometry: Algorithm 4 averages the detection's odometry position into the cell;
            ``True`` averages it after subtracting the registration's translation instead.
        max_iterations, seed: Algorithm 1's iteration cap and shuffle seed.
        shift_resolution: see ``registration.register`` (mm; ``None``: every candidate).
    """

    cell_size: float = 4.4
    nms_iou: float = 0.3
    n_init: int = 20
    anchor: str = "mean"
    min_image_share: float = 0.25
    min_support: int = 3
    min_hit_rate: float = 0.25
    grace_scans: int = 3
    pair_share: float = 0.5
    min_overlap: float = 0.25
    correct_odometry: bool = True
    max_iterations: int = 200
    seed: int = 0
    shift_resolution: float | None = 0.5

    def __post_init__(self):
        if self.anchor not in ("first", "mean"):
            raise ValueError(f"MapConfig.anchor: {self.anchor!r}, expected 'first' or 'mean'")
        if self.n_init < 1 or self.min_support < 1 or self.cell_size <= 0:
            raise ValueError("MapConfig: n_init, min_support must be >= 1 and cell_size > 0")


@dataclasses.dataclass(frozen=True)
class CellMap:
    """``N`` map cells.

    Attributes:
        sum_xy: ``(N, 2)`` sum of the detection positions averaged into each cell (mm).
        sum_radius: ``(N,)`` sum of their radii.
        count: ``(N,)`` number of detections ``o``.
        born: ``(N,)`` index of the scan that created the cell.
        views: ``(N,)`` tile images of updates that had the cell fully in view.
    """

    sum_xy: np.ndarray
    sum_radius: np.ndarray
    count: np.ndarray
    born: np.ndarray
    views: np.ndarray | None = None

    def __post_init__(self):
        if self.views is None:
            object.__setattr__(self, "views", np.zeros(len(self.count), np.int64))

    @property
    def xy(self) -> np.ndarray:
        return self.sum_xy / self.count[:, None]

    @property
    def radius(self) -> np.ndarray:
        return self.sum_radius / self.count

    def __len__(self) -> int:
        return int(self.count.shape[0])

    def take(self, index: np.ndarray) -> "CellMap":
        return CellMap(self.sum_xy[index], self.sum_radius[index], self.count[index], self.born[index],
                       self.views[index])

    @staticmethod
    def empty() -> "CellMap":
        return CellMap(np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))


def remap(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``table[index]`` where ``index >= 0`` and -1 where it is -1 (none), for index arrays that
    point through a chain of maps; -1 everywhere when ``table`` is empty (a tile or map with no
    cells)."""
    index = np.asarray(index)
    if len(table) == 0:
        return np.full(index.shape, -1, np.int64)
    return np.where(index >= 0, table[np.maximum(index, 0)], -1)


def suppress(cells: CellMap, iou: float) -> tuple[CellMap, np.ndarray]:
    """NMS at ``iou`` keeping the cell with more detections.

    Returns:
        the kept cells and ``(N,)`` the new index of every input cell: a suppressed cell maps
        to the cell that suppressed it (the two were one physical cell, §4.1's merge).
    """
    if not len(cells):
        return cells, np.zeros(0, np.int64)
    keep, winner = nms_cells(cells.xy, cells.radius, cells.count, iou, return_winner=True)
    new_index = np.full(len(cells), -1, np.int64)
    new_index[keep] = np.arange(keep.size)
    return cells.take(keep), new_index[winner]
