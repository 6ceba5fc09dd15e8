"""The transition model of §4.4.1 (Fig. A.17, Eq. 4-5), built from ``ModelParams``.

The chain is represented by what it is: every brood state has exactly one *path
successor* (the next day of its stage, or the first day of the next stage; the last egg
day branches to worker and drone larvae) and every state can fall back to *other*.  So a
one-day prediction is a fixed gather along the state axis plus one dot product for the
*other* column, ``O(43)`` per cell instead of the ``43 x 43`` of a dense matrix, and the
structural zeros of the chain stay exactly zero under learning.

Per-day cannibalism ``c`` solves Eq. 5, ``p_total = sum_{i=1}^{N} c (1-c)^{i-1}
= 1 - (1-c)^N``, in closed form ``c = 1 - (1 - p_total)^{1/N}`` (differentiable).
``N`` is the duration of the stage *on the path*: worker and drone larvae (5 / 7 days)
and capped brood (13 / 14 days) each get their own ``c`` so that both paths have the
stage's total cannibalism probability.

Complement rule (the paper: "unspecified transition probabilities are computed as the
complement"): a brood state advances along its path with ``1 - c``; *other* stays with
``1 - egg_emergence``; the last capped day goes to *other* with probability one
(emergence of the adult, or cannibalism on that day).

Early emergence (``ModelParams.early_emergence``, not in the paper; default 0): the
penultimate capped day also moves to *other*, with ``c + (1 - c) q``, and advances with
``(1 - c)(1 - q)``.  The chain keeps one path successor per state, so every kernel that
reads ``Chain`` (native ones included) runs it unchanged.  ``c`` still solves Eq. 5 over the
full stage: a path that emerges early has one day less to be cannibalised on.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import states as S
from .params import ModelParams


def _successors() -> np.ndarray:
    """(43,) path-successor index of every single-successor state; -1 elsewhere."""
    succ = np.full(S.NUM_STATES, -1, dtype=np.int64)
    succ[S.OTHER] = S.EGG_FIRST
    for i in range(S.EGG_FIRST, S.EGG_LAST):
        succ[i] = i + 1
    for sex in (S.WORKER, S.DRONE):
        for i in range(S.LARVA_FIRST[sex], S.LARVA_LAST[sex]):
            succ[i] = i + 1
        succ[S.LARVA_LAST[sex]] = S.CAPPED_FIRST[sex]
        for i in range(S.CAPPED_FIRST[sex], S.CAPPED_LAST[sex]):
            succ[i] = i + 1
    return succ


_SUCCESSOR = _successors()  # the last egg day branches: see _predecessors


def _predecessors() -> np.ndarray:
    """(43,) the single state each state is entered from along a path (0 for *other*)."""
    pred = np.zeros(S.NUM_STATES, dtype=np.int64)
    for i, j in enumerate(_SUCCESSOR):
        if j >= 0:
            pred[j] = i
    for sex in (S.WORKER, S.DRONE):
        pred[S.LARVA_FIRST[sex]] = S.EGG_LAST
    return pred


PREDECESSOR = _predecessors()
_ONE_HOT_OTHER = np.eye(S.NUM_STATES, dtype=np.float32)[S.OTHER]


def _successor_columns() -> tuple[np.ndarray, np.ndarray]:
    """Each state's path successors as two index columns (0 = none: entry_weight[0] is 0)."""
    a = np.where(_SUCCESSOR >= 0, _SUCCESSOR, 0)
    b = np.zeros(S.NUM_STATES, dtype=np.int64)
    a[S.EGG_LAST], b[S.EGG_LAST] = S.LARVA_FIRST[S.WORKER], S.LARVA_FIRST[S.DRONE]
    a[S.OTHER] = S.EGG_FIRST
    for sex in (S.WORKER, S.DRONE):
        a[S.CAPPED_LAST[sex]] = 0  # emergence goes to *other*, counted in to_other
    return a, b


_SUCCESSOR_A, _SUCCESSOR_B = _successor_columns()


def stage_duration(state: int) -> int:
    """Length in days of the stage (on its path) that ``state`` belongs to; 0 for *other*."""
    cls, sex = int(S.STATE_CLASS[state]), int(S.STATE_SEX[state])
    if cls == S.EGG:
        return S.EGG_DAYS
    if cls == S.LARVA:
        return S.LARVA_DAYS[sex]
    if cls == S.CAPPED:
        return S.CAPPED_DAYS[sex]
    return 0


def per_day_cannibalism(total, num_days: int):
    """Per-day probability ``c`` with ``1 - (1-c)^num_days = total`` (Eq. 5, closed form)."""
    return 1.0 - (1.0 - total) ** (1.0 / num_days)


class Chain(NamedTuple):
    """The transition model in path form (a pytree of arrays).

    Attributes:
        advance: ``(43,)`` probability of moving to the path successor in one day
            (for *other*: the egg-emergence probability).
        to_other: ``(43,)`` probability of moving to *other* in one day.
        entry_weight: ``(43,)`` factor on the predecessor's advancing mass when entering a state
            (the worker / drone share at the egg→larva branch, 1 elsewhere, 0 for *other*).
    """

    advance: jnp.ndarray
    to_other: jnp.ndarray
    entry_weight: jnp.ndarray


def build_chain(params: ModelParams, dtype=jnp.float32) -> Chain:
    """The one-day transition model of ``params`` (differentiable in every parameter)."""
    cann = {S.EGG: params.egg_cannibalism, S.LARVA: params.larva_cannibalism,
            S.CAPPED: params.capped_cannibalism}
    per_state_c = []
    for i in range(S.NUM_STATES):
        cls = int(S.STATE_CLASS[i])
        per_state_c.append(0.0 if cls == S.OTHER else per_day_cannibalism(cann[cls], stage_duration(i)))
    c = jnp.stack([jnp.asarray(x, dtype) for x in per_state_c])
    terminal = np.zeros(S.NUM_STATES, dtype=bool)
    penultimate = np.zeros(S.NUM_STATES, dtype=bool)
    for sex in (S.WORKER, S.DRONE):
        terminal[S.CAPPED_LAST[sex]] = True
        penultimate[S.CAPPED_LAST[sex] - 1] = True
    emergence = jnp.asarray(params.egg_emergence, dtype)
    # c + (1 - c) q, not 1 - (1 - c)(1 - q): float32 would round a small c away.
    early = jnp.where(jnp.asarray(penultimate), jnp.asarray(params.early_emergence, dtype), 0.0)
    advance = jnp.where(jnp.asarray(terminal), 0.0, (1.0 - c) * (1.0 - early)).at[S.OTHER].set(emergence)
    to_other = jnp.where(jnp.asarray(terminal), 1.0, c + (1.0 - c) * early).at[S.OTHER].set(1.0 - emergence)
    ratio = jnp.asarray(params.worker_drone_ratio, dtype)
    entry = jnp.ones(S.NUM_STATES, dtype).at[S.OTHER].set(0.0)
    entry = entry.at[S.LARVA_FIRST[S.WORKER]].set(ratio / (ratio + 1.0))
    entry = entry.at[S.LARVA_FIRST[S.DRONE]].set(1.0 / (ratio + 1.0))
    return Chain(advance.astype(dtype), to_other.astype(dtype), entry)


def predict_one_day(beliefs: jnp.ndarray, chain: Chain) -> jnp.ndarray:
    """One prediction step (Eq. 2) for every row.

    Args:
        beliefs: ``(..., 43)``.
        chain: the transition model.

    Returns:
        ``(..., 43)`` beliefs one day later.
    """
    moving = beliefs * chain.advance
    # entry_weight[OTHER] is 0, so column 0 of `entered` is empty and *other* is added in.
    entered = jnp.take(moving, jnp.asarray(PREDECESSOR), axis=-1) * chain.entry_weight
    other = jnp.sum(beliefs * chain.to_other, axis=-1, keepdims=True)
    return entered + other * jnp.asarray(_ONE_HOT_OTHER, beliefs.dtype)


def retrodict_one_day(values: jnp.ndarray, chain: Chain) -> jnp.ndarray:
    """The backward step ``T @ v`` (column vectors): ``v`` one day earlier.

    ``(T v)_i = advance_i * sum_{j entered from i} entry_j v_j + to_other_i * v_other``.

    Args:
        values: ``(..., 43)`` a function of the state (e.g. a backward message).
    """
    weighted = values * chain.entry_weight
    onward = (jnp.take(weighted, jnp.asarray(_SUCCESSOR_A), axis=-1)
              + jnp.take(weighted, jnp.asarray(_SUCCESSOR_B), axis=-1))
    return chain.advance * onward + chain.to_other * values[..., S.OTHER:S.OTHER + 1]


def transition_matrix(chain: Chain) -> jnp.ndarray:
    """Dense ``(43, 43)`` matrix ``T[i, j] = p(H_t = j | H_{t-1} = i)`` of the chain."""
    eye = jnp.eye(S.NUM_STATES, dtype=chain.advance.dtype)
    return predict_one_day(eye, chain)
