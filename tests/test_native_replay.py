"""The compiled replay (beefilter.native.replay) against the jitted scan on streams large enough
to split over the cores, in pieces, for both filters; per-cell equality with the reference is
tests/test_replay_reference.py."""
import numpy as np
import pytest

from beefilter import ModelParams, Observations, native, replay
from beefilter.simulate import SeasonConfig, simulate_season

pytestmark = pytest.mark.skipif(not native.available(), reason=f"no native kernels: {native.unavailable_reason()}")

FIELDS = ("posterior_class_prob", "integrated", "log_normalizer", "daily_t", "daily_class_prob", "daily_observed",
          "final_state", "final_clock")


def random_stream(cells: int, per_cell: int, days: float, seed: int) -> Observations:
    rng = np.random.default_rng(seed)
    m = cells * per_cell
    t = np.sort(rng.uniform(0, days, m))
    t[m // 2: m // 2 + 50] = t[m // 2]  # many events at one time
    score = rng.choice([0.0, 0.3, 0.5, 0.8, 0.95, 1.0], m)
    return Observations.from_arrays(t, rng.integers(0, cells - 7, m), rng.choice(3, m, p=[0.5, 0.44, 0.06]),
                                    score, rng.random(m))  # the last 7 cells are never observed


def assert_same(a, b, atol=1e-5, rtol=1e-5):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and x.dtype == y.dtype, f
        if f == "integrated":  # a gate read off a near-tie could flip: allow a handful
            assert (x != y).mean() < 1e-4, f
        else:
            np.testing.assert_allclose(x, y, atol=atol, rtol=rtol, equal_nan=True, err_msg=f)


@pytest.mark.parametrize("filter", ["paper", "generative"])
def test_native_replay_matches_the_scan_across_threads_and_pieces(filter):
    obs = random_stream(9000, 6, 12.0, seed=4)
    params = ModelParams(egg_cannibalism=0.2, open_detection=0.7)
    xla = replay(obs, 9000, params, filter=filter, backend="xla")
    done = []
    nat = replay(obs, 9000, params, filter=filter, backend="native", segments=5, progress=done.append)
    assert done == pytest.approx([0.2, 0.4, 0.6, 0.8, 1.0])
    # The generative filter's sub-stochastic predictions drift in float32 over long sequences:
    # on one cell here the scan is 2.7e-5 from a float64 replay, the compiled one 1e-7.
    assert_same(nat, xla, *((1e-4, 1e-4) if filter == "generative" else (1e-5, 1e-5)))
    assert not nat.observed[-7:].any() and np.isnan(nat.final_clock[-7:]).all()
    np.testing.assert_array_equal(nat.final_state[-7:], np.float32(1.0 / 43))


def test_native_replay_of_a_simulated_season_with_given_days():
    season, _ = simulate_season(SeasonConfig(days=8.0, full_scans=16), seed=2)
    obs, n = season.observations, season.num_cells
    days = np.array([0.5, 2.0, 2.25, 7.0, 30.0])  # between scans, on the last day and after the season
    assert_same(replay(obs, n, days=days, backend="native"), replay(obs, n, days=days, backend="xla"))
    assert_same(replay(obs, n, days=None, backend="native"), replay(obs, n, days=None, backend="xla"))


def test_interrupting_a_native_replay_between_pieces():
    obs = random_stream(200, 10, 5.0, seed=1)

    def stop(fraction):
        if fraction >= 0.5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        replay(obs, 200, backend="native", segments=4, progress=stop)


def test_empty_stream_and_bad_backend():
    empty = Observations.from_arrays(np.zeros(0), np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    r = replay(empty, 3, backend="native")
    assert r.posterior_class_prob.shape == (0, 4) and r.daily_class_prob.shape == (0, 3, 4)
    np.testing.assert_array_equal(r.final_state, np.float32(1.0 / 43))
    with pytest.raises(ValueError, match="backend"):
        replay(empty, 3, backend="gpu")


def test_model_tables_are_kept_on_disk_for_the_next_run(tmp_path, monkeypatch):
    # beefilter.beefilter.tables_cache: a second build at the same parameters reads the file the first
    # wrote, the same arrays; other parameters, the cache off, or a model outside MODELS build anew
    import dataclasses

    from beefilter.model import MODELS
    from beefilter.native import replay as native_replay
    from beefilter.params import Gates

    monkeypatch.setenv("BEEFILTER_CACHE", str(tmp_path))
    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "1")
    model, gates = MODELS["generative"], Gates()
    params = model.default_params().replace(scan_echo=0.2, backfill_share=0.1)
    built = native_replay.model_tables(params, gates, model)
    assert len(list((tmp_path / "tables").glob("*.npz"))) == 1
    calls = []
    real = native_replay._model_arrays_jit
    monkeypatch.setattr(native_replay, "_model_arrays_jit", lambda *a, **k: calls.append(1) or real(*a, **k))
    kept = native_replay.model_tables(params, gates, model)
    assert not calls and kept.keys() == built.keys() and kept["backfill"] == built["backfill"]
    for k, v in built.items():
        if isinstance(v, np.ndarray):
            assert kept[k].dtype == v.dtype and kept[k].flags.c_contiguous
            np.testing.assert_array_equal(kept[k], v, err_msg=k)
        else:
            assert kept[k] == v, k
    paper = native_replay.model_tables(ModelParams(), gates, MODELS["paper"])  # storage_rows None
    assert paper["storage_rows"] is None and native_replay.model_tables(ModelParams(), gates, MODELS["paper"])["storage_rows"] is None
    native_replay.model_tables(params.replace(scan_echo=0.3), gates, model)
    assert len(calls) == 2
    native_replay.model_tables(params, gates, dataclasses.replace(model))  # equal, but not MODELS' own
    assert len(calls) == 3
    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "0")
    native_replay.model_tables(params, gates, model)
    assert len(calls) == 4
    # the chain of a newly mapped cell's belief (beefilter.premap) is kept the same way
    from beefilter import premap

    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "1")
    fresh = premap._chain(model, params)
    chains = []
    real_chain = premap._matrix_and_prior_jit
    monkeypatch.setattr(premap, "_matrix_and_prior_jit", lambda *a: chains.append(1) or real_chain(*a))
    for got, want in zip(premap._chain(model, params), fresh):
        np.testing.assert_array_equal(got, want)
    assert not chains
    premap._chain(model, params.replace(egg_cannibalism=0.2))
    assert chains == [1]
    # and a replay through the kept tables is the one through fresh ones
    obs = random_stream(50, 20, 5.0, 1)
    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "1")
    a = replay(obs, 50, params, filter="generative", backend="native")
    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "0")
    assert_same(a, replay(obs, 50, params, filter="generative", backend="native"), atol=0, rtol=0)
