"""The Newton polish: its Hessian against closed forms, its steps on quadratics, flat
directions and non-convex functions, and its use in ``fit`` (the standard errors it shares)."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_fit import sample_from_model

from beefilter import ModelParams
from beefilter.fit import FitConfig, fit, split_cells
from beefilter.newton import Derivatives, hessian_fn, newton_direction, newton_polish
from beefilter.sequences import build_sequences
from beefilter.uncertainty import standard_errors


def test_hessian_matches_the_closed_form_whatever_the_chunk():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(7, 7))
    a, c, x = m @ m.T, rng.normal(size=7), rng.normal(size=7)

    def f(y):
        return 0.5 * y @ jnp.asarray(a, y.dtype) @ y + jnp.sum(jnp.exp(jnp.asarray(c, y.dtype) * y))

    want = a + np.diag(c**2 * np.exp(c * x))
    for chunk in (1, 3, 5, 7, 10):  # 3 and 5 pad the last pass; 10 is wider than the parameters
        got = hessian_fn(f, chunk)(jnp.asarray(x, jnp.float32))
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_value_gradient_and_hessian_come_from_one_program_and_never_go_stale():
    """The gradient is the first Hessian pass's primal; its products are reused only at the
    very point (and data) they were computed at."""
    rng = np.random.default_rng(3)
    c = jnp.asarray(rng.normal(size=(40, 5)), jnp.float32)

    def f(y, c):
        return jnp.sum(jnp.log1p(jnp.exp(c @ y))) + 0.1 * jnp.sum(y**4)

    d = Derivatives(f, chunk=2)
    x0, x1 = (jnp.asarray(rng.normal(size=5), jnp.float32) for _ in range(2))
    data = (c,)
    for x in (x0, x1):
        want_f, want_g = jax.value_and_grad(f)(x, c)
        got_f, got_g = d.value_and_grad(x, data)
        np.testing.assert_allclose(got_f, want_f, rtol=1e-5)
        np.testing.assert_allclose(got_g, want_g, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(d.hessian(x1, data), jax.hessian(f)(x1, c), rtol=1e-3, atol=1e-4)  # reused
    np.testing.assert_allclose(d.hessian(x0, data), jax.hessian(f)(x0, c), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(d.hessian(x1, (2 * c,)), jax.hessian(f)(x1, 2 * c), rtol=1e-3, atol=1e-4)


def test_the_data_is_an_argument_of_the_hessian_and_of_the_steps():
    """``fn(x, *data)``: one compiled program serves any data of the same shapes (a season's
    arrays are arguments, not constants folded into the program)."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=3)

    def f(y, c):
        return jnp.sum(jnp.exp(c[:, None] * y[None, :]))

    hess = hessian_fn(f, 2)
    for c in (rng.normal(size=50), rng.normal(size=50)):
        want = np.diag(np.sum(c[:, None] ** 2 * np.exp(c[:, None] * x[None, :]), axis=0))
        np.testing.assert_allclose(hess(jnp.asarray(x, jnp.float32), (jnp.asarray(c, jnp.float32),)), want,
                                   rtol=1e-4, atol=1e-4)

    def quadratic(y, b):
        return 0.5 * jnp.sum((y - b) ** 2)

    for b in (rng.uniform(-0.9, 0.9, 3), rng.uniform(-0.9, 0.9, 3)):  # within one step's trust region
        out = newton_polish(quadratic, jnp.zeros(3), max_steps=2, data=(jnp.asarray(b, jnp.float32),))
        np.testing.assert_allclose(out.x, b, atol=1e-5)


def test_one_step_solves_a_quadratic_and_returns_the_hessian_there():
    rng = np.random.default_rng(1)
    m = rng.normal(size=(5, 5))
    a, b = m @ m.T + np.eye(5), rng.normal(size=5)

    def f(y):
        return 0.5 * y @ jnp.asarray(a, y.dtype) @ y - jnp.asarray(b, y.dtype) @ y

    calls = []
    out = newton_polish(f, jnp.zeros(5), max_steps=3, tol=1e-6, on_step=lambda k, loss: calls.append((k, loss)))
    assert calls == [(1, out.losses[1])]
    np.testing.assert_allclose(out.x, np.linalg.solve(a, b), rtol=1e-4, atol=1e-5)
    assert len(out.losses) == 2  # one step, then the decrement at the minimum is below tol
    np.testing.assert_allclose(out.decrements[0], 0.5 * b @ np.linalg.solve(a, b), rtol=1e-4)
    np.testing.assert_allclose(out.hessian, a, rtol=1e-5)


def test_flat_directions_are_left_alone():
    def f(y):
        return (y[0] - 1.0) ** 2 + 0.0 * y[1]  # y[1] has neither gradient nor curvature

    d = newton_direction(np.array([-2.0, 0.0]), np.array([[2.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(d, [1.0, 0.0])
    out = newton_polish(f, jnp.asarray([0.0, 3.0]), max_steps=2)
    np.testing.assert_allclose(out.x, [1.0, 3.0], atol=1e-6)


def test_a_parameter_with_non_finite_curvature_is_left_alone():
    # its row of the Hessian overflowed (a rate at the edge of its range): the others still step
    h = np.array([[2.0, np.inf, 0.5], [np.inf, np.nan, np.inf], [0.5, np.inf, 1.0]])
    d = newton_direction(np.array([-2.0, 1e30, 1.0]), h)
    assert d[1] == 0.0
    np.testing.assert_allclose(d[[0, 2]], -np.linalg.solve([[2.0, 0.5], [0.5, 1.0]], [-2.0, 1.0]))
    np.testing.assert_array_equal(newton_direction(np.array([np.nan]), np.array([[np.nan]])), [0.0])


@settings(max_examples=25, deadline=None)
@example(seed=200, quartic=1.015625)  # a loss near 0: CI found the relative-only tolerance too tight
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 2.0))
def test_steps_never_raise_the_loss(seed, quartic):
    """From random starts on random convex-plus-quartic and non-convex (double-well) functions:
    the losses recorded are the function's values and never rise."""
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(4, 4))
    a, b, x0 = m @ m.T - 0.5 * np.eye(4), rng.normal(size=4), rng.normal(size=4) * 2

    def f(y):
        return (0.5 * y @ jnp.asarray(a, y.dtype) @ y - jnp.asarray(b, y.dtype) @ y
                + quartic * jnp.sum(y**4) + 0.1 * jnp.sum(y**4))

    out = newton_polish(f, jnp.asarray(x0, jnp.float32), max_steps=4)
    assert np.all(np.diff(out.losses) < 0)
    # float32, jitted against eager: terms of order 1-10 round at about 1e-6
    np.testing.assert_allclose(out.losses[-1], float(f(out.x)), rtol=1e-5, atol=1e-5)
    assert np.isfinite(out.x).all()


def test_fit_polish_lowers_the_training_loss_and_shares_its_hessian_with_the_errors():
    truth = ModelParams(egg_cannibalism=0.35, egg_emergence=0.15, laying_seen=0.8, open_detection=0.6,
                        nest_share=0.8)
    obs = sample_from_model(truth.to_dict(), 100, 20.0, np.random.default_rng(7))
    names = ("egg_cannibalism", "egg_emergence", "laying_seen", "open_detection", "nest_share")
    base = FitConfig(objective="unsupervised", trainable=names, steps=6, patience=6, optimizer="lbfgs")
    plain = fit([(obs, 100, None)], base, progress=False)
    polished = fit([(obs, 100, None)], dataclasses.replace(base, newton_steps=2, standard_errors=True),
                   progress=False)
    assert plain.polish is None
    losses = polished.polish.losses
    assert np.all(np.diff(losses) < 0) and losses[-1] < min(h["train_loss"] for h in plain.history)
    assert polished.after["loglik_per_obs"] > plain.after["loglik_per_obs"] - 1e-4
    # the errors from the polish's own Hessian are those computed afresh at the estimate
    assert polished.polish.hessian is not None
    none = np.full(len(obs), -1, np.int8)
    tr, va = split_cells(100, none, obs.cell, base.val_fraction, np.random.default_rng(base.seed), False)
    train = build_sequences(obs, 100, tr, none)
    bits = max(1, int(max(train.days.max(), build_sequences(obs, 100, va, none).days.max())).bit_length())
    fresh = standard_errors(polished.params, train, bits, names)
    for name in names:
        np.testing.assert_allclose(polished.errors.robust[name], fresh.robust[name], rtol=2e-3)
