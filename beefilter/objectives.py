"""Differentiable filtering of padded cell sequences and the fitting objectives.

``filter_sequences`` runs a model of ``beefilter.model`` with the replay's kernels
(``update``) over a ``Sequences`` batch, under ``jit`` and ``grad``.  Multi-day predictions
use powers of two of the transition matrix, ``T^(2^j)``, applied where bit ``j`` of a row's
day count is set: a fixed number of dense steps whatever the gaps, so reverse-mode
differentiation needs no data-dependent loop (it equals the replay's day-by-day steps up to
float rounding).

Objectives (both per event, lower is better):

* ``supervised_loss``: cross-entropy of the filtered class probabilities right after each
  annotated observation; the label "any open brood" (4) scores ``log(p_egg + p_larva)``
  (§5.4); optional class weights for the imbalance of Table A.10.
* ``unsupervised_loss``: minus the log-likelihood of the observations per observation,
  ``-sum log p(z_m | z_<m)``, under the generative model of how the rows arise
  (``beefilter.generative``: every outcome integrated, the detection process, the days
  without an E row, no uniform jumps, a first belief from the long-run distribution, storage
  cells beside the nest).  The filter's own
  likelihood is not one; fitted on simulated seasons it made 70% of eggs and up to 93% of
  larvae vanish.  ``uncertainty`` gets no gradient from this objective.
* the joint objective: ``unsupervised_loss`` on day steps that carry label rows
  (``sequences.group_days(..., codes=...)``): the observations and the §5.4 annotations in
  one likelihood, each label scored as a sensor of the true state that knows the labelling
  protocol (``beefilter.labels``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import states as S
from .filter import update
from .generative import STORAGE_LANES, backfilled_lanes, fold_storage
from .labels import label_table
from .model import BroodModel, get_model, rows_per_setting
from .outcomes import E_POSITIVE, E_POSITIVE_UNTRACKED, outcome_arrays
from .params import Gates, ModelParams
from .sequences import DaySteps, Sequences
from .sensors import SENSOR_E
from .transition import build_chain, transition_matrix


def _float():
    """The default float type: float32, or float64 where JAX runs with x64 enabled (tests)."""
    return jnp.asarray(1.0).dtype


def _powers(matrix: jnp.ndarray, num_bits: int):
    p = matrix
    out = [p]
    for _ in range(num_bits - 1):
        p = p @ p
        out.append(p)
    return out


def _day_powers(params: ModelParams, model: BroodModel, num_bits: int, dtype):
    """The model's first belief ``((43,), (3,) storage lanes)``, its day weight (or None),
    ``T^(2^j)`` for ``j < num_bits`` of its one-day step (the chain times the day weights,
    over 46 lanes, the back-filled lane fed by emptied brood, capped honey by open storage and
    back-filled nectar, for a model
    with storage cells), and the one-day step of an untracked day (``beefilter.untracked``: no
    day weight)."""
    chain_matrix = transition_matrix(build_chain(params, dtype))
    first = model.first(params, chain_matrix)
    weight = model.day_weight(params, dtype)

    def one_day(tracked: bool):
        matrix = chain_matrix * weight if weight is not None and tracked else chain_matrix
        if model.storage:  # one day of the 46 lanes: back-filled cells go from emptied brood to storage
            matrix = backfilled_lanes(matrix, model.backfill(params, dtype),
                                      model.storage_step(params, dtype, tracked=tracked), jnp)
        return matrix

    tracked = one_day(True)
    return first, weight, _powers(tracked, num_bits), (tracked, one_day(False))


def _predict_lanes(b, days, untracked, powers, single):
    """``b`` ``(S, L)`` lanes predicted by ``days`` ``(S,)`` whole days: the first ``U`` one at a
    time (``single``: the tracked and the untracked day's step; ``untracked`` ``(S, U)`` says
    which), the rest, all tracked, by the binary powers of the tracked step."""
    tracked, free = single
    lead = untracked.shape[-1]
    for d in range(lead):
        live = (d < days)[:, None]
        b = jnp.where(live, jnp.where(untracked[:, d:d + 1], b @ free, b @ tracked), b)
    rest = jnp.maximum(days - lead, 0) if lead else days
    for j, p in enumerate(powers):
        b = jnp.where(((rest >> j) & 1)[:, None] == 1, b @ p, b)
    return b


def filter_sequences(params: ModelParams, seq: Sequences, num_bits: int, gates: Gates = Gates(),
                     model: str | BroodModel = "paper"):
    """Filter every sequence; returns class probabilities ``(S, L, 4)`` after each event and
    the log normalisers ``(S, L)`` (0 where not integrated).

    Args:
        num_bits: bits of the largest day count (``int(seq.days.max()).bit_length()``, >= 1).
        model: the model (``beefilter.model``) or its name: ``"paper"``, the paper's filter
            (the integration rules of §5.5), whose class probabilities the supervised loss
            scores; ``"generative"``, whose likelihood the unsupervised objective scores.
    """
    model = get_model(model)
    dtype = _float()
    num = seq.days.shape[0]
    (nest0, store0), weight, powers, single = _day_powers(params, model, num_bits, dtype)
    initial = jnp.broadcast_to(nest0.astype(dtype), (num, S.NUM_STATES))

    def step(carry, x):
        b, store = carry
        days, first, valid, sensor, score, conf, repeat, untracked = x
        b = jnp.where(first[:, None], initial, b)
        store = jnp.where(first[:, None], store0, store)
        if model.storage:
            b = jnp.concatenate([b, store], axis=-1)
        b = _predict_lanes(b, days, untracked, powers, single)
        if model.storage:
            b, store = b[:, :S.NUM_STATES], b[:, S.NUM_STATES:]
        if weight is not None:  # the day weights made the prediction sub-stochastic
            mass = jnp.sum(b, axis=-1) + jnp.sum(store, axis=-1)
            b, store = b / mass[:, None], store / mass[:, None]
        cls = jnp.argmax(S.class_probs(b), axis=-1)
        integrate = model.integrate(sensor, score, cls, gates) & valid
        nest_lik, store_lik = model.rows(params, sensor, score, conf, gates, dtype, repeat)
        if model.storage:  # the storage hypothesis is three more states
            lik = jnp.concatenate([nest_lik, store_lik], axis=-1)
            post, log_z, _ = update(jnp.concatenate([b, store], axis=-1), lik, integrate,
                                    model.uncertainty(params))
            post, store = post[:, :S.NUM_STATES], post[:, S.NUM_STATES:]
            cls_out = S.class_probs(fold_storage(post, store))
        else:
            post, log_z, _ = update(b, nest_lik, integrate, model.uncertainty(params))
            cls_out = S.class_probs(post)
        if weight is not None:
            log_z = log_z + jnp.log(jnp.where(valid, mass, 1.0))
        return (post, store), (cls_out, log_z)

    xs = tuple(jnp.moveaxis(jnp.asarray(a), 1, 0) for a in (seq.days, seq.first, seq.valid, seq.sensor, seq.score,
                                                            seq.confidence, seq.repeat, seq.untracked))
    _, (cls, log_z) = jax.lax.scan(step, (initial, jnp.zeros((num, STORAGE_LANES), dtype)), xs)
    return jnp.swapaxes(cls, 0, 1), log_z.T


def day_step_log_likelihood(params: ModelParams, steps: DaySteps, model: BroodModel, gates: Gates, dtype):
    """``(S, T, L)`` log-likelihood of each day step's rows over the model's lanes (43, and the
    three storage lanes for a model with them).  A row's likelihood is its outcome's row
    (``model.rows`` at each outcome of ``outcomes.OUTCOMES``, the echoes of ``beefilter.echo``
    included), but for a positive E row's egg-day-1 entry, affine in its confidence; a step's
    second and later positive E rows are repeats (``schedule.repeated_layings``: no whole day
    lies between the rows of a step).  Steps with label rows (the joint objective) add their
    codes' log-probabilities (``labels.label_table``)."""
    sensor, score, echo = (jnp.asarray(a) for a in outcome_arrays())
    score = score.astype(dtype)

    # every outcome at confidence 0 and 1, as a step's first positive E row and as a repeat
    settings = [(c, r) for c in (0.0, 1.0) for r in (False, True)]
    rows = rows_per_setting(model, params, sensor, score,
                            [(c, jnp.where(sensor == SENSOR_E, echo | int(r), echo)) for c, r in settings], gates, dtype)
    tables = {setting: jnp.concatenate([nest, store], axis=-1) if model.storage else nest
              for setting, (nest, store) in zip(settings, rows)}
    at0 = tables[0.0, False]
    # a positive E row's egg-day-1 entry at confidence 0 and 1, as the step's first and as a
    # repeat, in a tracked and in an untracked step
    egg = {(c, r, u): t[E_POSITIVE_UNTRACKED if u else E_POSITIVE, S.EGG_FIRST]
           for (c, r), t in tables.items() for u in (False, True)}
    tiny = jnp.asarray(1e-37, dtype)
    log_lik = jnp.asarray(steps.counts, dtype) @ jnp.log(jnp.maximum(at0, tiny))  # (S, T, L)
    conf = jnp.asarray(steps.e_confidence, dtype)
    repeat = jnp.arange(conf.shape[-1]) >= 1
    untracked = jnp.asarray(steps.e_untracked)

    def affine(r, u):
        return egg[0.0, r, u] + (egg[1.0, r, u] - egg[0.0, r, u]) * conf

    entry = jnp.where(untracked, jnp.where(repeat, affine(True, True), affine(False, True)),
                      jnp.where(repeat, affine(True, False), affine(False, False)))
    counted = jnp.where(untracked, egg[0.0, False, True], egg[0.0, False, False])  # what log_lik took
    shift = jnp.log(jnp.maximum(entry, tiny)) - jnp.log(jnp.maximum(counted, tiny))
    log_lik = log_lik.at[..., S.EGG_FIRST].add(jnp.sum(jnp.where(steps.e_valid, shift, 0.0), axis=-1))
    if steps.labels is not None:
        annotator = jnp.asarray(steps.annotator, dtype)
        table = label_table(params, model.storage, annotator[0], annotator[1], dtype)
        log_lik = log_lik + jnp.asarray(steps.labels, dtype) @ jnp.log(jnp.maximum(table, tiny))
    return log_lik


def filter_day_steps(params: ModelParams, steps: DaySteps, num_bits: int, gates: Gates = Gates(),
                     model: str | BroodModel = "generative"):
    """``filter_sequences`` by day step (``sequences.group_days``) for a model that integrates
    every row with no mixture: class probabilities ``(S, T, 4)`` after each step and its log
    normaliser ``(S, T)``, the sum of its rows' (the same log-likelihood, with a scan over the
    day steps instead of the rows).

    A step's rows multiply to likelihoods hundreds of nats apart (a day of a hundred misses
    is far likelier for capped honey than for an open cell), so each step's likelihood is
    scaled by its largest lane of prior times likelihood: a lane without mass (capped honey
    where nothing is capped) cannot set the scale and underflow the rest."""
    model = get_model(model)
    if model.gated or model.uncertainty(params) != 0.0:
        raise ValueError(f"filter {model.name!r} gates or mixes before each row: give it events, not day steps")
    dtype = _float()
    num = steps.days.shape[0]
    (nest0, store0), _, powers, single = _day_powers(params, model, num_bits, dtype)
    lanes0 = jnp.concatenate([nest0, store0]) if model.storage else nest0
    initial = jnp.broadcast_to(lanes0.astype(dtype), (num, lanes0.shape[0]))
    log_lik = day_step_log_likelihood(params, steps, model, gates, dtype)
    live = jnp.sum(jnp.asarray(steps.counts), axis=-1) > 0

    def step(b, x):
        days, first, live, log_lik, untracked = x
        b = jnp.where(first[:, None], initial, b)
        b = _predict_lanes(b, days, untracked, powers, single)
        mass = jnp.sum(b, axis=-1)  # below 1 where day weights made the prediction sub-stochastic
        # The scale: the largest lane of prior times likelihood, a constant to the derivatives
        # (log b would put 1 / b**2 into the Hessian, infinite in float32 for a lane of 1e-20).
        # A lane without mass is left out, not weighed: its likelihood may exceed the scale by
        # more than float32 holds, and its derivative (ruled by that likelihood) would overflow
        # the gradient; one with mass never exceeds it by more than 1 / b.
        held = b > 0
        top = jax.lax.stop_gradient(jnp.max(jnp.where(held, jnp.log(jnp.where(held, b, 1.0)) + log_lik, -1e30),
                                            axis=-1, keepdims=True))
        joint = jnp.where(held, b * jnp.exp(jnp.minimum(log_lik - top, 87.0)), 0.0)
        z = jnp.sum(joint, axis=-1)
        post = jnp.where(live[:, None], joint / z[:, None], b / mass[:, None])
        log_z = jnp.where(live, top[:, 0] + jnp.log(z), 0.0)
        store = post[:, S.NUM_STATES:] if model.storage else jnp.zeros((num, STORAGE_LANES), dtype)
        nest = post[:, :S.NUM_STATES]
        return post, (S.class_probs(fold_storage(nest, store)), log_z)

    xs = tuple(jnp.moveaxis(jnp.asarray(a), 1, 0) for a in (steps.days, steps.first, live, log_lik, steps.untracked))
    _, (cls, log_z) = jax.lax.scan(step, initial, xs)
    return jnp.swapaxes(cls, 0, 1), log_z.T


def label_weights(seq: Sequences, class_weights=None) -> jnp.ndarray:
    """``(S, L)`` weight of each event in the supervised loss (0 where unannotated)."""
    label = jnp.asarray(seq.label)
    w = jnp.ones(5) if class_weights is None else jnp.asarray(class_weights)
    return jnp.where(label >= 0, w[jnp.maximum(label, 0)], 0.0)


def supervised_terms(params: ModelParams, seq: Sequences, num_bits: int, class_weights=None,
                     gates: Gates = Gates()) -> jnp.ndarray:
    """``(S,)`` weighted cross-entropy summed over each sequence's annotated events."""
    cls, _ = filter_sequences(params, seq, num_bits, gates)
    label = jnp.asarray(seq.label)
    p4 = jnp.concatenate([cls, (cls[..., S.EGG] + cls[..., S.LARVA])[..., None]], axis=-1)
    p = jnp.take_along_axis(p4, jnp.maximum(label, 0)[..., None].astype(jnp.int32), axis=-1)[..., 0]
    nll = -jnp.log(jnp.maximum(p, 1e-12))
    return jnp.sum(label_weights(seq, class_weights) * nll, axis=1)


def supervised_loss(params: ModelParams, seq: Sequences, num_bits: int, class_weights=None,
                    gates: Gates = Gates()) -> jnp.ndarray:
    """Mean (weighted) cross-entropy at annotated events."""
    total = jnp.sum(supervised_terms(params, seq, num_bits, class_weights, gates))
    return total / loss_scale(seq, "supervised", class_weights)


def unsupervised_terms(params: ModelParams, seq: Sequences | DaySteps, num_bits: int,
                       gates: Gates = Gates()) -> jnp.ndarray:
    """``(S,)`` minus the log-likelihood of each sequence's recorded outcomes (ungated); ``seq``
    by events or by day step (``sequences.group_days``: the same terms, faster)."""
    if isinstance(seq, DaySteps):
        _, log_z = filter_day_steps(params, seq, num_bits, gates, model="generative")
    else:
        _, log_z = filter_sequences(params, seq, num_bits, gates, model="generative")
    return -jnp.sum(log_z, axis=1)


def unsupervised_loss(params: ModelParams, seq: Sequences | DaySteps, num_bits: int,
                      gates: Gates = Gates()) -> jnp.ndarray:
    """Minus the log-likelihood of every recorded outcome, per observation (ungated)."""
    total = jnp.sum(unsupervised_terms(params, seq, num_bits, gates))
    return total / loss_scale(seq, "unsupervised")


def loss_scale(seq: Sequences | DaySteps, objective: str, class_weights=None) -> jnp.ndarray:
    """What a loss divides its terms' sum by: the (weighted) annotated events for
    ``"supervised"``, the observations for ``"unsupervised"`` (at least 1)."""
    if objective == "supervised":
        return jnp.maximum(jnp.sum(label_weights(seq, class_weights)), 1.0)
    if isinstance(seq, DaySteps):
        return jnp.maximum(jnp.sum(jnp.asarray(seq.counts)), 1.0)
    return jnp.maximum(jnp.sum(jnp.asarray(seq.valid)), 1)
