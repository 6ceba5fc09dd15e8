"""Sensor models B, C and E (§4.4.2-4.4.4, §5.5, Tables 6-8) and their integration rules.

Sensor codes, as in the season file: ``B = 0`` (open-brood classifier on a detected open
cell), ``C = 1`` (capped-brood classifier on a cell the map expects but did not detect),
``E = 2`` (egg-laying event positioned on the cell).  Each observation carries the
network's ``score`` for its positive class and, for E, the ``position_confidence``.

Choices where the paper is ambiguous (each used identically by the replay, the
differentiable replay and the reference in the tests):

* **Outcome from score.**  B and C are binary classifiers with a confusion-matrix sensor
  model, so an observation's outcome is its thresholded score: B is "open brood" when
  ``score > 0.5`` and "other" otherwise; C is "capped brood" when ``score > 0.5``.  Only C's
  positive outcome can pass its gate (both gate conditions require a score above 0.5).
  Scores are float32 (as stored in the season file) and every threshold is compared at
  that precision: a stored 0.8 does not exceed the 0.8 threshold.
* **B's "no observation" row** (Table 6) is virtual and never integrated: it only makes
  the columns sum to one.  Its effect is that *either* B outcome has likelihood
  ``b_given_capped = 0.001`` in a capped state, i.e. seeing an open cell at all is
  evidence that the cell is not capped.
* **C's gate reads the predicted belief** at the observation's time (after the whole-day
  prediction, before the uncertainty is added and before the update): "current estimate"
  is the class with the largest aggregated probability.  C is integrated when that class
  is larva and ``score > 0.5``, or when it is not capped brood and ``score > 0.8``, or
  (``Gates.c_if_capped``, not in the paper) when it is capped brood and ``score > 0.8``.
* **E** is integrated only when ``score > 0.5``.  Its likelihood for *egg day 1* is
  ``conf * e_correct + (1 - conf) * e_incorrect`` with ``conf`` the position confidence
  (the vote share), and ``e_given_other`` for every other state.  An integrated E resets
  the cell's clock to the event time (§5.5.3).
* **The 5% uncertainty** is a mixture with the uniform distribution over the 43 states,
  ``(1 - u) b + u / 43``, applied to the predicted belief right before each integrated
  observation (not before gated-out ones, which leave the belief untouched).
"""
from __future__ import annotations

from typing import Final

import jax.numpy as jnp
import numpy as np

from . import states as S
from .params import Gates, ModelParams

SENSOR_B: Final = 0
SENSOR_C: Final = 1
SENSOR_E: Final = 2
SENSOR_NAMES: Final = ("B", "C", "E")


def b_table(params: ModelParams) -> jnp.ndarray:
    """``(2, 4)`` likelihood of B's outcomes (open brood, other) per class (Table 6)."""
    n = params.b_noise
    pos_brood = (1.0 - n) * params.b_open_given_brood + n / 2.0
    pos_other = (1.0 - n) * params.b_open_given_other + n / 2.0
    cap = params.b_given_capped
    pos = jnp.stack([pos_other, pos_brood, pos_brood, cap * jnp.ones_like(pos_brood)])
    neg = jnp.stack([1.0 - pos_other, 1.0 - pos_brood, 1.0 - pos_brood, cap * jnp.ones_like(pos_brood)])
    return jnp.stack([pos, neg])


def c_table(params: ModelParams) -> jnp.ndarray:
    """``(2, 4)`` likelihood of C's outcomes (capped brood, otherwise) per class (Table 7)."""
    n = params.c_noise
    pos_cap = (1.0 - n) * params.c_capped_given_capped + n / 2.0
    pos_oth = (1.0 - n) * params.c_capped_given_other + n / 2.0
    pos = jnp.stack([pos_oth, pos_oth, pos_oth, pos_cap])
    return jnp.stack([pos, 1.0 - pos])


def likelihood_rows(params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray,
                    confidence: jnp.ndarray, gates: Gates = Gates(), dtype=jnp.float32) -> jnp.ndarray:
    """Likelihood ``p(z | H = state)`` of each observation for every state.

    Args:
        params: model parameters.
        sensor: ``(K,)`` sensor codes.
        score: ``(K,)`` network scores in [0, 1].
        confidence: ``(K,)`` E's position confidence (ignored for B and C).

    Returns:
        ``(K, 43)`` likelihood rows (the row for an observation that is not integrated is
        still defined; ``integrate_mask`` decides whether it is used).
    """
    cm = jnp.asarray(S.CLASS_MATRIX, dtype)  # (43, 4)
    b = b_table(params).astype(dtype) @ cm.T  # (2, 43)
    c = c_table(params).astype(dtype) @ cm.T
    b_row = jnp.where((score > gates.b_positive)[:, None], b[0], b[1])
    c_row = jnp.where((score > 0.5)[:, None], c[0], c[1])
    conf = confidence.astype(dtype)
    e_egg = conf * params.e_correct + (1.0 - conf) * params.e_incorrect
    e_row = jnp.broadcast_to(jnp.asarray(params.e_given_other, dtype), (score.shape[0], S.NUM_STATES))
    e_row = e_row.at[:, S.EGG_FIRST].set(e_egg.astype(dtype))
    sensor = sensor[:, None]
    return jnp.where(sensor == SENSOR_B, b_row, jnp.where(sensor == SENSOR_C, c_row, e_row))


def integrate_mask(sensor: jnp.ndarray, score: jnp.ndarray, predicted_class: jnp.ndarray,
                   gates: Gates = Gates()) -> jnp.ndarray:
    """Which observations are integrated (§5.5.2-5.5.3); ``(K,)`` bool.

    Args:
        sensor: ``(K,)`` sensor codes.
        score: ``(K,)`` scores.
        predicted_class: ``(K,)`` most likely class of the predicted belief (C's gate).
    """
    c_ok = ((predicted_class == S.LARVA) & (score > gates.c_if_larva)) | (
        (predicted_class != S.CAPPED) & (score > gates.c_otherwise)) | (
        (predicted_class == S.CAPPED) & (score > gates.c_if_capped))
    e_ok = score > gates.e_positive
    return jnp.where(sensor == SENSOR_B, True, jnp.where(sensor == SENSOR_C, c_ok, e_ok))


def resets_clock(sensor, score, gates: Gates = Gates()):
    """Whether an observation resets its cell's clock: an integrated E event (§5.5.3)."""
    return (sensor == SENSOR_E) & (score > gates.e_positive)


def positive_outcome(sensor: np.ndarray, score: np.ndarray, gates: Gates = Gates()) -> np.ndarray:
    """``(K,)`` bool, numpy: whether each row's outcome is its sensor's positive class (B open
    brood, C capped brood, E a laying), its score thresholded as the filters threshold it, at
    the score's precision."""
    cut = np.where(sensor == SENSOR_B, gates.b_positive, np.where(sensor == SENSOR_C, 0.5, gates.e_positive))
    return score > cut.astype(score.dtype)
