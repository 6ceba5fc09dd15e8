"""Parameters in an unconstrained space, for gradient fitting.

Every trainable ``ModelParams`` field maps to one real number: probabilities through a
logit, the worker:drone ratio through a log, and ``e_incorrect`` as a logit of its share of
``1 - e_correct`` so that the egg-laying table stays a distribution.  Any subset can be
trained; the rest stays at its value, untouched by gradients (it is not a leaf of what the
optimiser sees).  The gating thresholds (``Gates``) are decisions, not parameters: they are
never fitted.  The noise weights of B and C are frozen by default because they cannot be
told apart from the base rates they are mixed with (the likelihood only sees the mixture);
a fit folds a frozen weight into its rates first (``fold_noise``), so the rates can reach the
whole of [0, 1].
``early_emergence`` is frozen by default, at the paper's 0: on the simulated seasons,
fitting it removed capped-brood cannibalism's bias but pushed the worker:drone ratio a
third low (``experiments/README.md``).

A logit cannot leave 0 or 1 (its gradient vanishes there), so a fit starts a trainable
probability that sits at a closed end of its range just inside it (``start_inside``): the
paper's chain has no early emergence, ``ModelParams.early_emergence = 0``.
"""
from __future__ import annotations

import jax.numpy as jnp

from .choices import DEFAULT_FROZEN
from .params import PARAM_NAMES, ModelParams

_LOG = {"worker_drone_ratio"}
DEFAULT_TRAINABLE = tuple(n for n in PARAM_NAMES if n not in DEFAULT_FROZEN)
_EPS = 1e-6
BOUNDARY_START = 0.05  # where a fit starts a probability given as exactly 0 (1 - this for 1)


def _logit(p):
    p = jnp.clip(p, _EPS, 1.0 - _EPS)
    return jnp.log(p) - jnp.log1p(-p)


def to_unconstrained(params: ModelParams, names=DEFAULT_TRAINABLE) -> dict[str, jnp.ndarray]:
    """``{name: real}`` for the trainable ``names`` of ``params``."""
    out = {}
    for name in names:
        v = jnp.asarray(getattr(params, name), jnp.float32)
        if name in _LOG:
            out[name] = jnp.log(v)
        elif name == "e_incorrect":
            out[name] = _logit(v / (1.0 - jnp.asarray(params.e_correct)))
        else:
            out[name] = _logit(v)
    return out


def from_unconstrained(free: dict[str, jnp.ndarray], base: ModelParams) -> ModelParams:
    """``base`` with the fields in ``free`` replaced by their constrained values (differentiable)."""
    values = {}
    for name, x in free.items():
        if name in _LOG:
            values[name] = jnp.exp(x)
        elif name != "e_incorrect":
            values[name] = 1.0 / (1.0 + jnp.exp(-x))
    e_correct = values.get("e_correct", base.e_correct)
    if "e_incorrect" in free:
        values["e_incorrect"] = (1.0 - e_correct) / (1.0 + jnp.exp(-free["e_incorrect"]))
    return base.replace(**values)


_SENSOR_RATES = {"b_noise": ("b_open_given_brood", "b_open_given_other"),
                 "c_noise": ("c_capped_given_capped", "c_capped_given_other")}


def fold_noise(params: ModelParams, names=DEFAULT_TRAINABLE) -> ModelParams:
    """``params`` with the noise weight of B (C) folded into its rates, where the weight is not
    among ``names`` and a rate is: the weight 0 and each rate its noisy value, the same tables.

    The likelihood reads only the noisy rates, ``(1 - n) rate + n / 2``; with ``n`` frozen at
    the paper's 0.2 a fit could not take a rate below 0.1 or above 0.9, and every unsupervised fit
    of a simulated season sat on that floor for C's false-capped rate (``c_capped_given_other``
    at 0, a noisy 0.1, against the simulator's 0.015)."""
    changes = {}
    for noise, rates in _SENSOR_RATES.items():
        if noise in names or not any(r in names for r in rates):
            continue
        n = float(getattr(params, noise))
        changes[noise] = 0.0
        changes.update({r: (1.0 - n) * float(getattr(params, r)) + n / 2.0 for r in rates})
    return params.replace(**changes)


def start_inside(params: ModelParams, names=DEFAULT_TRAINABLE) -> ModelParams:
    """``params`` with each of ``names`` that is a probability at exactly 0 or 1 moved to
    ``BOUNDARY_START`` inside (``e_incorrect``: that share of ``1 - e_correct``)."""
    changes = {}
    for name in names:
        if name in _LOG:
            continue
        v = float(getattr(params, name))
        scale = 1.0 - float(params.e_correct) if name == "e_incorrect" else 1.0
        if v <= 0.0:
            changes[name] = BOUNDARY_START * scale
        elif v >= scale:
            changes[name] = (1.0 - BOUNDARY_START) * scale
    return params.replace(**changes)
