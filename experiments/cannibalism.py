"""Egg cannibalism (§5.7.1, Fig. 15): from egg-laying events and capped sequences, and from
smoothed brood timelines.

``classify_layings`` is the paper's procedure on the filter's daily estimates: every
integrated egg-laying event (score > 0.5) is *developed* if the nearest capped sequence
after it starts 6.5-13 days later with no other laying in between, *cannibalised* if no
capping follows in that window, and, where several layings precede one capping, the one
whose interval is closest to the typical one (8 days for workers, 10 for drones, the sex
read from the capped sequence's length) developed, earlier ones cannibalised, later ones
*false positives*.  Events less than 13 days before the end of the data are *excluded*.
"""
from __future__ import annotations

import numpy as np

from beefilter import states as S
from beefilter.observations import Observations
from beefilter.sensors import SENSOR_E

DEVELOPED, CANNIBALISED, FALSE_POSITIVE, EXCLUDED = 0, 1, 2, 3
OUTCOMES = ("developed", "cannibalised", "false_positive", "excluded")
WINDOW = (6.5, 13.0)
TYPICAL_DAYS = {S.WORKER: 8.0, S.DRONE: 10.0}  # laying to capping: 3 + 5, 3 + 7
DRONE_CAPPED_MIN = 14  # capped sequences this long (days) are read as drones (Table 2: 13 vs 14)


def capped_sequences(daily_t: np.ndarray, daily_class_prob: np.ndarray) -> list[list[tuple[float, int]]]:
    """Per cell, the (start time, length in days) of each run of days whose most likely class is capped."""
    capped = np.argmax(daily_class_prob, axis=-1) == S.CAPPED  # (D, N)
    runs: list[list[tuple[float, int]]] = [[] for _ in range(capped.shape[1])]
    padded = np.vstack([np.zeros((1, capped.shape[1]), bool), capped, np.zeros((1, capped.shape[1]), bool)])
    edges = np.diff(padded.astype(np.int8), axis=0)
    for d, c in zip(*np.nonzero(edges == 1)):
        end = d + np.argmax(edges[d + 1:, c] == -1) + 1
        runs[c].append((float(daily_t[d]), int(end - d)))
    return runs


def classify_layings(obs: Observations, daily_t: np.ndarray, daily_class_prob: np.ndarray,
                     end_t: float | None = None) -> dict[str, np.ndarray]:
    """Classify every integrated egg-laying event (see the module docstring).

    Returns:
        ``{"row": (L,) observation rows, "cell", "t", "outcome": OUTCOMES index, "capping_t"}``.
    """
    end_t = float(obs.t[-1]) if end_t is None else end_t
    rows = np.flatnonzero((obs.sensor == SENSOR_E) & (obs.score > np.float32(0.5)))
    outcome = np.full(rows.size, CANNIBALISED)
    capping = np.full(rows.size, np.nan)
    runs = capped_sequences(daily_t, daily_class_prob)
    by_cell: dict[int, list[int]] = {}
    for j, r in enumerate(rows):
        by_cell.setdefault(int(obs.cell[r]), []).append(j)
    for cell, js in by_cell.items():
        times = obs.t[rows[js]]
        groups: dict[int, list[int]] = {}
        for j, t in zip(js, times):
            nxt = [i for i, (s, _) in enumerate(runs[cell]) if s > t]
            if nxt:
                groups.setdefault(nxt[0], []).append(j)
        for run, members in groups.items():
            start, length = runs[cell][run]
            typical = TYPICAL_DAYS[S.DRONE if length >= DRONE_CAPPED_MIN else S.WORKER]
            gaps = np.array([start - obs.t[rows[j]] for j in members])
            ok = (gaps > WINDOW[0]) & (gaps < WINDOW[1])
            if not ok.any():
                continue
            pick = int(np.argmin(np.where(ok, np.abs(gaps - typical), np.inf)))
            best = members[pick]
            outcome[members[pick + 1:]] = FALSE_POSITIVE  # members are in time order
            outcome[best] = DEVELOPED
            capping[best] = start
    outcome[end_t - obs.t[rows] < WINDOW[1]] = EXCLUDED
    return {"row": rows, "cell": obs.cell[rows], "t": obs.t[rows], "outcome": outcome, "capping_t": capping}


def cannibalism_rate(outcome: np.ndarray) -> float:
    """Cannibalised share of the developed and cannibalised events (the paper's 31.4%)."""
    dev, can = np.sum(outcome == DEVELOPED), np.sum(outcome == CANNIBALISED)
    return float(can / (dev + can)) if dev + can else float("nan")


def timeline_cannibalism_rate(timeline: dict, start: float, end: float) -> float:
    """Share of smoothed (Viterbi) brood episodes laid in ``[start, end]`` removed before capping."""
    sel = (timeline["laying_t"] >= start) & (timeline["laying_t"] <= end)
    removed = sel & np.isnan(timeline["capping_t"]) & (timeline["fate"] == 2)
    return float(removed.sum() / sel.sum()) if sel.any() else float("nan")
