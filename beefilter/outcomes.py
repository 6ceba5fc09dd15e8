"""The outcomes a row can have, in one order: what the objective by day step counts
(``sequences.group_days``) and what the compiled replay's likelihood table holds
(``native/replay.cc``: ``Model::rows``).

An outcome is a sensor, its thresholded result (``sensors.positive_outcome``) and the row's code
(``schedule.row_codes``): a B or C row fresh, an echo that agrees with the previous row of its
sensor in the scan or one that differs (``beefilter.echo``); an E row in a tracked or an untracked
clock step (``beefilter.untracked``).  Outcome ``k`` is ``2 * sensor + (negative)``, plus
``ECHO_OFFSET[code]`` for a B or C echo and ``UNTRACKED_OFFSET`` for an E row in an untracked
step.  The day steps need no more: a step's second and later positive E rows are its repeats,
known by their place.  The compiled replay reads one row at a time, so its table adds the two
repeats of a laying after the day-step outcomes (``REPLAY_OUTCOMES``).
"""
from __future__ import annotations

import numpy as np

from .echo import AGREES, DIFFERS, FRESH, REPEATED_LAYING
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E
from .untracked import UNTRACKED_STEP

# (name, sensor, positive, code) of every outcome the day steps count
DAY_STEP_OUTCOMES = (
    ("B+", SENSOR_B, True, FRESH), ("B-", SENSOR_B, False, FRESH),
    ("C+", SENSOR_C, True, FRESH), ("C-", SENSOR_C, False, FRESH),
    ("E+", SENSOR_E, True, FRESH), ("E-", SENSOR_E, False, FRESH),
    ("B+ agrees", SENSOR_B, True, AGREES), ("B- agrees", SENSOR_B, False, AGREES),
    ("C+ agrees", SENSOR_C, True, AGREES), ("C- agrees", SENSOR_C, False, AGREES),
    ("B+ differs", SENSOR_B, True, DIFFERS), ("B- differs", SENSOR_B, False, DIFFERS),
    ("C+ differs", SENSOR_C, True, DIFFERS), ("C- differs", SENSOR_C, False, DIFFERS),
    ("E+ untracked", SENSOR_E, True, UNTRACKED_STEP), ("E- untracked", SENSOR_E, False, UNTRACKED_STEP),
)
# the compiled replay's table: the same, then a positive E row that repeats its step's laying,
# in a tracked and in an untracked step
REPLAY_OUTCOMES = DAY_STEP_OUTCOMES + (
    ("E+ repeat", SENSOR_E, True, REPEATED_LAYING),
    ("E+ repeat untracked", SENSOR_E, True, REPEATED_LAYING | UNTRACKED_STEP),
)
OUTCOMES = tuple(name for name, *_ in DAY_STEP_OUTCOMES)
E_POSITIVE, E_POSITIVE_UNTRACKED = OUTCOMES.index("E+"), OUTCOMES.index("E+ untracked")
E_REPEAT, E_REPEAT_UNTRACKED = len(OUTCOMES), len(OUTCOMES) + 1
ECHO_OFFSET = {AGREES: OUTCOMES.index("B+ agrees"), DIFFERS: OUTCOMES.index("B+ differs")}
UNTRACKED_OFFSET = E_POSITIVE_UNTRACKED - E_POSITIVE


def outcome_arrays(outcomes=DAY_STEP_OUTCOMES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(sensor, score, code)`` ``(K,)`` of a row of each outcome: the arguments of
    ``BroodModel.rows`` that give the outcome's likelihood (score 1 positive, 0 negative)."""
    sensor = np.asarray([s for _, s, _, _ in outcomes], np.int32)
    score = np.asarray([1.0 if p else 0.0 for _, _, p, _ in outcomes], np.float32)
    code = np.asarray([c for *_, c in outcomes], np.int32)
    return sensor, score, code
