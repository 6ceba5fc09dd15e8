"""Forecasts from a filter state with no further observations (§5.6.4).

``predict_ahead`` is the belief ``k`` days ahead; ``forecast`` walks a horizon day by day
and reports, per cell, the class probabilities of every day and when capping is expected:

* ``capping_prob[d]``: probability that the cell is capped on day ``d`` exactly, i.e. that
  it is in the first capped day (worker or drone) then; the first capped day can only be
  entered from the last larval day, so these are the probabilities of the capping event.
* ``capping_day``: the most likely day of that event within the horizon (1..H), with its
  probability ``capping_day_prob`` (small for cells with no brood: threshold on it).
* ``first_capped_day``: the first day ``d`` (0..H) at which *capped brood* is the most
  likely class, the criterion §5.6.3-5.6.4 evaluate; -1 if it never is within the horizon.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import states as S
from .filter import predict_days
from .params import ModelParams
from .transition import build_chain, predict_one_day


class Forecast(NamedTuple):
    """Result of ``forecast`` (horizon ``H``, ``N`` cells)."""

    class_probs: jnp.ndarray  # (H + 1, N, 4)
    capping_prob: jnp.ndarray  # (H + 1, N)
    capping_day: jnp.ndarray  # (N,) int32 in 1..H
    capping_day_prob: jnp.ndarray  # (N,)
    first_capped_day: jnp.ndarray  # (N,) int32 in 0..H, -1 for never


def predict_ahead(beliefs: jnp.ndarray, days: int | jnp.ndarray, params: ModelParams = ModelParams()) -> jnp.ndarray:
    """Beliefs ``days`` ahead with no observation.

    Args:
        beliefs: ``(N, 43)`` filter state.
        days: a whole number of days, or ``(N,)`` per cell.

    Returns:
        ``(N, 43)``.
    """
    beliefs = jnp.asarray(beliefs)
    days = jnp.broadcast_to(jnp.asarray(days, jnp.int32), beliefs.shape[:1])
    return predict_days(beliefs, days, build_chain(params, beliefs.dtype))


@partial(jax.jit, static_argnames=("horizon",))
def forecast(beliefs: jnp.ndarray, horizon: int, params: ModelParams = ModelParams()) -> Forecast:
    """Day-by-day forecast of ``horizon`` days from the state ``beliefs`` ``(N, 43)``."""
    chain = build_chain(params, beliefs.dtype)
    first_capped = jnp.asarray([S.CAPPED_FIRST[S.WORKER], S.CAPPED_FIRST[S.DRONE]])

    def step(b, _):
        nb = predict_one_day(b, chain)
        return nb, (S.class_probs(nb), nb[:, first_capped].sum(-1))

    _, (cls, cap) = jax.lax.scan(step, beliefs, None, length=horizon)
    cls = jnp.concatenate([S.class_probs(beliefs)[None], cls])
    cap = jnp.concatenate([beliefs[:, first_capped].sum(-1)[None], cap])
    day = jnp.argmax(cap[1:], axis=0).astype(jnp.int32) + 1
    is_capped = jnp.argmax(cls, axis=-1) == S.CAPPED
    first = jnp.where(is_capped.any(0), jnp.argmax(is_capped, axis=0), -1).astype(jnp.int32)
    return Forecast(cls, cap, day, jnp.take_along_axis(cap, day[None], 0)[0], first)
