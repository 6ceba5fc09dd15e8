"""The fixed-step filter equals a float64 per-cell loop; its log-likelihood is the sum of logs."""
import jax.numpy as jnp
import numpy as np

from beefilter import ModelParams
from beefilter.fixed_step import filter_fixed_step, filter_fixed_step_into
from beefilter.transition import build_chain
from reference import transition_matrix


def test_fixed_step_matches_per_cell_reference():
    rng = np.random.default_rng(0)
    t_steps, cells = 12, 7
    lik = rng.uniform(0.01, 1.0, (t_steps, cells, 43))
    init = rng.dirichlet(np.ones(43), cells)
    p = ModelParams(egg_emergence=0.2)
    T = transition_matrix(p.to_dict())
    filt, ll = filter_fixed_step(jnp.asarray(init, jnp.float32), build_chain(p), jnp.asarray(lik, jnp.float32))
    last, ll_last = filter_fixed_step(jnp.asarray(init, jnp.float32), build_chain(p), jnp.asarray(lik, jnp.float32),
                                      keep="last")
    for i in range(cells):
        b, total = init[i], 0.0
        for t in range(t_steps):
            b = (b if t == 0 else b @ T) * lik[t, i]
            total += np.log(b.sum())
            b = b / b.sum()
            np.testing.assert_allclose(np.asarray(filt)[t, i], b, atol=1e-5)
        np.testing.assert_allclose(float(ll[i]), total, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(last), np.asarray(filt)[-1], atol=1e-6)
    np.testing.assert_allclose(np.asarray(ll_last), np.asarray(ll), rtol=1e-6)
    # into a reused buffer: the same history, twice over the same (donated, returned) buffer
    buf = jnp.full((t_steps, cells, 43), jnp.nan, jnp.float32)
    for _ in range(2):
        buf, ll_into = filter_fixed_step_into(jnp.asarray(init, jnp.float32), build_chain(p),
                                              jnp.asarray(lik, jnp.float32), buf)
        np.testing.assert_allclose(np.asarray(buf), np.asarray(filt), atol=1e-6)
        np.testing.assert_allclose(np.asarray(ll_into), np.asarray(ll), rtol=1e-6)


def test_state_major_layout_matches_the_reference():
    rng = np.random.default_rng(1)
    t_steps, cells = 9, 11
    lik = rng.uniform(0.01, 1.0, (t_steps, cells, 43))
    lik[3, 2] = 0.0  # an impossible observation: that cell's belief stays all zero, never NaN
    init = rng.dirichlet(np.ones(43), cells)
    p = ModelParams(egg_cannibalism=0.3, worker_drone_ratio=6.0)
    T = transition_matrix(p.to_dict())
    lik_s = jnp.asarray(lik.transpose(0, 2, 1), jnp.float32)
    init_s = jnp.asarray(init.T, jnp.float32)
    filt, ll = filter_fixed_step(init_s, build_chain(p), lik_s, layout="states")
    assert filt.shape == (t_steps, 43, cells)
    for i in range(cells):
        b, total = init[i], 0.0
        for t in range(t_steps):
            b = (b if t == 0 else b @ T) * lik[t, i]
            z = b.sum()
            total += np.log(z) if z > 0 else 0.0
            b = b / z if z > 0 else b
            np.testing.assert_allclose(np.asarray(filt)[t, :, i], b, atol=1e-5)
        np.testing.assert_allclose(float(ll[i]), total, rtol=1e-5)
    assert np.isfinite(np.asarray(filt)).all() and not np.asarray(filt)[4:, :, 2].any()
    last, ll_last = filter_fixed_step(init_s, build_chain(p), lik_s, keep="last", layout="states")
    np.testing.assert_allclose(np.asarray(last), np.asarray(filt)[-1], atol=1e-6)
    buf = jnp.full((t_steps, 43, cells), jnp.nan, jnp.float32)
    buf, ll_into = filter_fixed_step_into(init_s, build_chain(p), lik_s, buf, layout="states")
    np.testing.assert_allclose(np.asarray(buf), np.asarray(filt), atol=1e-6)
    np.testing.assert_allclose(np.asarray(ll_into), np.asarray(ll), rtol=1e-6)
