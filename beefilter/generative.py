"""A generative model of how a season's rows arise: what the unsupervised objective scores,
and a second filter beside the paper's.

The paper's filter weighs evidence with gates: it integrates C only when the estimate is
larva or C is very sure, E only when positive, and mixes 5% of a uniform belief in before
every update.  That is no model of the data, and its likelihood is not one: maximised on
simulated seasons it made 70% of eggs and up to 93% of larvae vanish.  This model keeps the
paper's chain and sensor tables and adds what they leave out, each needed on those seasons
(``experiments/fitting_diagnosis.py``):

- **Every outcome counts.**  Scored on positives only, the likelihood is maximised by
  declaring every cell "capped" to C and "laid in" to E (C's false-positive rate ran to
  0.997).  So every row's recorded outcome is integrated: C's "otherwise", E's "no
  egg-laying" (Table 8's third row).
- **Which sensor fired is an observation.**  Every image of a mapped cell is a detection
  (a B row) or a miss (a C row, §4.4.3).  The paper's tables let an open cell's B outcomes
  sum to 1 *and* its C outcomes sum to 1.  Here a B row has likelihood
  ``open_detection * B(z | s)`` for open states and ``b_given_capped`` for capped ones
  (Table 6's virtual entries: a capped cell is detected with probability
  ``2 * b_given_capped``); a C row has ``(1 - open_detection) * C(z | s)`` for open states
  and ``(1 - 2 * b_given_capped) * C(z | s)`` for capped ones.
- **So is an E row's absence.**  Table 8 is conditional on a candidate event at the cell;
  scored alone it gives egg day 1 probability ~1 of an E row *and* 1 of none, and the fit
  explained every E row by laying eggs everywhere and cannibalising them.  Here each whole
  day that passes weighs a laying that day by ``1 - laying_seen`` (it went unseen) and any
  other state by ``1 - false_candidate_rate`` (no false candidate came): ``day_weights``,
  multiplied into each day's prediction.  An E row swaps that weight for ``laying_seen``
  (on egg day 1) or ``false_candidate_rate`` (elsewhere), times Table 8's outcome
  probability.  Predictions are sub-stochastic, and the lost mass is part of the next
  observation's likelihood.
- **... once per laying.**  The swap is the step's own: a positive E row after another in
  the same clock step (a neighbour's laying positioned on the cell, the queen back at it)
  is a second candidate, weighed by ``false_candidate_rate`` in every state, egg day 1
  included (``repeat``).  Swapped again, each such row would multiply the likelihood by
  ``laying_seen / (1 - laying_seen)``, unbounded as ``laying_seen`` -> 1: on a season without
  egg cannibalism, where no laying is ever lost from view, the unsupervised fit then puts it
  at 1 (truth 0.59).  A cell's first step is weighted too (``first_step_weights``).
- **A scan's images of a cell may echo.**  The overlapping tiles of one scan image a cell two to
  four times minutes apart, and a classifier that errs on the cell's look errs again: a B or C
  row after one of its sensor in the scan repeats that row's outcome with ``scan_echo``
  (``beefilter.echo``), so a repeated error counts about once, not once per image.  At the
  default 0 the rows are independent given the state, as in the paper.
- **No uniform jumps.**  The "5% uncertainty" guards the filter against a wrong model; as a
  process it lets the likelihood explain brood without a laying (it did, at three
  observations a day).  It is not applied here.
- **A cell's first belief is the chain's long-run distribution** (``stationary``), not
  uniform: uniform over 43 states says a newly mapped cell is capped brood with probability
  27/43 and *other* with 1/43, and the fit bent the transitions to forget it.
- **... mixed with *other*** by ``new_cell_empty`` (``first_belief``).  A cell enters the
  map at its first detection, and capped brood is never detected, so most cells first seen
  mid-season have just emerged.  The long-run distribution alone gives them egg and larva
  mass that the next empty days then "cannibalise": on a simulated season it put egg
  cannibalism a third above the truth (``experiments/fitting_diagnosis.py``).
- **Two kinds of cell.**  A comb holds the brood nest and, around it, honey and pollen
  cells that the queen never lays in; bees crowd the nest, so its cells are occluded more
  often.  One egg-emergence rate and one detection rate for both biased the fit on the
  simulated layout: on one season the worker:drone ratio came out 28% low from all cells,
  and within 3% from the nest cells alone, zones known (``experiments/fitting_diagnosis.py``).
  So a mapped cell is a nest cell with probability ``nest_share``, and otherwise a *storage*
  cell: *other* all season, detected with ``storage_detection``, scored as *other* by every
  sensor.  The filter carries the storage hypothesis as weights per cell beside the ``(43,)``
  belief, in effect absorbing states 44-46 (``first_mixture``, ``storage_rows``, and the
  next point); a reported belief folds them into *other* (``fold_storage``).
- **... whose honey is capped.**  A storage cell holds nectar or pollen, open and detected
  like an open cell; bees cap ripe honey, and a capped honey cell is never detected again, like
  capped brood.  Without a capped state a long run of misses on such a cell can only be capped
  brood (when C says so now and then) or an open storage cell missed again and again, and a fit
  bent the brood rates to explain it (``experiments/README.md``, self-fitted parameters: capped
  F1 94.8 -> 76.0 in the ``field`` world).  So the storage hypothesis has a lane of open
  storage and one of *capped honey*, which open storage enters at ``honey_capping`` per day and never
  leaves (``storage_matrix``).  Capped honey is detected as rarely as capped brood
  (``2 * b_given_capped``), and C scores its caps as it scores any cell that is not capped brood
  (Table 7's *other* column): its "capped" rate on honey is not published, and the run of
  misses with C rarely positive is what tells honey from brood.
- **... which emptied nest cells can join.**  Bees back-fill cells emptied of brood with nectar
  at the rim of a shrinking nest and cap the honey later.  Of the cells a day's step empties
  (a brood state to *other*), ``backfill_share`` go to a third lane, *back-filled nectar*,
  instead (``backfilled_lanes``; ``filter.predict_days_storage`` in the kernels).  Without it, a
  cell seen just emerged and never detected again can only be explained by a new laying.
- **... with their own capping rate.**  Back-filled nectar is capped days later
  (``backfill_capping`` per day, into the capped-honey lane), while the comb's old storage
  cells stay open all season.  With one ``honey_capping`` for both, the open storage cells held
  that rate near 0, so a back-filled cell's silence after its capping could only be brood laid
  unseen: the fit of the ``backfill`` world took a nest laying rate of 0.41 (0.08 where that
  honey is never capped) and over-counted eggs (``experiments/backfill_diagnosis.py``).  A
  back-filled cell lies in the nest's rim, so it is detected like an open nest cell
  (``open_detection``) and scored as *other* by every sensor (*other*'s entry of the nest rows).

``open_detection``, ``storage_detection``, ``laying_seen``, ``false_candidate_rate`` and
``nest_share`` describe how rows arise, not the brood; the paper's filter never reads them.
It has no storage cells either, so the single egg-emergence rate it should read from a fit
of this model is ``pooled_emergence``.  E resets the cell's clock exactly as in
the paper's filter (a positive event, §5.5.3).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import states as S
from .echo import FRESH, REPEATED_LAYING, echo_rows
from .params import Gates, ModelParams
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E, likelihood_rows
from .untracked import UNTRACKED_STEP
from .transition import build_chain, transition_matrix

_ONE_HOT_OTHER = np.eye(S.NUM_STATES, dtype=np.float32)[S.OTHER]


# The generative model's default ``egg_emergence``: a rate per empty cell of the brood nest and
# day.  The paper's 0.05 is its chain's rate over every *other* cell, storage cells included;
# this model keeps storage cells apart, never laid in, so its nest rate is higher.  0.15 is
# chosen across the simulated worlds (experiments/README.md, robustness: filtered egg totals
# error 4-12 points lower in all 8 worlds than at 0.05, F1 at most 0.2 lower); the unsupervised fit
# of the ``paper`` world finds 0.21 (experiments/results/paper_world_fit.json).
NEST_EGG_EMERGENCE = 0.15


# The storage hypothesis' lanes beside the 43 brood states: open storage (nectar or pollen),
# capped honey and back-filled nectar; every kernel carries them as a ``(..., STORAGE_LANES)``
# weight per cell.
STORAGE_LANES = 3
OPEN_STORAGE, CAPPED_HONEY, BACKFILLED = 0, 1, 2  # within the storage weights
NUM_LANES = S.NUM_STATES + STORAGE_LANES
# the same lanes beside the brood states, where kernels carry all 46 in one array
STORAGE_LANE, HONEY_LANE, BACKFILL_LANE = (S.NUM_STATES + OPEN_STORAGE, S.NUM_STATES + CAPPED_HONEY,
                                           S.NUM_STATES + BACKFILLED)
_CAPPED_STATE = S.CAPPED_FIRST[S.WORKER]  # any capped state: B and C read only the class


def outcome_rows(params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray, confidence: jnp.ndarray,
                 gates: Gates = Gates(), dtype=jnp.float32) -> jnp.ndarray:
    """Likelihood ``(K, 43)`` of every row's recorded outcome under the generative model.

    Args:
        sensor, score, confidence: ``(K,)`` the rows' fields (as ``sensors.likelihood_rows``).

    Returns:
        ``(K, 43)``: Tables 6-8 (negative outcomes included) times the detection factor of B
        and C rows and the candidate factor of E rows (module docstring).
    """
    return nest_and_storage_rows(params, sensor, score, confidence, gates, dtype)[0]


def storage_rows(params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray, confidence: jnp.ndarray,
                 gates: Gates = Gates(), dtype=jnp.float32) -> jnp.ndarray:
    """``(K, 3)`` likelihood of every row's outcome for a storage cell: open storage, *other*'s
    entry of ``outcome_rows`` with ``storage_detection`` for its detection factor; capped honey,
    detected like capped brood and scored by C as *other*; back-filled nectar, *other*'s entry of
    ``outcome_rows`` itself (a nest cell's detection)."""
    return nest_and_storage_rows(params, sensor, score, confidence, gates, dtype)[1]


def nest_and_storage_rows(params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray,
                          confidence: jnp.ndarray, gates: Gates = Gates(),
                          dtype=jnp.float32, repeat: jnp.ndarray | None = None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``outcome_rows`` ``(K, 43)`` and ``storage_rows`` ``(K, 3)`` from one table of Tables 6-8.

    ``repeat``: ``(K,)`` int codes (None: all 0).  On a positive E row, 1 marks one after
    another in the same clock step (``schedule.repeated_layings``): the step's laying was seen
    by the first, so a repeat is a second candidate that day, ``false_candidate_rate`` on egg
    day 1 too, never ``laying_seen`` again (module docstring).  On any E row, the bit
    ``untracked.UNTRACKED_STEP`` marks one in a clock step whose midpoint lies in a down-time of
    the robot: no day weight was applied there, so the row is a sighting with nothing to swap,
    ``laying_seen`` on egg day 1 (``false_candidate_rate`` for a repeat) and
    ``false_candidate_rate`` elsewhere.  On a B or C row, the echo code of ``beefilter.echo``: a
    row that agrees with or differs from the previous row of its sensor in the scan, scored with
    ``scan_echo``."""
    nest, store = _independent_rows(params, sensor, score, confidence, gates, dtype, repeat)
    if repeat is None:
        return nest, store
    # d(s) of B and of C, both outcomes summed: an echo's likelihood reads it (beefilter.echo)
    both_nest, both_store = _independent_rows(params, jnp.asarray([0, 0, 1, 1]), jnp.asarray([1.0, 0.0, 1.0, 0.0]),
                                              jnp.ones(4, dtype), gates, dtype, None)
    is_c = (jnp.asarray(sensor) == SENSOR_C)[:, None]
    total_nest = jnp.where(is_c, both_nest[2] + both_nest[3], both_nest[0] + both_nest[1])
    total_store = jnp.where(is_c, both_store[2] + both_store[3], both_store[0] + both_store[1])
    code = jnp.where(jnp.asarray(sensor) == SENSOR_E, FRESH, jnp.asarray(repeat))
    return (echo_rows(nest, total_nest, code, params.scan_echo, jnp),
            echo_rows(store, total_store, code, params.scan_echo, jnp))


def _independent_rows(params, sensor, score, confidence, gates, dtype, repeat):
    """``nest_and_storage_rows`` with every B and C row scored as independent of the others."""
    rows = likelihood_rows(params, sensor, score, confidence, gates, dtype)
    no_laying = jnp.full_like(rows, 1.0 - params.e_given_other)
    no_laying = no_laying.at[:, S.EGG_FIRST].set(1.0 - params.e_correct - params.e_incorrect)
    negative_e = (sensor == SENSOR_E) & (score <= gates.e_positive)
    rows = jnp.where(negative_e[:, None], no_laying, rows)
    capped = jnp.asarray(S.CLASS_MATRIX[:, S.CAPPED], bool)
    detect = jnp.where(capped, 1.0, params.open_detection)  # B's capped entries already hold it
    # a capped cell is detected with 2 b_given_capped, at most 1 (the parameter's range is Table 6's)
    capped_miss = jnp.maximum(1.0 - 2.0 * params.b_given_capped, 0.0)
    miss = jnp.where(capped, capped_miss, 1.0 - params.open_detection)
    q, r = params.laying_seen, params.false_candidate_rate
    false_odds = r / (1.0 - r)
    candidate = jnp.full((S.NUM_STATES,), false_odds).at[S.EGG_FIRST].set(q / (1.0 - q))
    # a storage cell's E row is a false candidate: swapped for the day's weight, or not where none was applied
    store_e = false_odds
    if repeat is not None:  # egg day 1 carries no "no false candidate" weight: the repeat's is r
        code = jnp.asarray(repeat)
        again = jnp.full((S.NUM_STATES,), false_odds).at[S.EGG_FIRST].set(r)
        # in an untracked step (beefilter.untracked) no weight was applied: nothing to swap
        seen = jnp.full((S.NUM_STATES,), r).at[S.EGG_FIRST].set(q)
        seen_again = jnp.full((S.NUM_STATES,), r)
        untracked = ((code & UNTRACKED_STEP) > 0)[:, None]
        repeated = ((code & REPEATED_LAYING) > 0)[:, None]
        candidate = jnp.where(untracked, jnp.where(repeated, seen_again, seen), jnp.where(repeated, again, candidate))
        store_e = jnp.where(untracked[:, 0], r, false_odds)
    is_b, is_c = sensor == SENSOR_B, sensor == SENSOR_C
    factor = jnp.where(is_b[:, None], detect, jnp.where(is_c[:, None], miss, candidate))
    other = rows[:, S.OTHER]
    store = jnp.where(is_b, params.storage_detection, jnp.where(is_c, 1.0 - params.storage_detection, store_e))
    honey = jnp.where(is_b, rows[:, _CAPPED_STATE], other * jnp.where(is_c, capped_miss, store_e))
    nest = rows * factor.astype(dtype)
    # back-filled nectar: an open nest cell that is *other* (never laid in, so never egg day 1's row)
    return nest, jnp.stack([other * store.astype(dtype), honey.astype(dtype), nest[:, S.OTHER]], axis=-1)


def day_weights(params: ModelParams, dtype=jnp.float32) -> jnp.ndarray:
    """``(43,)`` weight of one whole day without an E row, per state entered that day: a
    laying (egg day 1) went unseen, or no false candidate came."""
    w = jnp.full((S.NUM_STATES,), 1.0 - params.false_candidate_rate, dtype)
    return w.at[S.EGG_FIRST].set(jnp.asarray(1.0 - params.laying_seen, dtype))


def first_belief(params: ModelParams, matrix: jnp.ndarray) -> jnp.ndarray:
    """``(43,)`` belief of a cell at its first row: the long-run distribution mixed with
    *other* by ``new_cell_empty`` (a cell enters the map at its first detection, and
    capped brood is never detected: a cell seen for the first time mid-season has most
    often just emerged)."""
    w = jnp.asarray(params.new_cell_empty, matrix.dtype)
    return (1.0 - w) * stationary(matrix) + w * jnp.eye(S.NUM_STATES, dtype=matrix.dtype)[S.OTHER]


def first_mixture(params: ModelParams, matrix: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """A cell's joint belief at its first row: ``(43,)`` nest states (``first_belief``
    times ``nest_share``) and ``(3,)`` the storage lanes: the rest, all open storage (a cell
    enters the map at a detection, and capped honey is not detected; back-filled nectar is
    entered only from the nest's brood states)."""
    share = jnp.asarray(params.nest_share, matrix.dtype)
    zero = jnp.zeros((), matrix.dtype)
    return share * first_belief(params, matrix), jnp.stack([1.0 - share, zero, zero])


def first_step_weights(params: ModelParams, dtype=jnp.float32) -> jnp.ndarray:
    """``(46,)`` the day weights of a cell's first clock step, brood states then storage lanes.

    A cell's first belief holds layings as of its first row (egg day 1), and no whole day is
    predicted before the first step's rows, so without this no day weight ever reached them:
    an E row in that step multiplied ``laying_seen / (1 - laying_seen)`` into a belief that
    had no ``1 - laying_seen`` to swap, and a fit rewarded ``laying_seen`` without bound for
    every such row (9-14 % of the positive E rows of simulated seasons).  The first belief is
    weighted like any day's prediction (as ``predictive.log_evidence`` weighs a cell's day 0)."""
    return jnp.concatenate([day_weights(params, dtype), jnp.full((STORAGE_LANES,), storage_day_weight(params, dtype))])


def storage_day_weight(params: ModelParams, dtype=jnp.float32) -> jnp.ndarray:
    """Weight of one whole day without an E row for a storage cell: no false candidate came
    (*other*'s entry of ``day_weights``)."""
    return day_weights(params, dtype)[S.OTHER]


def storage_matrix(capping, backfill_capping, keep, xp=np, dtype=np.float64):
    """``(3, 3)`` one day of the storage lanes (rows from, columns to): open storage is capped
    with probability ``capping``, back-filled nectar with ``backfill_capping``, capped honey stays,
    and all are weighted by ``keep`` (the day weight of a storage cell, 1 where the caller has
    none).  ``xp`` as ``backfilled_lanes``'."""
    h, k = xp.asarray(capping, dtype), xp.asarray(keep, dtype)
    f = xp.asarray(backfill_capping, dtype)
    one, zero = xp.ones_like(h), xp.zeros_like(h)
    return k * xp.stack([xp.stack([one - h, h, zero]), xp.stack([zero, one, zero]), xp.stack([zero, f, one - f])])


def storage_step_of(params: ModelParams, keep=1.0, xp=np, dtype=np.float64):
    """``storage_matrix`` at ``params``' capping rates (``honey_capping``, ``backfill_capping``)."""
    return storage_matrix(params.honey_capping, params.backfill_capping, keep, xp, dtype)


def lane_detection(params: ModelParams) -> np.ndarray:
    """``(46,)`` float64 probability that one image of a cell in each lane is a detection (a B
    row): ``open_detection`` for the open brood states, *other* and back-filled nectar (nest
    cells), ``2 b_given_capped`` (at most 1) for capped brood and capped honey, and
    ``storage_detection`` for open storage."""
    capped = min(2.0 * float(params.b_given_capped), 1.0)
    detect = np.where(S.CLASS_MATRIX[:, S.CAPPED] > 0, capped, float(params.open_detection))
    return np.r_[detect, float(params.storage_detection), capped, float(params.open_detection)]


def backfilled_lanes(matrix, backfill, storage, xp=np):
    """``(46, 46)`` one day of a model with storage cells from the brood states' ``(43, 43)``
    ``matrix`` (day weights included where the caller has them) and the storage lanes'
    ``(3, 3)`` ``storage`` (``storage_matrix``): of the cells a step empties (brood state to
    *other*), ``backfill`` go to back-filled nectar instead.  ``xp``: ``numpy`` (float64 callers)
    or ``jax.numpy`` (differentiable)."""
    lanes = xp.arange(S.NUM_STATES)
    to_storage = xp.where(lanes != S.OTHER, backfill * matrix[:, S.OTHER], 0.0)
    nest = matrix - to_storage[:, None] * (lanes == S.OTHER)[None, :]
    none = xp.zeros_like(to_storage)
    inflow = xp.stack([none, none, to_storage], axis=1)
    storage = xp.asarray(storage, nest.dtype)
    return xp.concatenate([xp.concatenate([nest, inflow], axis=1),
                           xp.concatenate([xp.zeros((STORAGE_LANES, S.NUM_STATES), nest.dtype), storage], axis=1)],
                          axis=0)


def fold_storage(nest, storage):
    """``(..., 43)`` state belief of cells whose nest belief is ``nest`` ``(..., 43)`` and whose
    storage lanes are ``storage`` ``(..., 3)``: a storage cell is *other*, normalised.  Numpy
    or JAX arrays in, the same kind out."""
    b = nest + storage.sum(axis=-1)[..., None] * _ONE_HOT_OTHER
    return b / b.sum(axis=-1, keepdims=True).clip(min=1e-30)


def pooled_emergence(params: ModelParams) -> float:
    """The egg-emergence rate spread over the empty days of every cell, nest and storage:
    the single rate of the paper's chain that gives as many layings per empty cell-day.
    The paper's filter has no storage cells, so this, not ``egg_emergence`` (the nest's
    rate), is what it should read from a fit of this model.  Uses the nest's long-run
    share of *other* (``stationary``)."""
    nest_empty = params.nest_share * float(stationary(transition_matrix(build_chain(params)))[S.OTHER])
    return float(params.egg_emergence) * nest_empty / (nest_empty + 1.0 - params.nest_share)


def stationary(matrix: jnp.ndarray, squarings: int = 8) -> jnp.ndarray:
    """The chain's long-run state distribution ``(43,)``: a uniform belief after
    ``2**squarings`` days of ``matrix`` ``(43, 43)``."""
    p = matrix
    for _ in range(squarings):
        p = p @ p
    v = jnp.full((matrix.shape[0],), 1.0 / matrix.shape[0], matrix.dtype) @ p
    return v / jnp.sum(v)
