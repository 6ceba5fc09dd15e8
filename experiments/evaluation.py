"""The filter's evaluations of §5.6: Table 9, the sensor ablation (Fig. 12) with its
permutation test, the capping delay (§5.6.3) and capping forecasts (§5.6.4, Fig. 13)."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from beefilter import states as S
from beefilter.forecast import forecast
from beefilter.observations import Observations
from beefilter.params import Gates, ModelParams
from beefilter.replay import _scan_chunks_jit, replay, scatter_slots
from beefilter.schedule import Chunks, Plan, belief_rows
from beefilter.sensors import SENSOR_C

from .metrics import per_class_metrics

ABLATIONS = {"E": (2,), "B": (0,), "EB": (0, 2), "EBC": (0, 1, 2)}


def only_sensors(obs: Observations, sensors: tuple[int, ...]) -> Observations:
    """The stream with every other sensor's rows turned into probes: kept in place (so the
    filter reports its belief there) but never integrated (a C row with score 0 fails its gate)."""
    drop = ~np.isin(obs.sensor, sensors)
    sensor, score = obs.sensor.copy(), obs.score.copy()
    sensor[drop], score[drop] = SENSOR_C, 0.0
    return dataclasses.replace(obs, sensor=sensor, score=score)


def ablation(obs: Observations, num_cells: int, rows: np.ndarray, labels: np.ndarray,
             params: ModelParams = ModelParams()) -> dict[str, dict]:
    """Per-class metrics at the annotated ``rows`` (labels 0-3) for each sensor subset."""
    keep = labels < 4
    out = {}
    for name, sensors in ABLATIONS.items():
        r = replay(only_sensors(obs, sensors), num_cells, params, days=None)
        prob = r.posterior_class_prob[rows[keep]]
        out[name] = per_class_metrics(labels[keep], prob) | {"pred": prob.argmax(1)}
    return out


def _f1(true, pred, k):
    tp = np.sum((pred == k) & (true == k), axis=-1)
    fp = np.sum((pred == k) & (true != k), axis=-1)
    fn = np.sum((pred != k) & (true == k), axis=-1)
    return 2 * tp / np.maximum(2 * tp + fp + fn, 1)


def permutation_test(true: np.ndarray, pred_a: np.ndarray, pred_b: np.ndarray, num_perm: int = 2000,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """Paired randomisation test of per-class F1(a) - F1(b) (§5.6.1): under the null the two
    systems' predictions are exchangeable per sample.  Returns the differences and two-sided p-values."""
    rng = np.random.default_rng(seed)
    delta = np.array([_f1(true, pred_a, k) - _f1(true, pred_b, k) for k in range(4)])
    swap = rng.random((num_perm, true.size)) < 0.5
    pa, pb = np.where(swap, pred_b, pred_a), np.where(swap, pred_a, pred_b)
    null = np.stack([_f1(true, pa, k) - _f1(true, pb, k) for k in range(4)])  # (4, num_perm)
    p = (1 + np.sum(np.abs(null) >= np.abs(delta)[:, None] - 1e-12, axis=1)) / (num_perm + 1)
    n = np.array([np.sum(true == k) for k in range(4)])
    return {"delta_f1": delta, "p_value": p, "n": n}


def daily_beliefs(plan: Plan, params: ModelParams = ModelParams(), gates: Gates = Gates()) -> np.ndarray:
    """``(D, N, 43)`` the filter's full state at each day boundary (uniform where unobserved)."""
    rows = belief_rows(plan.num_cells)
    b0 = jnp.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, jnp.float32)
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    _, out = _scan_chunks_jit(params, gates, b0, chunks, keep_beliefs=True)
    _, daily = scatter_slots(plan, np.asarray(out[4]).reshape(-1, S.NUM_STATES), np.float32(1.0 / S.NUM_STATES))
    return daily


def capping_delay(daily_t: np.ndarray, daily_class_prob: np.ndarray, starts: dict[int, np.ndarray],
                  window: float = 6.0, hit: float = 3.0) -> dict[str, float]:
    """§5.6.3: first estimated vs first observed capping, per capped sequence.

    The estimated capping is the first day boundary within ``window`` days of the first capped
    sighting at which the daily estimate turns to capped brood (from another class).
    """
    capped = np.argmax(daily_class_prob, axis=-1) == S.CAPPED  # (D, N)
    onset = np.zeros_like(capped)
    onset[1:] = capped[1:] & ~capped[:-1]
    diffs, total = [], 0
    for c, ts in starts.items():
        for tc in ts:
            total += 1
            near = np.flatnonzero(onset[:, c] & (np.abs(daily_t - tc) <= window))
            if near.size:
                diffs.append(daily_t[near[0]] - tc)
    d = np.asarray(diffs)
    ok = np.abs(d) <= hit
    return {"sequences": total, "diffs": d[ok].tolist(),
            "detected_share": float(ok.sum() / total) if total else float("nan"),
            "mean_diff": float(d[ok].mean()) if ok.any() else float("nan"),
            "sd_diff": float(d[ok].std()) if ok.any() else float("nan")}


def forecast_capping(daily_t: np.ndarray, beliefs: np.ndarray, observed: np.ndarray,
                     starts: dict[int, np.ndarray], params: ModelParams, days_ahead=range(9, -1, -1),
                     hit: float = 3.0) -> dict[int, dict[str, float]]:
    """§5.6.4: from the filter state ``h`` days before each capped sequence's first sighting,
    forecast with no observations; the predicted capping is the first day capped brood is the
    most likely class.  Hit when within ``hit`` days; errors rounded towards zero (as the paper)."""
    seqs = [(c, tc) for c, ts in starts.items() for tc in ts]
    out = {}
    for h in days_ahead:
        cells, d_idx, t_true = [], [], []
        for c, tc in seqs:
            d = np.searchsorted(daily_t, tc, side="right") - 1 - h  # boundary h days before
            if d >= 0 and observed[d, c]:
                cells.append(c)
                d_idx.append(d)
                t_true.append(tc)
        if not cells:
            out[h] = {"n": 0, "hit_ratio": float("nan"), "mean_error": float("nan"), "errors": []}
            continue
        state = jnp.asarray(beliefs[np.asarray(d_idx), np.asarray(cells)])
        f = forecast(state, h + int(hit) + 2, params)
        first = np.asarray(f.first_capped_day)
        pred = np.where(first >= 0, daily_t[np.asarray(d_idx)] + first, np.inf)
        err = pred - np.asarray(t_true)
        ok = np.abs(err) <= hit
        out[h] = {"n": len(cells), "hit_ratio": float(ok.mean()),
                  "mean_error": float(np.trunc(err[ok]).mean()) if ok.any() else float("nan"),
                  "errors": np.trunc(err[ok]).tolist()}
    return out
