"""Host-side planning of a replay: the event stream cut into waves and padded chunks.

Cells are independent, so the result of applying events one at a time only depends on
the order of each cell's own events.  The ``w``-th event of every cell forms wave ``w``;
a wave has each cell at most once and can be applied as one batched step.  Waves are cut
into chunks of a fixed size (padded), which a ``lax.scan`` walks in order.

The per-event day counts (how many whole-day predictions precede each event) depend only
on times and on which E events reset the clock, never on beliefs, so they are computed
here in float64 with exactly the paper's recurrence (``k = floor(t - t_last)``,
``t_last += k``, ``t_last = t`` after an integrated E), in closed form over each cell's events.
Daily snapshots are extra events that predict and report, with no observation.

Rows of the device belief array are the cells renumbered by decreasing event count
(``Plan.row_of_cell``): the cells of wave ``w`` are then exactly rows ``[0, n_w)``, so every
chunk is a block of contiguous rows and its gather and scatter stream through memory.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .echo import REPEATED_LAYING, echo_codes
from .observations import Observations
from .params import Gates
from .sensors import SENSOR_E, positive_outcome, resets_clock
from .untracked import UNTRACKED_STEP, in_windows, untracked_days, untracked_windows


class Chunks(NamedTuple):
    """Padded event chunks, each field ``(num_chunks, chunk_size)``.

    Attributes:
        cell: device row to gather/scatter (``Plan.row_of_cell``; padding points at the dummy
            row ``num_cells``).
        days: whole days to predict before the event.
        first: the cell's first event: initialise it uniformly.
        is_obs: an observation (False: a daily snapshot or padding).
        sensor, score, confidence: the observation's fields (zeros elsewhere).
        repeat: int8 code: 1 on a positive E row after another of its cell in the same clock
            step (``repeated_layings``); on a B or C row its echo code (``echo.echo_codes``).
        untracked: ``(num_chunks, chunk_size, U)`` bool: day ``j`` of the event's prediction
            starts a clock step whose midpoint fell while the robot was down, so it carries no
            day weight (``beefilter.untracked``); ``U`` is 0 for a season without down-times.
    """

    cell: np.ndarray
    days: np.ndarray
    first: np.ndarray
    is_obs: np.ndarray
    sensor: np.ndarray
    score: np.ndarray
    confidence: np.ndarray
    repeat: np.ndarray
    untracked: np.ndarray


class Plan(NamedTuple):
    """Everything the device replay needs, plus how to scatter its outputs back.

    Attributes:
        chunks: the padded chunks.
        out_index: ``(num_chunks * chunk_size,)`` where each slot's output goes: ``m`` for
            observation ``m``, ``M + d * N + i`` for snapshot ``d`` of cell ``i``, -1 for padding.
        num_cells, num_obs, num_days: N, M, D.
        grid_start: ``(num_chunks * chunk_size,)`` time of the cell's last prediction before each
            slot's event (its whole-day steps land on ``grid_start + 1, + 2, ...``).
        rank: ``(num_chunks * chunk_size,)`` each slot's position in its cell's event sequence
            (its wave); -1 for padding.
        final_clock: ``(N,)`` float64 time of each cell's last prediction (NaN if never seen).
        first_time: ``(N,)`` float64 time of each cell's first event (inf if never seen).
        row_of_cell: ``(N,)`` the device row of each cell (``chunks.cell`` holds rows).
    """

    chunks: Chunks
    out_index: np.ndarray
    grid_start: np.ndarray
    rank: np.ndarray
    num_cells: int
    num_obs: int
    num_days: int
    final_clock: np.ndarray
    first_time: np.ndarray
    row_of_cell: np.ndarray

    def cell_of_row(self) -> np.ndarray:
        """``(N + 1,)`` the cell of each device row, ``N`` for the padding row ``N``."""
        out = np.full(self.num_cells + 1, self.num_cells, np.int64)
        out[self.row_of_cell] = np.arange(self.num_cells)
        return out


def default_days(t: np.ndarray) -> np.ndarray:
    """Day boundaries of a season: every integer day after the first observation up to
    the first one after the last observation."""
    if t.size == 0:
        return np.zeros(0)
    return np.arange(math.floor(t[0]) + 1, math.floor(t[-1]) + 2, dtype=np.float64)


def belief_rows(num_cells: int) -> int:
    """Rows of the device belief array for ``num_cells`` cells: one dummy row for padding
    slots, rounded up to 64 so that seasons of similar size share one compiled shape."""
    return -(-(num_cells + 1) // 64) * 64


def default_chunk_size(num_cells: int) -> int:
    """Events per batched step: about a quarter of the cells, a power of two in [256, 8192]."""
    return int(min(8192, max(256, 1 << max(0, (max(num_cells, 1) // 4 - 1).bit_length()))))


def bucket(n: int) -> int:
    """Round ``n`` up to a coarse grid (<= 12.5% larger) so that similar seasons share a compile."""
    if n <= 8:
        return max(n, 1)
    step = 1 << max(0, (n - 1).bit_length() - 4)
    return -(-n // step) * step


def _small_stable_argsort(keys: np.ndarray) -> np.ndarray:
    """Stable argsort of small non-negative integers (numpy radix-sorts 16-bit keys)."""
    if keys.size and keys.max() < 1 << 16:
        keys = keys.astype(np.uint16)
    return np.argsort(keys, kind="stable")


def day_steps(time: np.ndarray, starts: np.ndarray, resets: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's clock over events sorted by cell, then time: how many whole days each
    event predicts.

    A cell's clock is kept as anchor + whole days, the anchor being its first event or its
    last clock reset (an integrated E, §5.5.3) *before* the event, so day counts are exact
    integers: ``k_i = floor(t_i - anchor) - floor(t_{i-1} - anchor)``, in closed form.

    Args:
        time: ``(K,)`` event times.
        starts: ``(K,)`` bool, the first event of its cell.
        resets: ``(K,)`` bool, the event resets its cell's clock.

    Returns:
        ``k`` ``(K,)`` int64 days predicted before each event, ``grid_start`` ``(K,)`` the time of
        the cell's last whole day before that prediction, and ``last_anchor`` ``(K,)`` the index
        of the anchor in force after each event.
    """
    index = np.arange(time.size)
    last_anchor = np.maximum.accumulate(np.where(starts | resets, index, 0)) if time.size else index
    prev = np.maximum(index - 1, 0)
    anchor_t = time[last_anchor[prev]]  # the anchor in force before event i (same cell unless i starts one)
    done_before = np.floor(time[prev] - anchor_t)
    k = np.where(starts, 0, np.floor(time - anchor_t) - done_before).astype(np.int64)
    if (k < 0).any():
        raise AssertionError("negative day count: the stream was not time-sorted")
    return k, np.where(starts, time, anchor_t + done_before), last_anchor


def repeated_layings(k: np.ndarray, starts: np.ndarray, resets: np.ndarray) -> np.ndarray:
    """``(K,)`` bool: the resets (positive E rows) that follow another reset of their cell with
    no whole day predicted in between, over events sorted by cell, then time (``day_steps``'
    ``k``).  A clock step holds one laying: the generative model weighs these as candidates
    that found none (``generative.nest_and_storage_rows``)."""
    index = np.arange(k.size)
    # the last event that began a step (a cell's first, or one that predicted a day) at or before each
    step_start = np.maximum.accumulate(np.where(starts | (k > 0), index, 0)) if k.size else index
    # the last reset strictly before each event
    prev_reset = np.r_[-1, np.maximum.accumulate(np.where(resets, index, -1))[:-1]] if k.size else index
    return resets & (prev_reset >= step_start)


def row_codes(k: np.ndarray, starts: np.ndarray, resets: np.ndarray, t: np.ndarray, sensor: np.ndarray,
              positive: np.ndarray, is_row: np.ndarray | None = None,
              untracked: np.ndarray | None = None) -> np.ndarray:
    """``(K,)`` int8 the code every model's ``rows`` reads (``Chunks.repeat``) over events sorted
    by cell, then time: on an E row, 1 for a repeated laying (``repeated_layings``) plus
    ``untracked.UNTRACKED_STEP`` where its clock step is untracked (``untracked`` ``(K,)``,
    ``untracked_steps``; None: none is), else the echo code of a B or C row (``echo.echo_codes``)."""
    echo = echo_codes(starts, t, sensor, positive, is_row)
    code = np.where(repeated_layings(k, starts, resets), REPEATED_LAYING, echo)
    if untracked is not None:
        code = np.where(untracked & (np.asarray(sensor) == SENSOR_E), (code & REPEATED_LAYING) | UNTRACKED_STEP, code)
    return code.astype(np.int8)


def untracked_steps(t: np.ndarray, starts: np.ndarray, k: np.ndarray, grid_start: np.ndarray,
                    last_anchor: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """``(K,)`` bool over events sorted by cell, then time (``day_steps``' outputs): each event
    falls in an untracked clock step (``beefilter.untracked``) that is not its cell's first (the
    first belief carries that step's weight)."""
    if not len(windows) or not t.size:
        return np.zeros(t.size, bool)
    index = np.arange(t.size)
    anchor = np.where(starts, index, last_anchor[np.maximum(index - 1, 0)])  # in force before each event
    anchor_t = t[anchor]
    done = np.round(grid_start - anchor_t) + k  # whole days since the anchor: the step starts at anchor_t + done
    boundary = anchor_t + done
    # still the cell's first step: no day predicted, and no reset but at the first row's time
    first_t = t[np.maximum.accumulate(np.where(starts, index, 0))]
    first_step = (done == 0) & (anchor_t == first_t)
    return ~first_step & in_windows(boundary + 0.5, windows)


def plan_replay(obs: Observations, num_cells: int, days: np.ndarray | None = None,
                gates: Gates = Gates(), chunk_size: int | None = None,
                windows: np.ndarray | None = None) -> Plan:
    """Cut a validated stream (plus daily snapshots at ``days``) into waves and chunks.

    ``windows``: the season's down-times ``(G, 2)`` (``untracked.untracked_windows``); None reads
    them from ``obs``, which must then be the whole season's rows, not a part of its cells."""
    m, n = len(obs), num_cells
    windows = untracked_windows(obs.t) if windows is None else np.asarray(windows, np.float64).reshape(-1, 2)
    days = np.zeros(0) if days is None else np.asarray(days, dtype=np.float64)
    first_time = np.full(n, np.inf)
    np.minimum.at(first_time, obs.cell, obs.t)
    # Snapshot events: day d for every cell seen strictly before d.
    seen_before = first_time[None, :] < days[:, None] if days.size else np.zeros((0, n), bool)
    snap_day, snap_cell = np.nonzero(seen_before)
    snap_t = days[snap_day]
    # Merge into one time-ordered stream; a snapshot at tau precedes observations at t >= tau.
    pos_in_obs = np.searchsorted(obs.t, snap_t, side="left")
    ev_time = np.concatenate([obs.t, snap_t])
    ev_cell = np.concatenate([obs.cell, snap_cell.astype(np.int64)])
    # Snapshot d sorts before obs[pos] and after snapshots d' < d: the keys are unique per cell.
    nd = days.size + 1
    merge_key = np.concatenate([np.arange(m) * nd + days.size, pos_in_obs * nd + snap_day])
    # Rows: cells by decreasing event count, so that wave w is rows [0, n_w).
    row_of_cell = np.empty(n, np.int64)
    row_of_cell[np.argsort(-np.bincount(ev_cell, minlength=n), kind="stable")] = np.arange(n)
    # Per row, in stream order: one sort on a unique combined key.
    order = np.argsort(row_of_cell[ev_cell] * ((m + 1) * nd) + merge_key)
    ev_cell, ev_time = ev_cell[order], ev_time[order]
    is_obs = order < m
    obs_row = np.where(is_obs, order, 0)
    out_index = np.where(is_obs, order, m + snap_day[np.clip(order - m, 0, None)] * n
                         + ev_cell if snap_day.size else order)
    num_ev = ev_cell.size
    starts = np.ones(num_ev, dtype=bool)
    starts[1:] = ev_cell[1:] != ev_cell[:-1]
    index = np.arange(num_ev)
    group_start = np.maximum.accumulate(np.where(starts, index, 0))
    rank = index - group_start
    resets = is_obs & resets_clock(obs.sensor[obs_row], obs.score[obs_row], gates)

    # A snapshot predicts and writes back like any event (splitting a k-day prediction in two
    # leaves the result unchanged, bit for bit).
    k, grid_start, last_anchor = day_steps(ev_time, starts, resets)
    repeat = row_codes(k, starts, resets, ev_time, np.where(is_obs, obs.sensor[obs_row], 255),
                       is_obs & positive_outcome(obs.sensor[obs_row], obs.score[obs_row], gates), is_obs,
                       untracked_steps(ev_time, starts, k, grid_start, last_anchor, windows))
    clock = np.full(n, np.nan)
    if num_ev:
        last = np.flatnonzero(np.append(starts[1:], True))  # each cell's last event
        final_anchor = ev_time[last_anchor[last]]
        clock[ev_cell[last]] = final_anchor + np.floor(ev_time[last] - final_anchor)
    by_wave = _small_stable_argsort(rank)
    wave_sizes = np.bincount(rank, minlength=1) if num_ev else np.zeros(0, np.int64)
    wave_edges = np.concatenate([[0], np.cumsum(wave_sizes)])

    # Chunks: each wave cut into blocks of chunk_size consecutive rows (by_wave lists each
    # wave's events by increasing row, and wave w holds rows 0 .. n_w - 1).
    if chunk_size is None:
        chunk_size = default_chunk_size(n)
    untracked = untracked_days(grid_start, k, windows)
    chunks_per_wave = -(-wave_sizes // chunk_size)
    first_chunk = np.concatenate([[0], np.cumsum(chunks_per_wave)])
    num_chunks = bucket(int(first_chunk[-1]))
    wave = rank[by_wave]
    slot = first_chunk[wave] * chunk_size + (index - wave_edges[wave])
    total = num_chunks * chunk_size

    ob_rows = obs_row[by_wave]
    obs_w = is_obs[by_wave]
    sensor = np.where(obs_w, obs.sensor[ob_rows], 0)
    score = np.where(obs_w, obs.score[ob_rows], 0.0)
    conf = np.where(obs_w, obs.position_confidence[ob_rows], 1.0)
    chunks = Chunks(
        cell=_lay_sorted(row_of_cell[ev_cell[by_wave]], slot, total, chunk_size, n, np.int32),
        days=_lay_sorted(k[by_wave], slot, total, chunk_size, 0, np.int32),
        first=_lay_sorted(wave == 0, slot, total, chunk_size, False, bool),
        is_obs=_lay_sorted(obs_w, slot, total, chunk_size, False, bool),
        sensor=_lay_sorted(sensor, slot, total, chunk_size, 0, np.int32),
        score=_lay_sorted(score, slot, total, chunk_size, 0.0, np.float32),
        confidence=_lay_sorted(conf, slot, total, chunk_size, 1.0, np.float32),
        repeat=_lay_sorted(repeat[by_wave], slot, total, chunk_size, 0, np.int8),
        untracked=_lay_sorted(untracked[by_wave], slot, total, chunk_size, False, bool),
    )
    out = np.full(total, -1, dtype=np.int64)
    out[slot] = out_index[by_wave]
    grid = np.zeros(total)
    grid[slot] = grid_start[by_wave]
    ranks = np.full(total, -1, dtype=np.int32)
    ranks[slot] = wave
    return Plan(chunks, out, grid, ranks, n, m, int(days.size), clock, first_time, row_of_cell)


def empty_chunks(num_chunks: int, chunk_size: int, dummy_row: int, untracked_width: int = 0) -> Chunks:
    """``num_chunks`` chunks of padding only: every slot points at ``dummy_row`` and is no event."""
    shape = (num_chunks, chunk_size)
    return Chunks(np.full(shape, dummy_row, np.int32), np.zeros(shape, np.int32), np.zeros(shape, bool),
                  np.zeros(shape, bool), np.zeros(shape, np.int32), np.zeros(shape, np.float32),
                  np.ones(shape, np.float32), np.zeros(shape, np.int8), np.zeros((*shape, untracked_width), bool))


def widened(chunks: Chunks, untracked_width: int) -> Chunks:
    """``chunks`` with ``untracked`` padded to ``untracked_width`` days (at least its own): the
    days beyond an event's own are not predicted, so their flags are never read."""
    extra = untracked_width - chunks.untracked.shape[-1]
    if extra <= 0:
        return chunks
    return chunks._replace(untracked=np.pad(np.asarray(chunks.untracked), ((0, 0), (0, 0), (0, extra))))


def concatenate_chunks(parts: list[Chunks]) -> Chunks:
    """Chunks one after another (along the chunk axis), ``untracked`` widened to the widest."""
    width = max(p.untracked.shape[-1] for p in parts)
    parts = [widened(p, width) for p in parts]
    return Chunks(*(np.concatenate([np.asarray(getattr(p, f)) for p in parts]) for f in Chunks._fields))


def _lay_sorted(values, slot, total, chunk_size, fill, dtype):
    """``values`` (already in slot order, ``(K, ...)``) placed at ``slot`` of a padded
    ``(-1, chunk_size, ...)`` array."""
    a = np.full((total, *np.shape(values)[1:]), fill, dtype=dtype)
    a[slot] = values
    return a.reshape(total // chunk_size, chunk_size, *a.shape[1:])
