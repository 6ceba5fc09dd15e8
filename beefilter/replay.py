"""Season replay: a whole observation stream through the batched filter kernels.

``replay`` gives exactly the result of integrating the events one at a time, cell by
cell (the reference in ``tests/reference.py``), but in batched steps: ``schedule`` cuts
the stream into waves in which each cell appears at most once, and one jitted
``lax.scan`` walks them over the single ``(N, 43)`` float32 belief array.

Outputs (``ReplayResult``): the class probabilities of the observed cell right after each
observation; daily snapshots (the filter's prediction at each day boundary, taken without
disturbing the filter, §5.6.3); the expected total per class and its standard deviation
(Eq. 7-8, ``daily_counts``); and the final state with each cell's clock, from which
``forecast`` continues.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import native
from . import states as S
from .filter import predict_days, predict_days_storage, update
from .generative import STORAGE_LANES, fold_storage
from .model import PAPER, BroodModel, get_model
from .observations import Observations
from .params import Gates, ModelParams
from .schedule import Chunks, Plan, belief_rows, concatenate_chunks, default_days, empty_chunks, plan_replay
from .transition import build_chain, transition_matrix
from .untracked import UNTRACKED_GAP_DAYS, untracked_windows


@dataclasses.dataclass(frozen=True)
class ReplayResult:
    """Outputs of ``replay`` (numpy arrays).

    Attributes:
        posterior_class_prob: ``(M, 4)`` class probabilities of the observed cell right after
            observation ``m`` (the predicted belief where the observation was gated out).
        integrated: ``(M,)`` whether observation ``m`` passed its gate and was integrated.
        log_normalizer: ``(M,)`` ``log p(z_m | z_<m)`` of integrated observations, else 0.
        daily_t: ``(D,)`` snapshot times (day boundaries).
        daily_class_prob: ``(D, N, 4)`` predicted class probabilities at each day boundary;
            0.25 each for cells not observed before that day.
        daily_observed: ``(D, N)`` whether the cell had been observed before that day.
        final_state: ``(N, 43)`` filter state at ``final_clock``: after the cell's last event,
            which is the last daily snapshot when there are snapshots (uniform if never observed).
        final_clock: ``(N,)`` time of each cell's last whole-day prediction (NaN if never observed);
            ``forecast`` continues from here.
    """

    posterior_class_prob: np.ndarray
    integrated: np.ndarray
    log_normalizer: np.ndarray
    daily_t: np.ndarray
    daily_class_prob: np.ndarray
    daily_observed: np.ndarray
    final_state: np.ndarray
    final_clock: np.ndarray

    @property
    def observed(self) -> np.ndarray:
        """``(N,)`` cells that received at least one event."""
        return np.isfinite(self.final_clock)


def _scan_chunks(params: ModelParams, gates: Gates, beliefs: jnp.ndarray, chunks: Chunks,
                 keep_beliefs: bool = False, max_days: int | None = None, model: BroodModel = PAPER,
                 storage: jnp.ndarray | None = None, first: tuple[jnp.ndarray, jnp.ndarray] | None = None):
    """Walk the chunks under ``model`` (``beefilter.model``); per slot: class probs,
    integrated, log normaliser, likelihood used (and, with ``keep_beliefs``, the ``(43,)``
    belief right after the event and its ``(3,)`` storage lanes, for smoothing).

    ``first``: each cell's belief at its first row, ``(table (G, 46), group (rows,))`` as
    ``premap.FirstBeliefs`` indexed by belief row; None for the model's own (``BroodModel.first``).

    The carry is the pair ``(beliefs, storage)``: beside each cell's belief the weights of the
    storage lanes, ``(rows, 3)`` (zeros where None; they stay 0 for models without them).
    With a day weight (the generative model's "no E row" days) predictions are
    sub-stochastic; a snapshot stores its prediction unnormalised, so that the next
    observation's normaliser keeps the whole likelihood, and reports it normalised.  The mass
    lost between two observations of a cell is held in float32: with extreme day weights
    (``false_candidate_rate`` near 1) it falls below the normalisation floor (1e-30) within
    weeks, and the reported class probabilities no longer sum to 1; at the default rates a
    day keeps 0.991 of it."""
    dtype = beliefs.dtype
    chain = build_chain(params, dtype)
    start, store0 = model.first(params, transition_matrix(chain))
    start, store0 = start.astype(dtype), store0.astype(dtype)
    weight, storage_step = model.day_weight(params, dtype), model.storage_step(params, dtype)
    free_step = model.storage_step(params, dtype, tracked=False)
    backfill = model.backfill(params, dtype)
    storage = jnp.zeros((beliefs.shape[0], STORAGE_LANES), dtype) if storage is None else storage
    start_of = first_rows(start, store0, first, dtype, model.first_weight(params, dtype))

    def step(carry, ch: Chunks):
        beliefs, storage = carry
        start, store0 = start_of(ch.cell)
        b = jnp.where(ch.first[:, None], start, beliefs[ch.cell])
        if model.storage:  # the storage hypothesis: three more lanes, one fed by back-filling
            prior, store = predict_days_storage(b, jnp.where(ch.first[:, None], store0, storage[ch.cell]), ch.days,
                                                chain, max_days, weight, storage_step, backfill, ch.untracked,
                                                free_step)
        else:
            prior = predict_days(b, ch.days, chain, max_days, weight, ch.untracked)
        prior_class = jnp.argmax(S.class_probs(prior), axis=-1)
        integrate = model.integrate(ch.sensor, ch.score, prior_class, gates) & ch.is_obs
        nest_lik, store_lik = model.rows(params, ch.sensor, ch.score, ch.confidence, gates, dtype, ch.repeat)
        if model.storage:
            lik = jnp.concatenate([nest_lik, store_lik], axis=-1)
            post, log_z, used = update(jnp.concatenate([prior, store], axis=-1), lik, integrate,
                                       model.uncertainty(params))
            post, store = post[:, :S.NUM_STATES], post[:, S.NUM_STATES:]
            storage = storage.at[ch.cell].set(store)
            cls = S.class_probs(fold_storage(post, store))
        else:
            post, log_z, used = update(prior, nest_lik, integrate, model.uncertainty(params))
            store = jnp.zeros((*ch.cell.shape, STORAGE_LANES), dtype)
            cls = S.class_probs(post)
        # A snapshot keeps its prediction: the next event predicts only the remaining days,
        # the same one-day steps in the same order, so the filter is not disturbed.
        beliefs = beliefs.at[ch.cell].set(post)
        out = (cls, integrate, log_z, used)
        return (beliefs, storage), out + (post, store) if keep_beliefs else out

    return jax.lax.scan(step, (beliefs, storage), chunks)


def first_rows(start: jnp.ndarray, store0: jnp.ndarray, first: tuple[jnp.ndarray, jnp.ndarray] | None, dtype,
               weight: jnp.ndarray | None = None):
    """A function of the ``(K,)`` belief rows of a chunk giving their first beliefs ``(K, 43)``
    (or ``(43,)``) and storage lanes ``(K, 3)`` (or ``(3,)``): the model's own ``start`` and
    ``store0`` where ``first`` is None, else the rows of its table times the model's first-step
    ``weight`` ``(46,)`` (``BroodModel.first_weight``, already in ``start``; None: 1)."""
    if first is None:
        return lambda cell: (start, store0)
    table, group = first
    if weight is not None:
        table = table * weight.astype(table.dtype)

    def rows(cell):
        row = table[group[cell]].astype(dtype)
        return row[:, :S.NUM_STATES], row[:, S.NUM_STATES:]
    return rows


def first_by_row(first, plan: Plan, rows: int) -> tuple[jnp.ndarray, jnp.ndarray] | None:
    """``premap.FirstBeliefs`` (by cell) as the scan's ``first`` (by belief row), or None."""
    if first is None:
        return None
    group = np.zeros(rows, np.int32)
    group[plan.row_of_cell] = first.group
    return jnp.asarray(first.table), jnp.asarray(group)


_scan_chunks_jit = jax.jit(_scan_chunks, static_argnames=("gates", "keep_beliefs", "max_days", "model"),
                           donate_argnums=(2, 7))


def pad_plan(plan: Plan, num_chunks: int) -> Plan:
    """``plan`` with empty chunks appended up to ``num_chunks`` (to share one compiled shape)."""
    extra = num_chunks - plan.chunks.cell.shape[0]
    if extra <= 0:
        return plan
    k = plan.chunks.cell.shape[1]
    chunks = concatenate_chunks([plan.chunks, empty_chunks(extra, k, plan.num_cells, plan.chunks.untracked.shape[-1])])
    out = np.concatenate([plan.out_index, np.full(extra * k, -1, plan.out_index.dtype)])
    grid = np.concatenate([plan.grid_start, np.zeros(extra * k)])
    rank = np.concatenate([plan.rank, np.full(extra * k, -1, plan.rank.dtype)])
    return plan._replace(chunks=chunks, out_index=out, grid_start=grid, rank=rank)


def run_plan(plan: Plan, params: ModelParams | None = None, gates: Gates = Gates(),
             init_state: np.ndarray | None = None, rows: int | None = None,
             segments: int = 1, progress=None, filter: str | BroodModel = "paper",
             first=None) -> ReplayResult:
    """Execute a ``Plan`` on the device and scatter its outputs back (see ``replay``).

    Args:
        filter: a model of ``beefilter.model`` or its name (``"paper"``, the paper's gated
            filter; ``"generative"``; ...), read by ``_scan_chunks``.
        rows: size of the device belief array (>= N + 1; default rounded up to 64) so that
            several seasons can share one compiled shape.
        segments: split the scan into this many equal pieces (one compiled shape), calling
            ``progress(done_fraction)`` between them; an interrupt lands between pieces.
        first: ``premap.FirstBeliefs``, each cell's belief at its first row; None for the
            model's own first belief.
    """
    model = get_model(filter)
    params = model.default_params() if params is None else params
    n = plan.num_cells
    rows = rows or belief_rows(n)
    beliefs = np.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, dtype=np.float32)
    if init_state is not None:
        beliefs[plan.row_of_cell] = init_state
    segments = max(1, min(segments, plan.chunks.cell.shape[0]))
    per = -(-plan.chunks.cell.shape[0] // segments)
    plan = pad_plan(plan, per * segments)
    state, storage = jnp.asarray(beliefs), jnp.zeros((rows, STORAGE_LANES), jnp.float32)
    first_rows_ = first_by_row(first, plan, rows)
    outs = []
    for s in range(segments):
        piece = Chunks(*(jnp.asarray(a[s * per:(s + 1) * per]) for a in plan.chunks))
        (state, storage), out = _scan_chunks_jit(params, gates, state, piece, model=model, storage=storage,
                                                 first=first_rows_)
        outs.append(out[:3])
        if progress is not None:
            jax.block_until_ready(state)
            progress((s + 1) / segments)
    cls, integ, log_z = (np.concatenate([np.asarray(o[i]) for o in outs]) for i in range(3))
    return result_from_slots(plan, cls, integ, log_z, final_beliefs(state, storage, model))


def final_beliefs(beliefs, storage, model: BroodModel) -> np.ndarray:
    """``(..., rows, 43)`` final state from the scan's carry ``(beliefs, storage)``: for a
    model with storage cells, storage folded into *other* and the last prediction normalised."""
    if not model.storage:
        return np.asarray(beliefs)
    return np.asarray(fold_storage(np.asarray(beliefs), np.asarray(storage)))


def result_from_slots(plan: Plan, cls: np.ndarray, integ: np.ndarray, log_z: np.ndarray,
                      final: np.ndarray) -> ReplayResult:
    """A ``ReplayResult`` from the scan's per-slot outputs and final belief array."""
    index = slot_index(plan)
    posterior, daily = scatter_slots(plan, cls.reshape(-1, S.NUM_CLASSES), 0.25, index)
    integrated = integ.reshape(-1)[index.obs]
    log_norm = log_z.reshape(-1)[index.obs]
    seen = (index.day >= 0).reshape(plan.num_days, plan.num_cells)
    return ReplayResult(posterior, integrated, log_norm, np.zeros(0), daily, seen,
                        final[plan.row_of_cell], plan.final_clock)


class SlotIndex(NamedTuple):
    """Where each output comes from: ``obs`` ``(M,)`` the slot of observation ``m``; ``day``
    ``(D * N,)`` the slot of snapshot ``(d, i)``, -1 where the cell had none."""

    obs: np.ndarray
    day: np.ndarray


def slot_index(plan: Plan) -> SlotIndex:
    """The inverse of ``plan.out_index``, computed once for all of a replay's outputs."""
    m, n, d = plan.num_obs, plan.num_cells, plan.num_days
    slots = np.flatnonzero(plan.out_index >= 0)
    dest = plan.out_index[slots]
    is_obs = dest < m
    obs = np.empty(m, np.int64)
    obs[dest[is_obs]] = slots[is_obs]
    day = np.full(d * n, -1, np.int64)
    day[dest[~is_obs] - m] = slots[~is_obs]
    return SlotIndex(obs, day)


def scatter_slots(plan: Plan, values: np.ndarray, fill, index: SlotIndex | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot outputs ``(num_slots, ...)`` back to ``(M, ...)`` per observation and
    ``(D, N, ...)`` per daily snapshot (``fill`` where a cell had no snapshot)."""
    index = slot_index(plan) if index is None else index
    per_obs = values[index.obs]
    has = index.day >= 0
    per_day = np.full((index.day.size,) + values.shape[1:], fill, values.dtype)
    per_day[has] = values[index.day[has]]
    return per_obs, per_day.reshape((plan.num_days, plan.num_cells) + values.shape[1:])


def replay(obs: Observations, num_cells: int, params: ModelParams | None = None,
           days: np.ndarray | None | str = "auto", gates: Gates = Gates(),
           chunk_size: int | None = None, filter: str | BroodModel = "paper", backend: str = "auto",
           down_time_gap: float = UNTRACKED_GAP_DAYS, **run_options) -> ReplayResult:
    """Replay a season through the filter.

    Args:
        obs: the observation stream (validated here; bad rows raise ``ValueError``).
        num_cells: ``N``, the number of map cells.
        params: model parameters; by default the model's own (``BroodModel.default_params``:
            the paper's, the generative model's nest ``egg_emergence`` aside).
        days: snapshot times; ``"auto"`` for every day boundary of the season
            (``schedule.default_days``), ``None`` for no snapshots.
        gates: the integration thresholds.
        chunk_size: events per batched step (default: chosen from ``num_cells``).
        filter: the brood model (``beefilter.model``), or its name: ``"paper"``, the paper's
            gated filter; ``"long_run"``, the same with the chain's long-run first belief;
            ``"generative"``, the filter of the generative model the unsupervised objective
            fits (``beefilter.generative``): every outcome integrated, the detection process
            modelled, no uniform mixture.  Its ``log_normalizer`` sums to that model's
            log-likelihood.
        backend: ``"auto"`` (default): the compiled replay of ``beefilter.native.replay`` where
            it builds, else the jitted scan; ``"xla"``: the jitted scan over a host plan
            (``schedule.plan_replay``, ``run_plan``); ``"native"``: the compiled replay or an
            error.  Both give the same outputs to float32 rounding (tests/test_native_replay.py).
        down_time_gap: a gap longer than this (days) between consecutive rows of the season is
            a robot down-time (``beefilter.untracked``); ``inf`` reads none.
        run_options: passed to ``run_plan`` (``rows``, ``segments``, ``progress``,
            ``init_state``); the compiled replay takes ``segments`` and ``progress`` (pieces
            of the stream) and runs the scan where ``init_state`` is given.

    Returns:
        ``ReplayResult`` with posteriors ``(M, 4)``, daily snapshots ``(D, N, 4)`` and the
        final state ``(N, 43)``.
    """
    obs.validate(num_cells)
    days_arr = snapshot_days(obs, days)
    model = get_model(filter)
    params = model.default_params() if params is None else params
    if run_options.get("init_state") is None and native.use_backend(backend):
        from .native.replay import replay_native

        return replay_native(obs, num_cells, days_arr, params, gates, model,
                             segments=run_options.get("segments", 1), progress=run_options.get("progress"),
                             first=run_options.get("first"), down_time_gap=down_time_gap)
    plan = plan_replay(obs, num_cells, days_arr, gates, chunk_size, untracked_windows(obs.t, down_time_gap))
    result = run_plan(plan, params, gates, filter=model, **run_options)
    return dataclasses.replace(result, daily_t=days_arr)


def snapshot_days(obs: Observations, days: np.ndarray | None | str) -> np.ndarray:
    """The snapshot times a replay uses: ``"auto"`` for every day boundary of the season,
    ``None`` for none, else ``days`` itself, which must be strictly increasing."""
    if isinstance(days, str):
        return default_days(obs.t)
    days_arr = np.zeros(0) if days is None else np.asarray(days, dtype=np.float64)
    if days_arr.size > 1 and (np.diff(days_arr) <= 0).any():
        raise ValueError("days: snapshot times must be strictly increasing")
    return days_arr


# (4,) class probabilities that ``daily_counts`` counts for a cell not yet observed, when
# the model's own belief (``beefilter.premap``, ``fill="model"`` of ``beefilter replay``) is
# not asked for.
UNOBSERVED_FILLS = {
    # §4.4.1's first belief, uniform over the 43 states: 27/43 capped brood.  A cell not yet in
    # the map has not been seen open, and capped brood never is.
    "states": S.CLASS_MATRIX.sum(axis=0) / S.NUM_STATES,
    "classes": np.full(S.NUM_CLASSES, 0.25),  # §5.7.2: uniform over the four classes
}


def daily_counts(result: ReplayResult, include_unobserved: bool = True,
                 fill: str | np.ndarray = "states") -> tuple[np.ndarray, np.ndarray]:
    """Expected number of cells per class and its standard deviation (Eq. 7-8).

    Cells are independent Bernoulli variables per class, so ``E = sum p`` and
    ``sd = sqrt(sum p (1 - p))``.  A cell not yet observed on a day counts with the class
    probabilities ``fill``, unless ``include_unobserved`` is False, when it is left out.
    ``fill`` is a name of ``UNOBSERVED_FILLS`` or a ``(D, N, 4)`` array of per-cell beliefs
    (``premap.model_fill``: the model's belief of a cell imaged but not yet detected, what
    ``beefilter replay`` counts).  ``"states"`` is the paper filter's first belief, uniform
    over the 43 states (§4.4.1); ``"classes"`` is §5.7.2's uniform over the four classes.

    Returns:
        ``(D, 4)`` expected counts and ``(D, 4)`` standard deviations, float64.
    """
    return expected_totals(result.daily_class_prob, result.daily_observed, include_unobserved, fill)


def expected_totals(daily_class_prob: np.ndarray, daily_observed: np.ndarray, include_unobserved: bool = True,
                    fill: str | np.ndarray = "states") -> tuple[np.ndarray, np.ndarray]:
    """``daily_counts`` of any daily class probabilities ``(D, N, 4)`` (filtered or smoothed)
    with their ``(D, N)`` observed mask."""
    if isinstance(fill, str):
        if fill not in UNOBSERVED_FILLS:
            raise ValueError(f"fill {fill!r}: expected one of {tuple(UNOBSERVED_FILLS)} or a (D, N, 4) array")
        unseen = UNOBSERVED_FILLS[fill]
    else:
        unseen = np.asarray(fill, dtype=np.float64)
        if unseen.shape != daily_class_prob.shape:
            raise ValueError(f"fill: shape {unseen.shape}, expected the daily class probabilities' "
                             f"{daily_class_prob.shape}")
    if not include_unobserved:
        unseen = np.zeros(S.NUM_CLASSES)
    counts = np.zeros((daily_class_prob.shape[0], S.NUM_CLASSES))
    var = np.zeros_like(counts)
    per_cell = np.ndim(unseen) == 3
    for d in range(daily_class_prob.shape[0]):  # a day at a time: (N, 4) float64, not (D, N, 4)
        fill = unseen[d] if per_cell else unseen
        p = np.where(daily_observed[d, :, None], daily_class_prob[d].astype(np.float64), fill)
        counts[d] = p.sum(axis=0)
        var[d] = (p * (1.0 - p)).sum(axis=0)
    return counts, np.sqrt(var)


def season_log_likelihood(params: ModelParams, chunks: Chunks, num_rows: int, max_days: int,
                          gates: Gates = Gates(), dtype=jnp.float32) -> jnp.ndarray:
    """``log p(integrated observations)`` of a planned season, differentiable in ``params``.

    The same kernels as ``replay`` with a static bound ``max_days`` on the prediction loop
    (reverse-mode differentiation cannot pass a loop of data-dependent length); the gate
    decisions are taken in the forward pass and are not differentiated.

    Args:
        chunks: ``Plan.chunks`` (as arrays).
        num_rows: size of the belief array (> number of cells: the last row is padding).
        max_days: at least ``chunks.days.max()``.
    """
    beliefs = jnp.full((num_rows, S.NUM_STATES), 1.0 / S.NUM_STATES, dtype)
    _, (_, _, log_z, _) = _scan_chunks(params, gates, beliefs, chunks, max_days=max_days)
    return jnp.sum(log_z)
