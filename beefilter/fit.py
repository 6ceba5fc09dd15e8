"""Fitting the brood model by gradient on annotated (or unannotated) seasons.

``fit`` splits each season's cells into training and validation sequences (by cell, seeded),
lays them out with ``sequences.build_sequences`` and minimises the chosen objective
(``objectives``) over the unconstrained parameters (``constrain``) with any optax
optimiser (Adam by default), stopping early when the validation loss has not improved by more
than ``min_gain`` for ``patience`` steps and keeping the best parameters seen.  Optionally it
then takes a few Newton steps on the training loss from there (``newton``): the unsupervised
objective's valleys are too flat for early stopping to end anywhere in particular.  Deterministic under
its seed.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from .choices import OBJECTIVES
from .constrain import DEFAULT_TRAINABLE, fold_noise, from_unconstrained, start_inside, to_unconstrained
from .newton import Polish, newton_polish
from .labels import C_CAPPED, annotator_rates, label_codes
from .objectives import filter_sequences, loss_scale, supervised_loss, unsupervised_loss
from .observations import Observations
from .params import Gates, ModelParams
from .sequences import Sequences, bucketed, bucketed_steps, build_sequences, concatenate, group_days
from .uncertainty import ParameterErrors, standard_errors
from .untracked import UNTRACKED_GAP_DAYS


def unmoved_starts(init: ModelParams, start: ModelParams, fitted: ModelParams,
                   names: tuple[str, ...]) -> dict[str, float]:
    """The given values of the parameters that ``start_inside`` moved off a boundary and the fit
    then never moved: the objective does not read them (the paper's filter, fitted supervised,
    has no honey lane), so the file keeps what it was given instead of ``BOUNDARY_START``."""
    return {n: float(getattr(init, n)) for n in names
            if float(getattr(start, n)) != float(getattr(init, n))
            and abs(float(getattr(fitted, n)) - float(getattr(start, n))) <= 1e-6 * abs(float(getattr(start, n)))}


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Knobs of ``fit``.

    Attributes:
        objective: ``"supervised"`` (annotations), ``"unsupervised"`` (observations only) or
            ``"joint"`` (the observations and the annotations in one likelihood, the labels a
            sensor of the true state, ``beefilter.labels``).
        trainable: parameter names to fit; every other keeps its initial value.
        steps: maximum optimiser steps; patience: early-stopping window (validation loss).
        min_gain: a step is progress when it lowers the validation loss (a mean per row) by
            more than this below the best so far; the fit stops after ``patience`` steps
            without progress.  Gains far below the validation loss's sampling error are the
            optimiser crawling along a flat valley, which the Newton steps cross at once.
        learning_rate: Adam's step size (ignored when ``optimizer`` is given).
        optimizer: any ``optax.GradientTransformation``, or ``"lbfgs"``: ``optax.lbfgs`` with
            its zoom line search.  The loss is deterministic and full-batch over a couple of
            dozen parameters, where L-BFGS needs a fraction of Adam's steps (each costs one
            gradient plus its line-search evaluations).
        val_fraction: share of each season's cells held out for validation.
        class_weighted: weight the supervised loss by inverse label frequency (Table A.10's imbalance).
        seed: the train/validation split.
        newton_steps: after the optimiser, at most this many Newton steps on the training
            loss (``newton.newton_polish``), each one Hessian-vector product per trainable
            parameter; 0 for none.
        standard_errors: also compute the fitted parameters' standard errors on the training
            cells (``uncertainty.standard_errors``: one Hessian-vector product per trainable
            parameter, shared with the Newton steps where they ended at the estimate).  The
            block sandwich for any block size follows from them without refitting:
            ``FitResult.errors.blocked(cell_xy, side)``.
        down_time_gap: a gap longer than this (days) between consecutive rows of a season is a
            robot down-time whose days carry no day weight (``beefilter.untracked``); ``inf``
            reads none.
    """

    objective: str = "supervised"
    trainable: tuple[str, ...] = DEFAULT_TRAINABLE
    steps: int = 300
    patience: int = 40
    min_gain: float = 1e-6
    learning_rate: float = 0.05
    optimizer: optax.GradientTransformation | str | None = None
    val_fraction: float = 0.3
    class_weighted: bool = False
    seed: int = 0
    newton_steps: int = 0
    standard_errors: bool = False
    down_time_gap: float = UNTRACKED_GAP_DAYS


# per row of the validation loss: about 2 nats over a season's 200 000 validation rows, where
# the L-BFGS crawl along the flat valleys gains a few 1e-7 a step (benchmarks/README.md, fit)
SEASON_MIN_GAIN = 1e-5


def season_fit_config(trainable: tuple[str, ...] = DEFAULT_TRAINABLE, standard_errors: bool = True) -> FitConfig:
    """What ``beefilter fit S.h5 -o P.json`` runs with no options (``replay --fit`` too): the
    unsupervised objective (the generative model's likelihood, no labels needed) by L-BFGS,
    300 steps at most with early stopping after 40 without a gain of ``SEASON_MIN_GAIN``, one
    Newton step, and standard errors."""
    return FitConfig(objective="unsupervised", trainable=trainable, steps=300, patience=40,
                     min_gain=SEASON_MIN_GAIN, optimizer="lbfgs",
                     newton_steps=1, standard_errors=standard_errors)


@dataclasses.dataclass(frozen=True)
class FitResult:
    params: ModelParams
    history: list[dict]
    before: dict
    after: dict
    best_step: int
    errors: ParameterErrors | None = None
    polish: Polish | None = None  # the Newton steps (``config.newton_steps``), in the mean loss's units


def fit_summary(result: FitResult, config: FitConfig) -> dict:
    """What a parameter file's ``fit`` (``beefilter fit``) and a beliefs file's ``fit``
    (``replay --fit``) record of a fit: its objective, best step and the validation gain that
    counted as progress towards it, validation scores and the gap that read the seasons'
    down-times (null: none, ``inf``)."""
    gap = config.down_time_gap
    return {"objective": config.objective, "best_step": result.best_step, "min_gain": config.min_gain,
            "validation_before": result.before,
            "validation_after": result.after, "down_time_gap": None if gap == float("inf") else float(gap)}


def season_labels(obs: Observations, annotations) -> np.ndarray:
    """``(M,)`` label of each observation row from a season's annotations (-1 where none);
    an annotation applies to the observation of the same cell at the same time."""
    labels = np.full(len(obs), -1, np.int8)
    if annotations is None or annotations.t.size == 0:
        return labels
    key_obs = obs.cell.astype(np.float64) * 1e6 + obs.t
    order = np.argsort(key_obs, kind="stable")
    key_ann = annotations.cell.astype(np.float64) * 1e6 + annotations.t
    pos = np.clip(np.searchsorted(key_obs[order], key_ann), 0, len(obs) - 1)
    hit = key_obs[order][pos] == key_ann
    labels[order[pos[hit]]] = annotations.label[hit]
    return labels


def split_cells(num_cells: int, labels: np.ndarray, cell: np.ndarray, val_fraction: float,
                rng: np.random.Generator, annotated_only: bool) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation cells (annotated cells only for the supervised objective)."""
    pool = np.unique(cell[labels >= 0]) if annotated_only else np.arange(num_cells)
    pool = pool[rng.permutation(pool.size)]
    k = int(round(val_fraction * pool.size))
    return np.sort(pool[k:]), np.sort(pool[:k])


_filter_jit = jax.jit(filter_sequences, static_argnums=(2, 3, 4))
_unsupervised_jit = jax.jit(unsupervised_loss, static_argnums=(2, 3))
_supervised_jit = jax.jit(supervised_loss, static_argnums=(2, 4))


def evaluate(params: ModelParams, seq: Sequences, num_bits: int, gates: Gates = Gates(),
             model: str = "paper", steps: Sequences | None = None) -> dict:
    """Validation metrics: per-class F1 and cross-entropy at annotated events, and the
    unsupervised objective's log-likelihood per observation.

    ``model`` (``beefilter.model``, by name) picks the filter whose class probabilities are
    scored: the paper's (§5.5 gates, uniform start and the uncertainty mixture) by default,
    or ``"generative"``, the model the unsupervised objective scores (``objectives``).  The
    reported cross-entropy is always the supervised loss (the gated filter's).  F1 is over the events
    labelled with one class: an "any open brood" label (4) names no class, so its events are
    left out, as in Table 9 (``experiments.run_all``); the cross-entropy scores them as egg or
    larva.  ``steps``: ``seq`` by day step (``sequences.group_days``), where at hand, for the
    log-likelihood (the same number, faster)."""
    cls, _ = _filter_jit(params, seq, num_bits, gates, model)
    cls = np.asarray(cls)
    loglik = -float(_unsupervised_jit(params, seq if steps is None else steps, num_bits, gates))
    lab = seq.label
    f1 = []
    sel = (lab >= 0) & (lab < 4)
    pred, true = cls[sel].argmax(-1), lab[sel]
    for k in range(4):
        tp = np.sum((pred == k) & (true == k))
        denom = np.sum(pred == k) + np.sum(true == k)
        f1.append(float(2 * tp / denom) if denom else float("nan"))
    out = {"loglik_per_obs": loglik, "f1": f1}
    if (lab >= 0).any():
        out["cross_entropy"] = float(_supervised_jit(params, seq, num_bits, None, gates))
    return out


def strong_types(tree):
    """``tree`` with every weakly typed leaf made strongly typed, same dtype.

    ``optax.lbfgs().init`` holds Python scalars (weakly typed) in its line search's state where
    ``update`` returns strongly typed ones; a compiled step that takes the first state would
    otherwise compile again for the second (10 s of a 60 s fit of a small season here)."""
    # through numpy, whose arrays are never weakly typed
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), tree)


def fit(seasons: list[tuple[Observations, int, np.ndarray]], config: FitConfig = FitConfig(),
        init: ModelParams = ModelParams(), gates: Gates = Gates(), progress: bool = True,
        callback: Callable[[int, dict], None] | None = None) -> FitResult:
    """Fit ``config.trainable`` parameters on seasons of ``(observations, num_cells, labels)``
    (``labels``: ``(M,)`` int8 per observation, -1 where unannotated; ``None`` for none)."""
    rng = np.random.default_rng(config.seed)
    supervised, joint = config.objective == "supervised", config.objective == "joint"
    if config.objective not in OBJECTIVES:
        raise ValueError(f"objective {config.objective!r}: expected one of {', '.join(OBJECTIVES)}")
    train, val, train_season, codes = [], [], [], {"train": [], "val": []}
    annotator, shown = np.zeros(2), 0
    for k, (obs, n, labels) in enumerate(seasons):
        labels = np.full(len(obs), -1, np.int8) if labels is None else np.asarray(labels)
        if (supervised or joint) and not (labels >= 0).any():
            raise ValueError(f"the {config.objective} objective needs annotations (/annotations in the season file)")
        tr, va = split_cells(n, labels, obs.cell, config.val_fraction, rng, supervised)
        train.append(build_sequences(obs, n, tr, labels, gates, config.down_time_gap))
        train_season.append(np.full(len(tr), k, np.int64))
        val.append(build_sequences(obs, n, va, labels, gates, config.down_time_gap))
        if joint:  # each event's label code, laid out as its sequences
            row_codes = label_codes(obs, labels)
            for part, seq in (("train", train[-1]), ("val", val[-1])):
                codes[part].append(seq._replace(label=np.where(seq.row >= 0, row_codes[np.maximum(seq.row, 0)], -1)))
            m = int(np.sum(row_codes == C_CAPPED))  # the seasons' rates, pooled by labelled rows
            annotator, shown = annotator + np.asarray(annotator_rates(obs, row_codes)) * m, shown + m
    train, val = concatenate(train), concatenate(val)
    train_cells = train.cell
    num_bits = max(1, int(max(train.days.max(), val.days.max())).bit_length())
    # padded to a coarse grid of shapes: seasons of about the same size whose longest gaps take
    # as many bits then share every compiled program of the fit (through JAX's persistent cache)
    train, val = bucketed(train), bucketed(val)
    # the unsupervised objective integrates every row: it runs by day step, a few dozen
    # columns where a season with overlapping tiles has hundreds of rows per cell
    annotator = tuple(annotator / shown) if shown else None
    train_steps, val_steps = (train, val) if supervised else tuple(
        bucketed_steps(group_days(seq, gates, bucketed(concatenate(codes[part])).label if joint else None, annotator))
        for part, seq in (("train", train), ("val", val)))
    weights = None
    if supervised and config.class_weighted:
        counts = np.bincount(train.label[train.label >= 0], minlength=5).astype(float)
        weights = np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / 5.0, 0.0)

    # the same model with its sensor rates free over [0, 1]; the supervised route keeps the
    # paper's parameterisation, measured as it is (experiments/README.md, fitting)
    folded = init if supervised else fold_noise(init, config.trainable)
    start = start_inside(folded, config.trainable)

    def loss_fn(free, seq):
        p = from_unconstrained(free, start)
        if supervised:
            return supervised_loss(p, seq, num_bits, weights, gates)
        return unsupervised_loss(p, seq, num_bits, gates)

    lbfgs = config.optimizer == "lbfgs"
    if isinstance(config.optimizer, str) and not lbfgs:
        raise ValueError(f"optimizer {config.optimizer!r}: expected 'lbfgs' or an optax transformation")
    opt = optax.lbfgs() if lbfgs else (config.optimizer or optax.adam(config.learning_rate))
    free = to_unconstrained(start, config.trainable)
    state = strong_types(opt.init(free))
    train_j = jax.tree_util.tree_map(jnp.asarray, train_steps)
    val_j = jax.tree_util.tree_map(jnp.asarray, val_steps)

    # The season's arrays are arguments of every compiled program, never closed over: a closure
    # makes them constants, which XLA folds into the program (minutes at 650 000 rows) and
    # compiles again for every season.
    @jax.jit
    def step(free, state, seq):
        def train_loss(f):
            return loss_fn(f, seq)

        if lbfgs:
            loss, grads = optax.value_and_grad_from_state(train_loss)(free, state=state)
            updates, state = opt.update(grads, state, free, value=loss, grad=grads, value_fn=train_loss)
        else:
            loss, grads = jax.value_and_grad(train_loss)(free)
            updates, state = opt.update(grads, state, free)
        return optax.apply_updates(free, updates), state, loss

    val_loss = jax.jit(loss_fn)
    before = evaluate(init, val, num_bits, gates, steps=val_steps)
    best, best_loss, best_step, history = free, float(val_loss(free, val_j)), 0, []
    bar = tqdm(range(1, config.steps + 1), desc=f"fit ({config.objective})", disable=not progress)
    for i in bar:
        free, state, loss = step(free, state, train_j)
        v = float(val_loss(free, val_j))
        history.append({"step": i, "train_loss": float(loss), "val_loss": v})
        if callback:
            callback(i, history[-1])
        if v < best_loss - config.min_gain:
            best, best_loss, best_step = free, v, i
        bar.set_postfix(train=f"{float(loss):.4f}", val=f"{v:.4f}")
        if i - best_step >= config.patience:
            break
    bar.close()
    hessian, polish = None, None
    if config.newton_steps > 0:
        names = tuple(config.trainable)  # the Hessian's order; optax hands dicts back key-sorted

        def flat_loss(x, seq):
            return loss_fn({n: x[i] for i, n in enumerate(names)}, seq)

        newton_bar = tqdm(total=config.newton_steps, desc="Newton", disable=not progress)

        def on_step(k, loss):
            newton_bar.update(1)
            newton_bar.set_postfix(train=f"{loss:.6f}")

        polish = newton_polish(flat_loss, jnp.stack([best[n] for n in names]), config.newton_steps,
                               final_hessian=config.standard_errors, on_step=on_step, data=(train_j,))
        newton_bar.close()
        best = {n: polish.x[i] for i, n in enumerate(names)}
        if polish.hessian is not None:
            # the loss is a mean; the standard errors want the Hessian of the summed terms
            scale = float(loss_scale(train_j, config.objective, weights))
            hessian = polish.hessian * scale
    params = from_unconstrained(best, start)
    params = ModelParams(**{k: float(v) for k, v in params.to_dict().items()})
    params = params.replace(**unmoved_starts(folded, start, params, config.trainable))
    errors = None
    if config.standard_errors:
        errors = standard_errors(params, train_steps, num_bits, tuple(config.trainable), config.objective, weights,
                                 gates, hessian=hessian)
        errors = dataclasses.replace(errors, scores=errors.scores[:len(train_cells)],  # less the padding
                                     sequence_cells=np.column_stack([np.concatenate(train_season), train_cells]))
    return FitResult(params, history, before, evaluate(params, val, num_bits, gates,
                                                       steps=val_steps),
                     best_step, errors, polish)
