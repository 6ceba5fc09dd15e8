"""Comb geometry for the season simulator: a hexagonal lattice and its content zones.

The comb side is 420 x 220 mm (§3).  Worker cells sit on a hexagonal lattice of
``worker_pitch`` (5.3 mm centre to centre, the usual *Apis mellifera* worker cell); a
vertical strip at one edge of the brood nest holds drone cells on a coarser lattice
(``drone_pitch`` 6.4 mm).  Zones follow the classic comb pattern: an elliptic brood nest
in the lower middle, a pollen ring around it, honey above and in the upper corners.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

HONEY, POLLEN, NEST, EMPTY = 0, 1, 2, 3
ZONE_NAMES = ("honey", "pollen", "brood_nest", "empty")


@dataclasses.dataclass(frozen=True)
class CombLayout:
    """Geometry and zoning knobs (mm unless stated).

    Attributes:
        width, height: comb side size (420 x 220 mm, §3).
        worker_pitch: worker cell centre spacing (5.3 mm: ~5.2-5.4 mm in the literature).
        drone_pitch: drone cell centre spacing (6.4 mm: ~6.2-6.6 mm).
        nest_center: brood-nest ellipse centre as fractions of (width, height), y up.
        nest_axes: its semi-axes as fractions of (width, height).
        pollen_band: width of the pollen ring, in units of the normalised ellipse radius.
        pollen_share: share of ring cells holding pollen (the rest is nectar, open honey).
        honey_line: fraction of the height above which cells hold honey.
        capped_honey_share: share of honey cells that are capped (never seen open, so never in the map).
        drone_share: target share of brood-nest area given to drone cells (1:20 -> 1/21, §4.4.1).
    """

    width: float = 420.0
    height: float = 220.0
    worker_pitch: float = 5.3
    drone_pitch: float = 6.4
    nest_center: tuple[float, float] = (0.45, 0.42)
    nest_axes: tuple[float, float] = (0.33, 0.40)
    pollen_band: float = 0.15
    pollen_share: float = 0.6
    honey_line: float = 0.78
    capped_honey_share: float = 0.7
    drone_share: float = 1.0 / 21.0


def hex_lattice(width: float, height: float, pitch: float, margin: float = 0.0) -> np.ndarray:
    """``(K, 2)`` centres of a hexagonal lattice covering the rectangle."""
    dy = pitch * np.sqrt(3.0) / 2.0
    ys = np.arange(margin + pitch / 2, height - margin - pitch / 2 + 1e-9, dy)
    pts = []
    for r, y in enumerate(ys):
        xs = np.arange(margin + pitch / 2 + (pitch / 2) * (r % 2), width - margin - pitch / 2 + 1e-9, pitch)
        pts.append(np.stack([xs, np.full_like(xs, y)], axis=1))
    return np.concatenate(pts)


def nest_radius(xy: np.ndarray, layout: CombLayout) -> np.ndarray:
    """Normalised elliptic distance from the brood-nest centre (< 1 inside the nest)."""
    cx, cy = layout.nest_center[0] * layout.width, layout.nest_center[1] * layout.height
    ax, ay = layout.nest_axes[0] * layout.width, layout.nest_axes[1] * layout.height
    return np.hypot((xy[:, 0] - cx) / ax, (xy[:, 1] - cy) / ay)


def build_comb(layout: CombLayout, rng: np.random.Generator):
    """Lay out the comb.

    Returns:
        xy ``(K, 2)`` mm, radius ``(K,)`` mm, drone ``(K,)`` bool, zone ``(K,)`` int,
        capped_honey ``(K,)`` bool.
    """
    worker = hex_lattice(layout.width, layout.height, layout.worker_pitch)
    rw = nest_radius(worker, layout)
    # Drone strip: the right edge of the nest, as wide as needed for the target area share.
    inside = worker[rw < 1.0]
    area_share = layout.drone_share * (layout.drone_pitch / layout.worker_pitch) ** 2
    x_cut = np.quantile(inside[:, 0], 1.0 - min(area_share, 0.9)) if layout.drone_share > 0 else np.inf
    drone_pts = hex_lattice(layout.width, layout.height, layout.drone_pitch)
    drone_pts = drone_pts[(nest_radius(drone_pts, layout) < 1.0)
                          & (drone_pts[:, 0] >= x_cut + layout.drone_pitch / 2)]
    keep = ~((rw < 1.0) & (worker[:, 0] >= x_cut))
    if len(drone_pts):  # no worker cell may overlap a drone cell at the strip's edge
        near, _ = cKDTree(drone_pts).query(worker, k=1)
        keep &= near > 0.5 * (layout.worker_pitch + layout.drone_pitch)
    xy = np.concatenate([worker[keep], drone_pts])
    drone = np.concatenate([np.zeros(keep.sum(), bool), np.ones(len(drone_pts), bool)])
    radius = np.where(drone, layout.drone_pitch, layout.worker_pitch) * 0.45
    r = nest_radius(xy, layout)
    zone = np.full(len(xy), EMPTY)
    zone[r < 1.0] = NEST
    ring = (r >= 1.0) & (r < 1.0 + layout.pollen_band)
    zone[ring & (rng.random(len(xy)) < layout.pollen_share)] = POLLEN
    zone[ring & (zone != POLLEN)] = HONEY
    top = xy[:, 1] > layout.honey_line * layout.height
    corners = (r >= 1.0 + layout.pollen_band) & (xy[:, 1] > 0.55 * layout.height)
    zone[(top | corners) & (zone != NEST)] = HONEY
    capped_honey = (zone == HONEY) & (rng.random(len(xy)) < layout.capped_honey_share)
    return xy, radius, drone, zone, capped_honey
