"""Newton steps from where a first-order fit stopped.

The unsupervised objective has flat valleys: the worker:drone ratio and the small
cannibalism rates move the loss by a few 1e-6 nats per observation over wide ranges.  L-BFGS
crawls along them, and early stopping on a validation loss that moves by as little ends the
fit wherever the crawl happens to be (``experiments/README.md``, fitting: on the simulated
seasons the best step fell anywhere from 40 to 93 of 100).  A few exact Newton steps, with
the Hessian that the standard errors compute anyway (one Hessian-vector product per
parameter), go to the bottom of the valley from anywhere near it.

Directions along which the Hessian has no clear positive curvature (a parameter without
gradient, or a fit far from a minimum) are left where they are; a step moves no
coordinate by more than a set amount, and is halved until the training loss falls.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


class Derivatives:
    """Value, gradient and Hessian in ``x`` ``(P,)`` of the scalar ``fn(x, *data)``, from one
    compiled program: forward over reverse of ``value_and_grad``, whose primal outputs are
    the value and the gradient and whose tangents are Hessian-vector products, at most
    ``chunk`` at a time under ``vmap`` (fewer, wider passes over the data; a chunk holds that
    many copies of the tangents in memory).  The passes are made equally wide, so padding
    costs at most one product per pass (19 parameters: 3 passes of 7).

    One program, not a gradient program beside a Hessian one: on a season of 650 000 rows
    each takes seconds to compile, and the gradient comes with the Hessian's first pass at no
    cost, since that pass evaluates the primal anyway.  ``value_and_grad(x)`` runs that pass
    and keeps its products, which ``hessian(x)`` at the same ``x`` then reuses.

    Compiled once, on first use; ``data`` (a season's arrays) is an argument of the compiled
    program, never a constant folded into it, so one compilation serves every season of the
    same shapes."""

    def __init__(self, fn: Callable[..., jnp.ndarray], chunk: int = 7):
        value_and_grad = jax.value_and_grad(fn)
        self._chunk = chunk
        self._passes = jax.jit(jax.vmap(lambda y, v, data: jax.jvp(lambda z: value_and_grad(z, *data), (y,), (v,)),
                                        in_axes=(None, 0, None)))
        self._kept = None  # (x, data, first pass's products) of the last value_and_grad

    def _basis(self, p: int, dtype) -> np.ndarray:
        passes = -(-p // self._chunk)
        width = -(-p // passes)
        return np.eye(passes * width, p, dtype=dtype).reshape(passes, width, p)  # zero rows pad the last pass

    def value_and_grad(self, x: jnp.ndarray, data: tuple = ()) -> tuple[jnp.ndarray, jnp.ndarray]:
        """``fn(x, *data)`` and its gradient ``(P,)``."""
        (f, g), (_, hv) = self._passes(x, jnp.asarray(self._basis(x.size, x.dtype)[0]), tuple(data))
        self._kept = (x, data, hv)
        return f[0], g[0]

    def hessian(self, x: jnp.ndarray, data: tuple = ()) -> np.ndarray:
        """``(P, P)`` Hessian at ``x`` in float64, symmetrised."""
        basis = self._basis(x.size, x.dtype)
        kept = self._kept
        first = kept[2] if kept is not None and kept[0] is x and kept[1] is data else None
        chunks = [np.asarray(first if (i == 0 and first is not None)
                             else self._passes(x, jnp.asarray(b), tuple(data))[1][1], np.float64)
                  for i, b in enumerate(basis)]
        h = np.concatenate(chunks)[:x.size]
        return 0.5 * (h + h.T)

    __call__ = hessian


def hessian_fn(fn: Callable[..., jnp.ndarray], chunk: int = 7) -> Derivatives:
    """``(x (P,), data=()) -> (P, P)`` Hessian in ``x`` of the scalar ``fn(x, *data)`` in
    float64, symmetrised (``Derivatives``)."""
    return Derivatives(fn, chunk)


def hessian(fn: Callable[..., jnp.ndarray], x: jnp.ndarray, data: tuple = ()) -> np.ndarray:
    """``(P, P)`` Hessian in ``x`` ``(P,)`` of the scalar ``fn(x, *data)`` (``hessian_fn``)."""
    return hessian_fn(fn)(x, data)


def newton_direction(grad: np.ndarray, hess: np.ndarray, rel_floor: float = 1e-8) -> np.ndarray:
    """``-H^+ g`` over the eigendirections of ``hess`` whose curvature exceeds ``rel_floor``
    times the largest (``(P,)``, float64); zero along the others, and along every parameter
    whose gradient or row of ``hess`` is not finite (a rate fitted to the edge of its range,
    e.g. ``honey_capping`` where no honey is capped, whose float32 curvature overflows)."""
    finite = finite_block(hess) & np.isfinite(grad)
    out = np.zeros_like(grad, dtype=np.float64)
    if not finite.any():
        return out
    vals, vecs = np.linalg.eigh(hess[np.ix_(finite, finite)])
    top = max(float(vals[-1]), 0.0)
    keep = vals > rel_floor * top if top > 0 else np.zeros_like(vals, bool)
    coef = np.where(keep, (vecs.T @ grad[finite]) / np.where(keep, vals, 1.0), 0.0)
    out[finite] = -vecs @ coef
    return out


def finite_block(hess: np.ndarray) -> np.ndarray:
    """``(P,)`` bool: the parameters whose block of ``hess`` ``(P, P)`` is finite, found by
    leaving out, one at a time, the parameter with the most non-finite entries left."""
    keep = np.isfinite(np.diag(hess))
    bad = ~np.isfinite(hess)
    while keep.any():
        counts = (bad & keep[None, :]).sum(axis=1) * keep
        if not counts.any():
            break
        keep[np.argmax(counts)] = False
    return keep


@dataclasses.dataclass(frozen=True)
class Polish:
    """What ``newton_polish`` did.

    Attributes:
        x: ``(P,)`` the final point.
        hessian: ``(P, P)`` the Hessian at ``x`` in float64, or ``None`` if the last one was
            computed at an earlier point (the step budget ran out after an accepted step).
        losses: the loss at the start and after each accepted step.
        decrements: the predicted decrease ``-g.d / 2`` at each Hessian.
    """

    x: jnp.ndarray
    hessian: np.ndarray | None
    losses: tuple[float, ...]
    decrements: tuple[float, ...]


def newton_polish(fn: Callable[..., jnp.ndarray], x: jnp.ndarray, max_steps: int = 2,
                  tol: float = 1e-8, max_halvings: int = 12, max_move: float = 1.0,
                  final_hessian: bool = False,
                  on_step: Callable[[int, float], None] | None = None, data: tuple = ()) -> Polish:
    """Damped Newton steps on the scalar ``fn(x, *data)`` from ``x`` ``(P,)`` (``data``: the
    arrays it reads, passed to the compiled programs as arguments).

    A step moves no coordinate by more than ``max_move`` (a trust region: in the logit of a
    rate, 1.0 is a factor of e in its odds; a weakly curved direction would otherwise send
    a rate to 0 or 1, where the float32 gradient is no longer finite), and is halved until
    ``fn`` falls and its gradient is finite.  Stops when the predicted decrease of the next
    step is below ``tol``, when ``max_halvings`` halvings find no such step, or after
    ``max_steps`` accepted steps; in the first two cases the returned Hessian is the one at
    the final point, and in the last one only if ``final_hessian`` (one more Hessian, for
    standard errors at that point).  ``on_step(k, loss)`` is called after the ``k``-th
    accepted step (progress: a Hessian costs as much as several optimiser steps).
    """
    derivatives = Derivatives(fn)

    def value_and_grad(y):
        return derivatives.value_and_grad(y, data)

    def hess(y):
        return derivatives.hessian(y, data)

    f, g = value_and_grad(x)
    losses, decrements = [float(f)], []

    def direction(x, g):
        h = hess(x)
        d = newton_direction(np.asarray(g, np.float64), h)
        decrements.append(-0.5 * float(np.asarray(g, np.float64) @ d))
        return h, d * min(1.0, max_move / max(float(np.abs(d).max(initial=0.0)), 1e-300))

    for _ in range(max_steps):
        h, d = direction(x, g)
        if decrements[-1] < tol:
            return Polish(x, h, tuple(losses), tuple(decrements))
        step = 1.0
        for _ in range(max_halvings):
            trial = x + jnp.asarray(step * d, x.dtype)
            f_trial, g_trial = value_and_grad(trial)
            if float(f_trial) < losses[-1] and np.isfinite(np.asarray(g_trial)).all():
                break
            step *= 0.5
        else:
            return Polish(x, h, tuple(losses), tuple(decrements))
        x, g = trial, g_trial
        losses.append(float(f_trial))
        if on_step is not None:
            on_step(len(losses) - 1, losses[-1])
    h = direction(x, g)[0] if final_hessian else None
    return Polish(x, h, tuple(losses), tuple(decrements))
