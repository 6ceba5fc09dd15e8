"""Seasons drawn from the model given a season: the replicates ``beefilter check`` compares with.

A posterior predictive check (Gelman et al., *Bayesian Data Analysis*, ch. 6) asks whether
data the model would make, given what it learned from the season, look like the season.
The replicates here are drawn from the generative model (``beefilter.generative``: the
paper's chain and Tables 6-8 plus how rows arise) with a season's parameters:

1. **Hidden paths** ``(draws, N, D)`` from the posterior given the season, by forward
   filtering and backward sampling over the whole days of each cell's own clock, as the
   filters count them (``cell_clock``: day 0 starts at the cell's first row, an integrated E
   restarts the clock at its time), parallel over cells.  Day 0 holds the model's first
   belief (``generative.first_mixture``); lanes 43-45 are the storage hypothesis (a cell
   that is honey or pollen all season: open, then perhaps capped honey; or a nest cell
   back-filled with nectar when its brood left, then perhaps capped).  A day's evidence is the product of its rows' likelihoods
   (``generative.nest_and_storage_rows``) times the day weight of no E row (none on a day
   that starts a clock step the robot was down for, ``beefilter.untracked``).
2. **Rows** from those paths.  Every image of the season (its B and C rows, at their times and
   cells) is imaged again: the cell is detected with ``open_detection`` when open,
   ``2 b_given_capped`` when capped (brood or honey), ``storage_detection`` when open storage
   (back-filled nectar is a nest cell: ``open_detection``), and a detection is a
   B row and a miss a C row, each with its outcome drawn from Table 6 or 7, or, with
   probability ``scan_echo``, the outcome of the cell's previous row of the same sensor in the
   scan (``beefilter.echo``).  E rows come from
   the paths: a laying gives a candidate with ``laying_seen``, every other cell-day one with
   ``false_candidate_rate`` (neither on a day the robot was down), and Table 8 draws its outcome.  A laying on a day that an E row of
   the season started is placed at that row's time; any other candidate at the season's E
   rows' time of day.  Scores and position confidence are drawn from the season's own values
   of the same sensor and outcome.

The images are the season's, not drawn: where and when the robot looked is not what the
model explains.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import states as S
from .generative import (NUM_LANES, STORAGE_LANES, backfilled_lanes, day_weights, first_mixture,
                         lane_detection, nest_and_storage_rows, storage_day_weight, storage_step_of)
from .observations import Observations
from .params import Gates, ModelParams
from .echo import REPEATED_LAYING, echo_codes, previous_in_scan
from .schedule import day_steps, repeated_layings, untracked_steps
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E, b_table, c_table, positive_outcome, resets_clock
from .transition import build_chain, transition_matrix
from .untracked import UNTRACKED_GAP_DAYS, UNTRACKED_STEP, in_windows, untracked_windows

UNMAPPED = -1  # a day after the cell's last row
_CELL_BLOCK = 8192  # cells per forward pass: bounds the (cells, days, 46) evidence array


@dataclasses.dataclass(frozen=True)
class CellClock:
    """Every row's whole day in its cell's own clock, as the filters count days
    (``schedule.day_steps``: day 0 starts at the cell's first row, an integrated E restarts
    the clock at its time without a step), and what places a new row on that clock.

    Attributes:
        day: ``(M,)`` int64 each row's day in its cell's clock.
        num_days: ``(N,)`` int64 each cell's days, its last row's day + 1 (0 for a cell without rows).
        order: ``(M,)`` the rows sorted by cell, then time.
        anchor_t, anchor_day, anchor_is_e: ``(M,)`` per row in ``order``: the time and day of the
            anchor in force after it, and whether that anchor is an E row (else the first row).
        untracked_step: ``(M,)`` bool, each row falls in an untracked clock step
            (``schedule.untracked_steps``).
        windows: ``(G, 2)`` the season's down-times (``untracked.untracked_windows``).
    """

    day: np.ndarray
    num_days: np.ndarray
    order: np.ndarray
    anchor_t: np.ndarray
    anchor_day: np.ndarray
    anchor_is_e: np.ndarray
    untracked_step: np.ndarray
    windows: np.ndarray


def cell_clock(obs: Observations, num_cells: int, gates: Gates = Gates(),
               down_time_gap: float = UNTRACKED_GAP_DAYS) -> CellClock:
    """The filters' day count of every row (``CellClock``), the season's down-times read with
    ``down_time_gap`` (``untracked.untracked_windows``)."""
    order = np.lexsort((obs.t, obs.cell))
    cell, t = obs.cell[order], obs.t[order]
    starts = np.r_[True, cell[1:] != cell[:-1]] if t.size else np.zeros(0, bool)
    resets = np.asarray(resets_clock(obs.sensor[order], obs.score[order], gates), bool)
    k, grid_start, last_anchor = day_steps(t, starts, resets)
    total = np.cumsum(k)
    day_sorted = total - total[np.maximum.accumulate(np.where(starts, np.arange(t.size), 0))] if t.size else k
    day = np.empty_like(day_sorted)
    day[order] = day_sorted
    num_days = np.zeros(num_cells, np.int64)
    np.maximum.at(num_days, cell, day_sorted + 1)
    windows = untracked_windows(obs.t, down_time_gap)
    step = np.empty(t.size, bool)
    step[order] = untracked_steps(t, starts, k, grid_start, last_anchor, windows)
    return CellClock(day, num_days, order, t[last_anchor], day_sorted[last_anchor], resets[last_anchor], step, windows)


@dataclasses.dataclass(frozen=True)
class Paths:
    """Hidden paths drawn from the posterior, per day of each cell's clock (``CellClock``).

    Attributes:
        state: ``(draws, N, D)`` int8 lane per day (0-42, then the storage lanes 43-45); days at or beyond
            a cell's ``clock.num_days`` are ``UNMAPPED``.
        clock: the season's ``CellClock``.
        untracked: ``(N, D)`` bool, the days that start a clock step the robot was down for
            (``untracked_cell_days``): no E row comes on them; None: none.
    """

    state: np.ndarray
    clock: CellClock
    untracked: np.ndarray | None = None


def lane_transition(params: ModelParams) -> np.ndarray:
    """``(46, 46)`` float64 one-day transition: the chain's ``(43, 43)``, the back-filled lane
    fed by ``backfill_share`` of the cells emptied that day, open storage and back-filled nectar
    capped as honey (``honey_capping``, ``backfill_capping``), capped honey absorbing."""
    t = backfilled_lanes(np.asarray(transition_matrix(build_chain(params)), np.float64),
                         float(params.backfill_share), storage_step_of(params))
    return t / t.sum(axis=1, keepdims=True)


def lane_prior(params: ModelParams) -> np.ndarray:
    """``(46,)`` a cell's belief on the day of its first row (``generative.first_mixture``)."""
    nest, store = first_mixture(params, transition_matrix(build_chain(params)))
    p = np.append(np.asarray(nest, np.float64), np.asarray(store, np.float64))
    return p / p.sum()


def untracked_cell_days(clock: CellClock, sorted_cell: np.ndarray, windows: np.ndarray, total_days: int) -> np.ndarray:
    """``(N, D)`` bool: day ``i`` of each cell's clock starts an untracked step (its midpoint lies
    in a window, ``beefilter.untracked``), as the filters count it: the day carries no day
    weight, and no E row can come on it.  Day 0, the cell's first step, is tracked."""
    num_cells = clock.num_days.size
    out = np.zeros((num_cells, total_days), bool)
    if not len(windows) or not sorted_cell.size:
        return out
    cell, day = np.nonzero((np.arange(total_days)[None, :] < clock.num_days[:, None]) & (np.arange(total_days) >= 1))
    sorted_day = clock.day[clock.order]
    span = total_days + 2
    # the anchor in force for the step into day i: that after the cell's last row on or before day i - 1
    i = np.searchsorted(sorted_cell * span + sorted_day, cell * span + day - 1, side="right") - 1
    mid = clock.anchor_t[i] + (day - clock.anchor_day[i]) + 0.5  # the midpoint of the step day i starts
    out[cell, day] = in_windows(mid, windows)
    return out


def log_evidence(obs: Observations, cells: np.ndarray, day: np.ndarray, num_cells: int, num_days: int,
                 params: ModelParams, gates: Gates = Gates(), untracked: np.ndarray | None = None,
                 untracked_rows: np.ndarray | None = None) -> np.ndarray:
    """``(num_cells, D, 46)`` float64 log-likelihood of each cell-day's rows per lane, the day
    weight of no E row included but on untracked days (``untracked`` ``(num_cells, D)``, None:
    none); ``obs`` and ``day`` are the rows of the cells ``cells`` (local indices
    ``0..num_cells-1``), ``untracked_rows`` ``(M,)`` those in an untracked clock step
    (``CellClock.untracked_step``; None: none)."""
    out = np.zeros((num_cells * num_days, NUM_LANES))
    key = cells * num_days + day
    order = np.argsort(key, kind="stable")
    # a positive E row after another on the same day of its cell's clock repeats its laying: a
    # cell-day is a clock step (the rows of a key are in time order)
    sensor, positive = obs.sensor[order], positive_outcome(obs.sensor[order], obs.score[order], gates)
    laying = (sensor == SENSOR_E) & positive
    new_day = np.r_[True, key[order][1:] != key[order][:-1]] if order.size else np.zeros(0, bool)
    new_cell = np.r_[True, cells[order][1:] != cells[order][:-1]] if order.size else np.zeros(0, bool)
    # the rows of a cell are in time order (its days in turn): a B or C row's echo code
    repeat = np.where(repeated_layings(np.zeros(order.size, np.int64), new_day, laying), REPEATED_LAYING,
                      echo_codes(new_cell, obs.t[order], sensor, positive))
    if untracked_rows is not None:
        repeat = np.where(untracked_rows[order] & (sensor == SENSOR_E), (repeat & REPEATED_LAYING) | UNTRACKED_STEP,
                          repeat)
    for lo in range(0, len(obs), 1 << 18):  # the (K, 46) rows in pieces, summed per cell-day
        part = order[lo:lo + (1 << 18)]
        nest, store = nest_and_storage_rows(params, obs.sensor[part], obs.score[part],
                                            obs.position_confidence[part], gates, repeat=repeat[lo:lo + (1 << 18)])
        rows = np.concatenate([np.asarray(nest, np.float64), np.asarray(store, np.float64)], axis=1)
        k = key[part]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        out[k[starts]] += np.add.reduceat(np.log(np.maximum(rows, 1e-300)), starts, axis=0)
    weight = np.append(np.asarray(day_weights(params), np.float64), [float(storage_day_weight(params))] * STORAGE_LANES)
    log_w = np.broadcast_to(np.log(np.maximum(weight, 1e-300)), (num_cells, num_days, NUM_LANES))
    if untracked is not None:
        log_w = np.where(untracked[..., None], 0.0, log_w)
    return out.reshape(num_cells, num_days, NUM_LANES) + log_w


def _categorical(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One draw per leading index from unnormalised weights ``p`` ``(..., K)``."""
    c = np.cumsum(p, axis=-1)
    u = rng.random(p.shape[:-1])[..., None] * c[..., -1:]
    return np.minimum((c <= u).sum(axis=-1), p.shape[-1] - 1)


def _draw_block(log_e: np.ndarray, num_days: np.ndarray, trans: np.ndarray, prior: np.ndarray, draws: int,
                rng: np.random.Generator) -> np.ndarray:
    """Forward filtering, backward sampling for one block of cells: ``(draws, n, D)`` int8.
    Every cell's chain starts on day 0 with ``prior``; days beyond ``num_days`` carry no rows."""
    n, total_days, _ = log_e.shape
    alpha = np.zeros((n, total_days, NUM_LANES))
    for d in range(total_days):
        # in the log domain against the prediction: a day's rows can favour a lane without mass
        # (capped honey where nothing is capped) by more than float64's range
        predicted = alpha[:, d - 1] @ trans if d else np.broadcast_to(prior, (n, NUM_LANES))
        with np.errstate(divide="ignore"):
            w = np.log(predicted) + log_e[:, d]
        a = np.exp(w - w.max(axis=1, keepdims=True))
        alpha[:, d] = a / a.sum(axis=1, keepdims=True)
    out = np.empty((draws, n, total_days), np.int8)
    x = _categorical(np.broadcast_to(alpha[:, -1], (draws, n, NUM_LANES)), rng)
    out[:, :, -1] = x
    for d in range(total_days - 2, -1, -1):
        x = _categorical(alpha[None, :, d] * trans.T[x], rng)  # p(x_d | rows to d) p(x_{d+1} | x_d)
        out[:, :, d] = x
    return np.where(np.arange(total_days) < num_days[None, :, None], out, UNMAPPED).astype(np.int8)


def draw_paths(obs: Observations, num_cells: int, params: ModelParams = ModelParams(), draws: int = 20,
               seed: int = 0, gates: Gates = Gates(), down_time_gap: float = UNTRACKED_GAP_DAYS) -> Paths:
    """Hidden paths of every cell drawn from the posterior given ``obs`` (module docstring).

    Args:
        obs: the season's rows.
        num_cells: ``N``.
        draws: number of paths per cell.

    Returns:
        ``Paths`` with ``state`` ``(draws, N, D)``, ``D`` the most days of any cell.
    """
    rng = np.random.default_rng(seed)
    clock = cell_clock(obs, num_cells, gates, down_time_gap)
    total_days = max(int(clock.num_days.max()) if num_cells else 0, 1)
    trans, prior = lane_transition(params), lane_prior(params)
    state = np.empty((draws, num_cells, total_days), np.int8)
    sorted_cell = obs.cell[clock.order]
    untracked = untracked_cell_days(clock, sorted_cell, clock.windows, total_days)
    bounds = np.searchsorted(sorted_cell, np.arange(0, num_cells + _CELL_BLOCK, _CELL_BLOCK))
    for b, lo in enumerate(range(0, num_cells, _CELL_BLOCK)):
        hi = min(lo + _CELL_BLOCK, num_cells)
        rows = clock.order[bounds[b]:bounds[b + 1]]
        block = obs.take(rows)
        log_e = log_evidence(block, block.cell - lo, clock.day[rows], hi - lo, total_days, params, gates,
                             untracked[lo:hi], clock.untracked_step[rows])
        state[:, lo:hi] = _draw_block(log_e, clock.num_days[lo:hi], trans, prior, draws, rng)
    return Paths(state, clock, untracked)


def _resample(values: np.ndarray, size: int, fallback: float, rng: np.random.Generator) -> np.ndarray:
    return rng.choice(values, size) if values.size else np.full(size, fallback, values.dtype)


def _candidate_times(clock: CellClock, cell: np.ndarray, day: np.ndarray, frac: np.ndarray,
                     sorted_cell: np.ndarray) -> np.ndarray:
    """Times of new E rows on days ``day`` of cells ``cell`` of their clocks: on a day that an
    E row of the season restarted, at that row's time (the clock starts there); on any other
    day, ``frac`` of a day after the day's start."""
    sorted_day = clock.day[clock.order]
    span = int(clock.num_days.max(initial=0)) + 2
    key = sorted_cell * span + sorted_day
    i = np.maximum(np.searchsorted(key, cell * span + day, side="right") - 1, 0)  # last row on or before
    at_anchor = clock.anchor_is_e[i] & (clock.anchor_day[i] == day)
    return np.where(at_anchor, clock.anchor_t[i], clock.anchor_t[i] + (day - clock.anchor_day[i]) + frac)


def _echoed(cell: np.ndarray, t: np.ndarray, sensor: np.ndarray, positive: np.ndarray, echo: float,
            rng: np.random.Generator) -> np.ndarray:
    """``positive`` with each B or C row that has a ``echo.previous_in_scan`` row taking that
    row's outcome with probability ``echo`` (``beefilter.echo``); rows in time order."""
    order = np.lexsort((t, cell))
    c = cell[order]
    prev = previous_in_scan(np.r_[True, c[1:] != c[:-1]], t[order], sensor[order])
    copy = (prev >= 0) & (rng.random(order.size) < echo)
    pos = positive[order]
    while True:  # a copy of a copy: as many passes as the longest chain of a scan
        new = np.where(copy, pos[np.maximum(prev, 0)], pos)
        if np.array_equal(new, pos):
            break
        pos = new
    out = np.empty_like(positive)
    out[order] = pos
    return out


def draw_rows(obs: Observations, paths: Paths, draw: int, params: ModelParams = ModelParams(),
              seed: int = 0, gates: Gates = Gates()) -> Observations:
    """One replicate season's rows from path ``draw`` of ``paths`` (module docstring), time-sorted."""
    rng = np.random.default_rng([seed, draw])
    state, clock = paths.state[draw], paths.clock
    lane_class = np.append(S.STATE_CLASS, [S.OTHER] * STORAGE_LANES)
    detect = lane_detection(params)
    b_pos = np.asarray(b_table(params), np.float64)
    b_pos = b_pos[0] / (b_pos[0] + b_pos[1])  # an outcome given a detection
    c_pos = np.asarray(c_table(params), np.float64)[0]

    imaged = np.flatnonzero(obs.sensor != SENSOR_E)
    lane = state[obs.cell[imaged], clock.day[imaged]].astype(np.int64)
    cls = lane_class[lane]
    is_b = rng.random(imaged.size) < detect[lane]
    positive = rng.random(imaged.size) < np.where(is_b, b_pos[cls], c_pos[cls])
    sensor = np.where(is_b, SENSOR_B, SENSOR_C)
    if float(params.scan_echo) > 0.0:
        positive = _echoed(obs.cell[imaged], obs.t[imaged], sensor, positive, float(params.scan_echo), rng)

    mapped_cell, mapped_day = np.nonzero(state >= 0)
    s = state[mapped_cell, mapped_day]
    laid = s == S.EGG_FIRST
    rate = np.where(laid, float(params.laying_seen), float(params.false_candidate_rate))
    if paths.untracked is not None:  # the robot was down: no candidate could come
        rate = np.where(paths.untracked[mapped_cell, mapped_day], 0.0, rate)
    cand = rng.random(s.size) < rate
    p_pos = np.where(laid, min(float(params.e_correct + params.e_incorrect), 1.0), float(params.e_given_other))
    e_cell, e_day, e_pos = mapped_cell[cand], mapped_day[cand], rng.random(int(cand.sum())) < p_pos[cand]
    data_e = obs.sensor == SENSOR_E
    frac = _resample((obs.t[data_e] - np.floor(obs.t[data_e])), e_cell.size, 0.5, rng)
    e_t = _candidate_times(clock, e_cell, e_day, frac, obs.cell[clock.order])

    t = np.concatenate([obs.t[imaged], e_t])
    cell = np.concatenate([obs.cell[imaged], e_cell])
    sens = np.concatenate([sensor, np.full(e_cell.size, SENSOR_E)]).astype(np.uint8)
    pos = np.concatenate([positive, e_pos])
    score = np.empty(t.size, np.float32)
    conf = np.ones(t.size, np.float32)
    data_pos = positive_outcome(obs.sensor, obs.score, gates)
    for code in (SENSOR_B, SENSOR_C, SENSOR_E):
        for outcome in (True, False):
            want = (sens == code) & (pos == outcome)
            have = (obs.sensor == code) & (data_pos == outcome)
            score[want] = _resample(obs.score[have], int(want.sum()), 0.75 if outcome else 0.25, rng)
            if code == SENSOR_E:
                conf[want] = _resample(obs.position_confidence[have], int(want.sum()), 1.0, rng)
    order = np.argsort(t, kind="stable")
    return Observations(t[order], cell[order].astype(np.int64), sens[order], score[order], conf[order])
