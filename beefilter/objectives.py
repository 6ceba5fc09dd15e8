"""Differentiable filtering of padded cell sequences and the fitting objectives.

``filter_sequences`` runs the replay's kernels (``integrate_mask``, ``likelihood_rows``,
``update``) over a ``Sequences`` batch, under ``jit`` and ``grad``.  Multi-day predictions
use powers of two of the transition matrix, ``T^(2^j)``, applied where bit ``j`` of a row's
day count is set: a fixed number of dense steps whatever the gaps, so reverse-mode
differentiation needs no data-dependent loop (it equals the replay's day-by-day steps up to
float rounding).

Objectives (both per event, lower is better):

* ``supervised_loss``: cross-entropy of the filtered class probabilities right after each
  annotated observation; the label "any open brood" (4) scores ``log(p_egg + p_larva)``
  (§5.4); optional class weights for the imbalance of Table A.10.
* ``unsupervised_loss``: minus the marginal log-likelihood of the observations per
  observation, ``-sum log p(z_m | z_<m)``, with *every* row's recorded outcome integrated.
  The filter's gates integrate only positive C and E outcomes; scored that way the
  likelihood is maximised by declaring every cell "capped" to C and "laid in" to E (we
  measured it: C's false-positive rate ran to 0.997).  So the objective integrates
  negatives too: C's "otherwise", and E's "no egg-laying" (Table 8's third row).  The
  remaining virtual row, B's "no observation", stays as in the filter: a B row has
  likelihood ``b_given_capped`` under a capped state, so being *seen open* counts as evidence
  against capped brood.  It is not a full detection model: a C row is not scored as "not
  detected", because the paper's table would give an open cell zero probability of being
  missed.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import states as S
from .filter import update
from .params import Gates, ModelParams
from .sensors import integrate_mask, likelihood_rows
from .sequences import Sequences
from .transition import build_chain, transition_matrix


def _float():
    """The default float type: float32, or float64 where JAX runs with x64 enabled (tests)."""
    return jnp.asarray(1.0).dtype


def _powers(params: ModelParams, num_bits: int):
    p = transition_matrix(build_chain(params, _float()))
    out = [p]
    for _ in range(num_bits - 1):
        p = p @ p
        out.append(p)
    return out


def outcome_rows(params: ModelParams, sensor, score, conf, gates: Gates = Gates()):
    """Likelihood of every row's *recorded outcome*, negatives included: C's "otherwise" and
    E's "no egg-laying" (Table 8's third row), which the filter's gates never integrate."""
    rows = likelihood_rows(params, sensor, score, conf, gates, _float())
    no_laying = jnp.full_like(rows, 1.0 - params.e_given_other)
    no_laying = no_laying.at[:, S.EGG_FIRST].set(1.0 - params.e_correct - params.e_incorrect)
    negative_e = (sensor == 2) & (score <= gates.e_positive)
    return jnp.where(negative_e[:, None], no_laying, rows)


def filter_sequences(params: ModelParams, seq: Sequences, num_bits: int, gates: Gates = Gates(),
                     gated: bool = True):
    """Filter every sequence; returns class probabilities ``(S, L, 4)`` after each event and
    the log normalisers ``(S, L)`` (0 where not integrated).

    Args:
        num_bits: bits of the largest day count (``int(seq.days.max()).bit_length()``, >= 1).
        gated: apply the integration rules of §5.5 (the filter); False integrates every row's
            recorded outcome (``outcome_rows``), the generative model the unsupervised
            objective scores.
    """
    powers = _powers(params, num_bits)
    num = seq.days.shape[0]
    uniform = jnp.full((num, S.NUM_STATES), 1.0 / S.NUM_STATES, _float())

    def step(b, x):
        days, first, valid, sensor, score, conf = x
        b = jnp.where(first[:, None], uniform, b)
        for j, p in enumerate(powers):
            b = jnp.where(((days >> j) & 1)[:, None] == 1, b @ p, b)
        cls = jnp.argmax(S.class_probs(b), axis=-1)
        if gated:
            integrate = integrate_mask(sensor, score, cls, gates) & valid
            lik = likelihood_rows(params, sensor, score, conf, gates, _float())
        else:
            integrate = valid
            lik = outcome_rows(params, sensor, score, conf, gates)
        post, log_z, _ = update(b, lik, integrate, params.uncertainty)
        return post, (S.class_probs(post), log_z)

    xs = tuple(jnp.asarray(a).T for a in (seq.days, seq.first, seq.valid, seq.sensor, seq.score, seq.confidence))
    _, (cls, log_z) = jax.lax.scan(step, uniform, xs)
    return jnp.swapaxes(cls, 0, 1), log_z.T


def supervised_loss(params: ModelParams, seq: Sequences, num_bits: int, class_weights=None,
                    gates: Gates = Gates()) -> jnp.ndarray:
    """Mean (weighted) cross-entropy at annotated events."""
    cls, _ = filter_sequences(params, seq, num_bits, gates)
    label = jnp.asarray(seq.label)
    p4 = jnp.concatenate([cls, (cls[..., S.EGG] + cls[..., S.LARVA])[..., None]], axis=-1)
    p = jnp.take_along_axis(p4, jnp.maximum(label, 0)[..., None].astype(jnp.int32), axis=-1)[..., 0]
    nll = -jnp.log(jnp.maximum(p, 1e-12))
    w = jnp.ones(5) if class_weights is None else jnp.asarray(class_weights)
    weight = jnp.where(label >= 0, w[jnp.maximum(label, 0)], 0.0)
    return jnp.sum(weight * nll) / jnp.maximum(jnp.sum(weight), 1.0)


def unsupervised_loss(params: ModelParams, seq: Sequences, num_bits: int, gates: Gates = Gates()) -> jnp.ndarray:
    """Minus the log-likelihood of every recorded outcome, per observation (ungated)."""
    _, log_z = filter_sequences(params, seq, num_bits, gates, gated=False)
    return -jnp.sum(log_z) / jnp.maximum(jnp.sum(jnp.asarray(seq.valid)), 1)
