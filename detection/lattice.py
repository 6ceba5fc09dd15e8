"""Cell detection that uses the comb's lattice: circles from the Circle Hough Transform, kept,
completed and rejected against the hexagonal lattice they lie on.

A comb is a hexagonal lattice, locally of one pitch and one orientation.  The CHT alone finds
most open cells but fails in ways the lattice exposes (``experiments/README.md``, detection):
on light capped brood it misses cells and puts circles between two true centres, half a
lattice step off.  So, from one CHT pass at thresholds low enough to find faint circles:

1. **Candidates and weak circles.**  The pass's circles in vote order, thinned to one per
   ``HoughConfig.min_distance`` pitches, are the candidates (what the CHT detector keeps);
   the rest are weak circles, taken only where the lattice expects a cell.
2. **Seeds.**  A candidate with at least ``seed_neighbours`` others where its lattice
   neighbours would be (one median spacing away within ``length_tolerance``, along the comb's
   six directions within ``angle_tolerance``; the comb's orientation is the six-fold circular
   mean of all offsets) is on the lattice.  Of two seeds closer than ``conflict`` pitches the
   one with more such neighbours, then more votes, is kept.
3. **The local lattice.**  Around every accepted cell, the six lattice vectors are the mean
   offsets, per direction, between accepted cells one pitch apart within ``field_radius``
   pitches: the lattice may bend and stretch over the image, and growth follows it.
4. **Growth.**  Every accepted cell predicts its six neighbours' sites.  A site already held is
   skipped; a site takes the nearest free candidate within ``snap`` pitches, else the nearest
   weak circle within ``weak_snap``; a site with neither, predicted by at least ``min_votes``
   cells that were *seen* (circles, not inferred sites), is a missed cell, inferred there and
   labelled ``inferred``.  Only seen cells vote for it, so an inferred cell is always next to
   seen ones: a wax patch, a bee or the frame inside the comb is not filled with cells.  No two
   cells come closer than ``conflict`` pitches.  Growth repeats until nothing changes.
5. **Rejection.**  A circle that growth never reached is off the lattice (between two cells,
   on wax, wood or the frame) and dropped.
6. **Centres from the lattice.**  On light capped brood a circle's centre is often a third of
   a pitch off its cell's (the cell wall is faint, the circle catches one side of it).  So the
   centres are solved together by least squares (``refine_centres``): each stays near its own
   circle (weight 1, ``faint_weight`` for a faint circle, ``inferred_weight`` for an inferred
   site) while every pair of neighbours is pulled toward the local lattice vector between them
   (weight ``centre_pull``; 0 keeps the circles' centres).  Where the circles are good the
   lattice agrees with them and nothing moves; where one is off, its six neighbours outvote it.
7. **Out of focus.**  Where the comb leaves the camera's depth of field its cells blur into
   soft blobs that still give circles and still form a lattice; the real-comb annotators left
   such parts unmarked.  A cell whose surroundings hold less than ``min_sharpness`` of the
   image's typical share of fine detail (``detection.focus``, over ``focus_window`` pitches;
   the median over the cell and its lattice neighbours) is dropped.  An image in focus all
   over loses nothing.

A cell's centre lies inside the image; a cell whose circle crosses the border is labelled
``partially_occluded`` (or dropped with ``HoughConfig(border="drop")``, as the CHT detector does).  The
map pipeline (``beefilter map``) reads only seen cells (``mapping_only``): an inferred cell
was not detected, and a detection is what makes a B row.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from .focus import regional_sharpness
from .hough import (BORDER_MODES, FULLY_VISIBLE, PARTIALLY_OCCLUDED, Detections, HoughConfig, crosses_border,
                    detect_cells_hough, to_gray)
from .pitch import estimate_pitch

FAINT = "faint"  # a weak circle (below the candidates' thinning) at a lattice site
INFERRED = "inferred"  # a lattice site with no circle, between seen cells

_DIRECTIONS = np.arange(6) * (np.pi / 3.0)


@dataclasses.dataclass(frozen=True)
class LatticeConfig:
    """Parameters of the lattice detector; lengths in pitches (module docstring).  Defaults:
    ``accumulator_fraction``, ``seed_neighbours`` and ``weak_snap`` the best of a grid by F1 on
    both real images; ``centre_pull`` 1, the best on cam-1 (3 on cam-0, 0.0015 F1 above 1 there);
    the rest set by hand once (``experiments/detection.py`` cross-validates
    the grid: tuned on one image, scored on the other)."""

    hough: HoughConfig = HoughConfig()  # the candidates' thinning (min_distance), radii and border
    accumulator_fraction: float = 0.06  # the one CHT pass, below the CHT detector's 0.08
    pass_min_distance: float = 0.3
    seed_neighbours: int = 5
    angle_tolerance: float = 0.2  # radians
    length_tolerance: float = 0.15
    neighbour_range: tuple[float, float] = (0.75, 1.3)  # a neighbour is this far
    conflict: float = 0.7
    snap: float = 0.35
    weak_snap: float = 0.2
    min_votes: int = 3
    field_radius: float = 4.0
    max_rounds: int = 60
    centre_pull: float = 1.0  # step 6; 0: the circles' own centres
    faint_weight: float = 0.5
    inferred_weight: float = 0.05
    min_sharpness: float = 0.5  # step 7, of the median cell's; 0: keep blurred parts
    focus_window: float = 3.0


def orientation(points: np.ndarray, pitch: float, neighbour_range=(0.75, 1.3)) -> float:
    """The lattice's orientation in ``[0, pi/3)``: the six-fold circular mean of the angles of
    the offsets between points ``(K, 2)`` one pitch apart."""
    offsets = _neighbour_offsets(points, pitch, neighbour_range)[1]
    if len(offsets) == 0:
        return 0.0
    z = np.exp(6j * np.arctan2(offsets[:, 1], offsets[:, 0])).sum()
    return float(np.angle(z) / 6.0) % (np.pi / 3.0)


def _neighbour_offsets(points, pitch, neighbour_range):
    """Pairs ``(i, j)`` ``(P, 2)`` of points one pitch apart and their offsets ``(P, 2)``."""
    if len(points) < 2:
        return np.zeros((0, 2), int), np.zeros((0, 2))
    tree = cKDTree(points)
    pairs = tree.query_pairs(neighbour_range[1] * pitch, output_type="ndarray")
    pairs = np.concatenate([pairs, pairs[:, ::-1]])
    off = points[pairs[:, 1]] - points[pairs[:, 0]]
    keep = np.hypot(off[:, 0], off[:, 1]) >= neighbour_range[0] * pitch
    return pairs[keep], off[keep]


def _direction(offsets: np.ndarray, theta: float) -> np.ndarray:
    """``(P,)`` which of the six lattice directions ``theta + k pi/3`` each offset ``(P, 2)`` is nearest."""
    return np.round((np.arctan2(offsets[:, 1], offsets[:, 0]) - theta) / (np.pi / 3.0)).astype(int) % 6


def local_vectors(points: np.ndarray, pitch: float, theta: float, field_radius: float,
                  neighbour_range=(0.75, 1.3)) -> np.ndarray:
    """``(K, 6, 2)`` the six lattice vectors around each point: the offsets between points one
    pitch apart, each folded onto the nearest of the six directions ``theta + k pi/3``,
    averaged over the pairs that start within ``field_radius`` pitches (the global vectors
    where there are none)."""
    k = len(points)
    ideal = pitch * np.stack([np.cos(theta + _DIRECTIONS), np.sin(theta + _DIRECTIONS)], 1)  # (6, 2)
    out = np.broadcast_to(ideal, (k, 6, 2)).copy()
    pairs, off = _neighbour_offsets(points, pitch, neighbour_range)
    if len(pairs) == 0:
        return out
    direction = _direction(off, theta)
    # each point's own offsets per direction, then summed over the points within the field
    # (a sparse (K, K) matrix, itself included)
    own_counts = np.zeros((k, 6))
    own_sums = np.zeros((k, 6, 2))
    np.add.at(own_counts, (pairs[:, 0], direction), 1.0)
    np.add.at(own_sums, (pairs[:, 0], direction), off)
    close = cKDTree(points).query_pairs(field_radius * pitch, output_type="ndarray")
    rows = np.concatenate([close[:, 0], close[:, 1], np.arange(k)])
    cols = np.concatenate([close[:, 1], close[:, 0], np.arange(k)])
    field = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(k, k))
    counts = field @ own_counts
    sums = (field @ own_sums.reshape(k, 12)).reshape(k, 6, 2)
    seen = counts > 0
    out[seen] = sums[seen] / counts[seen][:, None]
    return out


def lattice_neighbours(points: np.ndarray, pitch: float, theta: float, config: "LatticeConfig") -> np.ndarray:
    """``(K,)`` how many other points lie where a lattice neighbour of each point would: one
    spacing away (within ``length_tolerance`` of the median spacing) along one of the six
    directions ``theta + k pi/3`` (within ``angle_tolerance`` radians)."""
    pairs, off = _neighbour_offsets(points, pitch, config.neighbour_range)
    if len(pairs) == 0:
        return np.zeros(len(points), int)
    length = np.hypot(off[:, 0], off[:, 1])
    turn = (np.arctan2(off[:, 1], off[:, 0]) - theta) % (np.pi / 3.0)
    deviation = np.minimum(turn, np.pi / 3.0 - turn)
    good = (deviation < config.angle_tolerance) & (np.abs(length / np.median(length) - 1.0) < config.length_tolerance)
    return np.bincount(pairs[good, 0], minlength=len(points))


def _seeds(points: np.ndarray, score: np.ndarray, pitch: float, theta: float, config: LatticeConfig) -> np.ndarray:
    """Indices of the seed candidates (module docstring, step 2): those with enough lattice
    neighbours, thinned to one per ``conflict`` pitches, the best supported first."""
    count = lattice_neighbours(points, pitch, theta, config)
    order = np.lexsort((-score, -count))
    order = order[count[order] >= config.seed_neighbours]
    return np.sort(order[_thin(points[order], config.conflict * pitch)])


def grow(points: np.ndarray, score: np.ndarray, weak: np.ndarray, pitch: float, width: int, height: int,
         config: LatticeConfig = LatticeConfig()) -> tuple[np.ndarray, np.ndarray]:
    """The cells of the lattice grown from the CHT's candidates (module docstring, steps 2-5).

    Args:
        points: ``(K, 2)`` the candidates, ``score`` ``(K,)`` their CHT scores.
        weak: ``(W, 2)`` the pass's other, weaker circles, taken only where the lattice
            expects a cell.
        width, height: the image's size: a cell's centre lies inside it.

    Returns:
        ``(C, 2)`` cell centres and ``(C,)`` the index of the candidate each is (``K + w`` for
        weak circle ``w``; -1: a site completed from its neighbours).
    """
    if len(points) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    theta = orientation(points, pitch, config.neighbour_range)
    seeds = _seeds(points, score, pitch, theta, config)
    pool = np.concatenate([points, np.asarray(weak, float).reshape(-1, 2)])
    used = np.zeros(len(pool), bool)
    used[seeds] = True
    cells, source = [p for p in points[seeds]], list(seeds)
    pool_tree = cKDTree(pool)
    for _ in range(config.max_rounds):
        xy = np.asarray(cells)
        vectors = local_vectors(xy, pitch, theta, config.field_radius, config.neighbour_range)
        sites = (xy[:, None, :] + vectors).reshape(-1, 2)
        voter = np.repeat(np.arange(len(xy)), 6)
        held = cKDTree(xy).query(sites)[0] < 0.5 * pitch
        inside = (sites[:, 0] >= 0) & (sites[:, 1] >= 0) & (sites[:, 0] < width) & (sites[:, 1] < height)
        sites, voter = sites[~held & inside], voter[~held & inside]
        if len(sites) == 0:
            break
        observed = np.asarray(source) >= 0
        added = _claim_sites(xy, sites, voter, observed, pool, len(points), used, pool_tree, pitch, config)
        if not added:
            break
        for position, index in added:
            cells.append(position)
            source.append(index)
    return np.asarray(cells), np.asarray(source, int)


def _claim_sites(xy, sites, voter, observed, pool, num_strong, used, pool_tree, pitch, config) -> list:
    """One round of growth (module docstring, step 4): the predicted sites grouped, the most
    predicted first; ``[(position, pool index or -1 for an inferred cell)]``."""
    groups = _group(sites, config.snap * pitch)
    seen_votes = np.array([len(np.unique(voter[g][observed[voter[g]]])) for g in groups])
    added, placed = [], []
    votes = np.array([len(np.unique(voter[g])) for g in groups])
    for gi in np.argsort(-votes, kind="stable"):
        site = sites[groups[gi]].mean(axis=0)
        near = [j for j in pool_tree.query_ball_point(site, config.snap * pitch) if not used[j]
                and (j < num_strong or np.hypot(*(pool[j] - site)) <= config.weak_snap * pitch)]
        if near:
            j = min(near, key=lambda j: np.hypot(*(pool[j] - site)))
            position, index = pool[j], j
        elif seen_votes[gi] >= config.min_votes:
            position, index = site, -1
        else:
            continue
        if np.min(np.hypot(*(xy - position).T)) < config.conflict * pitch:
            continue
        if placed and np.min(np.hypot(*(np.asarray(placed) - position).T)) < config.conflict * pitch:
            continue
        if index >= 0:
            used[index] = True
        placed.append(position)
        added.append((position, index))
    return added


def refine_centres(points: np.ndarray, weight: np.ndarray, pitch: float, theta: float,
                   config: LatticeConfig = LatticeConfig()) -> np.ndarray:
    """``(K, 2)`` cell centres solved against the lattice (module docstring, step 6).

    Minimises ``sum_i weight_i |x_i - p_i|^2 + centre_pull * sum_(i,j) |x_j - x_i - v_ij|^2``
    over neighbour pairs ``(i, j)`` one pitch apart, ``v_ij`` the local lattice vector
    (``local_vectors``) at ``i`` along the direction of ``j``: one sparse linear system per axis.

    Args:
        points: ``(K, 2)`` the cells' centres; weight: ``(K,)`` how much each is trusted (> 0).
    """
    k = len(points)
    if k < 2 or config.centre_pull <= 0:
        return np.asarray(points, float).copy()
    pairs, off = _neighbour_offsets(points, pitch, config.neighbour_range)
    if len(pairs) == 0:
        return np.asarray(points, float).copy()
    vectors = local_vectors(points, pitch, theta, config.field_radius, config.neighbour_range)
    direction = _direction(off, theta)
    v = vectors[pairs[:, 0], direction]
    m = len(pairs)
    # normal equations of the stacked residuals: sqrt(w) (x_i - p_i) and sqrt(pull) (x_j - x_i - v)
    anchor = sparse.diags(np.asarray(weight, float))
    incidence = sparse.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)],
                                                                    np.r_[pairs[:, 1], pairs[:, 0]])), shape=(m, k))
    normal = (anchor + config.centre_pull * (incidence.T @ incidence)).tocsc()
    rhs = anchor @ points + config.centre_pull * (incidence.T @ v)
    solve = splu(normal)
    return np.stack([solve.solve(rhs[:, 0]), solve.solve(rhs[:, 1])], axis=1)


def _group(sites: np.ndarray, radius: float) -> list[np.ndarray]:
    """Sites within ``radius`` of each other, grouped (connected components)."""
    pairs = cKDTree(sites).query_pairs(radius, output_type="ndarray")
    parent = np.arange(len(sites))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in pairs:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(i) for i in range(len(sites))])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]


def _thin(points: np.ndarray, distance: float) -> np.ndarray:
    """``(K,)`` bool: points kept in order, each at least ``distance`` from every kept one before it."""
    keep = np.zeros(len(points), bool)
    if len(points) == 0:
        return keep
    tree = cKDTree(points)
    blocked = np.zeros(len(points), bool)
    for i in range(len(points)):
        if not blocked[i]:
            keep[i] = True
            blocked[tree.query_ball_point(points[i], distance)] = True
    return keep


def detect_cells_lattice(image: np.ndarray, config: LatticeConfig = LatticeConfig()) -> Detections:
    """Detect cells in a comb image (grey or BGR) against the comb's lattice (module docstring).

    Returns:
        ``Detections``, strongest first: a circle's score is its rank in the CHT pass's vote
        order (1 the strongest), an inferred cell's 0; radii the circles' own, the candidates'
        median for inferred cells.
    """
    border = config.hough.border
    if border not in BORDER_MODES:
        raise ValueError(f"border {border!r}: expected one of {BORDER_MODES}")
    gray = to_gray(image)
    pitch = config.hough.pitch_px or estimate_pitch(gray)
    circles = detect_cells_hough(gray, dataclasses.replace(config.hough, pitch_px=pitch, border="keep",
                                                            accumulator_fraction=config.accumulator_fraction,
                                                            min_distance=config.pass_min_distance))
    xy = np.stack([circles.center_x, circles.center_y], 1)
    candidate = _thin(xy, config.hough.min_distance * pitch)
    # the pool: candidates first, then weak circles (grow's indices)
    order = np.r_[np.flatnonzero(candidate), np.flatnonzero(~candidate)]
    height, width = gray.shape
    cells, source = grow(xy[candidate], circles.score[candidate], xy[~candidate], pitch, width, height, config)
    if len(cells) == 0:
        return Detections.empty()
    seen = source >= 0
    index = order[np.maximum(source, 0)]
    radius = np.where(seen, circles.radius[index], float(np.median(circles.radius[candidate])))
    score = np.where(seen, circles.score[index], 0.0)
    faint = seen & (source >= int(candidate.sum()))
    weight = np.where(~seen, config.inferred_weight, np.where(faint, config.faint_weight, 1.0))
    cells = refine_centres(cells, weight, pitch, orientation(cells, pitch, config.neighbour_range), config)
    cells = np.clip(cells, 0.0, [width - 1.0, height - 1.0])  # a cell's centre lies inside the image
    if config.min_sharpness > 0:
        sharp = regional_sharpness(gray, cells, pitch, config.focus_window,
                                   config.neighbour_range[1]) >= config.min_sharpness
        cells, radius, score, seen, faint = cells[sharp], radius[sharp], score[sharp], seen[sharp], faint[sharp]
    crossing = crosses_border(cells[:, 0], cells[:, 1], radius, gray.shape)
    label = np.where(~seen, INFERRED, np.where(faint, FAINT, np.where(crossing, PARTIALLY_OCCLUDED, FULLY_VISIBLE)))
    keep = np.flatnonzero(~crossing if border == "drop" else np.ones(len(cells), bool))
    keep = keep[np.argsort(-score[keep], kind="stable")]  # strongest first
    return Detections(cells[:, 0], cells[:, 1], radius, score, label.astype(object)).subset(keep)


def seen_only(detections: Detections) -> Detections:
    """The candidates on the lattice: ``detections`` without faint circles and inferred cells.
    What the map reads: a detection makes a B row, the evidence of an open cell, and faint
    circles and inferred sites are mostly light capped cells (``beefilter map``)."""
    return detections.subset((detections.label != INFERRED) & (detections.label != FAINT))
