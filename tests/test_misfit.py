"""The model-misfit term of the totals' bands (beefilter.misfit): closed forms, the calibration's
minimality, the shipped file and what ``beefilter replay`` writes."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beefilter import misfit
from beefilter.cli import main
from beefilter.misfit import (EARLY_DAYS, WAYS, MisfitShares, calibrate_share, calibrate_split, load_shares,
                              misfit_sd, needed_share, way_of)
from beefilter.season import read_beliefs


def _block(est, sd, true):
    return np.stack([np.asarray(est, float), np.asarray(sd, float), np.asarray(true, float)])


def _covered(block, share):
    est, sd, true = block
    return (np.abs(true - est) <= 2 * misfit_sd(sd, est, share)).mean(axis=0)


def test_misfit_sd_in_closed_form():
    own = np.array([[3.0, 0.0, 1.0, 2.0]])
    totals = np.array([[40.0, 0.2, 100.0, 50.0]])
    share = np.array([0.1, 0.5, 0.0, 0.03])
    # sqrt(9 + 16), sqrt(0 + 0.25) (a total below one cell counts as one), 1, sqrt(4 + 2.25)
    np.testing.assert_allclose(misfit_sd(own, totals, share), [[5.0, 0.5, 1.0, 2.5]])


def test_needed_share_lies_on_the_band_edge():
    est, sd = np.array([[100.0] * 4]), np.array([[3.0, 3.0, 0.0, 10.0]])
    true = np.array([[120.0, 100.0, 90.0, 110.0]])
    need = needed_share(est, sd, true)
    # 20 % off: (0.2² / 4 - 0.03²) ** 0.5; no error: 0; Eq. 8 already wide enough: 0
    np.testing.assert_allclose(need, [[np.sqrt(0.01 - 0.0009), 0.0, 0.05, 0.0]])
    edge = 2 * misfit_sd(sd, est, need[0])  # where a share is needed, the truth lies on the band's edge
    np.testing.assert_allclose(edge[0, [0, 2]], np.abs(true - est)[0, [0, 2]])


def test_calibrated_share_is_the_least_covering_every_block():
    rng = np.random.default_rng(0)
    blocks = []
    for bias, days in ((0.05, 40), (-0.12, 23), (0.02, 61)):
        est = rng.uniform(50, 500, (days, 4))
        sd = np.sqrt(est) * rng.uniform(0.2, 1.0, (days, 4))
        true = est * (1 + bias + rng.normal(0, 0.04, (days, 4)))
        blocks.append(_block(est, sd, true))
    share = calibrate_share(blocks, coverage=0.9)
    for b in blocks:
        assert (_covered(b, share) >= 0.9).all()
    for k in range(4):  # a little less in any one class uncovers some block
        smaller = share.copy()
        smaller[k] *= 0.999
        assert min(_covered(b, smaller)[k] for b in blocks) < 0.9
    with pytest.raises(ValueError, match="coverage"):
        calibrate_share(blocks, coverage=0.0)
    with pytest.raises(ValueError, match="no calibration"):
        calibrate_share([])


def test_split_calibrates_each_part_of_the_season_apart():
    days = np.arange(3.0, 25.0)
    est = np.full((days.size, 4), 100.0)
    true = np.where(days[:, None] < EARLY_DAYS, 140.0, 104.0) * np.ones(4)  # 40 % off early, 4 % later
    shares = calibrate_split([_block(est, np.zeros_like(est), true)], [days])
    np.testing.assert_allclose(shares, [[0.2] * 4, [0.02] * 4], rtol=1e-6)
    m = MisfitShares("generative", tuple(map(tuple, shares)), tuple(map(tuple, shares)), "test")
    daily = m.daily("filtered", days + 0.5, start=0.5)  # counted from the season's first row
    np.testing.assert_allclose(daily, np.where(days[:, None] < EARLY_DAYS, shares[0], shares[1]))
    with pytest.raises(ValueError, match="pass"):
        m.of("viterbi")


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (7, 4), elements=st.floats(0, 1e4)), arrays(np.float64, (7, 4), elements=st.floats(0, 1e3)),
       arrays(np.float64, (7, 4), elements=st.floats(0, 1e4)), st.floats(0.05, 1.0))
def test_calibration_covers_random_days(est, sd, true, coverage):
    share = calibrate_share([_block(est, sd, true)], coverage)
    assert np.isfinite(share).all() and (share >= 0).all()
    assert (_covered(_block(est, sd, true), share) >= coverage - 1e-12).all()
    wide = misfit_sd(sd, est, share)
    assert (wide >= sd).all() and np.isfinite(wide).all()


def test_shipped_file_holds_every_way():
    for way in WAYS:
        shares = load_shares(way)
        assert shares is not None, way
        for p in ("filtered", "smoothed"):
            s = shares.of(p)
            assert s.shape == (2, 4) and np.isfinite(s).all() and (s >= 0).all()
    assert way_of("generative", True) == "generative, fitted" and way_of("paper", True) is None


def test_bad_misfit_files_are_named(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="m.json"):
        load_shares("paper", bad)
    bad.write_text(json.dumps({"ways": {"paper": {"filtered": [0.1, 0.2, 0.1, 0.1], "smoothed": [[0] * 4] * 2}}}))
    with pytest.raises(ValueError, match="ways/paper/filtered"):
        load_shares("paper", bad)
    assert load_shares("long_run", bad) is None
    assert load_shares("paper", tmp_path / "missing.json") is None


def test_replay_writes_the_misfit_band(tmp_path, monkeypatch):
    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "11", "--scans", "22", "--seed", "2"]) == 0
    table = tmp_path / "misfit.json"
    shares = {"filtered": [[0.01, 0.2, 0.1, 0.05], [0.02, 0.05, 0.03, 0.01]],
              "smoothed": [[0.02, 0.1, 0.05, 0.3], [0.0, 0.07, 0.02, 0.04]]}
    table.write_text(json.dumps({"source": "test", "ways": {"generative": shares, "generative, fitted": shares}}))
    monkeypatch.setattr(misfit, "MISFIT_PATH", table)
    band, eq8 = tmp_path / "band.h5", tmp_path / "eq8.h5"
    assert main(["replay", str(s), "-o", str(band), "--smooth", "-q", "--no-fit"]) == 0
    assert main(["replay", str(s), "-o", str(eq8), "--smooth", "--band", "eq8", "-q", "--no-fit"]) == 0
    b, e = read_beliefs(band), read_beliefs(eq8)
    assert b.misfit["way"] == "generative" and e.misfit is None
    np.testing.assert_allclose(b.counts_std_eq8, e.counts_std)
    np.testing.assert_allclose(e.counts_std_eq8, e.counts_std)
    early = b.daily_t < EARLY_DAYS  # the simulated season's first row is at about 0
    daily = np.where(early[:, None], shares["filtered"][0], shares["filtered"][1])
    assert early.any() and not early.all()
    np.testing.assert_allclose(b.counts_std, misfit_sd(e.counts_std, b.counts, daily))
    sm = b.smoothed
    daily = np.where(early[:, None], shares["smoothed"][0], shares["smoothed"][1])
    np.testing.assert_allclose(sm["daily_counts_std"], misfit_sd(sm["daily_counts_std_eq8"], sm["daily_counts"], daily))
    np.testing.assert_allclose(sm["daily_counts_std_eq8"], e.smoothed["daily_counts_std"])
    # a parameter file of a season's unsupervised fit replays the fitted way's shares
    params = tmp_path / "p.json"
    assert main(["params", "--filter", "generative", "-o", str(params)]) == 0
    doc = json.loads(params.read_text())
    doc["fit"] = {"objective": "unsupervised"}
    params.write_text(json.dumps(doc))
    fitted = tmp_path / "fitted.h5"
    assert main(["replay", str(s), "-o", str(fitted), "--params", str(params), "-q"]) == 0
    assert read_beliefs(fitted).misfit["way"] == "generative, fitted"
    assert main(["report", str(band), "-o", str(tmp_path / "r")]) == 0
    assert "the model's misfit" in (tmp_path / "r" / "summary.txt").read_text()


def test_experiment_scores_each_world_with_the_others_shares():
    from experiments.misfit import analyse, new_seeds_table, score_new_seeds

    days = np.arange(3.0, 25.0)
    est = np.full((days.size, 4), 100.0)

    def season(off):
        block = _block(est, np.zeros_like(est), est * (1 + off))
        return {"filtered": block, "smoothed": block, "since": days}

    data = {"generative": {"a": [season(0.4)], "b": [season(0.04)], "c": [season(0.06)]}}
    result = analyse(data, ["a", "b", "c"])
    np.testing.assert_allclose(result["shares"]["generative"]["filtered"], [[0.2] * 4] * 2, rtol=1e-6)
    score = {r["world"]: r for r in result["scores"] if r["pass"] == "filtered"}
    np.testing.assert_allclose(score["a"]["held_out_share"], [[0.03] * 4] * 2, rtol=1e-6)  # from c
    assert score["a"]["coverage_pct"] == [0.0] * 4 and score["b"]["coverage_pct"] == [100.0] * 4
    assert score["a"]["eq8_coverage_pct"] == [0.0] * 4
    np.testing.assert_allclose(score["a"]["signed_error_pct"], [[-40.0 / 1.4] * 4] * 2)  # 100 against 140: % of the true total
    # a new season of world b, scored with the shares calibrated on all three: 0.2 covers 30 % off
    new = score_new_seeds(result["shares"], {"generative": {"b": [season(0.3)]}}, ["a", "b"])
    assert [r["coverage_pct"] for r in new] == [[100.0] * 4] * 2
    missed = {**new[1], "coverage_pct": [0.0] * 4, "season_coverage_pct": [[0.0] * 4]}
    assert "| generative | 1 of 2 | 3 of 6 | 1 of 2 |" in "\n".join(new_seeds_table(new[:1] + [missed], "3"))


def test_experiment_calibrates_on_each_season_not_a_worlds_pool():
    from experiments.misfit import analyse

    days = np.arange(3.0, 23.0)  # 20 days
    est = np.full((days.size, 4), 100.0)

    def season(off):
        block = _block(est, np.zeros_like(est), est * (1 + off[:, None]))
        return {"filtered": block, "smoothed": block, "since": days}

    steady = season(np.full(days.size, 0.04))
    bad_days = season(np.where(np.arange(days.size) % 5 == 0, 0.3, 0.0))  # 20 % of its days 30 % off
    # pooled, 90 % of the world's days need 0.02 at most; the second season alone needs 0.15
    result = analyse({"generative": {"a": [steady, bad_days], "b": [season(np.zeros(days.size))]}}, ["a", "b"])
    np.testing.assert_allclose(result["shares"]["generative"]["filtered"], [[0.15] * 4] * 2, rtol=1e-6)
    score = {r["world"]: r for r in result["scores"] if r["pass"] == "filtered"}
    assert score["a"]["season_coverage_pct"] == [[0.0] * 4, [80.0] * 4]  # held out: b's shares, 0
    assert score["b"]["season_coverage_pct"] == [[100.0] * 4]
