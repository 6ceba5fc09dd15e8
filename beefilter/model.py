"""Brood models as values: what every kernel reads of one.

A model is a frozen dataclass with four things to say (after dynamax's initial, transition
and emission components): its first belief for a newly mapped cell, a per-day weight
multiplied into each whole-day prediction, the likelihood rows of observations, and which
observations it integrates with how much uniform mixture.  The jitted scan
(``replay._scan_chunks``), the compiled replay (``native.replay.model_tables``), the
smoother, Viterbi and the fitting objectives read these and nothing else, so a new variant
is one new class here, never an ``if`` in each kernel.  The replays, the smoother and Viterbi
also take a first belief per cell in place of ``first`` (``premap.first_beliefs``, from the
scans that imaged a cell before without a detection), weighted by ``first_weight`` as the
model's own first belief is; the objectives keep ``first``.  The rows of a positive E row that
follows another in its clock step carry a ``repeat`` code (``schedule.repeated_layings``), as
do B and C rows that follow one of their sensor in the same scan (``beefilter.echo``); ``echoes``
says whether a model's ``rows`` reads the latter (the generative model's, with ``scan_echo``).

A model may also carry a *storage* hypothesis: a cell that is honey or pollen, *other* to every
sensor and never laid in, as three weights beside the ``(43,)`` belief (``beefilter.generative``):
open storage; back-filled nectar, which each day gains ``backfill`` of the cells the day empties
of brood; and capped honey, which the other two enter by ``storage_step``.
``storage`` says whether it does.  ``gated`` picks the
integration rule: the paper's gates and uniform mixture (§5.5) or every row counted.  The
compiled replay runs these two rules only, which is why ``integrate`` is not overridden.
A new variant subclasses ``BroodModel`` and overrides what differs.

Every entry point that takes a model (``replay``, ``run_plan``, the smoother, Viterbi, the
batched and parallel replays, the premap fill) runs it at ``default_params()`` when given no
parameters: the paper's, but for the generative model's nest laying rate.

Models (``MODELS``):

- ``paper``: the paper's filter (§4.4.1, §5.5): a uniform first belief over the 43 states.
- ``long_run``: the paper's filter with the generative model's first belief, the chain's
  long-run distribution mixed with *other* by ``new_cell_empty`` (``generative.first_belief``).
  Uniform over 43 states says a newly mapped cell is capped brood with probability 27/43
  and *other* with 1/43; a cell enters the map at its first detection, when it is open.
- ``generative``: the generative model of how rows arise (``beefilter.generative``).
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from . import states as S
from .choices import DEFAULT_MODEL, MODEL_NAMES  # noqa: F401 (names of MODELS, re-exported)
from .generative import (NEST_EGG_EMERGENCE, STORAGE_LANES, day_weights, first_belief, first_mixture,
                         first_step_weights, nest_and_storage_rows, storage_day_weight, storage_step_of)
from .params import Gates, ModelParams
from .sensors import integrate_mask, likelihood_rows


@dataclasses.dataclass(frozen=True)
class BroodModel:
    """The interface every kernel reads, with the paper's filter's answers as the defaults:
    a uniform first belief, no day weight, Tables 6-8, the gates and the uniform mixture."""

    name: ClassVar[str] = "paper"
    storage: ClassVar[bool] = False
    gated: ClassVar[bool] = True
    echoes: ClassVar[bool] = False  # whether ``rows`` scores echoes (``beefilter.echo``)

    def first(self, params: ModelParams, matrix: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """``(43,)`` belief of a cell at its first row and the ``(3,)`` storage lanes beside it."""
        return jnp.full((S.NUM_STATES,), 1.0 / S.NUM_STATES, matrix.dtype), jnp.zeros(STORAGE_LANES, matrix.dtype)

    def day_weight(self, params: ModelParams, dtype) -> jnp.ndarray | None:
        """``(43,)`` weight multiplied into each whole-day prediction, or None for none; an
        untracked day (the robot down, ``beefilter.untracked``) carries none."""
        return None

    def first_weight(self, params: ModelParams, dtype) -> jnp.ndarray | None:
        """``(46,)`` weight of a cell's first clock step, already in ``first``; the kernels
        multiply a first belief given per cell (``premap.first_beliefs``) by it too.  None for none."""
        return None

    def storage_step(self, params: ModelParams, dtype, tracked: bool = True) -> jnp.ndarray:
        """``(3, 3)`` one whole day of the storage lanes (``generative.storage_matrix``); on an
        untracked day (``tracked`` False, ``beefilter.untracked``) without the day weight."""
        return jnp.eye(STORAGE_LANES, dtype=dtype)

    def backfill(self, params: ModelParams, dtype) -> jnp.ndarray:
        """Share of each day's cells emptied of brood (emerged or removed) that move to the
        back-filled lane, filled with nectar; 0 for a model without storage cells."""
        return jnp.zeros((), dtype)

    def rows(self, params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray, confidence: jnp.ndarray,
             gates: Gates, dtype, repeat: jnp.ndarray | None = None) -> tuple[jnp.ndarray, jnp.ndarray]:
        """Likelihood ``(K, 43)`` of each row for the brood states and ``(K, 3)`` for the storage
        lanes; ``repeat`` ``(K,)`` int codes: 1 on a positive E row after another in the same
        clock step (``schedule.repeated_layings``), the echo code on a B or C row
        (``beefilter.echo``); Table 8 alone scores a repeat as any other row, and the paper's
        sensors take every row as independent."""
        return (likelihood_rows(params, sensor, score, confidence, gates, dtype),
                jnp.zeros((*sensor.shape, STORAGE_LANES), dtype))

    def integrate(self, sensor: jnp.ndarray, score: jnp.ndarray, predicted_class: jnp.ndarray,
                  gates: Gates) -> jnp.ndarray:
        """``(K,)`` which rows are integrated, from the predicted belief's most likely class."""
        if self.gated:
            return integrate_mask(sensor, score, predicted_class, gates)
        return jnp.ones(sensor.shape, bool)

    def uncertainty(self, params: ModelParams):
        """Weight of the uniform mixture before each integrated row."""
        return params.uncertainty if self.gated else 0.0

    def default_params(self) -> ModelParams:
        """The parameters the model runs at when none are given: the paper's."""
        return ModelParams()


@dataclasses.dataclass(frozen=True)
class PaperModel(BroodModel):
    """The paper's filter (§4.4.1, §5.5) exactly."""

    name: ClassVar[str] = "paper"


@dataclasses.dataclass(frozen=True)
class LongRunModel(BroodModel):
    """The paper's filter with the long-run first belief mixed with *other* (module docstring)."""

    name: ClassVar[str] = "long_run"

    def first(self, params, matrix):
        return first_belief(params, matrix), jnp.zeros(STORAGE_LANES, matrix.dtype)


@dataclasses.dataclass(frozen=True)
class GenerativeModel(BroodModel):
    """The generative model of how rows arise (``beefilter.generative``)."""

    name: ClassVar[str] = "generative"
    storage: ClassVar[bool] = True
    gated: ClassVar[bool] = False
    echoes: ClassVar[bool] = True

    def first(self, params, matrix):
        nest, store = first_mixture(params, matrix)
        w = first_step_weights(params, matrix.dtype)  # the first step's "no E row" weight
        return nest * w[:S.NUM_STATES], store * w[S.NUM_STATES:]

    def first_weight(self, params, dtype):
        return first_step_weights(params, dtype)

    def day_weight(self, params, dtype):
        return day_weights(params, dtype)

    def storage_step(self, params, dtype, tracked=True):
        keep = storage_day_weight(params, dtype) if tracked else jnp.ones((), dtype)
        return storage_step_of(params, keep, jnp, dtype)

    def backfill(self, params, dtype):
        return jnp.asarray(params.backfill_share, dtype)

    def rows(self, params, sensor, score, confidence, gates, dtype, repeat=None):
        return nest_and_storage_rows(params, sensor, score, confidence, gates, dtype, repeat)

    def default_params(self):
        """The paper's, but for ``egg_emergence``: the brood nest's rate
        (``generative.NEST_EGG_EMERGENCE``), not the paper's rate over every *other* cell."""
        return ModelParams(egg_emergence=NEST_EGG_EMERGENCE)


MODELS: dict[str, BroodModel] = {m.name: m for m in (PaperModel(), LongRunModel(), GenerativeModel())}
PAPER = MODELS["paper"]


def rows_per_setting(model: BroodModel, params: ModelParams, sensor: jnp.ndarray, score: jnp.ndarray,
                     settings: list[tuple[float, jnp.ndarray]], gates: Gates, dtype) -> list[tuple[jnp.ndarray, jnp.ndarray]]:
    """``model.rows`` of the outcomes ``sensor``, ``score`` ``(K,)`` at each of ``settings``,
    ``[(confidence, codes (K,))]``, in one call over that many copies of them (a row is scored
    on its own), so that a program and its derivatives compile one table's graph, not one per
    setting.  Returns ``[(nest (K, 43), store (K, 3))]`` in the settings' order."""
    k, n = sensor.shape[0], len(settings)
    confidence = jnp.repeat(jnp.asarray([c for c, _ in settings], dtype), k)
    codes = jnp.concatenate([jnp.asarray(c) for _, c in settings])
    nest, store = model.rows(params, jnp.tile(sensor, n), jnp.tile(score, n), confidence, gates, dtype, codes)
    return [(nest[i * k:(i + 1) * k], store[i * k:(i + 1) * k]) for i in range(n)]


def get_model(model: str | BroodModel) -> BroodModel:
    """A model from its name (``MODELS``) or the model itself.

    Raises:
        ValueError: for an unknown name, naming the known ones.
    """
    if isinstance(model, BroodModel):
        return model
    if model not in MODELS:
        raise ValueError(f"filter {model!r}: expected one of {MODEL_NAMES}")
    return MODELS[model]
