"""Standard errors of fitted parameters (``beefilter.uncertainty``): the sandwich's algebra
in closed form, its derivatives against float64 finite differences, and its coverage on
data drawn from the model."""
import textwrap

import numpy as np
from float64 import run_in_float64
from test_fit import sample_from_model

from beefilter import ModelParams
from beefilter.fit import FitConfig, fit
from beefilter.uncertainty import _delta, _sandwich


def test_sandwich_is_h_inverse_j_h_inverse():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    h = a @ a.T + 3 * np.eye(3)
    scores = rng.normal(size=(40, 3))
    cov, h_inv = _sandwich(h, scores)
    want_inv = np.linalg.inv(h)
    np.testing.assert_allclose(h_inv, want_inv, rtol=1e-12)
    np.testing.assert_allclose(cov, want_inv @ scores.T @ scores @ want_inv, rtol=1e-12)


def test_undetermined_parameter_is_nan_and_does_not_spread():
    h = np.diag([4.0, 0.0, 2.0])  # the second parameter has no curvature (no gradient at all)
    h[0, 2] = h[2, 0] = 1.0
    scores = np.random.default_rng(1).normal(size=(30, 3))
    scores[:, 1] = 0.0
    cov, _ = _sandwich(h, scores)
    assert np.isnan(cov[1]).all() and np.isnan(cov[:, 1]).all()
    keep = [0, 2]
    inv = np.linalg.inv(h[np.ix_(keep, keep)])
    np.testing.assert_allclose(cov[np.ix_(keep, keep)], inv @ scores[:, keep].T @ scores[:, keep] @ inv)
    # A flat direction shared by two parameters drops one of them, not everything.
    flat = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 5.0]])
    cov, _ = _sandwich(flat, np.random.default_rng(2).normal(size=(30, 3)))
    assert np.isnan(np.diag(cov)).sum() == 1 and np.isfinite(cov[2, 2])


def test_delta_method_keeps_nan_local():
    cov = np.array([[1.0, np.nan, 0.1], [np.nan, np.nan, np.nan], [0.1, np.nan, 2.0]])
    jac = np.diag([2.0, 1.0, 3.0])
    out = _delta(jac, cov)
    assert np.isnan(out[1, 1])
    np.testing.assert_allclose(out[np.ix_([0, 2], [0, 2])], [[4.0, 0.6], [0.6, 18.0]])


CURVATURE_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    from beefilter import ModelParams, Observations
    from beefilter.constrain import from_unconstrained, to_unconstrained
    from beefilter.objectives import unsupervised_terms
    from beefilter.sequences import build_sequences
    from beefilter.uncertainty import curvature
    rng = np.random.default_rng(5)
    m, n = 160, 6
    obs = Observations.from_arrays(np.sort(rng.uniform(0, 12, m)), rng.integers(0, n, m),
                                   rng.choice(3, m, p=[.5, .35, .15]), rng.random(m), rng.random(m))
    seq = build_sequences(obs, n, np.arange(n), np.full(m, -1, np.int8))
    bits = int(seq.days.max()).bit_length()
    base = ModelParams(egg_cannibalism=0.2, egg_emergence=0.1)
    names = ("egg_cannibalism", "egg_emergence", "worker_drone_ratio", "open_detection", "new_cell_empty",
             "nest_share")
    free = to_unconstrained(base, names)
    x0 = jnp.asarray([free[k] for k in names], jnp.float64)
    terms = lambda x: unsupervised_terms(from_unconstrained(dict(zip(names, x)), base), seq, bits)
    hess, scores = curvature(terms, x0)
    h = 1e-5
    eye = np.eye(len(names))
    fd_scores = np.stack([(terms(x0 + h * e) - terms(x0 - h * e)) / (2 * h) for e in eye], axis=1)
    np.testing.assert_allclose(scores, fd_scores, rtol=1e-6, atol=1e-9)
    g = jax.grad(lambda x: jnp.sum(terms(x)))
    fd_hess = np.stack([(g(x0 + h * e) - g(x0 - h * e)) / (2 * h) for e in eye])
    np.testing.assert_allclose(hess, fd_hess, rtol=1e-5, atol=1e-8)
    assert np.abs(hess).max() > 1e-3
    print("ok")
""")


def test_curvature_matches_finite_differences():
    run_in_float64(CURVATURE_SCRIPT)


def test_intervals_cover_the_truth_on_data_from_the_model():
    truth = ModelParams(egg_cannibalism=0.35, egg_emergence=0.15, laying_seen=0.8, open_detection=0.6,
                        new_cell_empty=0.3, nest_share=0.8)
    obs = sample_from_model(truth.to_dict(), 250, 40.0, np.random.default_rng(4))
    names = ("egg_cannibalism", "egg_emergence", "laying_seen", "open_detection", "new_cell_empty", "nest_share")
    cfg = FitConfig(objective="unsupervised", trainable=names, steps=100, patience=15, optimizer="lbfgs",
                    standard_errors=True)
    res = fit([(obs, 250, None)], cfg, progress=False)
    e = res.errors
    assert e.names == names and e.num_sequences > 100
    for name in names:
        got, se, want = e.estimate[name], e.robust[name], float(getattr(truth, name))
        assert 0 < se < 0.25 * want, (name, se)
        assert abs(got - want) < 3.5 * se, (name, got, se)  # fails about 1 time in 2 000 per parameter
        assert 0.5 < se / e.model_based[name] < 2.0, name  # the model is true: both errors agree
