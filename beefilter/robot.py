"""The robot's side of a simulated season: when the queen is tracked, when tiles are imaged,
which tiles image a cell, and the days the robot is down.

The paper's robot (§3.2-3.4) follows the queen ``tracked_share`` of the time; a second robot
scans the comb only while she rests, one tile after another over a grid of 462 tiles, so a
full scan is spread over several resting bouts.  Tiles overlap ("a grid of partially
overlapping images"): a cell near a tile's edge is in two, three or four images of one
scan, taken minutes apart, with the same bee often still on it.  Down-times (maintenance, a
re-tagged queen, §6) leave whole days with neither scans nor queen tracking.

Every function here draws from the generator it is given only for the features switched on,
so a configuration with them off gives the same seasons as before they existed.
"""
from __future__ import annotations

import numpy as np

from .comb import CombLayout

TILES_PER_SCAN = 462
TILE_GRID = (22, 21)  # columns x rows over one comb side (§3.2)


def tracked_bouts(days: float, tracked_share: float, bout_minutes: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Alternating tracked / resting bouts over the season: ``(starts, ends)`` of resting bouts."""
    if not 0.0 < tracked_share < 1.0:
        # Scans happen only while the queen rests: at 1 no tile would ever be imaged.
        raise ValueError(f"SeasonConfig.tracked_share = {tracked_share!r}: expected a share in (0, 1); "
                         "the scanning robot images the comb only while the queen is not tracked (§3.4)")
    mean_on = bout_minutes / (24 * 60)
    mean_off = mean_on * (1 - tracked_share) / tracked_share
    n = int(days / (mean_on + mean_off) * 1.5) + 10
    on, off = rng.exponential(mean_on, n), rng.exponential(mean_off, n)
    edges = np.cumsum(np.stack([on, off], 1).ravel())
    rest_start, rest_end = edges[0::2], edges[1::2]
    keep = rest_start < days
    return rest_start[keep], np.minimum(rest_end[keep], days)


def downtime_windows(days: float, count: int, length: float, rng) -> np.ndarray:
    """``(2, count)`` starts and ends of robot down-times, placed at random inside the season
    (not in its first or last day, so the map is built and the season ends observed)."""
    if count <= 0:
        return np.zeros((2, 0))
    if length <= 0 or length > days - 2.0:
        raise ValueError(f"SeasonConfig.downtime_days = {length!r}: expected a length in (0, days - 2]")
    start = np.sort(rng.uniform(1.0, days - 1.0 - length, count))
    return np.stack([start, start + length])


def in_windows(t: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Whether each time lies inside one of ``windows`` ``(2, K)`` (half-open)."""
    t = np.asarray(t)
    inside = np.zeros(t.shape, bool)
    for a, b in windows.T:
        inside |= (t >= a) & (t < b)
    return inside


def tile_times(days: float, full_scans: int, rest: np.ndarray, down: np.ndarray) -> np.ndarray:
    """``(full_scans, 462)`` imaging time of every tile: the scans spread evenly over the
    resting time that is not inside a down-time."""
    rest_start, rest_end = rest
    if down.shape[1]:
        up = ~in_windows(rest_start, down) & ~in_windows(rest_end, down)
        rest_start, rest_end = rest_start[up], rest_end[up]
    rest_len = rest_end - rest_start
    cum = np.concatenate([[0.0], np.cumsum(rest_len)])
    total = full_scans * TILES_PER_SCAN
    k = (np.arange(total) + 0.5) / total * cum[-1]  # tiles spread over the resting time
    bout = np.clip(np.searchsorted(cum, k, side="right") - 1, 0, len(rest_len) - 1)
    times = rest_start[bout] + (k - cum[bout])
    return times.reshape(full_scans, TILES_PER_SCAN)


def is_tracked(t: np.ndarray, rest: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Whether the queen is tracked at each time: outside resting bouts and down-times."""
    i = np.searchsorted(rest[0], t, side="right") - 1
    tracked = ~((i >= 0) & (t < rest[1][np.clip(i, 0, None)]))
    return tracked & ~in_windows(t, down) if down.shape[1] else tracked


def _tile_index(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    gx = TILE_GRID[0]
    col = np.where(iy % 2 == 0, ix, gx - 1 - ix)  # serpentine from the lower-left corner
    return iy * gx + col


def tiles_of_cells(xy: np.ndarray, layout: CombLayout, overlap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Which tiles image each cell: ``(cell, tile)`` index pairs, cell-major.

    Args:
        xy: ``(K, 2)`` cell centres (mm).
        overlap: how much a tile's footprint exceeds its grid pitch, as a share of the pitch
            on each axis.  0: the tiles abut and each cell is in one image per scan; 1: every
            footprint is twice its pitch and a cell is in about four.
    """
    gx, gy = TILE_GRID
    px, py = layout.width / gx, layout.height / gy
    base_x, base_y = (xy[:, 0] / layout.width * gx).astype(int), (xy[:, 1] / layout.height * gy).astype(int)
    if overlap <= 0.0:
        ix, iy = np.clip(base_x, 0, gx - 1), np.clip(base_y, 0, gy - 1)
        return np.arange(len(xy)), _tile_index(ix, iy)
    cells, tiles = [], []
    reach = 1 + int(np.ceil(overlap / 2))
    for dx in range(-reach, reach + 1):
        for dy in range(-reach, reach + 1):
            ix, iy = base_x + dx, base_y + dy
            ok = (ix >= 0) & (ix < gx) & (iy >= 0) & (iy < gy)
            ok &= np.abs(xy[:, 0] - (ix + 0.5) * px) < px * (1 + overlap) / 2
            ok &= np.abs(xy[:, 1] - (iy + 0.5) * py) < py * (1 + overlap) / 2
            cells.append(np.flatnonzero(ok))
            tiles.append(_tile_index(ix[ok], iy[ok]))
    cells, tiles = np.concatenate(cells), np.concatenate(tiles)
    order = np.lexsort((tiles, cells))
    return cells[order], tiles[order]
