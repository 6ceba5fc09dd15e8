"""The simulated worlds depart from the paper's world in the ways docs/worlds.md says."""
import dataclasses

import numpy as np
import pytest

from beefilter import states as S
from beefilter.comb import CombLayout, hex_lattice
from beefilter.robot import tiles_of_cells
from beefilter.sensors import SENSOR_B, SENSOR_C, SENSOR_E
from beefilter.simulate import FATE_EMERGED, SeasonConfig, _lay_eggs, _persist_within_scans, simulate_season
from beefilter.worlds import WORLD_NAMES, WORLDS, world_config

SHORT = dict(days=8.0, burn_in_days=24.0, full_scans=24)


@pytest.fixture(scope="module")
def seasons():
    return {w: simulate_season(world_config(w, **SHORT), seed=5) for w in WORLD_NAMES}


def test_every_world_gives_a_valid_season(seasons):
    for world, (season, truth) in seasons.items():
        obs = season.observations
        obs.validate(season.num_cells)
        assert np.all(np.diff(obs.t) >= 0), world
        assert truth.obs_class.shape == obs.t.shape and truth.daily_counts.shape[1] == 4
        assert season.num_cells > 1000, world


def test_paper_world_is_the_default_config():
    assert world_config("paper") == SeasonConfig()
    for name, world in WORLDS.items():
        cfg = world_config(name)
        for key, value in world.changes.items():
            assert getattr(cfg, key) == value
        assert world.assumes


def test_unknown_world_names_the_known_ones():
    with pytest.raises(ValueError, match="known: paper, literature"):
        world_config("meadow")


def test_overlapping_tiles_image_each_cell_several_times(seasons):
    per_cell = {w: len(seasons[w][0].observations) / seasons[w][0].num_cells for w in ("paper", "overlap")}
    assert 2.5 < per_cell["overlap"] / per_cell["paper"] < 4.5
    layout = CombLayout()
    xy = hex_lattice(layout.width, layout.height, layout.worker_pitch)
    cell, tile = tiles_of_cells(xy, layout, 0.9)
    counts = np.bincount(cell, minlength=len(xy))
    assert counts.min() >= 1 and counts.max() <= 4 and 2.5 < counts.mean() < 4.0
    one_cell, one_tile = tiles_of_cells(xy, layout, 0.0)
    np.testing.assert_array_equal(one_cell, np.arange(len(xy)))
    pairs = set(zip(cell.tolist(), tile.tolist()))
    assert all((c, t) in pairs for c, t in zip(one_cell.tolist(), one_tile.tolist()))  # its own tile too


def test_occlusion_persists_within_a_scan():
    rng = np.random.default_rng(0)
    pair_cell = np.array([0, 0, 0, 1, 2, 2])
    visible = rng.random(3 * len(pair_cell)) < 0.5
    kept = _persist_within_scans(visible, pair_cell, 3, 1.0, rng).reshape(3, -1)
    np.testing.assert_array_equal(kept[:, 1], kept[:, 0])
    np.testing.assert_array_equal(kept[:, 2], kept[:, 0])
    np.testing.assert_array_equal(kept[:, 5], kept[:, 4])
    np.testing.assert_array_equal(kept[:, [0, 3, 4]], visible.reshape(3, -1)[:, [0, 3, 4]])


def test_correlated_world_repeats_a_cells_classifier_error_within_a_scan(seasons):
    def repeated_share(season):
        # a B score that another B row of the same cell has exactly: the same noise on the same class
        obs = season.observations
        b = obs.sensor == SENSOR_B
        keys = np.unique(np.column_stack([obs.cell[b], obs.score[b].view(np.int32)]), axis=0, return_counts=True)[1]
        return (keys[keys > 1].sum()) / b.sum()

    assert repeated_share(seasons["overlap"][0]) < 0.01 and repeated_share(seasons["paper"][0]) < 0.01
    assert repeated_share(seasons["correlated"][0]) > 0.3
    base = world_config("overlap")
    assert dataclasses.replace(world_config("correlated"), score_persistence=0.0) == base  # nothing else differs


def test_capped_honey_enters_the_map_and_fools_c(seasons):
    def false_capped(world):
        season, truth = seasons[world]
        obs = season.observations
        return np.mean((obs.score > 0.5)[(obs.sensor == SENSOR_C) & (truth.obs_class == S.OTHER)]), season.num_cells

    (rate_paper, cells_paper), (rate_honey, cells_honey) = false_capped("paper"), false_capped("capped_honey")
    assert cells_honey > cells_paper * 1.05
    assert rate_honey > 2 * rate_paper


def test_backfilled_cells_are_never_laid_in_again():
    cfg = world_config("backfill", **SHORT)
    rng = np.random.default_rng(1)
    from beefilter.comb import build_comb

    xy, _, drone, zone, _ = build_comb(cfg.layout, rng)
    eggs, _, backfilled = _lay_eggs(cfg, rng, xy, zone, drone)
    filled = np.flatnonzero(np.isfinite(backfilled))
    assert len(filled) > 20
    for c in filled:
        assert np.all(eggs["t_lay"][eggs["cell"] == c] < backfilled[c])
    _, _, none = _lay_eggs(dataclasses.replace(cfg, backfill_share=0.0), np.random.default_rng(1), xy, zone, drone)
    assert np.isinf(none).all()


def test_downtimes_leave_day_long_gaps(seasons):
    def longest_gap(world, sensors):
        obs = seasons[world][0].observations
        return np.diff(np.sort(obs.t[np.isin(obs.sensor, sensors)])).max()

    assert longest_gap("paper", [SENSOR_B, SENSOR_C]) < 0.5
    assert longest_gap("downtime", [SENSOR_B, SENSOR_C]) > 1.2
    assert longest_gap("downtime", [SENSOR_E]) > 1.2


def test_literature_world_develops_at_literature_lengths(seasons):
    lay = seasons["literature"][1].layings
    worker = ~lay["drone"] & (lay["fate"] == FATE_EMERGED)
    capped = (lay["t_end"] - lay["t_capped"])[worker]
    assert abs(capped.mean() - 12.0) < 0.2 and 0.3 < capped.std() < 0.7
