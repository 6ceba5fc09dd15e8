"""What a cell was before it entered the map: the daily totals' belief of cells not yet observed.

A cell enters the map at its first detection as an open cell (§3.3), so a cell that the
season's map holds but that has no row yet on day ``d`` was imaged on every scan before
``d`` and never detected.  That is evidence: capped brood (and a bee-covered cell) is not
detected, so after a few days of scans such a cell is almost surely capped.  Counting it
with a fixed fill (the 43 states uniformly, 27/43 capped; or §5.7.2's four classes) puts
hundreds of these capped cells into the egg and larva totals of the first two weeks.

This module gives each such cell the model's own belief, by a forward-backward pass over
whole days on the model's chain (the storage lanes beside it for models with them):

- the comb before the first scan: the chain's long-run distribution (``generative.stationary``;
  for a model with storage, split by ``nest_share``);
- each day's images without a detection: ``(1 - open_detection) ** k`` for the open states,
  ``(1 - 2 b_given_capped) ** k`` for capped brood and capped honey, ``(1 - storage_detection) ** k``
  for open storage (back-filled nectar, in the nest, as the open states), where ``k`` is the day's images per mapped cell (the robot scans the whole comb);
- *filtered* (causal): the belief on day ``d`` given no detection up to ``d``;
- *smoothed*: also given the detection in the interval where the cell's first row falls
  (``1 - (1 - q) ** k`` for each state's detection rate ``q``).  Later rows are not used:
  the cell's own smoothed belief takes over from that day on.

The same filter gives a cell's own belief at its first row (``first_beliefs``), which the
kernels take as ``first=`` in place of the model's fixed first belief (``BroodModel.first``):
``beefilter replay --first-belief premap``.

The pass runs in float64 numpy: it is ``D`` steps of a ``(46, 46)`` matrix, whatever the
number of cells.  Cells are grouped by the snapshot at which they are first observed, so the
result is one table ``(D + 1, D, 4)`` for all cells.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from . import states as S
from .choices import FIRST_BELIEFS
from .generative import NUM_LANES, backfilled_lanes, lane_detection, storage_step_of
from .model import BroodModel, get_model
from .observations import Observations
from .params import ModelParams
from .sensors import SENSOR_E
from .tables_cache import kept_tables, key_of, params_record


def interval_images(obs: Observations, days: np.ndarray) -> np.ndarray:
    """``(D,)`` B and C rows per mapped cell in each interval before a snapshot: the first from
    the season's first row to ``days[0]``, then ``(days[j - 1], days[j]]``.  A cell counts as
    mapped in an interval when it has a B or C row in it."""
    days = np.asarray(days, dtype=np.float64)
    # the stream is time-sorted: interval j is the rows from edges[j] to edges[j + 1]; each is
    # masked on its own, not the whole stream at once (two copies of every row, 0.3-0.7 s of
    # fresh pages at 7.5 million rows here)
    edges = np.r_[0, np.searchsorted(obs.t, days, side="right")]
    rows = np.zeros(len(days))
    # each (interval, cell) once, as a (D, N) mask: np.unique of the pairs took 13.6 s of a
    # 26 s replay of 20 million rows here
    seen = np.zeros((len(days), int(obs.cell.max(initial=-1)) + 1), bool)
    for j in range(len(days)):
        image = obs.sensor[edges[j]:edges[j + 1]] != SENSOR_E
        rows[j] = np.count_nonzero(image)
        seen[j, obs.cell[edges[j]:edges[j + 1]][image]] = True
    cells = seen.sum(axis=1).astype(np.float64)
    return np.divide(rows, cells, out=np.zeros_like(rows), where=cells > 0)


def _matrix_and_prior(params: ModelParams):
    """The chain's float32 daily transition matrix ``(43, 43)`` and long-run distribution ``(43,)``."""
    from .generative import stationary
    from .transition import build_chain, transition_matrix

    a = transition_matrix(build_chain(params))
    return a, stationary(a)


# one compiled program, not one per operation (op by op: 2 s of a 5 s cold replay here)
_matrix_and_prior_jit = jax.jit(_matrix_and_prior)


def _chain(model: BroodModel, params: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The daily transition matrix ``(L, L)``, the long-run prior ``(L,)`` and each lane's
    per-image detection rate ``(L,)``: 43 brood states, and the three storage lanes (open,
    capped honey, back-filled) for models with them."""
    kept = kept_tables(key_of({"kind": "premap", "params": params_record(params)}),
                       lambda: dict(zip(("a", "prior"), (np.asarray(x) for x in _matrix_and_prior_jit(params)))))
    a, prior = (np.asarray(kept[k], dtype=np.float64) for k in ("a", "prior"))
    detect = lane_detection(params)
    if model.storage:
        share = float(params.nest_share)
        a = backfilled_lanes(a, float(params.backfill_share), storage_step_of(params))
        prior = np.r_[share * prior, 1.0 - share, 0.0, 0.0]
    return a, prior / prior.sum(), detect[:len(prior)]


def _class_probs(lanes: np.ndarray, storage: bool) -> np.ndarray:
    """``(..., 4)`` class probabilities of lane beliefs ``(..., L)`` (storage is *other*)."""
    brood = lanes[..., : S.NUM_STATES] @ S.CLASS_MATRIX.astype(np.float64)
    if storage:
        brood[..., S.OTHER] += lanes[..., S.NUM_STATES:].sum(axis=-1)
    return brood / brood.sum(axis=-1, keepdims=True).clip(min=1e-300)


def _normalise(weights: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``weights`` normalised, or ``fallback`` where the evidence had no probability under the
    model (a detection that the model rules out, e.g. no images in the interval)."""
    total = weights.sum()
    return weights / total if total > 1e-300 else fallback / fallback.sum()


def _undetected(days: np.ndarray, images: np.ndarray, params: ModelParams, model: BroodModel,
                start: float | None) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], np.ndarray]:
    """The filter of a cell imaged and never detected: the prior ``(L,)``, the belief on each
    snapshot ``(D, L)``, each interval's transition ``(L, L)`` and its miss weight ``(D, L)``."""
    days = np.asarray(days, dtype=np.float64)
    images = np.asarray(images, dtype=np.float64)
    a, prior, detect = _chain(model, params)
    start = days[0] - 1.0 if start is None else float(start)
    gaps = np.diff(np.r_[start, days])
    steps = [np.linalg.matrix_power(a, max(int(round(g)), 0)) for g in gaps]
    missed = (1.0 - detect)[None, :] ** images[:, None]  # (D, L)
    alpha = np.empty((len(days), len(prior)))
    belief = prior
    for j in range(len(days)):  # predicted, then the interval's images, none detected
        predicted = belief @ steps[j]
        belief = _normalise(predicted * missed[j], predicted)
        alpha[j] = belief
    return prior, alpha, steps, missed


def unmapped_tables(days: np.ndarray, images: np.ndarray, params: ModelParams | None = None,
                    model: str | BroodModel = "paper", start: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Class probabilities of a cell not yet observed, per snapshot and first-observed snapshot.

    Args:
        days: ``(D,)`` snapshot times; images: ``(D,)`` images per cell in each interval
            (``interval_images``); start: the season's first time (default ``days[0] - 1``).

    Returns:
        ``filtered``, ``smoothed``: ``(D + 1, D, 4)``; entry ``[m, j]`` is the belief on
        snapshot ``j`` of a cell first observed by snapshot ``m`` (``m = D``: after the last),
        meaningful for ``j < m``.
    """
    model = get_model(model)
    params = model.default_params() if params is None else params
    num = len(days)
    _, alpha, steps, missed = _undetected(days, images, params, model, start)
    storage = model.storage
    filtered = np.broadcast_to(_class_probs(alpha, storage), (num + 1, num, S.NUM_CLASSES)).copy()
    smoothed = filtered.copy()
    for m in range(1, num):  # first observed in interval m: detected there, missed before
        beta = 1.0 - missed[m]
        for j in range(m - 1, -1, -1):
            beta = steps[j + 1] @ beta
            smoothed[m, j] = _class_probs(_normalise(alpha[j] * beta, alpha[j]), storage)
            beta = beta * missed[j]
    return filtered, smoothed


def unmapped_fill(table: np.ndarray, daily_observed: np.ndarray) -> np.ndarray:
    """``(D, N, 4)`` belief of every cell on every snapshot from ``unmapped_tables``' ``table``,
    for the entries where ``daily_observed`` ``(D, N)`` is False (elsewhere unspecified)."""
    num = daily_observed.shape[0]
    seen = daily_observed.any(axis=0)
    first = np.where(seen, daily_observed.argmax(axis=0), num)  # (N,)
    return np.transpose(table[first, :, :], (1, 0, 2))


def model_fill(obs: Observations, days: np.ndarray, daily_observed: np.ndarray, params: ModelParams,
               model: str | BroodModel, smoothed: bool) -> np.ndarray:
    """``(D, N, 4)`` the model's belief of each cell not yet observed (``unmapped_tables``)
    for the days ``days`` of the season ``obs``: filtered, or with ``smoothed`` also given
    the interval of its first row."""
    if daily_observed.shape[0] == 0:
        return np.zeros((*daily_observed.shape, S.NUM_CLASSES))
    images = interval_images(obs, days)
    start = float(obs.t.min()) if len(obs) else None
    tables = unmapped_tables(days, images, params, model, start)
    return unmapped_fill(tables[1] if smoothed else tables[0], daily_observed)


def resolve_fill(fill: str, obs: Observations, days: np.ndarray, daily_observed: np.ndarray | None,
                 params: ModelParams, model: str | BroodModel, smoothed: bool = False):
    """What ``replay.expected_totals`` counts for a cell not yet observed: for ``"model"`` the
    model's belief (``model_fill``), else ``fill`` itself (a name of ``UNOBSERVED_FILLS``)."""
    if fill != "model" or daily_observed is None:
        return fill
    return model_fill(obs, days, daily_observed, params, model, smoothed)


def first_table(days: np.ndarray, images: np.ndarray, params: ModelParams | None = None,
                model: str | BroodModel = "paper", start: float | None = None) -> np.ndarray:
    """``(D + 1, 46)`` float32 belief of a cell on the day of its first row, by the interval the
    row falls in (``first_beliefs``; arguments as ``unmapped_tables``'): row 0 the prior, row
    ``j`` the belief on snapshot ``j - 1`` given no detection, carried one day further."""
    model = get_model(model)
    params = model.default_params() if params is None else params
    a, prior, _ = _chain(model, params)
    alpha = np.zeros((0, len(prior)))
    if len(days):
        alpha = _undetected(days, images, params, model, start)[1] @ a  # the day's step, not its images
        alpha /= alpha.sum(axis=1, keepdims=True).clip(min=1e-300)
    lanes = np.vstack([prior, alpha])
    table = np.zeros((len(lanes), NUM_LANES), np.float32)
    table[:, : lanes.shape[1]] = lanes
    return table


class FirstBeliefs(NamedTuple):
    """Each cell's belief at its first row, for the kernels' ``first`` argument.

    Attributes:
        table: ``(G, 46)`` float32 rows: the 43 brood states, then the storage lanes (open,
            capped honey, back-filled; 0 for a model without storage cells); each row sums to 1.
        group: ``(N,)`` int32, the row of ``table`` each cell starts from.
    """

    table: np.ndarray
    group: np.ndarray


def first_beliefs(obs: Observations, num_cells: int, params: ModelParams | None = None,
                  model: str | BroodModel = "paper") -> FirstBeliefs:
    """The model's belief of each cell just before its first row, given that every scan before
    it imaged the cell without a detection (the filter of ``unmapped_tables``, on every day
    boundary of the season, ``schedule.default_days``).

    A cell whose first row falls in ``(days[j - 1], days[j]]`` starts from the belief on
    ``days[j - 1]`` carried one day further (a capped cell emerges with a day's step, and
    the row that maps a cell late is most often the first sight of it just emerged); a cell
    first seen before the first boundary from the prior (the chain's long-run distribution,
    split by ``nest_share`` for a model with storage cells).  Images of the cell earlier on
    the day of its first row are not used.  This replaces a model's fixed
    first belief (``BroodModel.first``): a cell first detected after a week of scans was, with
    high probability, capped brood that has just emerged, and one mapped in the first scan is
    any cell of the comb.
    """
    from .schedule import default_days

    days = default_days(obs.t) if len(obs) else np.zeros(0)
    images = interval_images(obs, days) if len(days) else np.zeros(0)
    table = first_table(days, images, params, model, float(obs.t.min()) if len(obs) else None)
    first_time = np.full(num_cells, np.inf)
    np.minimum.at(first_time, obs.cell, obs.t)
    group = np.searchsorted(days, first_time, side="left")  # first row in (days[g-1], days[g]]
    group = np.where(np.isfinite(first_time), group, 0).astype(np.int32)
    return FirstBeliefs(table, group)


def resolve_first(first: str, obs: Observations, num_cells: int, params: ModelParams,
                  model: str | BroodModel) -> FirstBeliefs | None:
    """The kernels' ``first`` argument for a name of ``FIRST_BELIEFS``: None (``"model"``, the
    model's own first belief, ``BroodModel.first``) or ``first_beliefs`` (``"premap"``).

    Raises:
        ValueError: for another name.
    """
    if first not in FIRST_BELIEFS:
        raise ValueError(f"first belief {first!r}: expected one of {FIRST_BELIEFS}")
    return None if first == "model" else first_beliefs(obs, num_cells, params, model)
