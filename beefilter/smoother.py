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

Every model of ``beefilter.model`` runs here.  A model with a day weight ``w`` (the
generative model's days without an E row) predicts by ``T diag(w)`` per day, so its backward
step is ``diag(w) T`` per day; its storage hypothesis is three more lanes beside the brood
states (open storage, capped honey and back-filled nectar), weighted by the storage rows and stepped by
``storage_step`` per day.  The generative
model integrates every row and mixes in no uniform jumps (``u = 0``).

Gates.  Sensor C's gate reads the filtered estimate, so whether an observation enters the
chain depends on the data seen before it.  The smoother takes the gate decisions of the
forward pass as fixed (``integrated`` of the filter) and smooths the chain they define;
observations the filter gated out carry no likelihood in either pass.  The same holds for
the rare observation whose likelihood is zero under every state with mass (the filter
ignores it, so does the smoother).

Memory: the forward pass keeps the ``(43,)`` belief and the three storage weights of every
event, i.e. ``184 bytes x (observations + snapshots)``, on top of the filter's working set.
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import states as S
from .echo import REPEATED_LAYING
from .observations import Observations
from .params import Gates, ModelParams
from .sensors import resets_clock
from .generative import BACKFILLED, NUM_LANES, STORAGE_LANES, fold_storage
from .filter import emptied_rates, untracked_flag, weight_on
from .model import PAPER, BroodModel, get_model
from .replay import ReplayResult, _scan_chunks_jit, final_beliefs, first_by_row, result_from_slots, scatter_slots, snapshot_days
from .schedule import Chunks, Plan, belief_rows, plan_replay
from .transition import Chain, build_chain, retrodict_one_day
from .untracked import UNTRACKED_GAP_DAYS, untracked_windows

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


def retrodict_days(values: jnp.ndarray, days: jnp.ndarray, chain: Chain,
                   day_weight: jnp.ndarray | None = None, untracked: jnp.ndarray | None = None) -> jnp.ndarray:
    """``(T diag(w))^days @ v`` per row: the transpose of ``filter.predict_days``, whose day
    multiplies the prediction by ``day_weight`` (``w``) after the step, but on its untracked days
    (``untracked`` ``(K, U)``).  Step ``d`` back undoes the prediction's day ``days - 1 - d``."""
    def body(d, v):
        w = weight_on(day_weight, untracked_flag(untracked, days - 1 - d))
        a = v if w is None else v * w
        return jnp.where((d < days)[:, None], retrodict_one_day(a, chain), v)

    return jax.lax.fori_loop(0, jnp.max(days, initial=0), body, values)


def retrodict_days_storage(values: jnp.ndarray, storage_values: jnp.ndarray, days: jnp.ndarray, chain: Chain,
                           day_weight: jnp.ndarray | None, storage_step: jnp.ndarray,
                           backfill, untracked: jnp.ndarray | None = None,
                           untracked_step: jnp.ndarray | None = None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The backward messages ``days`` earlier of the brood states ``(K, 43)`` and the storage
    lanes ``(K, 3)`` (``values``, ``storage_values`` at the end), for a model whose back-filled
    lane takes in ``backfill`` of the cells emptied each day and whose lanes step by
    ``storage_step`` ``(3, 3)`` (``untracked_step`` on untracked days): the transpose of
    ``filter.predict_days_storage``.  A day back, a brood state's emptying leads to *other* with
    ``1 - backfill`` and to back-filled nectar with ``backfill``."""
    emptying = emptied_rates(chain)
    free_step = storage_step if untracked_step is None else untracked_step

    def body(d, carry):
        v, vs = carry
        flag = untracked_flag(untracked, days - 1 - d)
        w = weight_on(day_weight, flag)
        w_other = 1.0 if w is None else w[..., S.OTHER]
        a = v if w is None else v * w
        back = retrodict_one_day(a, chain) + (backfill * w_other * (vs[:, BACKFILLED] - v[:, S.OTHER]))[:, None] * emptying
        back_s = vs @ storage_step.T if flag is None else jnp.where(flag[:, None], vs @ free_step.T, vs @ storage_step.T)
        live = d < days
        return jnp.where(live[:, None], back, v), jnp.where(live[:, None], back_s, vs)

    return jax.lax.fori_loop(0, jnp.max(days, initial=0), body, (values, storage_values))


def laid_by_e_row(params: ModelParams, confidence: jnp.ndarray) -> jnp.ndarray:
    """``(K,)`` the share of an integrated E row's ``egg_d1`` likelihood that is this cell's own
    laying, seen as it happened (E positioned on the right cell), not a row that fell on a cell
    laid in earlier (``sensors.likelihood_rows``' E row)."""
    own = confidence * params.e_correct
    return own / jnp.maximum(own + (1.0 - confidence) * params.e_incorrect, _TINY)


def _backward(params: ModelParams, gates: Gates, messages: jnp.ndarray, chunks: Chunks,
              filtered: jnp.ndarray, integrated: jnp.ndarray, used: jnp.ndarray, model: BroodModel = PAPER):
    """Backward pass over chunks given in reverse order; per slot the smoothed class probs.

    ``messages``: ``(rows, 46)``, the brood states' backward message and, in lanes 43-45, the
    storage lanes' (0 for a model without them, whose forward weight there is 0), with ``(rows,)``
    the ``laid_by_e_row`` of an E row later in the same clock step (0 where none); ``filtered``:
    ``(slots, 46)`` likewise, the forward pass's belief right after each event.

    The chain's state holds over a clock step, and an integrated E row starts a new step
    (§5.5.3): a laying the row sees at ``t`` enters ``egg_d1`` at the old step's start, up to a
    day before ``t``.  The row is the laying itself, so at the events of that step before it
    (a snapshot, a B row) the cell held no egg yet: there the share of ``egg_d1`` that the row
    explains (``laid_by_e_row``) is reported as *other*.  Without this a seen laying counts
    about half a day too many as an egg (smoothed egg totals 10 % high in the ``paper`` world at
    fitted rates, experiments/README.md)."""
    dtype = messages[0].dtype
    chain = build_chain(params, dtype)
    u = model.uncertainty(params)
    weight, storage_step = model.day_weight(params, dtype), model.storage_step(params, dtype)
    free_step = model.storage_step(params, dtype, tracked=False)
    backfill = model.backfill(params, dtype)

    def step(carry, x):
        messages, laid_ahead = carry  # laid_ahead: (rows,) laid_by_e_row of an E row later in this step
        ch, f, integ, use = x
        beta = messages[ch.cell]
        joint = f * beta
        z = jnp.sum(joint, axis=-1, keepdims=True)
        smoothed = jnp.where(z > _TINY, joint / jnp.where(z > _TINY, z, 1.0), f)
        ahead = laid_ahead[ch.cell]
        not_yet = smoothed[:, S.EGG_FIRST] * ahead
        smoothed = smoothed.at[:, S.EGG_FIRST].add(-not_yet).at[:, S.OTHER].add(not_yet)
        # a repeated E row is not the step's laying (schedule.repeated_layings): the first one is
        resets = ch.is_obs & integ & resets_clock(ch.sensor, ch.score, gates) & (ch.repeat != REPEATED_LAYING)
        # what the cell's previous event sees ahead: this row, or what lay ahead of it in the same step
        laid_ahead = laid_ahead.at[ch.cell].set(jnp.where(
            ch.days == 0, jnp.where(resets, laid_by_e_row(params, ch.confidence).astype(dtype), ahead),
            jnp.zeros_like(ahead)))
        nest_lik, store_lik = model.rows(params, ch.sensor, ch.score, ch.confidence, gates, dtype, ch.repeat)
        lik = jnp.concatenate([nest_lik, store_lik], axis=-1)
        v = jnp.where(use[:, None], lik * beta, beta)
        lanes = slice(None) if model.storage else slice(0, S.NUM_STATES)  # the mixture's support
        mixed = (1.0 - u) * v[:, lanes] + u * jnp.mean(v[:, lanes], axis=-1, keepdims=True)
        v = v.at[:, lanes].set(jnp.where(integ[:, None], mixed, v[:, lanes]))
        if model.storage:
            nest, store = retrodict_days_storage(v[:, :S.NUM_STATES], v[:, S.NUM_STATES:], ch.days, chain, weight,
                                                 storage_step, backfill, ch.untracked, free_step)
        else:
            nest = retrodict_days(v[:, :S.NUM_STATES], ch.days, chain, weight, ch.untracked)
            store = jnp.zeros((*ch.days.shape, STORAGE_LANES), dtype)
        v = jnp.concatenate([nest, store], axis=-1)
        scale = jnp.max(v, axis=-1, keepdims=True)  # messages are defined up to a constant
        v = jnp.where(scale > _TINY, v / jnp.where(scale > _TINY, scale, 1.0), jnp.ones_like(v))
        messages = messages.at[ch.cell].set(v)
        return (messages, laid_ahead), S.class_probs(fold_storage(smoothed[:, :S.NUM_STATES], smoothed[:, S.NUM_STATES:]))

    return jax.lax.scan(step, messages, (chunks, filtered, integrated, used))


_backward_jit = jax.jit(_backward, static_argnames=("gates", "model"), donate_argnums=(2,))


def run_smoother(plan: Plan, params: ModelParams | None = None, gates: Gates = Gates(),
                 filter: str | BroodModel = "paper", first=None) -> SmoothResult:
    """Forward and backward pass over a ``Plan`` under a model of ``beefilter.model`` (see
    the module docstring); ``first`` as ``replay.run_plan``'s (the first beliefs enter the
    forward pass only: the backward messages do not depend on them)."""
    model = get_model(filter)
    params = model.default_params() if params is None else params
    n = plan.num_cells
    rows = belief_rows(n)
    beliefs = jnp.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, jnp.float32)
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    (final, storage), (cls, integ, log_z, used, post, store) = _scan_chunks_jit(
        params, gates, beliefs, chunks, keep_beliefs=True, model=model, first=first_by_row(first, plan, rows))
    reverse = partial(jax.tree_util.tree_map, lambda a: a[::-1])
    filtered = jnp.concatenate([post, store], axis=-1)
    messages = jnp.ones((rows, NUM_LANES), jnp.float32)
    carry = (messages, jnp.zeros((rows,), jnp.float32))
    _, smoothed = _backward_jit(params, gates, carry, reverse(chunks), filtered[::-1], integ[::-1],
                                used[::-1], model=model)
    smoothed = np.asarray(smoothed)[::-1].reshape(-1, S.NUM_CLASSES)
    filtered = result_from_slots(plan, *(np.asarray(a) for a in (cls, integ, log_z)),
                                 final_beliefs(final, storage, model))
    smoothed_obs, smoothed_daily = scatter_slots(plan, smoothed, 0.25)
    return SmoothResult(filtered, smoothed_obs, smoothed_daily,
                        float(filtered.log_normalizer.astype(np.float64).sum()), (np.asarray(integ), np.asarray(used)))


def smooth(obs: Observations, num_cells: int, params: ModelParams | None = None,
           days: np.ndarray | None | str = "auto", gates: Gates = Gates(),
           chunk_size: int | None = None, filter: str | BroodModel = "paper", first=None,
           down_time_gap: float = UNTRACKED_GAP_DAYS) -> SmoothResult:
    """Filter and smooth a season (arguments as ``replay.replay``; every model of
    ``beefilter.model``)."""
    obs.validate(num_cells)
    days_arr = snapshot_days(obs, days)
    plan = plan_replay(obs, num_cells, days_arr, gates, chunk_size, untracked_windows(obs.t, down_time_gap))
    result = run_smoother(plan, params, gates, filter, first)
    return dataclasses.replace(result, filtered=dataclasses.replace(result.filtered, daily_t=days_arr))
