"""Fixed-interval smoothing of a finished season, in the same batched kernels as the filter.

Per cell the replay is one Markov chain over its events (observations and daily
snapshots): from one event to the next the state moves by ``k`` whole-day steps of the
transition model ``T``, then, for an integrated observation, by the uncertainty mixture
``M = (1 - u) I + (u / 43) 1 1^T`` (a proper Markov kernel), and the observation's
likelihood row weighs it.  The filter is the forward pass of that chain; the smoother adds
the backward pass

    beta_e = T^k M (l_{e+1} * beta_{e+1}),   beta_last = 1,

over the same waves in reverse order, and the smoothed marginal at an event is
``filtered_e * beta_e`` normalised.

Gates.  Sensor C's gate reads the filtered estimate, so whether an observation enters the
chain depends on the data seen before it.  The smoother takes the gate decisions of the
forward pass as fixed (``integrated`` of the filter) and smooths the chain they define;
observations the filter gated out carry no likelihood in either pass.  The same holds for
the rare observation whose likelihood is zero under every state with mass (the filter
ignores it, so does the smoother).

Memory: the forward pass keeps the ``(43,)`` belief of every event, i.e. ``172 bytes x
(observations + snapshots)``, on top of the filter's working set.
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import states as S
from .observations import Observations
from .params import Gates, ModelParams
from .replay import ReplayResult, _scan_chunks_jit, result_from_slots, scatter_slots, snapshot_days
from .schedule import Chunks, Plan, belief_rows, plan_replay
from .sensors import likelihood_rows
from .transition import Chain, build_chain, retrodict_one_day

_TINY = 1e-30


@dataclasses.dataclass(frozen=True)
class SmoothResult:
    """The filter's outputs plus their smoothed counterparts.

    Attributes:
        filtered: the ``ReplayResult`` of the forward pass.
        smoothed_class_prob: ``(M, 4)`` class probabilities at each observation given the whole season.
        smoothed_daily_class_prob: ``(D, N, 4)`` the same at each day boundary (0.25 where unobserved).
        log_likelihood: ``log p(all integrated observations)`` under the model (sum of the filter's
            log normalisers), the quantity whose gradients give the same marginals.
        slot_gates: the forward pass's per-slot ``(integrated, used)`` flags, ``(num_chunks,
            chunk_size)`` each, which ``viterbi.viterbi`` can take instead of filtering again.
    """

    filtered: ReplayResult
    smoothed_class_prob: np.ndarray
    smoothed_daily_class_prob: np.ndarray
    log_likelihood: float
    slot_gates: tuple[np.ndarray, np.ndarray] | None = None


def retrodict_days(values: jnp.ndarray, days: jnp.ndarray, chain: Chain) -> jnp.ndarray:
    """``T^days @ v`` per row (the transpose of ``filter.predict_days``)."""
    def body(d, v):
        return jnp.where((d < days)[:, None], retrodict_one_day(v, chain), v)

    return jax.lax.fori_loop(0, jnp.max(days, initial=0), body, values)


def _backward(params: ModelParams, gates: Gates, messages: jnp.ndarray, chunks: Chunks,
              filtered: jnp.ndarray, integrated: jnp.ndarray, used: jnp.ndarray):
    """Backward pass over chunks given in reverse order; per slot the smoothed class probs."""
    chain = build_chain(params, messages.dtype)
    u = params.uncertainty

    def step(messages, x):
        ch, f, integ, use = x
        beta = messages[ch.cell]
        joint = f * beta
        z = jnp.sum(joint, axis=-1, keepdims=True)
        smoothed = jnp.where(z > _TINY, joint / jnp.where(z > _TINY, z, 1.0), f)
        lik = likelihood_rows(params, ch.sensor, ch.score, ch.confidence, gates, messages.dtype)
        v = jnp.where(use[:, None], lik * beta, beta)
        v = jnp.where(integ[:, None], (1.0 - u) * v + u * jnp.mean(v, axis=-1, keepdims=True), v)
        v = retrodict_days(v, ch.days, chain)
        scale = jnp.max(v, axis=-1, keepdims=True)  # messages are defined up to a constant
        v = jnp.where(scale > _TINY, v / jnp.where(scale > _TINY, scale, 1.0), jnp.ones_like(v))
        messages = messages.at[ch.cell].set(v)
        return messages, S.class_probs(smoothed)

    return jax.lax.scan(step, messages, (chunks, filtered, integrated, used))


_backward_jit = jax.jit(_backward, static_argnames=("gates",), donate_argnums=(2,))


def run_smoother(plan: Plan, params: ModelParams = ModelParams(), gates: Gates = Gates()) -> SmoothResult:
    """Forward and backward pass over a ``Plan`` (see the module docstring)."""
    n = plan.num_cells
    rows = belief_rows(n)
    beliefs = jnp.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, jnp.float32)
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    final, (cls, integ, log_z, used, post) = _scan_chunks_jit(params, gates, beliefs, chunks, keep_beliefs=True)
    reverse = partial(jax.tree_util.tree_map, lambda a: a[::-1])
    messages = jnp.ones((rows, S.NUM_STATES), jnp.float32)
    _, smoothed = _backward_jit(params, gates, messages, reverse(chunks), post[::-1], integ[::-1], used[::-1])
    smoothed = np.asarray(smoothed)[::-1].reshape(-1, S.NUM_CLASSES)
    filtered = result_from_slots(plan, *(np.asarray(a) for a in (cls, integ, log_z, final)))
    smoothed_obs, smoothed_daily = scatter_slots(plan, smoothed, 0.25)
    return SmoothResult(filtered, smoothed_obs, smoothed_daily,
                        float(filtered.log_normalizer.astype(np.float64).sum()), (np.asarray(integ), np.asarray(used)))


def smooth(obs: Observations, num_cells: int, params: ModelParams = ModelParams(),
           days: np.ndarray | None | str = "auto", gates: Gates = Gates(),
           chunk_size: int | None = None) -> SmoothResult:
    """Filter and smooth a season (arguments as ``replay.replay``)."""
    obs.validate(num_cells)
    days_arr = snapshot_days(obs, days)
    result = run_smoother(plan_replay(obs, num_cells, days_arr, gates, chunk_size), params, gates)
    return dataclasses.replace(result, filtered=dataclasses.replace(result.filtered, daily_t=days_arr))
