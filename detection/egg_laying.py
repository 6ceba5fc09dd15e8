"""Sensor E from queen tracks (§4.4.4): candidate stops, 3-second segments, voting over cells.

A track is split where frames are more than ``max_gap`` seconds apart.  A candidate event is
a run of frames in which the queen moves slower than ``stop_speed`` for at least
``min_stop`` seconds; its time is the run's middle.  Its segment is every frame within
``segment / 2`` of that time; each frame is rotated so the queen faces up and scored by the
classifier, and the event's score is the mean.  Each frame votes for the map cell nearest
the estimated laying point, ``abdomen`` mm behind the tracked position along the heading
(the tracker follows a marker on the thorax; the egg is laid by the abdomen's tip), within
half a cell; the cell with most votes is the laying cell and its vote share the position
confidence.

Heading: degrees counter-clockwise from the hive frame's +y (up), the direction she faces.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree


@dataclasses.dataclass(frozen=True)
class EggLayingConfig:
    stop_speed: float = 1.0     # mm/s
    min_stop: float = 2.0       # s
    segment: float = 3.0        # s (§4.4.4)
    max_gap: float = 1.0        # s: longer gaps end a track
    abdomen: float = 4.0        # mm behind the tracked point
    cell_size: float = 4.4      # G: votes count within G / 2 of a cell


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One candidate event: ``time`` (s), ``frames`` (indices into the track arrays)."""

    time: float
    frames: np.ndarray


def candidate_stops(t: np.ndarray, xy: np.ndarray, config: EggLayingConfig = EggLayingConfig()) -> list[Candidate]:
    """Candidate egg-laying events in a time-sorted stream of queen positions.

    Args:
        t: ``(F,)`` seconds; xy: ``(F, 2)`` mm.
    """
    t, xy = np.asarray(t, float), np.asarray(xy, float)
    out: list[Candidate] = []
    if len(t) < 2:
        return out
    dt = np.diff(t)
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.maximum(dt, 1e-9)
    slow = np.concatenate([[False], (speed < config.stop_speed) & (dt <= config.max_gap)])
    # runs of slow steps: frame i is in a run when the step into it was slow
    edges = np.flatnonzero(np.diff(np.concatenate([[0], slow.astype(int), [0]])))
    for start, end in zip(edges[::2], edges[1::2]):
        first = start - 1  # the run starts at the frame before its first slow step
        if t[end - 1] - t[first] >= config.min_stop:
            centre = 0.5 * (t[first] + t[end - 1])
            frames = np.flatnonzero(np.abs(t - centre) <= config.segment / 2)
            out.append(Candidate(float(centre), frames))
    return out


def laying_points(xy: np.ndarray, heading_deg: np.ndarray, abdomen: float) -> np.ndarray:
    """``(F, 2)`` estimated laying points: ``abdomen`` mm behind each tracked position."""
    h = np.deg2rad(np.asarray(heading_deg, float))
    facing = np.stack([-np.sin(h), np.cos(h)], -1)
    return np.asarray(xy, float) - abdomen * facing


def vote(points: np.ndarray, cells: cKDTree, cell_size: float) -> tuple[int, float]:
    """The cell with most votes and its vote share (-1, 0 when no frame lands on a cell)."""
    d, k = cells.query(points, distance_upper_bound=cell_size / 2)
    k = k[np.isfinite(d)]
    if not k.size:
        return -1, 0.0
    ids, n = np.unique(k, return_counts=True)
    return int(ids[np.argmax(n)]), float(n.max() / len(points))


def egg_laying_events(t: np.ndarray, xy: np.ndarray, heading_deg: np.ndarray, cells_xy: np.ndarray,
                      frame_scores: Callable[[np.ndarray], np.ndarray],
                      config: EggLayingConfig = EggLayingConfig()) -> dict[str, np.ndarray]:
    """E observations from a queen stream and the map.

    Args:
        t, xy, heading_deg: ``(F,)`` s, ``(F, 2)`` mm, ``(F,)`` deg of each frame.
        cells_xy: ``(N, 2)`` map cells.
        frame_scores: frame indices -> their classifier scores (it loads, rotates, classifies).

    Returns:
        ``time`` (s), ``cell``, ``score``, ``position_confidence``: one entry per candidate that
        landed on a cell.
    """
    tree = cKDTree(cells_xy)
    rows = {"time": [], "cell": [], "score": [], "position_confidence": []}
    for cand in candidate_stops(t, xy, config):
        cell, share = vote(laying_points(xy[cand.frames], heading_deg[cand.frames], config.abdomen), tree,
                           config.cell_size)
        if cell < 0:
            continue
        rows["time"].append(cand.time)
        rows["cell"].append(cell)
        rows["score"].append(float(np.mean(frame_scores(cand.frames))))
        rows["position_confidence"].append(share)
    return {k: np.asarray(v) for k, v in rows.items()}
