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
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import states as S
from .filter import predict_days, update
from .observations import Observations
from .params import Gates, ModelParams
from .schedule import Chunks, Plan, default_days, plan_replay
from .sensors import integrate_mask, likelihood_rows
from .transition import build_chain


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
        final_state: ``(N, 43)`` filter state after the last event (uniform if never observed).
        final_clock: ``(N,)`` time of each cell's last whole-day prediction (NaN if never observed).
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


def _scan_chunks(params: ModelParams, gates: Gates, beliefs: jnp.ndarray, chunks: Chunks):
    chain = build_chain(params, beliefs.dtype)
    uniform = jnp.full((S.NUM_STATES,), 1.0 / S.NUM_STATES, beliefs.dtype)

    def step(beliefs, ch: Chunks):
        b = jnp.where(ch.first[:, None], uniform, beliefs[ch.cell])
        prior = predict_days(b, ch.days, chain)
        prior_class = jnp.argmax(S.class_probs(prior), axis=-1)
        integrate = integrate_mask(ch.sensor, ch.score, prior_class, gates) & ch.is_obs
        lik = likelihood_rows(params, ch.sensor, ch.score, ch.confidence, gates, beliefs.dtype)
        post, log_z = update(prior, lik, integrate, params.uncertainty)
        # Snapshots report the prediction but leave the filter as it was.
        beliefs = beliefs.at[ch.cell].set(jnp.where(ch.is_obs[:, None], post, b))
        return beliefs, (S.class_probs(post), integrate, log_z)

    return jax.lax.scan(step, beliefs, chunks)


_scan_chunks_jit = jax.jit(_scan_chunks, static_argnames=("gates",), donate_argnums=(2,))


def run_plan(plan: Plan, params: ModelParams = ModelParams(), gates: Gates = Gates(),
             init_state: np.ndarray | None = None) -> ReplayResult:
    """Execute a ``Plan`` on the device and scatter its outputs back (see ``replay``)."""
    n, m, d = plan.num_cells, plan.num_obs, plan.num_days
    rows = -(-(n + 1) // 64) * 64  # dummy row at index n; coarse size so seasons share compiles
    beliefs = np.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, dtype=np.float32)
    if init_state is not None:
        beliefs[:n] = init_state
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    final, (cls, integ, log_z) = _scan_chunks_jit(params, gates, jnp.asarray(beliefs), chunks)
    cls = np.asarray(cls).reshape(-1, S.NUM_CLASSES)
    integ = np.asarray(integ).reshape(-1)
    log_z = np.asarray(log_z).reshape(-1)
    slots = plan.out_index >= 0
    dest = plan.out_index[slots]
    posterior = np.empty((m, S.NUM_CLASSES), np.float32)
    integrated = np.zeros(m, bool)
    log_norm = np.zeros(m, np.float32)
    obs_slots = dest < m
    posterior[dest[obs_slots]] = cls[slots][obs_slots]
    integrated[dest[obs_slots]] = integ[slots][obs_slots]
    log_norm[dest[obs_slots]] = log_z[slots][obs_slots]
    daily = np.full((d * n, S.NUM_CLASSES), 0.25, np.float32)
    daily_seen = np.zeros(d * n, bool)
    daily[dest[~obs_slots] - m] = cls[slots][~obs_slots]
    daily_seen[dest[~obs_slots] - m] = True
    return ReplayResult(posterior, integrated, log_norm, np.zeros(0), daily.reshape(d, n, 4),
                        daily_seen.reshape(d, n), np.asarray(final)[:n], plan.final_clock)


def replay(obs: Observations, num_cells: int, params: ModelParams = ModelParams(),
           days: np.ndarray | None | str = "auto", gates: Gates = Gates(),
           chunk_size: int | None = None) -> ReplayResult:
    """Replay a season through the filter.

    Args:
        obs: the observation stream (validated here; bad rows raise ``ValueError``).
        num_cells: ``N``, the number of map cells.
        params: model parameters (the paper's by default).
        days: snapshot times; ``"auto"`` for every day boundary of the season
            (``schedule.default_days``), ``None`` for no snapshots.
        gates: the integration thresholds.
        chunk_size: events per batched step (default: chosen from ``num_cells``).

    Returns:
        ``ReplayResult`` with posteriors ``(M, 4)``, daily snapshots ``(D, N, 4)`` and the
        final state ``(N, 43)``.
    """
    obs.validate(num_cells)
    if isinstance(days, str):
        days = default_days(obs.t)
    days_arr = np.zeros(0) if days is None else np.asarray(days, dtype=np.float64)
    if days_arr.size > 1 and (np.diff(days_arr) <= 0).any():
        raise ValueError("days: snapshot times must be strictly increasing")
    plan = plan_replay(obs, num_cells, days_arr, gates, chunk_size)
    result = run_plan(plan, params, gates)
    return dataclasses.replace(result, daily_t=days_arr)


def daily_counts(result: ReplayResult, include_unobserved: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Expected number of cells per class and its standard deviation (Eq. 7-8).

    Cells are independent Bernoulli variables per class, so ``E = sum p`` and
    ``sd = sqrt(sum p (1 - p))``.  Cells not yet observed count as uniform over the four
    classes (§5.7.2) unless ``include_unobserved`` is False, when they are left out.

    Returns:
        ``(D, 4)`` expected counts and ``(D, 4)`` standard deviations, float64.
    """
    p = result.daily_class_prob.astype(np.float64)
    if not include_unobserved:
        p = p * result.daily_observed[..., None]
    return p.sum(axis=1), np.sqrt((p * (1.0 - p)).sum(axis=1))
