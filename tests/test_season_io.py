"""Season and beliefs files: round trips and atomic writes."""
import os

import numpy as np
import pytest

from beefilter import ModelParams, replay
from beefilter.replay import daily_counts
from beefilter.season import (Annotations, Season, atomic_h5, read_beliefs, read_season, write_beliefs,
                              write_season)
from beefilter.simulate import SeasonConfig, simulate_season


@pytest.fixture(scope="module")
def small_season():
    return simulate_season(SeasonConfig(days=6, full_scans=12, burn_in_days=25), seed=3)


def test_season_round_trip(tmp_path, small_season):
    season, _ = small_season
    ann = Annotations(season.observations.t[:5], season.observations.cell[:5], np.array([0, 1, 2, 3, 4], np.uint8))
    season = Season(season.xy, season.radius, season.observations, season.side, season.t0, ann)
    write_season(tmp_path / "s.h5", season)
    back = read_season(tmp_path / "s.h5")
    np.testing.assert_array_equal(back.xy, season.xy)
    for f in ("t", "cell", "sensor", "score", "position_confidence"):
        a, b = getattr(back.observations, f), getattr(season.observations, f)
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    np.testing.assert_array_equal(back.annotations.label, ann.label)
    assert back.t0 == season.t0


def test_beliefs_round_trip(tmp_path, small_season):
    season, _ = small_season
    r = replay(season.observations, season.num_cells)
    counts, std = daily_counts(r)
    write_beliefs(tmp_path / "b.h5", r, counts, std, ModelParams().to_dict(), "s.h5")
    b = read_beliefs(tmp_path / "b.h5")
    np.testing.assert_array_equal(b.posterior_class_prob, r.posterior_class_prob)
    np.testing.assert_array_equal(b.daily_class_prob, r.daily_class_prob)
    np.testing.assert_array_equal(b.final_state, r.final_state)
    np.testing.assert_array_equal(b.counts, counts)
    assert b.parameters == ModelParams().to_dict() and b.season == "s.h5"


@pytest.mark.parametrize("compression", ["none", "gzip", "lzf"])
def test_beliefs_round_trip_with_each_compression(tmp_path, small_season, compression):
    import h5py

    season, _ = small_season
    r = replay(season.observations, season.num_cells)
    counts, std = daily_counts(r)
    smoothed = {"class_prob": r.posterior_class_prob, "daily_class_prob": r.daily_class_prob,
                "daily_counts": counts, "daily_counts_std": std}
    write_beliefs(tmp_path / "b.h5", r, counts, std, ModelParams().to_dict(), smoothed=smoothed,
                  compression=compression)
    b = read_beliefs(tmp_path / "b.h5")
    np.testing.assert_array_equal(b.posterior_class_prob, r.posterior_class_prob)
    np.testing.assert_array_equal(b.daily_class_prob, r.daily_class_prob)
    np.testing.assert_array_equal(b.smoothed["daily_class_prob"], r.daily_class_prob)
    with h5py.File(tmp_path / "b.h5") as f:
        for name in ("daily/class_prob", "smoothed/daily_class_prob"):
            ds = f[name]
            assert ds.compression == {"none": None}.get(compression, compression)
            if compression != "none":  # one day's map is one chunk row
                assert ds.chunks == (1, season.num_cells, 4)
    with pytest.raises(ValueError, match="compression"):
        write_beliefs(tmp_path / "c.h5", r, counts, std, {}, compression="zip")
    assert not (tmp_path / "c.h5").exists()


def test_interrupted_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.h5"
    target.write_bytes(b"previous")
    with pytest.raises(KeyboardInterrupt):
        with atomic_h5(target) as f:
            f["x"] = np.zeros(10)
            raise KeyboardInterrupt
    assert target.read_bytes() == b"previous"  # the old file is untouched
    assert os.listdir(tmp_path) == ["out.h5"]  # and no temporary file is left behind


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_written_files_get_the_permissions_of_the_umask(tmp_path, umask):
    # a temporary file is private; renamed into place it must read as a file the user wrote
    from beefilter.params import atomic_write_text

    old = os.umask(umask)
    try:
        with atomic_h5(tmp_path / "a.h5") as f:
            f["x"] = np.zeros(3)
        atomic_write_text(tmp_path / "a.json", "{}")
        (tmp_path / "plain").write_text("")
    finally:
        os.umask(old)
    want = (tmp_path / "plain").stat().st_mode & 0o777
    assert want == 0o666 & ~umask
    for name in ("a.h5", "a.json"):
        assert (tmp_path / name).stat().st_mode & 0o777 == want


def test_daily_counts_fill_of_cells_not_yet_observed():
    from beefilter import Observations
    from beefilter.replay import UNOBSERVED_FILLS

    # cell 0 observed at 0.5, cell 1 only at 3.2: unobserved at the boundaries 1 and 2
    obs = Observations.from_arrays(np.array([0.5, 3.2]), np.array([0, 1]), np.array([0, 0]),
                                   np.array([0.9, 0.9], np.float32), np.ones(2))
    r = replay(obs, 2, days=[1.0, 2.0, 4.0])
    seen = r.daily_class_prob[:, 0].astype(np.float64)
    for fill, unseen in UNOBSERVED_FILLS.items():
        counts, sd = daily_counts(r, fill=fill)
        np.testing.assert_allclose(counts[:2], seen[:2] + unseen, atol=1e-6)
        np.testing.assert_allclose(sd[:2] ** 2, seen[:2] * (1 - seen[:2]) + unseen * (1 - unseen), atol=1e-6)
    np.testing.assert_allclose(UNOBSERVED_FILLS["states"], [1 / 43, 3 / 43, 12 / 43, 27 / 43])
    np.testing.assert_allclose(daily_counts(r, include_unobserved=False)[0][:2], seen[:2], atol=1e-6)
    with pytest.raises(ValueError, match="fill"):
        daily_counts(r, fill="uniform")
