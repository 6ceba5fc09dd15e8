"""One large season replayed as independent groups of cells: planned in threads, run sharded.

Cells never interact, so a season is the union of the seasons of any partition of its cells.
``replay_parallel`` deals the cells round-robin into ``groups`` sub-seasons, plans them in a
thread pool (the planner is numpy, which releases the GIL in its array loops, so the host
planning, the largest cost of a big replay, runs on every core), replays them together with
``batch.replay_seasons`` (the group axis sharded over the available devices: with one CPU
device it is one vmapped scan; with ``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>``
each core runs a share), and merges the results.  The result equals ``replay.replay(..., backend="xla")`` exactly.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from . import states as S
from .batch import replay_seasons
from .observations import Observations
from .params import Gates, ModelParams
from .replay import ReplayResult, snapshot_days
from .schedule import default_chunk_size, plan_replay
from .untracked import UNTRACKED_GAP_DAYS, untracked_windows


def replay_parallel(obs: Observations, num_cells: int, params: ModelParams | None = None,
                    days: np.ndarray | None | str = "auto", gates: Gates = Gates(), groups: int | None = None,
                    chunk_size: int | None = None, filter: str = "paper",
                    down_time_gap: float = UNTRACKED_GAP_DAYS) -> ReplayResult:
    """``replay.replay`` over ``groups`` cell groups (default: the larger of the device and core
    counts), planned in parallel threads; the arguments and result of ``replay``, every model
    of ``beefilter.model`` (``filter``)."""
    obs.validate(num_cells)
    days_arr = snapshot_days(obs, days)
    groups = max(1, min(num_cells, groups or max(len(jax.devices()), os.cpu_count() or 1)))
    group_of_row = obs.cell % groups
    rows = [np.flatnonzero(group_of_row == g) for g in range(groups)]
    cells = [np.arange(g, num_cells, groups) for g in range(groups)]
    subs = [Observations(obs.t[r], obs.cell[r] // groups, obs.sensor[r], obs.score[r], obs.position_confidence[r])
            for r in rows]
    chunk = chunk_size or default_chunk_size(max(c.size for c in cells))
    windows = untracked_windows(obs.t, down_time_gap)  # the whole comb's down-times, not a group's
    with ThreadPoolExecutor(groups) as pool:
        plans = list(pool.map(lambda g: plan_replay(subs[g], cells[g].size, days_arr, gates, chunk, windows),
                              range(groups)))
    parts = replay_seasons(plans, params, gates, filter=filter)
    m, d = len(obs), days_arr.size
    posterior = np.empty((m, S.NUM_CLASSES), np.float32)
    integrated = np.empty(m, bool)
    log_norm = np.empty(m, np.float32)
    daily = np.empty((d, num_cells, S.NUM_CLASSES), np.float32)
    observed = np.empty((d, num_cells), bool)
    final = np.empty((num_cells, S.NUM_STATES), np.float32)
    clock = np.empty(num_cells)
    for r, c, part in zip(rows, cells, parts):
        posterior[r], integrated[r], log_norm[r] = part.posterior_class_prob, part.integrated, part.log_normalizer
        daily[:, c], observed[:, c] = part.daily_class_prob, part.daily_observed
        final[c], clock[c] = part.final_state, part.final_clock
    return ReplayResult(posterior, integrated, log_norm, days_arr, daily, observed, final, clock)
