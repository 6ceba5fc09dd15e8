"""Most likely state path of every cell (Viterbi, max-product over the replay's chain).

The chain is the smoother's (see ``smoother``): whole-day steps of ``T``, the uncertainty
mixture before each integrated observation, the observation's likelihood; gate decisions
from the forward filter.  The forward max-product pass runs in the batched chunks on
log-scores.  A one-day step needs a back-pointer only for *other* (every other state has
a single predecessor; back-filled nectar's and capped honey's are packed beside it), and the
mixture needs one argmax and a "jumped" flag per state, so the pass keeps ``2 max_days + 46``
bytes per event.  Backtracking walks the waves in reverse
on the host, vectorised over the cells of each chunk.  The model (``beefilter.model``)
gives the first belief, the day weights and, for a model with storage cells, three more lanes:
open storage, which nothing enters; back-filled nectar, which only back-filling enters (a cell
emptied of brood, ``BroodModel.backfill``); and capped honey, which the other two enter and
nothing leaves.  A day's back-pointer then also says whether, and from which state, the
back-filled lane's best path was filled that day, and whether, and from which lane, capped
honey's was capped that day.

``timeline`` turns the daily path into brood episodes: laying, capping and end times, sex
and fate, the per-cell table a finished season is summarised by.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import states as S
from .params import Gates, ModelParams
from .filter import untracked_flag
from .generative import BACKFILL_LANE, HONEY_LANE, NUM_LANES, STORAGE_LANE, STORAGE_LANES
from .model import PAPER, BroodModel, get_model
from .replay import _scan_chunks_jit, first_by_row, first_rows
from .schedule import Chunks, Plan, belief_rows
from .transition import PREDECESSOR, build_chain, transition_matrix

_NEG = -1e30
STORAGE, HONEY, FILLED = STORAGE_LANE, HONEY_LANE, BACKFILL_LANE  # open storage, capped honey, back-filled
# A day's back-pointer (int16): *other*'s predecessor, plus BACKFILLED where the back-filled lane's
# best path was filled that day, plus FILL_FROM times the brood state it was emptied from (< 43),
# plus CAPPED_TODAY where capped honey's best path was open storage the day before, or
# CAPPED_FILLED where it was back-filled nectar.
BACKFILLED, FILL_FROM, CAPPED_TODAY, CAPPED_FILLED = 64, 128, 8192, 16384


def _viterbi_forward(params: ModelParams, gates: Gates, scores: jnp.ndarray, chunks: Chunks,
                     integrated: jnp.ndarray, used: jnp.ndarray, max_days: int, model: BroodModel = PAPER,
                     first: tuple[jnp.ndarray, jnp.ndarray] | None = None):
    """Max-product over 46 lanes: the 43 states and, in lanes 43-45, the storage lanes of a
    model that has them (``_NEG`` for a model without); ``first`` as ``replay._scan_chunks``'."""
    dtype = jnp.float32
    chain = build_chain(params, dtype)
    pred = jnp.asarray(PREDECESSOR)
    # log T[pred[j], j] for every state entered along a path; *other* is handled by its own max.
    log_step = jnp.maximum(jnp.log(jnp.take(chain.advance, pred) * chain.entry_weight), _NEG)
    log_step = jnp.where(jnp.arange(S.NUM_STATES) == S.OTHER, _NEG, log_step)
    log_to_other = jnp.maximum(jnp.log(chain.to_other), _NEG)
    weight = model.day_weight(params, dtype)
    log_w = jnp.zeros(S.NUM_STATES, dtype) if weight is None else jnp.maximum(jnp.log(weight), _NEG)
    log_store = jnp.maximum(jnp.log(model.storage_step(params, dtype)), _NEG)  # (3, 3)
    log_free_store = jnp.maximum(jnp.log(model.storage_step(params, dtype, tracked=False)), _NEG)
    start_of = first_rows(*model.first(params, transition_matrix(chain)), first, dtype,
                          model.first_weight(params, dtype))

    def log_start(cell):
        start, store0 = start_of(cell)
        start = jnp.broadcast_to(start, (cell.shape[0], S.NUM_STATES))
        store0 = jnp.broadcast_to(store0, (cell.shape[0], STORAGE_LANES))
        return jnp.maximum(jnp.log(jnp.concatenate([start, store0], axis=-1)), _NEG)
    u = model.uncertainty(params)
    log_stay = jnp.log(1.0 - u + u / S.NUM_STATES)
    log_jump = jnp.maximum(jnp.log(u / S.NUM_STATES), _NEG)

    q = model.backfill(params, dtype)
    log_fill, log_unfilled = jnp.maximum(jnp.log(q), _NEG), jnp.log1p(-q)
    emptied = jnp.arange(S.NUM_STATES) != S.OTHER  # a step from these into *other* empties a cell

    def day(carry, d):
        delta, days, untracked = carry
        flag = untracked_flag(untracked, d)  # an untracked day carries no weight (beefilter.untracked)
        lw = log_w if flag is None else jnp.where(flag[:, None], 0.0, log_w)
        log_w_other = lw[..., S.OTHER]
        ls = log_store if flag is None else jnp.where(flag[:, None, None], log_free_store, log_store)
        nest = delta[:, :S.NUM_STATES]
        cand = nest + log_to_other
        # into *other*: staying empty, or emptied and not back-filled
        to_other = cand + jnp.where(emptied, log_unfilled, 0.0)
        bp = jnp.argmax(to_other, axis=-1)
        new = jnp.take(nest, pred, axis=-1) + log_step
        new = new.at[:, S.OTHER].set(jnp.max(to_other, axis=-1)) + lw
        # open storage stays; back-filled nectar stays, or takes in a cell emptied and back-filled this day
        fill = jnp.where(emptied, cand, _NEG)
        stay, filled = delta[:, FILLED] + ls[..., 2, 2], jnp.max(fill, axis=-1) + log_fill + log_w_other
        # capped honey stays, or open storage or back-filled nectar is capped this day
        kept, capped = delta[:, HONEY] + ls[..., 1, 1], delta[:, STORAGE] + ls[..., 0, 1]
        capped_filled = delta[:, FILLED] + ls[..., 2, 1]
        honey = jnp.maximum(kept, jnp.maximum(capped, capped_filled))
        new = jnp.concatenate([new, (delta[:, STORAGE] + ls[..., 0, 0])[:, None], honey[:, None],
                               jnp.maximum(stay, filled)[:, None]], axis=-1)
        delta = jnp.where((d < days)[:, None], new, delta)
        from_storage = (capped > kept) & (capped >= capped_filled)
        from_filled = (capped_filled > kept) & (capped_filled > capped)
        packed = (bp + jnp.where(filled > stay, BACKFILLED, 0) + FILL_FROM * jnp.argmax(fill, axis=-1)
                  + jnp.where(from_storage, CAPPED_TODAY, 0) + jnp.where(from_filled, CAPPED_FILLED, 0))
        return (delta, days, untracked), packed.astype(jnp.int16)

    def step(scores, x):
        ch, integ, use = x
        delta = jnp.where(ch.first[:, None], log_start(ch.cell), scores[ch.cell])
        (delta, _, _), bp_days = jax.lax.scan(day, (delta, ch.days, ch.untracked), jnp.arange(max_days))
        nest = delta[:, :S.NUM_STATES]  # the uniform mixture jumps between brood states only
        best = jnp.max(nest, axis=-1, keepdims=True)
        bp_mix = jnp.argmax(nest, axis=-1)
        jumped = (best + log_jump) > (nest + log_stay)
        mixed = jnp.where(jumped, best + log_jump, nest + log_stay)
        nest = jnp.where(integ[:, None], mixed, nest)
        nest_lik, store_lik = model.rows(params, ch.sensor, ch.score, ch.confidence, gates, dtype, ch.repeat)
        lik = jnp.concatenate([nest_lik, store_lik], axis=-1)
        delta = jnp.concatenate([nest, delta[:, S.NUM_STATES:]], axis=-1)
        delta = jnp.where(use[:, None], delta + jnp.maximum(jnp.log(lik), _NEG), delta)
        delta = delta - jnp.max(delta, axis=-1, keepdims=True)
        scores = scores.at[ch.cell].set(delta)
        return scores, (bp_days.T, bp_mix.astype(jnp.int8), jumped & integ[:, None])

    return jax.lax.scan(step, scores, (chunks, integrated, used))


_viterbi_forward_jit = jax.jit(_viterbi_forward, static_argnames=("gates", "max_days", "model"))


@dataclasses.dataclass(frozen=True)
class ViterbiPath:
    """The most likely path.

    Attributes:
        node_state: ``(num_slots,)`` state at each planned event (-1 for padding).
        cell, t, state: ``(P,)`` the path as rows sorted by (cell, time): every event and every
            whole-day step in between, with its time.
    """

    node_state: np.ndarray
    cell: np.ndarray
    t: np.ndarray
    state: np.ndarray


def viterbi(plan: Plan, params: ModelParams | None = None, gates: Gates = Gates(),
            slot_gates: tuple[np.ndarray, np.ndarray] | None = None,
            filter: str | BroodModel = "paper", first=None) -> ViterbiPath:
    """Most likely state path of every cell of a planned season.

    Args:
        slot_gates: the filter's per-slot ``(integrated, used)`` flags for this plan and these
            parameters (``SmoothResult.slot_gates``); ``None`` runs the filter to get them.
        filter: the model (``beefilter.model``) or its name.  A cell whose most likely path
            is a storage cell (models with storage cells) is *other* at every step.
        first: ``premap.FirstBeliefs``, each cell's belief at its first row (as
            ``replay.run_plan``'s; None for the model's own); the same as the filter's that
            gave ``slot_gates``.
    """
    model = get_model(filter)
    params = model.default_params() if params is None else params
    n = plan.num_cells
    rows = belief_rows(n)
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    if slot_gates is None:
        beliefs = jnp.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, jnp.float32)
        _, (_, integ, _, used) = _scan_chunks_jit(params, gates, beliefs, chunks, model=model,
                                                  first=first_by_row(first, plan, rows))
    else:
        integ, used = (jnp.asarray(a) for a in slot_gates)
    max_days = max(1, int(plan.chunks.days.max(initial=0)))
    final, (bp_days, bp_mix, jumped) = _viterbi_forward_jit(
        params, gates, jnp.zeros((rows, NUM_LANES), jnp.float32), chunks, integ, used, max_days, model,
        first_by_row(first, plan, rows))
    final = np.asarray(final)
    bp_days, bp_mix, jumped = np.asarray(bp_days), np.asarray(bp_mix), np.asarray(jumped)
    cell, days = plan.chunks.cell, plan.chunks.days
    c_count, k_size = cell.shape
    grid = plan.grid_start.reshape(c_count, k_size)
    current = np.argmax(final, axis=1)  # state at each cell's last event (43-45: a storage lane)
    node_state = np.full(cell.shape, -1, np.int64)
    out_cell, out_t, out_state = [], [], []
    pred = np.append(PREDECESSOR, [STORAGE, HONEY, FILLED])  # a storage lane stays one
    cell_of_row = plan.cell_of_row()
    for c in range(c_count - 1, -1, -1):
        live = cell[c] < n
        if not live.any():
            continue
        cc = cell[c][live]
        s = current[cc]
        node_state[c, live] = s
        out_cell.append(cell_of_row[cc])
        out_t.append(grid[c][live] + days[c][live])
        out_state.append(s)
        jm = (s < S.NUM_STATES) & jumped[c][live][np.arange(len(s)), np.minimum(s, S.NUM_STATES - 1)]
        s = np.where(jm, bp_mix[c][live], s)
        k = days[c][live]
        for d in range(int(k.max(initial=0)) - 1, -1, -1):
            active = d < k
            if d < k.max():
                out_cell.append(cell_of_row[cc[active]])
                out_t.append(grid[c][live][active] + d + 1)
                out_state.append(s[active])
            bp = bp_days[c][live][:, d].astype(np.int64)
            filled = (s == FILLED) & ((bp & BACKFILLED) > 0)  # back-filled this day: from a brood state
            capped = (s == HONEY) & ((bp & CAPPED_TODAY) > 0)  # capped this day: open storage before
            capped_filled = (s == HONEY) & ((bp & CAPPED_FILLED) > 0)  # or back-filled nectar
            back = np.where(s == S.OTHER, bp % BACKFILLED,
                            np.where(filled, (bp % CAPPED_TODAY) // FILL_FROM,
                                     np.where(capped, STORAGE, np.where(capped_filled, FILLED, pred[s]))))
            s = np.where(active, back, s)
        current[cc] = s
    cell_a = np.concatenate(out_cell) if out_cell else np.zeros(0, np.int64)
    t_a = np.concatenate(out_t) if out_t else np.zeros(0)
    st_a = np.concatenate(out_state) if out_state else np.zeros(0, np.int64)
    st_a, node_state = (np.where(a >= S.NUM_STATES, S.OTHER, a) for a in (st_a, node_state))
    # Rows at the same (cell, time): the day step precedes the event, keep the event's state.
    order = np.lexsort((np.arange(len(t_a))[::-1], t_a, cell_a))
    return ViterbiPath(node_state.reshape(-1), cell_a[order], t_a[order], st_a[order])


def state_age(state: np.ndarray) -> np.ndarray:
    """Days since laying at the start of each state's day (0 for egg day 1; -1 for *other*)."""
    cls, sex, day = S.STATE_CLASS[state], S.STATE_SEX[state], S.STATE_DAY[state]
    larva_len = np.where(sex == S.DRONE, S.LARVA_DAYS[S.DRONE], S.LARVA_DAYS[S.WORKER])
    age = np.where(cls == S.EGG, day - 1, np.where(cls == S.LARVA, S.EGG_DAYS + day - 1,
                                                   S.EGG_DAYS + larva_len + day - 1))
    return np.where(cls == S.OTHER, -1, age)


TIMELINE_FIELDS = ("cell", "laying_t", "capping_t", "end_t", "drone", "fate")
FATES = ("ongoing", "emerged", "removed")


def timeline(path: ViterbiPath) -> dict[str, np.ndarray]:
    """Brood episodes of the most likely path, one row each.

    A new episode starts where the path enters a brood state from *other*, or where the
    laying time implied by the state's age jumps by more than half a day (the uncertainty
    mixture let the path jump).  ``laying_t`` is implied by the first brood state's age,
    ``capping_t`` by the first capped state's (NaN if never capped), ``end_t`` is the time of
    the first step back to *other* (NaN while ongoing at the cell's last event); ``fate`` is
    ``emerged`` after the last capped day, ``removed`` otherwise, ``ongoing`` at the end.
    """
    cell, t, state = path.cell, path.t, path.state
    brood = state != S.OTHER
    implied = t - state_age(state)
    prev_same = np.concatenate([[False], cell[1:] == cell[:-1]])
    prev_brood = np.concatenate([[False], brood[:-1]]) & prev_same
    prev_implied = np.concatenate([[np.nan], implied[:-1]])
    start = brood & (~prev_brood | (np.abs(implied - prev_implied) > 0.5))
    episode = np.cumsum(start) - 1
    rows = np.flatnonzero(start)
    ep_of = np.where(brood, episode, -1)
    num = len(rows)
    laying = implied[rows]
    capping = np.full(num, np.nan)
    capped = brood & (S.STATE_CLASS[state] == S.CAPPED)
    idx = np.flatnonzero(capped)
    if idx.size:
        earliest = np.full(num, np.iinfo(np.int64).max)
        np.minimum.at(earliest, ep_of[idx], idx)
        has = earliest < np.iinfo(np.int64).max
        e_rows = earliest[has]
        capping[has] = t[e_rows] - (S.STATE_DAY[state[e_rows]] - 1)
    last_row = np.full(num, -1)
    b_idx = np.flatnonzero(brood)
    np.maximum.at(last_row, ep_of[b_idx], b_idx)
    nxt = last_row + 1
    has_next = (nxt < len(cell)) & (cell[np.minimum(nxt, len(cell) - 1)] == cell[last_row])
    end_t = np.where(has_next, t[np.minimum(nxt, len(cell) - 1)], np.nan)
    last_state = state[last_row]
    terminal = np.isin(last_state, [S.CAPPED_LAST[S.WORKER], S.CAPPED_LAST[S.DRONE]])
    fate = np.where(~has_next, 0, np.where(terminal, 1, 2))
    sex = S.STATE_SEX[state[last_row]]
    return {"cell": cell[rows], "laying_t": laying, "capping_t": capping, "end_t": end_t,
            "drone": sex == S.DRONE, "fate": fate}
