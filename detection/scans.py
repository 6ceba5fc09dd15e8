"""Scans as the mapping sees them: the tile grid and per-scan cell detections in the hive frame.

A full scan (§3.2) is 462 overlapping tiles; each tile image has the camera position the
robot's odometry reports (§3.3).  A detection's hive-frame position is that camera position
plus its pixel offset from the image centre times the image scale (mm per pixel), with the
image's y axis (down) flipped into the hive frame's (up): so every detection of one tile
image carries that image's odometry error, which is what registration corrects.
"""
from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TileGrid:
    """The scan's tile locations.

    Attributes:
        centres: ``(K, 2)`` nominal camera positions in mm (hive frame, y up).
        footprint: ``(2,)`` width and height of one tile's field of view in mm.
    """

    centres: np.ndarray
    footprint: np.ndarray

    @property
    def num_tiles(self) -> int:
        return int(self.centres.shape[0])

    def overlapping_pairs(self, min_overlap: float = 0.25) -> np.ndarray:
        """``(P, 2)`` tile pairs ``i < j`` whose footprints overlap by at least this share of a tile."""
        d = np.abs(self.centres[:, None] - self.centres[None])
        share = np.prod(np.clip(self.footprint - d, 0, None), axis=2) / np.prod(self.footprint)
        i, j = np.nonzero(np.triu(share >= min_overlap, 1))
        return np.stack([i, j], 1)


def paper_tile_grid(width: float = 420.0, height: float = 220.0, columns: int = 22, rows: int = 21,
                    image_px: tuple[int, int] = (1920, 1080), mm_per_px: float = 0.037) -> TileGrid:
    """A 22 x 21 = 462-tile raster over one comb side at the comb-scan zoom (37 um/px, §3.1),
    tiles at the edges flush with the comb's edges; row-major from the lower left (§3.2)."""
    footprint = np.asarray(image_px, float) * mm_per_px
    xs = np.linspace(footprint[0] / 2, width - footprint[0] / 2, columns)
    ys = np.linspace(footprint[1] / 2, height - footprint[1] / 2, rows)
    gx, gy = np.meshgrid(xs, ys)
    return TileGrid(np.stack([gx.ravel(), gy.ravel()], 1), footprint)


@dataclasses.dataclass(frozen=True)
class ScanDetections:
    """Fully-visible cell detections of one full scan, in the hive frame.

    Attributes:
        tile: ``(D,)`` int tile index of each detection's image.
        xy: ``(D, 2)`` float64 positions in mm from the reported camera position.
        radius: ``(D,)`` float64 radii in mm.
        tile_time: ``(K,)`` float64 time of each tile image (days).
        camera: ``(K, 2)`` reported camera positions (mm).
        truth: ``(D,)`` int true cell of each detection, -1 for a false one (synthetic scans only).
    """

    tile: np.ndarray
    xy: np.ndarray
    radius: np.ndarray
    tile_time: np.ndarray
    camera: np.ndarray
    truth: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.tile.shape[0])

    def of_tile(self, k: int) -> np.ndarray:
        """Indices of tile ``k``'s detections (``tile`` is sorted by construction)."""
        lo, hi = np.searchsorted(self.tile, [k, k + 1])
        return np.arange(lo, hi)


def pixel_to_hive(u: np.ndarray, v: np.ndarray, camera: np.ndarray, image_px: tuple[int, int],
                  mm_per_px: float) -> np.ndarray:
    """``(D, 2)`` hive-frame positions of pixel coordinates (x right, y down) in an image."""
    w, h = image_px
    return np.stack([camera[0] + (np.asarray(u) - w / 2) * mm_per_px,
                     camera[1] - (np.asarray(v) - h / 2) * mm_per_px], -1)


def hive_to_pixel(xy: np.ndarray, camera: np.ndarray, image_px: tuple[int, int], mm_per_px: float) -> np.ndarray:
    """``(D, 2)`` pixel coordinates of hive-frame positions (the inverse of ``pixel_to_hive``)."""
    w, h = image_px
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.stack([(xy[:, 0] - camera[0]) / mm_per_px + w / 2, h / 2 - (xy[:, 1] - camera[1]) / mm_per_px], -1)


@dataclasses.dataclass(frozen=True)
class SyntheticScanConfig:
    """The synthetic detection model of the mapping acceptance (all lengths in mm).

    Attributes:
        odometry_sd: white odometry error per tile and axis (0.5 mm).
        drift_sd: the step of a random walk over the tiles of one scan, per axis: the slow
            drift; it restarts at zero with each scan, because the robot re-zeroes on the
            first marker before scanning (§3.3).  0.01 mm/tile gives ~0.2 mm by the scan's end.
        miss: probability that a cell in view is not detected in one tile image.
        false_share: false detections per tile as a share of its true ones (Poisson).
        position_sd: detection-centre noise per axis (0.1 mm, ~3 px at 37 um/px).
        radius: cell radius (the paper's G = 4.4 mm is a cell's diameter); radius_sd its noise.
        scans: number of full scans; scan_interval: days between scan starts; tile_seconds: per tile.
    """

    odometry_sd: float = 0.5
    drift_sd: float = 0.01
    miss: float = 0.3
    false_share: float = 0.05
    position_sd: float = 0.1
    radius: float = 2.2
    radius_sd: float = 0.1
    scans: int = 73
    scan_interval: float = 25.0 / 73
    tile_seconds: float = 4.0


def simulate_scans(cells: np.ndarray, grid: TileGrid, config: SyntheticScanConfig = SyntheticScanConfig(),
                   seed: int = 0) -> list[ScanDetections]:
    """Synthetic detections of ``cells`` ``(N, 2)`` (true centres, mm) in every tile of every scan.

    A cell is in view of a tile when its whole circle lies inside the tile's true footprint;
    misses are independent per tile image; false detections are uniform over the footprint.
    """
    rng = np.random.default_rng(seed)
    scans = []
    half = grid.footprint / 2 - config.radius
    for s in range(config.scans):
        drift = np.cumsum(rng.normal(0, config.drift_sd, (grid.num_tiles, 2)), axis=0)
        error = drift + rng.normal(0, config.odometry_sd, (grid.num_tiles, 2))
        tiles, xys, radii, truth = [], [], [], []
        for k in range(grid.num_tiles):
            actual = grid.centres[k] + error[k]  # where the camera really is
            inside = np.flatnonzero(np.all(np.abs(cells - actual) < half, axis=1))
            seen = inside[rng.random(inside.size) >= config.miss]
            n_false = rng.poisson(config.false_share * seen.size)
            false = actual + rng.uniform(-half, half, (n_false, 2))
            true_xy = cells[seen] + rng.normal(0, config.position_sd, (seen.size, 2))
            # The image is placed at the reported position, so detections inherit -error.
            xy = np.vstack([true_xy, false]) - error[k]
            order = rng.permutation(len(xy))
            tiles.append(np.full(len(xy), k))
            xys.append(xy[order])
            radii.append((config.radius + rng.normal(0, config.radius_sd, len(xy)))[order])
            truth.append(np.concatenate([seen, np.full(n_false, -1)])[order])
        start = s * config.scan_interval
        scans.append(ScanDetections(np.concatenate(tiles), np.concatenate(xys), np.concatenate(radii),
                                    start + np.arange(grid.num_tiles) * config.tile_seconds / 86400,
                                    grid.centres.copy(), np.concatenate(truth)))
    return scans
