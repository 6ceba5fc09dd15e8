"""The compiled fixed-step kernel (beefilter.native) against the pure-JAX scan and a float64
per-cell loop: filtered beliefs, log-likelihoods and gradients, on random inputs."""
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beefilter import ModelParams, native
from beefilter.fixed_step import filter_fixed_step, filter_fixed_step_into
from beefilter.transition import PREDECESSOR, Chain, build_chain

K = 43
needs_native = pytest.mark.skipif(not native.available(), reason=f"no native kernel: {native.unavailable_reason()}")


def test_the_kernel_builds_wherever_a_compiler_exists():
    if os.environ.get("BEEFILTER_NATIVE") == "0" or not (os.environ.get("CXX") or shutil.which("c++")):
        pytest.skip("no C++ compiler, or disabled")
    assert native.available(), native.unavailable_reason()


def dense(chain) -> np.ndarray:
    """float64 T[i, j] = p(j | i) straight from the chain's three vectors."""
    adv, oth, ent = (np.asarray(x, np.float64) for x in chain)
    T = np.zeros((K, K))
    for j in range(K):
        T[PREDECESSOR[j], j] += adv[PREDECESSOR[j]] * ent[j]
    T[:, 0] += oth
    return T


def reference(init, chain, lik):
    """float64, one cell and one day at a time: history (T, B, 43) and log-likelihoods (B,)."""
    T = dense(chain)
    hist, ll = np.zeros(lik.shape), np.zeros(lik.shape[1])
    for i in range(lik.shape[1]):
        b = init[i]
        for t in range(lik.shape[0]):
            j = (b if t == 0 else b @ T) * lik[t, i]
            z = j.sum()
            b = j / z if z > 0 else j
            ll[i] += np.log(z) if z > 0 else 0.0
            hist[t, i] = b
    return hist, ll


def random_problem(rng, steps, cells, tiny=True):
    # bounded away from zero where not exactly zero: float32 flushes what float64 keeps
    lik = rng.uniform(0.02, 1.0, (steps, cells, K)) * (rng.random((steps, cells, K)) < 0.9)
    lik[:, rng.random(cells) < 0.1] *= rng.random() < 0.5  # some cells see impossible rows
    if steps > 1:
        lik[rng.integers(steps), rng.integers(cells)] = 0.0
        lik[rng.integers(steps), rng.integers(cells)] *= 1e-20 if tiny else 1.0  # tiny normalisers
    init = rng.dirichlet(np.ones(K), cells)
    p = ModelParams(egg_cannibalism=rng.uniform(0.01, 0.6), larva_cannibalism=rng.uniform(0.0, 0.3),
                    egg_emergence=rng.uniform(0.01, 0.5), worker_drone_ratio=rng.uniform(2.0, 30.0))
    return init, build_chain(p), lik


@needs_native
@settings(max_examples=25, deadline=None)
@given(st.integers(1, 40), st.integers(1, 200), st.integers(0, 2**31 - 1))
def test_native_filter_matches_the_float64_loop(steps, cells, seed):
    init, chain, lik = random_problem(np.random.default_rng(seed), steps, cells)
    i32, l32 = jnp.asarray(init, jnp.float32), jnp.asarray(lik, jnp.float32)
    hist, ll = filter_fixed_step(i32, chain, l32, backend="native")
    last, ll_last = filter_fixed_step(i32, chain, l32, keep="last", backend="native")
    ref_hist, ref_ll = reference(init, chain, lik)
    hist = np.asarray(hist)
    assert np.isfinite(hist).all() and (hist >= 0).all()
    sums = hist.sum(-1)
    assert np.all((np.abs(sums - 1) < 1e-5) | (sums == 0))
    np.testing.assert_allclose(hist, ref_hist, atol=2e-5)
    np.testing.assert_allclose(np.asarray(ll), ref_ll, rtol=2e-5, atol=2e-4)
    np.testing.assert_array_equal(np.asarray(last), hist[-1])
    np.testing.assert_array_equal(np.asarray(ll_last), np.asarray(ll))
    xla_hist, xla_ll = filter_fixed_step(i32, chain, l32, backend="xla")
    np.testing.assert_allclose(hist, np.asarray(xla_hist), atol=2e-6)
    buf = jnp.full(lik.shape, jnp.nan, jnp.float32)
    for _ in range(2):  # the donated buffer, written twice
        buf, ll_into = filter_fixed_step_into(i32, chain, l32, buf, backend="native")
        np.testing.assert_array_equal(np.asarray(buf), hist)


def _loss(backend, weights, keep):
    def f(init, chain, lik):
        out, ll = filter_fixed_step(init, chain, lik, keep=keep, backend=backend)
        return jnp.sum(ll) + jnp.sum(out * weights)
    return f


@needs_native
@settings(max_examples=10, deadline=None)
@given(st.integers(1, 25), st.integers(1, 60), st.sampled_from(["all", "last"]), st.integers(0, 2**31 - 1))
def test_native_gradient_matches_autodiff_of_the_scan(steps, cells, keep, seed):
    rng = np.random.default_rng(seed)
    # no tiny normalisers here: autodiff of the scan's b / z overflows on z ** 2 below ~1e-19
    init, chain, lik = random_problem(rng, steps, cells, tiny=False)
    chain = chain._replace(entry_weight=chain.entry_weight.at[0].set(0.25))  # every entry used
    args = (jnp.asarray(init, jnp.float32), chain, jnp.asarray(lik, jnp.float32))
    weights = jnp.asarray(rng.normal(size=(steps, cells, K) if keep == "all" else (cells, K)), jnp.float32)
    got = jax.jit(jax.grad(_loss("native", weights, keep), argnums=(0, 1, 2)))(*args)
    want = jax.grad(_loss("xla", weights, keep), argnums=(0, 1, 2))(*args)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=2e-3, atol=2e-3 * (1 + np.abs(w).max()))
    # only the chain differentiated: no (T, B, 43) cotangent computed, the same chain gradient
    only_chain = jax.grad(lambda c: _loss("native", weights, keep)(args[0], c, args[2]))(chain)
    for g, w in zip(only_chain, got[1]):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-6, atol=1e-6)


@needs_native
def test_native_chain_gradient_matches_float64_finite_differences():
    rng = np.random.default_rng(7)
    init, chain, lik = random_problem(rng, 15, 40)
    lik = 0.05 + lik  # away from zero normalisers, where the loss has kinks
    vecs = [np.asarray(x, np.float64) for x in chain]

    def loss64(v):
        return reference(init, Chain(*v), lik)[1].sum()

    grad = jax.grad(lambda c: jnp.sum(filter_fixed_step(jnp.asarray(init, jnp.float32), c,
                                                        jnp.asarray(lik, jnp.float32), keep="last",
                                                        backend="native")[1]))(chain)
    h = 1e-6
    for which in range(3):
        for state in (0, 1, 3, 8, 15, 27, 42):
            up = [v.copy() for v in vecs]
            dn = [v.copy() for v in vecs]
            up[which][state] += h
            dn[which][state] -= h
            fd = (loss64(up) - loss64(dn)) / (2 * h)
            assert abs(float(grad[which][state]) - fd) <= 1e-3 * (1 + abs(fd)), (which, state)


@needs_native
def test_subnormals_are_treated_alike_on_every_thread_count():
    rng = np.random.default_rng(5)
    init = np.zeros((9000, K), np.float32)
    init[:, 0] = 1.0  # certain of *other*, which stays *other* with egg emergence 0
    lik = rng.uniform(0.5, 1.0, (6, 9000, K)).astype(np.float32)
    lik[3, ::7] = 1e-39  # subnormal in float32
    chain = build_chain(ModelParams(egg_emergence=0.0))
    xla = filter_fixed_step(jnp.asarray(init), chain, jnp.asarray(lik), backend="xla")
    one = filter_fixed_step(jnp.asarray(init[:1]), chain, jnp.asarray(lik[:, :1]), backend="native")
    many = filter_fixed_step(jnp.asarray(init), chain, jnp.asarray(lik), backend="native")  # > 1 thread
    np.testing.assert_allclose(np.asarray(many[1]), np.asarray(xla[1]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(many[0]), np.asarray(xla[0]))
    np.testing.assert_array_equal(np.asarray(one[0]), np.asarray(many[0])[:, :1])


@needs_native
def test_native_filter_under_vmap_and_auto_backend():
    rng = np.random.default_rng(3)
    init, chain, lik = random_problem(rng, 6, 30)
    i32, l32 = jnp.asarray(init, jnp.float32), jnp.asarray(lik, jnp.float32)
    chains = jax.tree.map(lambda a: jnp.stack([a, a * 0.9]), chain)  # two parameter sets at once
    out = jax.vmap(lambda c: filter_fixed_step(i32, c, l32, backend="native")[1])(chains)
    for k in range(2):
        one = filter_fixed_step(i32, jax.tree.map(lambda a: a[k], chains), l32, backend="xla")[1]
        np.testing.assert_allclose(np.asarray(out[k]), np.asarray(one), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="cells layout in float32"):
        filter_fixed_step(i32.T, chain, jnp.swapaxes(l32, 1, 2), layout="states", backend="native")
    with pytest.raises(ValueError, match="T >= 1"):
        filter_fixed_step(i32, chain, l32[:0], backend="native")
    with pytest.raises(ValueError, match="expected"):
        filter_fixed_step_into(i32, chain, l32, jnp.zeros((2, 30, 43), jnp.float32), backend="native")
