"""The spatial map (Algorithms 2-4) on synthetic detections, and its pieces on closed forms."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from beefilter.comb import hex_lattice
from beefilter.mapping import carry_beliefs
from detection.cellmap import MapConfig
from detection.initial_map import build_initial_map, per_tile_map, solve_corrections
from detection.map_update import update_map
from detection.registration import register
from detection.scans import SyntheticScanConfig, TileGrid, hive_to_pixel, paper_tile_grid, pixel_to_hive, simulate_scans


def test_eq1_least_squares_recovers_corrections_exactly():
    rng = np.random.default_rng(0)
    e = rng.normal(0, 0.5, (6, 2))
    pairs = np.array([(i, j) for i in range(6) for j in range(i + 1, 6) if (i, j) != (0, 5)])
    c = solve_corrections(6, pairs, e[pairs[:, 0]] - e[pairs[:, 1]], "first")
    np.testing.assert_allclose(c, e - e[0], atol=1e-12)
    c = solve_corrections(6, pairs, e[pairs[:, 0]] - e[pairs[:, 1]], "mean")
    np.testing.assert_allclose(c, e - e.mean(0), atol=1e-12)
    # image 3 registered with nobody: no correction, its detections are not used
    sub = pairs[(pairs != 3).all(1)]
    c = solve_corrections(6, sub, e[sub[:, 0]] - e[sub[:, 1]])
    assert np.isnan(c[3]).all() and np.isfinite(np.delete(c, 3, 0)).all()
    # image 0 without detections (a skipped tile image): the others are tied to image 1
    rest = pairs[(pairs != 0).all(1)]
    c = solve_corrections(6, rest, e[rest[:, 0]] - e[rest[:, 1]], "first", reference=1)
    assert np.isnan(c[0]).all()
    np.testing.assert_allclose(c[1:], e[1:] - e[1], atol=1e-12)


def test_pixel_hive_round_trip():
    cam = np.array([100.0, 50.0])
    xy = np.array([[90.0, 45.0], [100.0, 50.0], [130.0, 61.0]])
    uv = hive_to_pixel(xy, cam, (1920, 1080), 0.037)
    np.testing.assert_allclose(pixel_to_hive(uv[:, 0], uv[:, 1], cam, (1920, 1080), 0.037), xy, atol=1e-9)
    assert uv[1].tolist() == [960.0, 540.0] and uv[2, 1] < 540  # hive y up = image y down


def test_per_tile_map_aligns_images_and_clusters_each_cell_once():
    rng = np.random.default_rng(1)
    cells = hex_lattice(70, 40, 5.3)
    e = rng.normal(0, 0.5, (12, 2))
    images = []
    for s in range(12):
        seen = rng.random(len(cells)) > 0.3
        images.append((cells[seen] - e[s] + rng.normal(0, 0.05, (seen.sum(), 2)), np.full(seen.sum(), 2.2)))
    tile = per_tile_map(images, MapConfig(anchor="first"))
    np.testing.assert_allclose(tile.corrections, -(e - e[0]), atol=0.05)
    d, k = cKDTree(cells - e[0]).query(tile.cells.xy)  # the map lives in image 0's frame
    assert np.unique(k).size == len(cells) == len(tile.cells) and d.max() < 0.2


def test_smallest_translation_needs_pair_support_among_stray_cells():
    # Algorithm 1's smallest-V rule alone can pick a half-cell shift onto stray map cells
    rng = np.random.default_rng(3)
    cells = hex_lattice(70, 40, 5.3)
    holes = cells[:-1] + [2.65, 1.53]  # stray cells in the lattice's holes (false detections)
    fixed = np.vstack([cells, holes[rng.random(len(holes)) < 0.3]])
    error = np.array([1.6, 0.5])
    moving = cells[rng.random(len(cells)) > 0.3] + error
    good = register(moving, fixed, 4.4, pair_share=0.5)
    np.testing.assert_allclose(good.translation, error, atol=0.05)
    assert len(good.pairs) > 0.9 * len(moving)


@pytest.fixture(scope="module")
def season_of_scans():
    cells = hex_lattice(120, 70, 5.3)
    grid = paper_tile_grid(120, 70, columns=6, rows=6)
    scans = simulate_scans(cells, grid, SyntheticScanConfig(scans=12), seed=2)
    return cells, grid, scans


def test_initial_map_and_updates_meet_the_acceptance_on_a_small_comb(season_of_scans):
    cells, grid, scans = season_of_scans
    config = MapConfig(n_init=6)
    m, assignment = build_initial_map(scans[:6], grid, config)
    tree = cKDTree(cells)
    d, k = tree.query(m.xy)
    assert np.unique(k[d < 2.2]).size >= 0.97 * len(cells)
    assert (d < 2.2).sum() - np.unique(k[d < 2.2]).size <= 0.01 * len(m) and (d >= 2.2).sum() <= 0.01 * len(m)
    assert np.sqrt(np.mean(d[d < 2.2] ** 2)) < 0.3
    truth = np.concatenate([s.truth for s in scans[:6]])
    got = np.concatenate(assignment)
    ok = (truth >= 0) & (got >= 0)
    assert (k[got[ok]] == truth[ok]).mean() > 0.99
    right = total = 0
    for s in range(6, 12):
        u = update_map(m, scans[s], s, grid.footprint, config)
        assert u.correspondence().shape == (len(m), len(u.cells))
        m = u.cells
        d, k = tree.query(m.xy)
        real = scans[s].truth >= 0
        a = u.assignment[real]
        right += ((a >= 0) & (k[np.maximum(a, 0)] == scans[s].truth[real]) & (d[np.maximum(a, 0)] < 2.2)).sum()
        total += real.sum()
    assert right / total > 0.99
    # false-detection cells are judged and removed: what remains is the comb plus young ones
    d, _ = tree.query(m.xy[m.born <= 12 - config.grace_scans])
    assert (d >= 2.2).mean() < 0.01


def test_update_adds_new_cells_removes_false_ones_and_beliefs_follow(season_of_scans):
    cells, grid, scans = season_of_scans
    config = MapConfig(n_init=6)
    m, _ = build_initial_map(scans[:6], grid, config)
    # hide one row of the comb from the initial map: the update must add it
    low = m.xy[:, 1] < 10
    m = m.take(np.flatnonzero(~low))
    beliefs = np.random.default_rng(0).dirichlet(np.ones(43), len(m)).astype(np.float32)
    clock = np.arange(len(m), dtype=float)
    for s in range(6, 6 + config.grace_scans):
        u = update_map(m, scans[s], s, grid.footprint, config)
        beliefs, clock = carry_beliefs(beliefs, clock, u.correspondence())
        kept = u.new_of_old >= 0
        assert kept.mean() > 0.9
        new_cells = np.setdiff1d(np.arange(len(u.cells)), u.new_of_old[kept])
        np.testing.assert_allclose(beliefs[new_cells], 1 / 43, rtol=1e-5)  # new cells start uniform
        m = u.cells
    d, k = cKDTree(cells).query(m.xy)
    # (the outermost cells, at the footprints' edges, are seen too rarely to pass the judgement)
    inner = (cells[:, 1] > 3) & (cells[:, 1] < 10) & (cells[:, 0] > 5) & (cells[:, 0] < 115)
    assert np.isin(np.flatnonzero(inner), k[d < 2.2]).mean() > 0.97
    assert np.isfinite(beliefs).all() and np.allclose(beliefs.sum(1), 1, atol=1e-5)


def test_paper_grid_has_462_overlapping_tiles():
    grid = paper_tile_grid()
    assert grid.num_tiles == 462 and np.allclose(grid.footprint, [71.04, 39.96])
    pairs = grid.overlapping_pairs()
    assert len(pairs) > 462 and (pairs[:, 0] < pairs[:, 1]).all()
    assert isinstance(TileGrid(grid.centres[:2], grid.footprint).overlapping_pairs(), np.ndarray)
