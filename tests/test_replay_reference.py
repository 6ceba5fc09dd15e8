"""Both replays, the batched scan and the compiled one, equal the one-event-at-a-time reference
on random streams."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beefilter import native

from beefilter import Gates, ModelParams, Observations, replay
from beefilter import states as S
from beefilter.model import get_model
from beefilter.params import PAPER_GATES
from reference import reference_replay


@st.composite
def streams(draw):
    num_cells = draw(st.integers(1, 6))
    m = draw(st.integers(0, 40))
    # gaps: zero (same time), fractions of a day, whole days and long jumps
    # (under 0.05 d: one scan's images, where a B or C row can be an echo, beefilter.echo)
    gap = st.one_of(st.just(0.0), st.floats(0.0, 0.06), st.floats(0.0, 0.99), st.integers(1, 3).map(float),
                    st.floats(3.0, 25.0))
    gaps = draw(st.lists(gap, min_size=m, max_size=m))
    t = draw(st.floats(0, 5)) + np.cumsum(gaps) if m else np.zeros(0)
    cell = draw(st.lists(st.integers(0, num_cells - 1), min_size=m, max_size=m))
    sensor = draw(st.lists(st.integers(0, 2), min_size=m, max_size=m))
    score = draw(st.lists(st.one_of(st.floats(0, 1), st.sampled_from([0.0, 0.5, 0.8, 0.95, 1.0])),
                          min_size=m, max_size=m))
    conf = draw(st.lists(st.floats(0, 1), min_size=m, max_size=m))
    return num_cells, Observations.from_arrays(t, cell, sensor, score, conf)


BACKENDS = ["xla", pytest.param("native", marks=pytest.mark.skipif(
    not native.available(), reason=f"no native kernels: {native.unavailable_reason()}"))]


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=60, deadline=None)
@given(streams(), st.sampled_from([None, 2, 7]), st.sampled_from([1, 3]), st.sampled_from([Gates(), PAPER_GATES]),
       st.sampled_from(["paper", "long_run"]))
def test_replay_matches_reference(backend, stream, chunk, segments, gates, model):
    num_cells, obs = stream
    params = ModelParams()
    result = replay(obs, num_cells, params, gates=gates, chunk_size=chunk, backend=backend, segments=segments,
                    filter=model)
    posts, daily, final = reference_replay(params.to_dict(), num_cells, obs.t, obs.cell, obs.sensor,
                                           obs.score, obs.position_confidence, result.daily_t,
                                           c_if_capped=gates.c_if_capped, long_run=model == "long_run")
    np.testing.assert_allclose(result.posterior_class_prob, posts, atol=1e-5)
    np.testing.assert_allclose(result.daily_class_prob, daily, atol=1e-5)
    np.testing.assert_allclose(result.final_state, final, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=40, deadline=None)
@given(streams(), st.sampled_from([None, 3]), st.sampled_from([0.0, 0.4]), st.sampled_from([0.0, 0.3]),
       st.sampled_from([0.0, 0.6]), st.sampled_from([1, 3]))
def test_generative_replay_matches_reference(backend, stream, chunk, backfill, capping, echo, segments):
    """The generative model's filter (beefilter.generative) against its own per-cell reference,
    log normalisers included, with and without back-filling, capping of honey and of back-filled
    nectar, and echoes within a
    scan (``scan_echo``), the compiled replay in one piece of the stream or three."""
    num_cells, obs = stream
    params = ModelParams(egg_cannibalism=0.3, egg_emergence=0.1, early_emergence=0.2, open_detection=0.6, laying_seen=0.5,
                         false_candidate_rate=0.02, nest_share=0.7, storage_detection=0.85, backfill_share=backfill,
                         honey_capping=capping, backfill_capping=0.5 * capping, scan_echo=echo)
    result = replay(obs, num_cells, params, chunk_size=chunk, filter="generative", backend=backend,
                    segments=segments)
    posts, daily, final, log_z = reference_replay(params.to_dict(), num_cells, obs.t, obs.cell, obs.sensor,
                                                  obs.score, obs.position_confidence, result.daily_t,
                                                  generative=True)
    np.testing.assert_allclose(result.posterior_class_prob, posts, atol=1e-5)
    np.testing.assert_allclose(result.daily_class_prob, daily, atol=1e-5)
    np.testing.assert_allclose(result.final_state, final, atol=1e-5)
    np.testing.assert_allclose(result.log_normalizer, log_z, rtol=1e-4, atol=1e-4)
    assert result.integrated.all()


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=30, deadline=None)
@given(streams(), st.sampled_from(["paper", "generative"]), st.integers(0, 2**31 - 1))
def test_replay_with_first_beliefs_per_cell_matches_reference(backend, stream, model, seed):
    """``first``: each cell starts from its own row of a table (``premap.FirstBeliefs``)."""
    from beefilter.premap import FirstBeliefs

    num_cells, obs = stream
    rng = np.random.default_rng(seed)
    storage = model == "generative"
    table = rng.dirichlet(np.full(46 if storage else 43, 0.3), size=3).astype(np.float32)
    table = np.pad(table, ((0, 0), (0, 46 - table.shape[1])))
    first = FirstBeliefs(table, rng.integers(0, 3, num_cells).astype(np.int32))
    params = (ModelParams(open_detection=0.7, honey_capping=0.2, backfill_share=0.3, backfill_capping=0.4) if storage
              else ModelParams())
    result = replay(obs, num_cells, params, filter=model, backend=backend, first=first)
    out = reference_replay(params.to_dict(), num_cells, obs.t, obs.cell, obs.sensor, obs.score,
                           obs.position_confidence, result.daily_t, generative=storage, first=first)
    # float32 against float64: a Dirichlet(0.3) first belief carried over a 13-day gap (days
    # without weight, the robot down) drifts by 1.07e-5 in both backends alike
    np.testing.assert_allclose(result.posterior_class_prob, out[0], atol=2e-5)
    np.testing.assert_allclose(result.daily_class_prob, out[1], atol=2e-5)
    np.testing.assert_allclose(result.final_state, out[2], atol=2e-5)


def test_generative_replay_and_objective_agree_on_a_season():
    """Two implementations of the generative likelihood: the replay's waves (path-form days,
    snapshots in between) and the fitting objective's padded sequences (binary matrix powers)."""
    from beefilter.objectives import filter_sequences
    from beefilter.sequences import build_sequences
    from beefilter.simulate import SeasonConfig, simulate_season

    season, _ = simulate_season(SeasonConfig(days=6.0, full_scans=12), seed=3)
    obs, n = season.observations, season.num_cells
    params = ModelParams(egg_cannibalism=0.3, open_detection=0.7, nest_share=0.6, storage_detection=0.8,
                         backfill_share=0.1, honey_capping=0.1, backfill_capping=0.2)
    total = replay(obs, n, params, filter="generative").log_normalizer.astype(np.float64).sum()
    seq = build_sequences(obs, n, np.arange(n), np.full(len(obs), -1, np.int8))
    cls, log_z = filter_sequences(params, seq, max(1, int(seq.days.max()).bit_length()), model="generative")
    assert total < 0
    np.testing.assert_allclose(total, np.asarray(log_z, np.float64).sum(), rtol=1e-5)


def test_a_storage_cell_whose_detections_stop_is_capped_honey():
    """Seen open as *other* for a week, then three misses a day for two weeks with C now and then
    positive: capped honey explains the misses (never detected, C as on any cell not capped
    brood) far better than open storage missed 42 times or capped brood that never emerges."""
    days_open, days_capped = 7, 14
    t = np.concatenate([np.arange(days_open * 3) / 3.0, days_open + np.arange(days_capped * 3) / 3.0]) + 0.1
    sensor = np.r_[np.zeros(days_open * 3, int), np.ones(days_capped * 3, int)]
    score = np.full(len(t), 0.2, np.float32)
    score[days_open * 3::7] = 0.9  # C positive on one row in seven
    obs = Observations.from_arrays(t, np.zeros(len(t), int), sensor, score, np.ones(len(t), np.float32))
    base = get_model("generative").default_params()
    results = {h: replay(obs, 1, base.replace(honey_capping=h), filter="generative") for h in (0.0, 0.1)}
    log_lik = {h: float(r.log_normalizer.astype(np.float64).sum()) for h, r in results.items()}
    assert log_lik[0.1] > log_lik[0.0] + 10
    assert results[0.1].final_state[0, S.OTHER] > 0.99  # capped honey is *other* to every sensor


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_backfilled_cell_whose_detections_stop_is_capped_nectar(backend):
    """Capped brood for six days, then emerged and seen open for six, then only misses for two
    weeks: with back-filled nectar capped at its own rate (``backfill_capping``), the misses are a
    back-filled cell capped, far likelier than brood laid unseen and capped, which the model is
    left with where that rate is 0 (the comb's open storage never caps it)."""
    brood, empty, capped = (np.arange(d * 3) / 3.0 for d in (6, 6, 14))
    t = np.concatenate([brood, 6 + empty, 12 + capped]) + 0.1
    sensor = np.r_[np.ones(len(brood), int), np.zeros(len(empty), int), np.ones(len(capped), int)]
    score = np.r_[np.full(len(brood), 0.9), np.full(len(empty) + len(capped), 0.2)].astype(np.float32)
    obs = Observations.from_arrays(t, np.zeros(len(t), int), sensor, score, np.ones(len(t), np.float32))
    base = get_model("generative").default_params().replace(backfill_share=0.3)
    results = {f: replay(obs, 1, base.replace(backfill_capping=f), filter="generative", backend=backend)
               for f in (0.0, 0.15)}
    log_lik = {f: float(r.log_normalizer.astype(np.float64).sum()) for f, r in results.items()}
    assert log_lik[0.15] > log_lik[0.0] + 20
    assert results[0.0].final_state[0, S.OTHER] < 0.95  # brood laid unseen keeps its mass
    assert results[0.15].final_state[0, S.OTHER] > 0.999


def test_every_model_speaks_the_kernels_shapes():
    """Each model's first belief, storage lanes, day step and rows have the shapes every kernel
    reads; the compiled replay refuses a model that does not (it would read past its tables)."""
    import dataclasses

    import jax.numpy as jnp

    from beefilter.model import MODELS, LongRunModel
    from beefilter.transition import build_chain, transition_matrix

    for model in MODELS.values():
        params = model.default_params()
        start, store = model.first(params, transition_matrix(build_chain(params)))
        assert start.shape == (S.NUM_STATES,) and store.shape == (3,), model.name
        assert model.storage_step(params, jnp.float32).shape == (3, 3)
        nest, storage = model.rows(params, jnp.asarray([0, 1, 2]), jnp.full(3, 0.7), jnp.ones(3), Gates(),
                                   jnp.float32)
        assert nest.shape == (3, S.NUM_STATES) and storage.shape == (3, 3), model.name
    if not native.available():
        return
    from beefilter.native.replay import model_tables

    @dataclasses.dataclass(frozen=True)
    class OneLane(LongRunModel):
        name = "one_lane"

        def first(self, params, matrix):
            return super().first(params, matrix)[0], jnp.zeros((), matrix.dtype)

    with pytest.raises(ValueError, match="storage_start"):
        model_tables(ModelParams(), Gates(), OneLane())
