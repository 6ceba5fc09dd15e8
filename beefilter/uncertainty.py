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

Cells are not quite independent: the queen lays in bouts over neighbouring cells, and the
drone cells lie together, so a season holds fewer independent cases than cells.  The
*block* sandwich (``ParameterErrors.blocked``) sums the per-sequence gradients within
spatial blocks before the outer product, ``J = sum_g (sum_{i in g} d l_i)(...)^T``, times
``G / (G - 1)`` for ``G`` blocks (the usual small-sample factor of cluster-robust errors):
it holds wherever cells in different blocks are independent, whatever happens within a
block.  Any block size can be tried after the fit without refitting: the errors keep the
per-sequence gradients and ``H^-1``.  With few blocks it is itself noisy.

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
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import newton
from .constrain import from_unconstrained, to_unconstrained
from .objectives import _float, supervised_terms, unsupervised_terms
from .params import Gates, ModelParams, param_range
from .sequences import DaySteps, Sequences


@dataclasses.dataclass(frozen=True)
class ParameterErrors:
    """Standard errors of ``names`` at ``estimate`` (readable space), from ``num_sequences``.

    Attributes:
        robust: the sandwich's standard error per parameter (``nan`` where undetermined),
            cells taken as independent.
        model_based: ``H^-1``'s, valid only where the model is exactly true.
        covariance: ``(P, P)`` the sandwich covariance in readable space, ``names`` order.
        scores: ``(S, P)`` each sequence's gradient in the unconstrained space (0 for a
            sequence without observations); bread: ``(P, P)`` ``H^-1`` there (``nan`` rows and
            columns for undetermined parameters); jacobian: ``(P, P)`` of the readable
            parameters in the unconstrained ones.  What ``blocked`` recombines.
        sequence_cells: ``(S, 2)`` each sequence's season (its index in ``fit``'s list) and cell.
        remaining: the Newton step still left to the training loss's minimum, per parameter in
            readable units (``-H^-1 g`` by the delta method; ``nan`` where undetermined): where it
            exceeds the standard error (``unsettled``) the fit stopped short along that
            parameter, and ``estimate -+ 1.96 se`` is no 95 % interval; where it also heads for
            an edge of the parameter's range (``at_edge``), the minimum is at that edge.
    """

    names: tuple[str, ...]
    estimate: dict[str, float]
    robust: dict[str, float]
    model_based: dict[str, float]
    covariance: np.ndarray
    num_sequences: int
    scores: np.ndarray
    bread: np.ndarray
    jacobian: np.ndarray
    sequence_cells: np.ndarray
    remaining: dict[str, float] = dataclasses.field(default_factory=dict)

    def unsettled(self, errors: dict[str, float] | None = None) -> tuple[str, ...]:
        """The parameters whose ``remaining`` step is larger than their standard error
        (``errors``, e.g. ``blocked``'s, else ``robust``): their estimates are not yet at the
        minimum the errors are derived at (the module's caveats)."""
        errors = self.robust if errors is None else errors
        return tuple(n for n in self.names
                     if math.isfinite(self.remaining.get(n, math.nan)) and math.isfinite(errors[n])
                     and abs(self.remaining[n]) > errors[n])

    def at_edge(self, errors: dict[str, float] | None = None) -> tuple[str, ...]:
        """Of the ``unsettled`` parameters, those whose remaining step covers at least half
        the way from the estimate to the nearer edge of its range, toward it (``e_incorrect``
        falling to 0 where the queen is never tracked to the wrong cell, ``honey_capping``
        where no honey is capped): the data put their minimum at that edge, which a rate in
        a logit never reaches, so more Newton steps do not settle them."""
        out = []
        for n in self.unsettled(errors):
            lo, hi = param_range(n)
            e, step = self.estimate[n], self.remaining[n]
            edge = lo if (e - lo) <= (hi - e) else hi
            if (edge - e) * step > 0 and abs(step) >= 0.5 * abs(edge - e):
                out.append(n)
        return tuple(out)

    def interval(self, name: str, z: float = 1.96) -> tuple[float, float]:
        """``estimate -+ z * robust`` for ``name`` (95% by default)."""
        e, s = self.estimate[name], self.robust[name]
        return e - z * s, e + z * s

    def clustered(self, groups: np.ndarray) -> dict[str, float]:
        """Standard errors of the block sandwich (module docstring) for ``groups`` ``(S,)``:
        any integer label per sequence, sequences with equal labels in one block."""
        groups = np.asarray(groups)
        if groups.shape != (self.scores.shape[0],):
            raise ValueError(f"groups {groups.shape}: expected one label per sequence, ({self.scores.shape[0]},)")
        live = np.any(self.scores != 0.0, axis=1)
        _, ids = np.unique(groups[live], return_inverse=True)
        num = int(ids.max(initial=-1)) + 1
        if num < 2:
            return {n: float("nan") for n in self.names}
        summed = np.zeros((num, self.scores.shape[1]))
        np.add.at(summed, ids.reshape(-1), self.scores[live])
        cov_free = _bread_meat_bread(self.bread, summed) * (num / (num - 1))
        return _sd(_delta(self.jacobian, cov_free), self.names)

    def blocked(self, cell_xy: list[np.ndarray], side: float) -> dict[str, float]:
        """``clustered`` on square spatial blocks of ``side`` (the units of ``cell_xy``, mm in a
        season file), each season's blocks its own.

        Args:
            cell_xy: one ``(N_k, 2)`` array of cell positions per season, in ``fit``'s order.
        """
        if not side > 0:
            raise ValueError(f"block side {side}: expected a positive length")
        season, cell = self.sequence_cells[:, 0], self.sequence_cells[:, 1]
        if len(cell_xy) <= int(season.max(initial=0)):
            raise ValueError(f"{len(cell_xy)} arrays of cell positions for {int(season.max()) + 1} seasons")
        xy = np.zeros((len(cell), 2))
        for k in np.unique(season):
            xy[season == k] = np.asarray(cell_xy[k], np.float64)[cell[season == k]]
        keys = np.column_stack([season, np.floor(xy / side).astype(np.int64)])
        _, groups = np.unique(keys, axis=0, return_inverse=True)
        return self.clustered(groups.reshape(-1))


def _sandwich(hessian: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(H^-1 J H^-1, H^-1)`` in float64 over the parameters the data determine; rows and
    columns of the others are ``nan``.

    A parameter is undetermined when the Hessian has (almost) no curvature along it: first
    those with a vanishing diagonal (no gradient at all, e.g. ``uncertainty`` under the
    unsupervised objective), then, one at a time, the one that loads most on the flattest
    direction of what is left, until that block is positive definite.  So is one whose row of
    the Hessian or whose scores are not finite (a rate fitted to the edge of its range, e.g.
    ``honey_capping`` where no honey is capped, whose float32 curvature overflows).
    """
    h = 0.5 * (hessian + hessian.T)
    p = h.shape[0]
    finite = newton.finite_block(h) & np.isfinite(scores).all(axis=0)
    h = np.where(finite[:, None] & finite[None, :], h, 0.0)
    scale = max(float(np.abs(np.diag(h)).max(initial=0.0)), 1e-300)
    keep = finite & (np.diag(h) > 1e-9 * scale)
    while keep.any():
        idx = np.flatnonzero(keep)
        vals, vecs = np.linalg.eigh(h[np.ix_(idx, idx)])
        if vals[0] > 1e-9 * scale:
            break
        keep[idx[np.argmax(np.abs(vecs[:, 0]))]] = False
    idx = np.flatnonzero(keep)
    h_inv = np.full((p, p), np.nan)
    if idx.size:
        h_inv[np.ix_(idx, idx)] = np.linalg.inv(h[np.ix_(idx, idx)])
    return _bread_meat_bread(h_inv, scores), h_inv


def _bread_meat_bread(h_inv: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """``H^-1 (scores^T scores) H^-1`` with ``h_inv``'s ``nan`` rows and columns (undetermined
    parameters) kept ``nan`` and left out of the rest; ``scores`` ``(S, P)``, one row per
    independent unit (a sequence, or a block's sum)."""
    undetermined = np.isnan(h_inv)
    b = np.where(undetermined, 0.0, h_inv)
    scores = np.where(np.isnan(np.diag(h_inv))[None, :], 0.0, scores)  # may be infinite there
    return np.where(undetermined, np.nan, b @ (scores.T @ scores) @ b)


def curvature(terms, x: jnp.ndarray, data: tuple = ()) -> tuple[np.ndarray, np.ndarray]:
    """The Hessian ``(P, P)`` of ``sum(terms(x, *data))`` and the per-term gradients ``(S, P)``
    at ``x`` ``(P,)``, in float64: one Hessian-vector product per parameter (forward over
    reverse) and one ``jacfwd`` of the ``(S,)`` terms."""
    return newton.hessian(lambda y, *d: jnp.sum(terms(y, *d)), x, data), term_gradients(terms, x, data)


def _sd(cov: np.ndarray, names: tuple[str, ...]) -> dict[str, float]:
    """``{name: sqrt(cov[i, i])}``, ``nan`` where undetermined."""
    return {n: float(np.sqrt(cov[i, i])) if cov[i, i] >= 0 else float("nan") for i, n in enumerate(names)}


def term_gradients(terms, x: jnp.ndarray, data: tuple = ()) -> np.ndarray:
    """``(S, P)`` gradient in ``x`` ``(P,)`` of each of the ``(S,)`` ``terms(x, *data)``, in
    float64: one forward pass with ``P`` tangents (``jax.jacfwd``); ``data`` is an argument of
    the compiled program, not a constant in it."""
    return np.asarray(jax.jit(jax.jacfwd(terms))(x, *data), np.float64)


def remaining_step(h_inv: np.ndarray, gradient: np.ndarray, jac: np.ndarray) -> np.ndarray:
    """``(P,)`` the Newton step ``-H^-1 g`` from the estimate to the quadratic model's minimum,
    mapped to readable units by ``jac``; ``nan`` for an undetermined parameter (a ``nan`` row of
    ``h_inv``) and for any readable parameter that reads one."""
    bad = np.isnan(np.diag(h_inv))
    step = -np.where(np.isnan(h_inv), 0.0, h_inv) @ np.where(bad, 0.0, gradient)
    out = jac @ np.where(bad, 0.0, step)
    out[(np.abs(jac[:, bad]) > 0).any(axis=1)] = np.nan
    return out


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
        seq: the sequences the estimate was fitted on (its training cells); for the
            unsupervised objective, by events or by day step (``sequences.group_days``).
        objective: ``"unsupervised"``, ``"joint"`` (day steps with label rows) or
            ``"supervised"``, as in ``fit``.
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

    def terms(x, seq):
        p = from_unconstrained(unravel(x), params)
        if objective == "supervised":
            return supervised_terms(p, seq, num_bits, class_weights, gates)
        return unsupervised_terms(p, seq, num_bits, gates)

    if hessian is None:
        hessian, scores = curvature(terms, flat, (seq_j,))
    else:
        scores = term_gradients(terms, flat, (seq_j,))
    rows = seq.counts if isinstance(seq, DaySteps) else seq.valid  # by day step or by events
    live = np.asarray(rows).reshape(len(seq.cell), -1).any(axis=1)
    cov_free, h_inv = _sandwich(hessian, scores[live])

    def readable(x):
        p = from_unconstrained(unravel(x), params)
        return jnp.stack([jnp.asarray(getattr(p, n), x.dtype) for n in names])

    jac = np.asarray(jax.jacfwd(readable)(flat), np.float64)  # (P, P): e_incorrect reads e_correct too
    cov, cov_model = (_delta(jac, c) for c in (cov_free, h_inv))
    est = {n: float(getattr(params, n)) for n in names}
    left = remaining_step(h_inv, scores[live].sum(axis=0), jac)
    scores = np.where(live[:, None], scores, 0.0)
    cells = np.column_stack([np.zeros(len(seq.cell), np.int64), np.asarray(seq.cell, np.int64)])
    return ParameterErrors(names, est, _sd(cov, names), _sd(cov_model, names), cov, int(live.sum()), scores, h_inv,
                           jac, cells, dict(zip(names, left.tolist())))
