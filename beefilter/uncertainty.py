"""Standard errors of fitted parameters: how well one season pins each of them down.

Cell sequences are independent, so a fit is an M-estimator: it minimises a sum of
per-sequence losses ``sum_i l_i(theta)`` over the unconstrained parameters ``theta``
(``constrain``).  Its asymptotic covariance is the sandwich

    cov(theta) = H^-1 J H^-1,   H = sum_i d2 l_i,   J = sum_i (d l_i)(d l_i)^T,

which holds whether or not the model is the world's (it is not: the simulator's stages
jitter, its queen lays in clusters), and for the supervised cross-entropy as much as for
the likelihood.  ``model_based`` is ``H^-1``, right only where the unsupervised objective's
model is exactly true.  Both are mapped to the readable parameters by the delta method
(the Jacobian of ``from_unconstrained``).

Caveats.  The sandwich is derived at the training loss's minimum; early stopping leaves
the estimate a little short of it, and a fit stopped far from it has an indefinite Hessian.
A parameter along which the Hessian has no positive curvature (no gradient at all, a flat
direction, or a fit not at a minimum) is *undetermined*: its error is ``nan``.  For a rate
pushed close to 0 or 1 the delta method shrinks the error with the logit's slope, so such
errors are too small to trust.

Cost: one Hessian-vector product per trainable parameter (18 by default) and one forward
pass with as many tangents (``jax.jacfwd``) for the per-sequence gradients.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import newton
from .constrain import from_unconstrained, to_unconstrained
from .objectives import _float, supervised_terms, unsupervised_terms
from .params import Gates, ModelParams
from .sequences import Sequences


@dataclasses.dataclass(frozen=True)
class ParameterErrors:
    """Standard errors of ``names`` at ``estimate`` (readable space), from ``num_sequences``.

    Attributes:
        robust: the sandwich's standard error per parameter (``nan`` where undetermined).
        model_based: ``H^-1``'s, valid only where the model is exactly true.
        covariance: ``(P, P)`` the sandwich covariance in readable space, ``names`` order.
    """

    names: tuple[str, ...]
    estimate: dict[str, float]
    robust: dict[str, float]
    model_based: dict[str, float]
    covariance: np.ndarray
    num_sequences: int

    def interval(self, name: str, z: float = 1.96) -> tuple[float, float]:
        """``estimate -+ z * robust`` for ``name`` (95% by default)."""
        e, s = self.estimate[name], self.robust[name]
        return e - z * s, e + z * s


def _sandwich(hessian: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(H^-1 J H^-1, H^-1)`` in float64 over the parameters the data determine; rows and
    columns of the others are ``nan``.

    A parameter is undetermined when the Hessian has (almost) no curvature along it: first
    those with a vanishing diagonal (no gradient at all, e.g. ``uncertainty`` under the
    unsupervised objective), then, one at a time, the one that loads most on the flattest
    direction of what is left, until that block is positive definite.
    """
    h = 0.5 * (hessian + hessian.T)
    p = h.shape[0]
    scale = max(float(np.abs(np.diag(h)).max(initial=0.0)), 1e-300)
    keep = np.diag(h) > 1e-9 * scale
    while keep.any():
        idx = np.flatnonzero(keep)
        vals, vecs = np.linalg.eigh(h[np.ix_(idx, idx)])
        if vals[0] > 1e-9 * scale:
            break
        keep[idx[np.argmax(np.abs(vecs[:, 0]))]] = False
    idx = np.flatnonzero(keep)
    h_inv = np.full((p, p), np.nan)
    cov = np.full((p, p), np.nan)
    if idx.size:
        inv = np.linalg.inv(h[np.ix_(idx, idx)])
        s = scores[:, idx]
        h_inv[np.ix_(idx, idx)] = inv
        cov[np.ix_(idx, idx)] = inv @ (s.T @ s) @ inv
    return cov, h_inv


def curvature(terms, x: jnp.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Hessian ``(P, P)`` of ``sum(terms(x))`` and the per-term gradients ``(S, P)`` at
    ``x`` ``(P,)``, in float64: one Hessian-vector product per parameter (forward over
    reverse) and one ``jacfwd`` of the ``(S,)`` terms."""
    return newton.hessian(lambda y: jnp.sum(terms(y)), x), term_gradients(terms, x)


def term_gradients(terms, x: jnp.ndarray) -> np.ndarray:
    """``(S, P)`` gradient of each of the ``(S,)`` ``terms(x)`` at ``x`` ``(P,)``, in float64:
    one forward pass with ``P`` tangents (``jax.jacfwd``)."""
    return np.asarray(jax.jit(jax.jacfwd(terms))(x), np.float64)


def _delta(jac: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``jac cov jac^T`` where undetermined (``nan``) parameters stay ``nan`` and do not
    spread to the others (``jac`` is diagonal but for ``e_incorrect``'s dependence)."""
    bad = np.isnan(np.diag(cov))
    c = np.where(np.isnan(cov), 0.0, cov)
    out = jac @ c @ jac.T
    spread = (np.abs(jac[:, bad]) > 0).any(axis=1)
    out[spread, :] = np.nan
    out[:, spread] = np.nan
    return out


def standard_errors(params: ModelParams, seq: Sequences, num_bits: int, trainable: tuple[str, ...],
                    objective: str = "unsupervised", class_weights=None, gates: Gates = Gates(),
                    hessian: np.ndarray | None = None) -> ParameterErrors:
    """Standard errors of the ``trainable`` parameters of ``params`` on the sequences ``seq``.

    Args:
        params: the fitted parameters (the estimate).
        seq: the sequences the estimate was fitted on (its training cells).
        objective: ``"unsupervised"`` or ``"supervised"``, as in ``fit``.
        hessian: ``(P, P)`` the Hessian of the summed terms over the unconstrained
            ``trainable`` (in that order) at ``params``, where already known (``fit``'s
            Newton polish computes it); otherwise computed here.
    """
    names = tuple(trainable)
    free = to_unconstrained(params, names)
    flat = jnp.stack([jnp.asarray(free[n], _float()) for n in names])

    def unravel(x):
        return {n: x[i] for i, n in enumerate(names)}

    seq_j = jax.tree_util.tree_map(jnp.asarray, seq)

    def terms(x):
        p = from_unconstrained(unravel(x), params)
        if objective == "supervised":
            return supervised_terms(p, seq_j, num_bits, class_weights, gates)
        return unsupervised_terms(p, seq_j, num_bits, gates)

    if hessian is None:
        hessian, scores = curvature(terms, flat)
    else:
        scores = term_gradients(terms, flat)
    live = np.asarray(seq.valid).any(axis=1)
    cov_free, h_inv = _sandwich(hessian, scores[live])

    def readable(x):
        p = from_unconstrained(unravel(x), params)
        return jnp.stack([jnp.asarray(getattr(p, n), x.dtype) for n in names])

    jac = np.asarray(jax.jacfwd(readable)(flat), np.float64)  # (P, P): e_incorrect reads e_correct too
    cov, cov_model = (_delta(jac, c) for c in (cov_free, h_inv))
    est = {n: float(getattr(params, n)) for n in names}

    def sd(c):  # nan where undetermined
        return {n: float(np.sqrt(c[i, i])) if c[i, i] >= 0 else float("nan") for i, n in enumerate(names)}

    return ParameterErrors(names, est, sd(cov), sd(cov_model), cov, int(live.sum()))
