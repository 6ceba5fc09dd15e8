"""Standard errors of fitted parameters (``beefilter.uncertainty``): the sandwich's algebra
in closed form, its derivatives against float64 finite differences, and its coverage on
data drawn from the model."""
import textwrap

import numpy as np
import pytest
from float64 import run_in_float64
from test_fit import sample_from_model

from beefilter import ModelParams
from beefilter.fit import FitConfig, fit
from beefilter.uncertainty import ParameterErrors, _delta, _sandwich, remaining_step


def test_sandwich_is_h_inverse_j_h_inverse():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    h = a @ a.T + 3 * np.eye(3)
    scores = rng.normal(size=(40, 3))
    cov, h_inv = _sandwich(h, scores)
    want_inv = np.linalg.inv(h)
    np.testing.assert_allclose(h_inv, want_inv, rtol=1e-12)
    np.testing.assert_allclose(cov, want_inv @ scores.T @ scores @ want_inv, rtol=1e-12)


def _errors(h, scores, cells=None):
    """ParameterErrors of identity-parametrised ``p0, p1, ...`` from a Hessian and scores."""
    cov, h_inv = _sandwich(h, scores)
    names = tuple(f"p{i}" for i in range(h.shape[0]))
    sd = {n: float(np.sqrt(cov[i, i])) for i, n in enumerate(names)}
    cells = np.column_stack([np.zeros(len(scores), int), np.arange(len(scores))]) if cells is None else cells
    return ParameterErrors(names, dict.fromkeys(names, 0.0), sd, sd, cov, len(scores), scores, h_inv,
                           np.eye(h.shape[0]), cells)


def test_block_sandwich_sums_scores_within_blocks():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    h = a @ a.T + 3 * np.eye(3)
    scores = rng.normal(size=(40, 3))
    e = _errors(h, scores)
    groups = rng.integers(0, 7, 40)
    inv = np.linalg.inv(h)
    summed = np.stack([scores[groups == g].sum(0) for g in np.unique(groups)])
    g = len(summed)
    want = np.sqrt(np.diag(inv @ summed.T @ summed @ inv) * g / (g - 1))
    np.testing.assert_allclose([e.clustered(groups)[n] for n in e.names], want, rtol=1e-12)
    # one sequence per block: the plain sandwich times the small-sample factor
    single = e.clustered(np.arange(40))
    np.testing.assert_allclose([single[n] / e.robust[n] for n in e.names], np.sqrt(40 / 39), rtol=1e-12)
    # every cell seen twice: the plain sandwich halves the variance, blocks of the pairs do not
    twice = _errors(2 * h, np.concatenate([scores, scores]))
    pairs = twice.clustered(np.concatenate([np.arange(40), np.arange(40)]))
    for n in e.names:
        np.testing.assert_allclose(twice.robust[n], e.robust[n] / np.sqrt(2), rtol=1e-12)
        np.testing.assert_allclose(pairs[n], single[n], rtol=1e-12)
    with pytest.raises(ValueError, match="one label per sequence"):
        e.clustered(np.arange(39))


def test_blocks_follow_cell_positions_per_season():
    rng = np.random.default_rng(4)
    h = np.diag([2.0, 0.0])  # the second parameter is undetermined, and stays so
    scores = rng.normal(size=(6, 2))
    scores[:, 1] = 0.0
    cells = np.array([[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]])
    e = _errors(h, scores, cells)
    xy = [np.array([[0.0, 0.0], [5.0, 5.0], [25.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 1.0], [40.0, 0.0]])]
    got = e.blocked(xy, 20.0)  # blocks: {0, 1}, {2} in season 0 and {3, 4}, {5} in season 1
    assert got["p0"] == e.clustered(np.array([0, 0, 1, 2, 2, 3]))["p0"] > 0
    assert got["p0"] != e.clustered(np.arange(6))["p0"]
    assert np.isnan(got["p1"])
    with pytest.raises(ValueError, match="positive"):
        e.blocked(xy, 0.0)
    with pytest.raises(ValueError, match="2 seasons"):
        e.blocked(xy[:1], 20.0)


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


def test_parameter_with_non_finite_curvature_is_undetermined_and_does_not_spread():
    h = np.array([[4.0, np.inf, 1.0], [np.inf, np.nan, np.inf], [1.0, np.inf, 2.0]])
    scores = np.random.default_rng(3).normal(size=(30, 3))
    scores[:5, 1] = np.inf
    cov, _ = _sandwich(h, scores)
    assert np.isnan(cov[1]).all() and np.isnan(cov[:, 1]).all()
    keep = [0, 2]
    inv = np.linalg.inv(h[np.ix_(keep, keep)])
    np.testing.assert_allclose(cov[np.ix_(keep, keep)], inv @ scores[:, keep].T @ scores[:, keep] @ inv)


def test_remaining_step_reaches_a_quadratics_minimum_in_one_step():
    # terms 0.5 (x - y_i)^T A (x - y_i): H = n A, g = n A (x - mean y), so -H^-1 g = mean y - x
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    a = a @ a.T + np.eye(3)
    y = rng.normal(size=(25, 3))
    x = np.array([0.3, -1.0, 2.0])
    scores = (x - y) @ a
    _, h_inv = _sandwich(len(y) * a, scores)
    np.testing.assert_allclose(remaining_step(h_inv, scores.sum(axis=0), np.eye(3)), y.mean(axis=0) - x, rtol=1e-10)
    jac = np.diag([0.5, 2.0, 1.0])  # readable units: the step times each parameter's slope
    np.testing.assert_allclose(remaining_step(h_inv, scores.sum(axis=0), jac), jac @ (y.mean(axis=0) - x), rtol=1e-10)
    # an undetermined parameter has no step, and neither has one that reads it
    h = len(y) * a
    h[1, :] = h[:, 1] = 0.0
    _, h_inv = _sandwich(h, scores)
    jac = np.eye(3)
    jac[2, 1] = 0.1
    step = remaining_step(h_inv, scores.sum(axis=0), jac)
    assert np.isnan(step[1]) and np.isnan(step[2]) and np.isfinite(step[0])


def test_unsettled_names_steps_larger_than_their_error():
    h, scores = np.diag([4.0, 4.0, 4.0]), np.random.default_rng(6).normal(size=(40, 3))
    errors = _errors(h, scores)
    se = errors.robust
    errors = ParameterErrors(**{**errors.__dict__, "remaining": {"p0": 2 * se["p0"], "p1": -0.5 * se["p1"],
                                                                  "p2": float("nan")}})
    assert errors.unsettled() == ("p0",)
    assert errors.unsettled({"p0": 3 * se["p0"], "p1": 0.1 * se["p1"], "p2": 1.0}) == ("p1",)


def test_at_edge_names_unsettled_rates_whose_minimum_is_at_their_range_edge():
    names = ("e_incorrect", "egg_cannibalism", "e_correct", "worker_drone_ratio")
    est = {"e_incorrect": 5e-4, "egg_cannibalism": 0.35, "e_correct": 0.995, "worker_drone_ratio": 3.0}
    se = dict.fromkeys(names, 1e-5)
    left = {"e_incorrect": -5e-4, "egg_cannibalism": -0.02, "e_correct": 0.004, "worker_drone_ratio": -2.0}
    h = np.eye(4)
    base = _errors(h, np.zeros((3, 4)))
    errors = ParameterErrors(names, est, se, se, base.covariance, 3, base.scores, base.bread, base.jacobian,
                             base.sequence_cells, left)
    assert errors.unsettled() == names
    # toward 0 by all the way, toward 1 by most of it, toward 0 by most of the way from 3
    assert errors.at_edge() == ("e_incorrect", "e_correct", "worker_drone_ratio")
    left["e_incorrect"] = 2e-4  # away from its edge: unsettled, not at it
    left["e_correct"] = 0.001  # a fifth of the way
    assert errors.at_edge() == ("worker_drone_ratio",)
    assert errors.at_edge(dict.fromkeys(names, 10.0)) == ()  # settled within errors this wide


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
    terms_jit = jax.jit(terms)  # the differences evaluated compiled, not op by op
    fd_scores = np.stack([(terms_jit(x0 + h * e) - terms_jit(x0 - h * e)) / (2 * h) for e in eye], axis=1)
    np.testing.assert_allclose(scores, fd_scores, rtol=1e-6, atol=1e-9)
    g = jax.jit(jax.grad(lambda x: jnp.sum(terms(x))))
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
    # blocks smaller than the cell spacing hold one training cell each: the cell sandwich again
    xy = np.column_stack([10.0 * np.arange(250), np.zeros(250)])
    alone = e.blocked([xy], 1.0)
    g = e.num_sequences
    for name in names:
        np.testing.assert_allclose(alone[name], e.robust[name] * np.sqrt(g / (g - 1)), rtol=1e-9)
    assert set(e.sequence_cells[:, 1]) <= set(range(250)) and len(set(e.sequence_cells[:, 1])) == len(e.scores)
