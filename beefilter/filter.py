"""Batched filter kernels: whole-day prediction and gated measurement update (Eq. 2-3).

Pure functions of arrays, in the spirit of dynamax's ``hmm_filter``: they see beliefs
``(K, 43)``, a ``Chain`` and likelihood rows; sensor tables and gating live in
``sensors``.  Rows are independent cells, so every function is vectorised over rows.

Normalisation: the posterior is ``prior * likelihood / z``.  Every default likelihood is
positive and the uncertainty mixture keeps every prior entry positive, so ``z > 0``.  With
user parameters an observation can have zero likelihood under all states that carry
mass (``z`` below ``_TINY``, or not finite): such an observation is treated as
uninformative and the belief stays as predicted (with the uncertainty mixed in).  No row
ever becomes NaN, infinite or all zero.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import states as S
from .generative import BACKFILLED
from .transition import Chain, predict_one_day

_TINY = 1e-30


def untracked_flag(untracked: jnp.ndarray | None, d) -> jnp.ndarray | None:
    """``(K,)`` bool: day ``d`` (a scalar, or ``(K,)`` one per row) of each row's prediction is
    untracked (``beefilter.untracked``), from ``untracked`` ``(K, U)``; None where no day can be
    (``U`` = 0 or no flags given)."""
    if untracked is None or untracked.shape[-1] == 0:
        return None
    width = untracked.shape[-1]
    index = jnp.broadcast_to(jnp.asarray(d), untracked.shape[:-1])
    got = jnp.take_along_axis(untracked, jnp.clip(index, 0, width - 1)[..., None], axis=-1)[..., 0]
    return (index >= 0) & (index < width) & got


def weight_on(day_weight: jnp.ndarray | None, flag: jnp.ndarray | None):
    """The day weight of each row on a day: ``day_weight`` ``(43,)``, or ``(K, 43)`` with 1 on the
    rows whose day is untracked (``flag`` ``(K,)``); None for no weight."""
    if day_weight is None or flag is None:
        return day_weight
    return jnp.where(flag[:, None], jnp.ones_like(day_weight), day_weight)


def predict_days(beliefs: jnp.ndarray, days: jnp.ndarray, chain: Chain,
                 max_days: int | None = None, day_weight: jnp.ndarray | None = None,
                 untracked: jnp.ndarray | None = None) -> jnp.ndarray:
    """Predict every row by its own whole number of days (Eq. 2 applied ``days[i]`` times).

    The loop runs ``max(days)`` one-day steps over the rows, each row frozen once its own
    count is reached, so memory stays ``O(K x 43)`` whatever the mix of gaps.

    Args:
        beliefs: ``(K, 43)``.
        days: ``(K,)`` non-negative integers.
        chain: the transition model.
        max_days: a static bound on ``days`` (needed for reverse-mode differentiation,
            which cannot pass a loop of data-dependent length); ``None`` loops
            ``max(days)`` times.
        day_weight: ``(43,)`` multiplied into each day's prediction, per state entered
            (the generative model's days without an E row, ``generative.day_weights``).
        untracked: ``(K, U)`` bool, the days of each row's prediction that carry no day weight
            (the robot was down, ``beefilter.untracked``); None: none.

    Returns:
        ``(K, 43)`` predicted beliefs.
    """
    def body(d, b):
        w = weight_on(day_weight, untracked_flag(untracked, d))
        nb = predict_one_day(b, chain)
        nb = nb if w is None else nb * w
        return jnp.where((d < days)[:, None], nb, b)

    if max_days is None:
        return jax.lax.fori_loop(0, jnp.max(days, initial=0), body, beliefs)
    return jax.lax.fori_loop(0, max_days, body, beliefs)


def predict_days_storage(beliefs: jnp.ndarray, storage: jnp.ndarray, days: jnp.ndarray, chain: Chain,
                         max_days: int | None = None, day_weight: jnp.ndarray | None = None,
                         storage_step=None, backfill=0.0, untracked: jnp.ndarray | None = None,
                         untracked_step=None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``predict_days`` for beliefs with the storage lanes beside them (``beefilter.generative``).

    Each day the brood states take their step (times ``day_weight``), and ``backfill`` of the
    mass the step moved from brood states into *other* (cells emptied that day) goes to the
    back-filled lane instead, weighted like *other*; the storage lanes take their own step
    ``storage_step`` (open storage and back-filled nectar capped as honey, all weighted by a
    storage cell's day weight).  ``backfill = 0`` and an identity step give exactly ``predict_days``.  On an
    untracked day (``untracked``) nothing is weighted and the lanes take ``untracked_step``.

    Args:
        beliefs: ``(K, 43)``; storage: ``(K, 3)``; days: ``(K,)``; storage_step: ``(3, 3)``
            (None: the identity); backfill: a scalar; untracked: ``(K, U)`` bool or None;
            untracked_step: ``(3, 3)``, the storage step without its weight (None: ``storage_step``).

    Returns:
        ``(K, 43)`` predicted beliefs and ``(K, 3)`` storage lanes.
    """
    emptying = emptied_rates(chain)
    step = jnp.eye(storage.shape[-1], dtype=storage.dtype) if storage_step is None else storage_step
    free_step = step if untracked_step is None else untracked_step

    def body(d, carry):
        b, s = carry
        flag = untracked_flag(untracked, d)
        w = weight_on(day_weight, flag)
        w_other = 1.0 if w is None else w[..., S.OTHER]
        flow = backfill * w_other * jnp.sum(b * emptying, axis=-1)
        nb = predict_one_day(b, chain)
        nb = nb if w is None else nb * w
        nb = nb.at[:, S.OTHER].add(-flow)
        ns = s @ step if flag is None else jnp.where(flag[:, None], s @ free_step, s @ step)
        ns = ns.at[:, BACKFILLED].add(flow)
        live = d < days
        return jnp.where(live[:, None], nb, b), jnp.where(live[:, None], ns, s)

    steps = jnp.max(days, initial=0) if max_days is None else max_days
    return jax.lax.fori_loop(0, steps, body, (beliefs, storage))


def emptied_rates(chain: Chain) -> jnp.ndarray:
    """``(43,)`` each state's one-day probability of being emptied: moving to *other* from a
    brood state (emergence or removal); 0 for *other* itself."""
    return chain.to_other.at[S.OTHER].set(0.0)


class Update(NamedTuple):
    """Result of ``update``.

    Attributes:
        beliefs: ``(K, 43)`` posterior (or the unchanged prior where not integrated).
        log_normalizer: ``(K,)`` ``log p(z | past)`` of integrated rows, 0 elsewhere.
        used: ``(K,)`` rows whose likelihood entered the posterior (integrated and not zero).
    """

    beliefs: jnp.ndarray
    log_normalizer: jnp.ndarray
    used: jnp.ndarray


def add_uncertainty(beliefs: jnp.ndarray, weight) -> jnp.ndarray:
    """Mix ``weight`` of the uniform distribution into each row ("5% uncertainty", §4.4.1)."""
    return (1.0 - weight) * beliefs + weight / S.NUM_STATES


def update(prior: jnp.ndarray, likelihood: jnp.ndarray, integrate: jnp.ndarray,
           uncertainty) -> Update:
    """Measurement update (Eq. 3) with the uncertainty mixture, for the rows in ``integrate``.

    Args:
        prior: ``(K, 43)`` predicted beliefs.
        likelihood: ``(K, 43)`` ``p(z | state)`` per row.
        integrate: ``(K,)`` bool; rows that are False are returned unchanged.
        uncertainty: weight of the uniform mixture.
    """
    mixed = add_uncertainty(prior, uncertainty)
    joint = mixed * likelihood
    z = jnp.sum(joint, axis=-1)
    ok = jnp.isfinite(z) & (z > _TINY)
    safe_z = jnp.where(ok, z, 1.0)
    post = jnp.where(ok[:, None], joint / safe_z[:, None], mixed)
    post = jnp.where(integrate[:, None], post, prior)
    log_z = jnp.where(integrate & ok, jnp.log(safe_z), 0.0)
    return Update(post, log_z, integrate & ok)
