"""The §5.4 annotations as a sensor of the true state: the label rows of the joint objective.

An annotation is not the class of the cell at its row.  The annotators work back from a
capped sequence (``beefilter.annotate``): an open-cell image is an egg if it lies 5.5 to 8
days before the capping (no laying seen) or less than 2.5 days after the seen laying that
led to it; brood that is never capped stays *other*, or is an egg for two days after a seen
laying (rule (c)); images 8 to 10 days before a capping with no laying seen are excluded.
So a label depends on the brood's future (is it capped, and when) and on earlier E rows.

The chain knows both.  For each state this module gives ``p(label | state, the row labelled)``:
the state's age fixes the days to its capping along its sex's path (worker capped 8 days
after laying, drone 10, the chain's stage lengths); the chance that it is capped at all comes
from the chain (``retrodict_one_day``: absorption into the capped states, so it carries the
cannibalism rates and the sex ratio, and their gradients); a state's age is uniform within
its day.  Which rule applies is read from the data: a B row with a positive E row of its
cell less than ``LAYING_WINDOW`` days before it is scored by the seen-laying rules.  The
annotator dates a capping by its first capped label, which comes late by an exponential lag
at the rate of capped labels in a run.  A C row of an annotated cell is labelled capped where
the annotator saw the capping: with the season's share of visible capped rows on capped brood
(``annotator_rates``), with ``HUMAN_ERROR`` elsewhere; an unlabelled C row is the rest.

A row's code (``label_codes``) holds the whole days left in the season after it, ``h`` (10
for 10 or more: a brood capped after the season's end is no capped sequence to the
annotator).  A B row with no positive E row of its cell in the ``LAYING_WINDOW`` days before
it is labelled by rule (a): code ``h * 5 + label``.  One with such a row ``u`` days before it
is labelled by the row's time, not the state's age (egg for 2 days, then any open brood or
excluded, then larva until the capping where the annotator dates one, *other* where not): from
``u`` = ``SEEN_FROM`` on it tells only brood from other, code ``SEEN_FIRST + 2 h + brood``;
before that it says nothing and is left out, as is a row with a positive E row in the
``LAYING_WINDOW`` days after it (rule (b) leaves the images before its laying *other*, whatever
they show).  ``C_CAPPED``: a C row labelled capped; ``C_UNLABELLED``: a C row of an annotated
cell without that label; -1 no label row.  The exclusions are conditioned on, not scored (a
row's absence from the annotations is not a label).
"""
from __future__ import annotations

import numpy as np

from . import states as S
from .annotate import ANY_OPEN, CAPPED, EGG, LARVA, OTHER, SEQUENCE_GAP
from .generative import STORAGE_LANES
from .observations import Observations
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E

NUM_LABELS = 5  # the labels a B row can take: other, egg, larva, capped, any open brood
HORIZONS = 11  # whole days left in the season after a row, 0 to 9, and 10 or more
SEEN_FIRST = NUM_LABELS * HORIZONS  # codes of B rows after a seen laying: (horizon, brood or other)
C_CAPPED = SEEN_FIRST + 2 * HORIZONS
C_UNLABELLED = C_CAPPED + 1
NUM_CODES = C_UNLABELLED + 1
LAYING_WINDOW = 10.0  # days: a drone's laying to capping, the longest open stage of the chain
SEEN_FROM = 3.0  # days after a seen laying from which its rules tell brood from other
HUMAN_ERROR = 1e-3  # a C row labelled capped on a cell that is not capped brood
# a B label drawn at random: development times spread about the chain's, so a few labels
# (0.2 % of a simulated season's, at its true rates) are impossible to the protocol's timing
LABEL_NOISE = 0.01
EXCLUDED = NUM_LABELS  # the sixth outcome of rule (a): an image left out
_CAPPING_AGE = {S.WORKER: S.EGG_DAYS + S.LARVA_DAYS[S.WORKER], S.DRONE: S.EGG_DAYS + S.LARVA_DAYS[S.DRONE]}
_LAGS = 8  # quadrature points of the annotator's lag
_OPEN_BROOD = np.isin(S.STATE_CLASS, (S.EGG, S.LARVA))
# how the annotator sees capped brood where a season says nothing of it (no C row labelled):
# half the capped rows, two capped labels a day (annotator_rates)
DEFAULT_ANNOTATOR = (0.5, 2.0)


def _unseen_rule(before, xp=np):
    """Outcome (label 0-4 or ``EXCLUDED``) of an open-cell image ``before`` days before the
    capping the annotator dated, no laying seen (rule (a))."""
    out = xp.full(before.shape, OTHER)
    out = xp.where((before > 8.0) & (before <= 10.0), EXCLUDED, out)
    out = xp.where((before > 5.5) & (before <= 8.0), EGG, out)
    out = xp.where((before > 4.5) & (before <= 5.5), ANY_OPEN, out)
    return xp.where((before > 0) & (before <= 4.5), LARVA, out)


def _state_ages(samples: int = 64) -> np.ndarray:
    """``(43, samples)`` ages (days since laying) spread over each state's day; NaN for *other*."""
    day = (np.arange(samples) + 0.5) / samples
    age = np.full((S.NUM_STATES, samples), np.nan)
    for s in range(1, S.NUM_STATES):
        cls, sex, d = S.STATE_CLASS[s], S.STATE_SEX[s], S.STATE_DAY[s]
        start = {S.EGG: 0, S.LARVA: S.EGG_DAYS, S.CAPPED: _CAPPING_AGE.get(sex, 0)}[cls]
        age[s] = start + d - 1 + day
    return age


_AGES = _state_ages()


def protocol_shares(lag_rate, xp=np) -> dict:
    """What the protocol makes of each state, ``(HORIZONS, 43)`` and ``(HORIZONS, 43, 6)``, for a
    brood capped on each sex's path: ``dated_worker``, ``dated_drone``, the share of the state's
    day whose capping the annotator dates inside the season, and ``unseen_worker``,
    ``unseen_drone``, rule (a)'s outcome shares (labels 0-4, excluded).  The annotator dates a
    capping by its first visible C row, ``lag_rate`` per day after it (exponential, by
    quadrature), and sees none after the season's end: ``h`` days left, a later capping is
    none; a brood never capped, or not dated, is *other* to rule (a)."""
    age = xp.asarray(np.nan_to_num(_AGES, nan=-1.0))[None, :, :, None]  # (1, 43, A, 1)
    empty = xp.asarray(np.isnan(_AGES))[None, :, :, None]
    lag = -xp.log1p(-(xp.arange(_LAGS) + 0.5) / _LAGS) / lag_rate  # (K,)
    left = xp.asarray(np.r_[np.arange(HORIZONS - 1) + 0.5, np.inf])[:, None, None, None]  # (H, 1, 1, 1)
    out = {}
    for sex, name in ((S.WORKER, "worker"), (S.DRONE, "drone")):
        before = _CAPPING_AGE[sex] - age + lag  # (1, 43, A, K): days to the capping the annotator dates
        dated = (before < left) & ~empty  # (H, 43, A, K)
        outcome = xp.where(dated, _unseen_rule(before, xp), OTHER)
        out[f"dated_{name}"] = xp.mean(dated, axis=(2, 3))
        out[f"unseen_{name}"] = xp.stack([xp.mean(outcome == k, axis=(2, 3)) for k in range(EXCLUDED + 1)], axis=-1)
    return out


def capping_chances(params, dtype):
    """``(43,)`` twice: each state's chance that its brood is capped as a worker and as a drone
    (``T @ v`` from the capped states back through the open stages; *other* 0: a later laying
    is new brood).  Differentiable in the chain's rates."""
    import jax.numpy as jnp

    from .transition import build_chain, retrodict_one_day

    chain = build_chain(params, dtype)
    open_brood = jnp.asarray(_OPEN_BROOD)
    out = []
    for sex in (S.WORKER, S.DRONE):
        target = jnp.asarray(((S.STATE_CLASS == S.CAPPED) & (S.STATE_SEX == sex)).astype(np.float64), dtype)
        v = target
        for _ in range(S.EGG_DAYS + max(S.LARVA_DAYS.values()) + 1):  # the longest open path, and one more
            v = jnp.where(open_brood, retrodict_one_day(v[None], chain)[0], target)
        out.append(v)
    return out[0], out[1]


def label_table(params, storage: bool, visibility, lag_rate, dtype):
    """``(NUM_CODES, L)`` probability of each code at each lane (43 states, and the open
    storage, capped honey and back-filled lanes for a model with storage cells): a B code given the row is
    labelled under its rule and horizon, a C code given the row is a C row of an annotated cell."""
    import jax.numpy as jnp

    worker, drone = capping_chances(params, dtype)
    lost = 1.0 - worker - drone
    shares = protocol_shares(jnp.asarray(lag_rate, dtype), jnp)
    other = np.eye(EXCLUDED + 1)[OTHER]
    joint = (worker[:, None] * shares["unseen_worker"] + drone[:, None] * shares["unseen_drone"]
             + lost[:, None] * jnp.asarray(other)).astype(dtype)  # (H, 43, 6)
    labelled = jnp.maximum(1.0 - joint[..., EXCLUDED], 1e-12)
    unseen = jnp.swapaxes(joint[..., :EXCLUDED] / labelled[..., None], 1, 2).reshape(SEEN_FIRST, S.NUM_STATES)
    unseen = (1.0 - LABEL_NOISE) * unseen + LABEL_NOISE / NUM_LABELS
    # after a seen laying (rule (b)), an image is brood where the state is open brood whose
    # capping the annotator dates, else other (rule (c))
    brood = jnp.where(jnp.asarray(_OPEN_BROOD), worker * shares["dated_worker"] + drone * shares["dated_drone"], 0.0).astype(dtype)
    brood = (1.0 - LABEL_NOISE) * brood + LABEL_NOISE / 2
    seen = jnp.stack([1.0 - brood, brood], axis=1).reshape(2 * HORIZONS, S.NUM_STATES)
    capped = jnp.asarray(S.STATE_CLASS == S.CAPPED)
    c_capped = jnp.where(capped, visibility, HUMAN_ERROR).astype(dtype)
    table = jnp.concatenate([unseen, seen, jnp.stack([c_capped, 1.0 - c_capped])])  # (NUM_CODES, 43)
    if storage:  # a storage cell is *other* to a B label and no capped brood to a C label
        store = np.zeros((NUM_CODES, STORAGE_LANES))
        store[:SEEN_FIRST] = LABEL_NOISE / NUM_LABELS
        store[:SEEN_FIRST][np.arange(SEEN_FIRST) % NUM_LABELS == OTHER] += 1.0 - LABEL_NOISE
        store[SEEN_FIRST:C_CAPPED] = LABEL_NOISE / 2
        store[SEEN_FIRST:C_CAPPED:2] += 1.0 - LABEL_NOISE
        store[C_CAPPED], store[C_UNLABELLED] = HUMAN_ERROR, 1.0 - HUMAN_ERROR
        table = jnp.concatenate([table, jnp.asarray(store, dtype)], axis=1)
    return table


def _by_cell_time(obs: Observations) -> np.ndarray:
    return np.lexsort((obs.t, obs.cell))


def label_codes(obs: Observations, labels: np.ndarray) -> np.ndarray:
    """``(M,)`` int16 code of each observation row (module docstring), from its annotation
    ``labels`` ``(M,)`` (-1 where none; ``fit.season_labels``).  C rows take codes only where
    some C row of the season is labelled."""
    labels = np.asarray(labels)
    codes = np.full(len(obs), -1, np.int16)
    if not (labels >= 0).any():
        return codes
    order = _by_cell_time(obs)
    t, cell, sensor = obs.t[order], obs.cell[order], obs.sensor[order]
    lab = labels[order]
    laying = (sensor == SENSOR_E) & (obs.score[order] > np.float32(0.5))
    # each row's latest positive E row of its cell before it, and its next one after it
    cell_start = np.r_[0, np.flatnonzero(np.diff(cell)) + 1]
    bounds = np.diff(np.r_[cell_start, t.size])
    first_of, last_of = np.repeat(cell_start, bounds), np.repeat(np.r_[cell_start[1:], t.size] - 1, bounds)
    idx = np.arange(t.size)
    before = np.maximum.accumulate(np.where(laying, idx, -1))
    after = np.minimum.accumulate(np.where(laying, idx, t.size)[::-1])[::-1]
    since = np.where(before >= first_of, t - t[np.maximum(before, 0)], np.inf)
    until = np.where(after <= last_of, t[np.minimum(after, t.size - 1)] - t, np.inf)
    horizon = np.minimum(np.floor(obs.t.max() - t), HORIZONS - 1).astype(np.int64)
    out = np.full(t.size, -1, np.int16)
    b = (sensor == SENSOR_B) & (lab >= 0) & (lab < NUM_LABELS) & ~(until < LAYING_WINDOW)
    unseen = b & ~(since < LAYING_WINDOW)
    out[unseen] = horizon[unseen] * NUM_LABELS + lab[unseen]
    # an image after a seen laying: the rules tell brood from other only from SEEN_FROM days on
    seen = b & (since >= SEEN_FROM) & (since < LAYING_WINDOW)
    out[seen] = SEEN_FIRST + 2 * horizon[seen] + (lab[seen] != OTHER)
    if ((sensor == SENSOR_C) & (lab >= 0)).any():
        annotated = np.isin(cell, np.unique(cell[lab >= 0]))
        c = (sensor == SENSOR_C) & annotated
        out[c] = np.where(lab[c] == CAPPED, C_CAPPED, C_UNLABELLED)
    codes[order] = out
    return codes


def annotator_rates(obs: Observations, codes: np.ndarray) -> tuple[float, float]:
    """How the annotator sees capped brood, from an annotated season: the share of its C rows
    labelled capped within capped runs (from the first to the last capped label of a run,
    labels at most ``annotate.SEQUENCE_GAP`` apart), and the rate per day of those labels in
    a run (what dates a capping late).  ``DEFAULT_ANNOTATOR`` where no C row is labelled."""
    order = _by_cell_time(obs)
    t, cell, code = obs.t[order], obs.cell[order], np.asarray(codes)[order]
    c = (code == C_CAPPED) | (code == C_UNLABELLED)
    t, cell, capped = t[c], cell[c], code[c] == C_CAPPED
    rows = np.flatnonzero(capped)
    joined = (cell[rows[1:]] == cell[rows[:-1]]) & (t[rows[1:]] - t[rows[:-1]] <= SEQUENCE_GAP)
    if not joined.any():
        return DEFAULT_ANNOTATOR
    inside = int(rows.size + np.sum(np.where(joined, rows[1:] - rows[:-1] - 1, 0)))
    gaps = (t[rows[1:]] - t[rows[:-1]])[joined]
    return float(np.clip(rows.size / inside, 0.05, 0.99)), float(1.0 / max(gaps.mean(), 1e-3))
