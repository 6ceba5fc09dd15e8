"""The simulator's seasons have the statistics its docstring claims (stated tolerances)."""
import numpy as np
import pytest

from beefilter import states as S
from beefilter.simulate import FATE_EGG, FATE_EMERGED, SeasonConfig, simulate_season


@pytest.fixture(scope="module")
def season_truth():
    return simulate_season(SeasonConfig(), seed=11)


def test_durations_and_fates(season_truth):
    _, truth = season_truth
    lay = truth.layings
    worker, emerged = ~lay["drone"], lay["fate"] == FATE_EMERGED
    to_cap = (lay["t_capped"] - lay["t_lay"])[worker]
    assert abs(to_cap.mean() - 8.0) < 0.1 and 0.2 < to_cap.std() < 0.5  # egg 3 + larva 5, jitter
    total = (lay["t_end"] - lay["t_lay"])[worker & emerged]
    assert abs(total.mean() - 21.0) < 0.1
    assert abs(np.mean(lay["fate"] == FATE_EGG) - 0.29) < 0.03
    assert abs(truth.egg_cannibalism_rate - 0.314) < 0.05  # the paper's 31.4 %
    assert 0.02 < lay["drone"].mean() < 0.08  # ~1:20 drone share


def test_observation_counts_and_confusion(season_truth):
    season, truth = season_truth
    obs, cls = season.observations, truth.obs_class
    per_cell = np.bincount(obs.cell, minlength=season.num_cells)
    assert 40 < per_cell.mean() < 73 + 5  # at most one B/C row per full scan, plus E rows
    b, c = obs.sensor == 0, obs.sensor == 1
    pos = obs.score > 0.5
    assert abs(pos[b & (cls == S.LARVA)].mean() - 0.82) < 0.03
    assert abs(pos[b & (cls == S.EGG)].mean() - 0.70) < 0.04
    assert abs(pos[b & (cls == S.OTHER)].mean() - 0.20) < 0.02
    assert not (b & (cls == S.CAPPED)).any()  # a capped cell is never detected as open
    assert abs(pos[c & (cls != S.CAPPED)].mean() - 0.0147) < 0.005
    e_pos = ((obs.sensor == 2) & pos).sum()
    assert 700 < e_pos < 1500  # ~half of the paper's 2 136 detected layings (two sides)
    assert season.num_cells > 2000 and np.isfinite(season.xy).all()
    assert np.all(np.diff(obs.t) >= 0)


def test_seeded(season_truth):
    season, _ = season_truth
    again, _ = simulate_season(SeasonConfig(), seed=11)
    np.testing.assert_array_equal(again.observations.score, season.observations.score)


@pytest.mark.parametrize("share", [0.0, 1.0, 1.5])
def test_tracked_share_outside_the_open_interval_is_refused(share):
    # The robot scans only while the queen rests: at 1 nothing would be imaged, at 0 no E row.
    with pytest.raises(ValueError, match="tracked_share"):
        simulate_season(SeasonConfig(days=2.0, burn_in_days=1.0, tracked_share=share), seed=0)
