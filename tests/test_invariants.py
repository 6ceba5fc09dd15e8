"""Beliefs stay finite, non-negative and normalised on random inputs; zero-likelihood safety."""
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beefilter import ModelParams, Observations, native, replay
from beefilter.filter import predict_days, update
from beefilter.forecast import forecast, predict_ahead
from beefilter.transition import build_chain

prob = st.floats(0.0, 1.0)


@st.composite
def params(draw):
    return ModelParams(egg_cannibalism=draw(st.floats(0, 0.99)), larva_cannibalism=draw(st.floats(0, 0.99)),
                       capped_cannibalism=draw(st.floats(0, 0.99)), egg_emergence=draw(prob),
                       worker_drone_ratio=draw(st.floats(0.01, 100)), early_emergence=draw(st.floats(0, 0.99)),
                       uncertainty=draw(st.floats(0, 0.99)),
                       b_open_given_brood=draw(prob), b_open_given_other=draw(prob), b_noise=draw(prob),
                       b_given_capped=draw(prob), c_capped_given_capped=draw(prob),
                       c_capped_given_other=draw(prob), e_correct=draw(st.floats(0, 0.5)),
                       e_incorrect=draw(st.floats(0, 0.5)), e_given_other=draw(prob),
                       # At most 0.5: a generative prediction keeps its lost mass until the next
                       # observation, and at a day weight 1 - 0.94 that mass falls below float32's
                       # normalisation floor within the 30 days drawn here (a known limit,
                       # beefilter.replay._scan_chunks).
                       open_detection=draw(prob), laying_seen=draw(st.floats(0, 0.5)),
                       false_candidate_rate=draw(st.floats(0, 0.5)), new_cell_empty=draw(prob),
                       nest_share=draw(prob), storage_detection=draw(prob))


@pytest.mark.parametrize("backend", ["xla", pytest.param("native", marks=pytest.mark.skipif(
    not native.available(), reason="no native kernels"))])
@pytest.mark.parametrize("filter", ["paper", "long_run", "generative"])
@settings(max_examples=40, deadline=None)
@given(params(), st.integers(0, 300), st.integers(1, 5), st.data())
def test_replay_beliefs_are_distributions(backend, filter, p, m, n, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    t = np.sort(rng.uniform(0, 30, m))
    obs = Observations.from_arrays(t, rng.integers(0, n, m), rng.integers(0, 3, m), rng.random(m), rng.random(m))
    r = replay(obs, n, p, backend=backend, filter=filter)
    for a in (r.posterior_class_prob, r.daily_class_prob, r.final_state):
        assert np.isfinite(a).all() and (a >= 0).all()
        np.testing.assert_allclose(a.sum(-1), 1.0, atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(params(), st.integers(0, 60))
def test_predict_and_forecast_keep_distributions(p, days):
    b = jnp.asarray(np.random.default_rng(days).dirichlet(np.ones(43), 7), jnp.float32)
    out = predict_ahead(b, days, p)
    np.testing.assert_allclose(np.asarray(out).sum(1), 1.0, atol=1e-5)
    f = forecast(b, 12, p)
    np.testing.assert_allclose(np.asarray(f.class_probs).sum(-1), 1.0, atol=1e-5)


def test_zero_likelihood_keeps_the_prior_and_never_nans():
    prior = jnp.asarray(np.eye(43)[[0, 5]], jnp.float32)
    lik = jnp.zeros((2, 43)).at[1, 5].set(1.0)
    post, log_z, used = update(prior, lik, jnp.array([True, True]), 0.0)
    assert list(np.asarray(used)) == [False, True]
    np.testing.assert_allclose(np.asarray(post), np.asarray(prior))  # row 0: z = 0 -> prior kept
    assert np.isfinite(np.asarray(log_z)).all()


def test_predict_days_per_row_counts():
    chain = build_chain(ModelParams())
    b = jnp.asarray(np.eye(43)[[1, 1, 1]], jnp.float32)
    out = np.asarray(predict_days(b, jnp.array([0, 1, 3]), chain))
    one = np.asarray(predict_days(b[:1], jnp.array([1]), chain))
    np.testing.assert_allclose(out[0], np.eye(43)[1])
    np.testing.assert_allclose(out[1], one[0])
    assert out[2, 4] > 0.9 and out[2, 3] == 0  # three days on: first larval day; egg day 3 left behind


def test_forecast_capping_day_of_a_young_larva():
    from beefilter import states as S
    b = jnp.asarray(np.eye(43)[[S.index("larva_w_d2")]], jnp.float32)
    f = forecast(b, 10, ModelParams())
    assert int(f.capping_day[0]) == 4  # larva day 2 -> capped day 1 after 4 days
    assert int(f.first_capped_day[0]) == 4
