"""Bands with the rates' uncertainty (beefilter.bands): closed forms and the command line."""
import numpy as np
import pytest

from beefilter import ModelParams
from beefilter.bands import RATE_RANGES, parameter_sets, rate_bands, total_sd
from beefilter.cli import main
from beefilter.season import read_beliefs


def test_parameter_sets_fill_each_stratum_once():
    base = ModelParams(b_noise=0.3)
    sets = parameter_sets(base, 8, seed=2)
    assert len(sets) == 8
    for name, (lo, hi) in RATE_RANGES.items():
        values = np.array([getattr(p, name) for p in sets])
        assert ((values >= lo) & (values <= hi)).all()
        strata = np.floor((values - lo) / (hi - lo) * 8).astype(int)  # a Latin hypercube: one per stratum
        assert sorted(strata) == list(range(8))
    assert all(p.storage_detection == p.open_detection and p.b_noise == 0.3 for p in sets)
    with pytest.raises(ValueError, match="at least 2"):
        parameter_sets(base, 1)
    with pytest.raises(ValueError, match="unknown"):
        parameter_sets(base, 4, ranges={"queen_mood": (0.0, 1.0)})


def test_total_variance_in_closed_form():
    own = np.array([[3.0, 4.0, 0.0, 1.0]])
    sets = np.array([[[10.0, 0.0, 5.0, 1.0]], [[18.0, 0.0, 5.0, 1.0]], [[14.0, 0.0, 5.0, 1.0]]])
    # between-set variances (ddof 1): 16, 0, 0, 0
    np.testing.assert_allclose(total_sd(own, sets), [[5.0, 4.0, 0.0, 1.0]])


def test_rate_bands_of_totals_linear_in_a_rate():
    own = np.full((2, 4), 1.0)
    seen = []

    def totals_of(p):
        seen.append(p.egg_emergence)
        return np.full((2, 4), 100.0 * p.egg_emergence)

    calls = []
    sd = rate_bands(totals_of, ModelParams(), own, num_sets=5, seed=1, progress=calls.append)
    want = np.sqrt(1.0 + np.var(100.0 * np.array(seen), ddof=1))
    np.testing.assert_allclose(sd, want)
    assert calls == [1] * 5


def test_replay_writes_rate_bands(tmp_path):
    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    for extra in ([], ["--smooth"]):
        b = tmp_path / f"b{len(extra)}.h5"
        assert main(["replay", str(s), "-o", str(b), "--rate-bands", "3", "-q", "--no-fit", *extra]) == 0
        beliefs = read_beliefs(b)
        assert beliefs.counts_std_rates.shape == beliefs.counts_std.shape
        assert (beliefs.counts_std_rates >= beliefs.counts_std - 1e-9).all()
        assert (beliefs.counts_std_rates[2:, 1:] > beliefs.counts_std[2:, 1:]).any()
        if extra:
            sm = beliefs.smoothed
            assert (sm["daily_counts_std_rates"] >= sm["daily_counts_std"] - 1e-9).all()
    plain = tmp_path / "plain.h5"
    assert main(["replay", str(s), "-o", str(plain), "-q", "--no-fit"]) == 0
    assert read_beliefs(plain).counts_std_rates is None
    assert main(["report", str(tmp_path / "b0.h5"), "-o", str(tmp_path / "r")]) == 0
    assert "the rates" in (tmp_path / "r" / "summary.txt").read_text()


def test_band_coverage_by_hand():
    from experiments.bands import coverage

    days = np.array([2.0, 3.0, 4.0])
    est = np.array([[0.0, 10, 10, 10], [0.0, 10, 10, 10], [0.0, 10, 10, 10]])
    sd = np.full((3, 4), 1.0)
    true = np.array([[0.0, 99, 99, 99], [0.0, 11, 13, 10], [0.0, 12, 10, 7]])  # day 2 not scored
    np.testing.assert_allclose(coverage(days, est, sd, days, true), [100, 100, 50, 50])


def test_fit_ranges_from_standard_errors():
    from beefilter.bands import fit_ranges

    est = ModelParams(egg_cannibalism=0.3, worker_drone_ratio=10.0, open_detection=0.99)
    got = fit_ranges(est, {"egg_cannibalism": 0.05, "worker_drone_ratio": 2.0, "open_detection": 0.1,
                           "laying_seen": None, "nest_share": float("nan"), "b_noise": 0.0})
    assert set(got) == {"egg_cannibalism", "worker_drone_ratio", "open_detection"}
    np.testing.assert_allclose(got["egg_cannibalism"], (0.2, 0.4))
    np.testing.assert_allclose(got["worker_drone_ratio"], (6.0, 14.0))
    assert got["open_detection"][0] == pytest.approx(0.79) and got["open_detection"][1] < 1.0  # clipped inside
    with pytest.raises(ValueError, match="unknown"):
        fit_ranges(est, {"queen_mood": 0.1})
    # a fit's ranges spread its own parameters only: storage keeps its own value
    sets = parameter_sets(est, 4, ranges=got)
    assert all(p.storage_detection == est.storage_detection for p in sets)


def test_replay_reads_a_fits_standard_errors(tmp_path):
    import json

    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    p = tmp_path / "p.json"
    assert main(["params", "-o", str(p)]) == 0
    doc = json.loads(p.read_text())
    doc["fit"] = {"standard_errors": {"egg_emergence": 1e-7}}  # a fit that pins its one rate
    p.write_text(json.dumps(doc))
    b = tmp_path / "b.h5"
    assert main(["replay", str(s), "-o", str(b), "--params", str(p), "--rate-bands", "3", "-q"]) == 0
    beliefs = read_beliefs(b)
    np.testing.assert_allclose(beliefs.counts_std_rates, beliefs.counts_std, rtol=1e-3, atol=1e-3)
