"""Bands of the daily totals that carry the model's uncertainty about its own rates.

Eq. 8's band, ``sqrt(sum p (1 - p))``, treats the cells as independent and the model's rates as
known.  On the simulated worlds the truth lies inside its ±2 sd on a minority of days: the
error of a total comes mostly from the rates (how often the queen lays into an empty cell,
how often bees hide an open cell, how many eggs are eaten), not from the cells' coin flips.

``rate_bands`` replays the season under ``num_sets`` parameter sets spread over
``RATE_RANGES`` by a Latin hypercube (``scipy.stats.qmc``), around the replay's own
parameters, and combines them by the law of total variance:

    Var[total] = Var_Eq.8 (the replay's own) + Var over the sets of the expected total.

The ranges are a prior, not a fit: what a season of a hive the model has never seen may
plausibly need.  Each is named with where it comes from.  Parameters fitted with standard errors
(``beefilter fit`` records them by default) replace them by the fit's own ±2 se (``fit_ranges``).  The
band is centred on the replay's own totals; only its width changes.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .params import ModelParams
from .untracked import UNTRACKED_GAP_DAYS

# name: (low, high), each a range a real hive may need (the parameter docstrings give the paper's
# values).  ``storage_detection`` follows ``open_detection`` (experiments/README.md, detection
# rates: a storage cell detected less often than a nest cell explains the nest's misses).
RATE_RANGES: dict[str, tuple[float, float]] = {
    "egg_emergence": (0.05, 0.3),  # the paper's chain-wide 0.05 up to the nest rates fits find (0.20)
    "open_detection": (0.45, 0.9),  # YOLOv5's 0.905 on fully visible cells (Table 3), down to half covered by bees
    "egg_cannibalism": (0.05, 0.4),  # the paper's 0.05 up to its measured 31.4 % brood cannibalism (§5.7.1)
    "larva_cannibalism": (0.01, 0.1),
    "laying_seen": (0.45, 0.75),  # around the queen's tracked share, 58.1 % (§3.4)
    "nest_share": (0.3, 0.7),
}


def parameter_sets(base: ModelParams, num_sets: int, seed: int = 0,
                   ranges: dict[str, tuple[float, float]] | None = None) -> list[ModelParams]:
    """``num_sets`` parameter sets: ``base`` with the ``ranges`` drawn by a Latin hypercube;
    by default ``RATE_RANGES``, with ``storage_detection`` set to each set's ``open_detection``."""
    from scipy.stats import qmc

    tie_storage = ranges is None  # RATE_RANGES' convention; a fit's ranges spread what it fitted
    ranges = RATE_RANGES if ranges is None else ranges
    if num_sets < 2:
        raise ValueError(f"num_sets {num_sets}: a spread needs at least 2 parameter sets")
    unknown = sorted(set(ranges) - set(ModelParams.__dataclass_fields__))
    if unknown:
        raise ValueError(f"ranges: unknown parameter(s) {unknown}")
    u = qmc.LatinHypercube(d=len(ranges), seed=seed).random(num_sets)
    sets = []
    for row in u:
        values = {name: lo + (hi - lo) * x for (name, (lo, hi)), x in zip(ranges.items(), row)}
        if tie_storage:
            values["storage_detection"] = values["open_detection"]
        sets.append(base.replace(**values))
    return sets


def fit_ranges(estimate: ModelParams, errors: dict[str, float | None], z: float = 2.0) -> dict[str, tuple[float, float]]:
    """Ranges ``estimate -+ z * error`` from a fit's standard errors (what ``beefilter fit``
    records), clipped inside each parameter's valid range; parameters whose
    error is missing, undetermined (None or nan) or zero are left out."""
    from .params import _RANGES

    out = {}
    for name, se in errors.items():
        if name not in _RANGES:
            raise ValueError(f"standard errors: unknown parameter {name!r}")
        if se is None or not np.isfinite(se) or se <= 0:
            continue
        lo, hi, _, _ = _RANGES[name]
        est = float(getattr(estimate, name))
        out[name] = (max(est - z * se, lo + 1e-6), min(est + z * se, hi - 1e-6))  # inside open bounds
    return out


def ranges_in_file(path) -> dict[str, float | None] | None:
    """The standard errors a parameter file's fit recorded (the spatial-block ones where
    there, else the cell sandwich's), or None for a file without them."""
    import json
    from pathlib import Path

    fit = json.loads(Path(path).read_text()).get("fit") or {}
    return fit.get("block_standard_errors") or fit.get("standard_errors")


def total_sd(own_sd: np.ndarray, set_totals: np.ndarray) -> np.ndarray:
    """``(D, 4)`` sd of the totals: Eq. 8's ``own_sd`` ``(D, 4)`` and the spread of the
    expected totals over parameter sets ``set_totals`` ``(K, D, 4)`` (law of total variance)."""
    between = set_totals.var(axis=0, ddof=1) if set_totals.shape[0] > 1 else np.zeros_like(own_sd)
    return np.sqrt(own_sd ** 2 + between)


def rate_bands(totals_of: Callable[[ModelParams], np.ndarray], base: ModelParams, own_sd: np.ndarray,
               num_sets: int = 16, seed: int = 0, progress: Callable[[int], None] | None = None,
               ranges: dict[str, tuple[float, float]] | None = None) -> np.ndarray:
    """``(D, 4)`` sd of the daily totals with the rates' uncertainty (module docstring).

    Args:
        totals_of: the expected daily totals ``(D, 4)`` of the season replayed at a parameter
            set (filtered or smoothed, with the same fill of cells not yet observed).
        base: the replay's own parameters; own_sd: its Eq. 8 sd ``(D, 4)``.
        progress: called with 1 after each parameter set.
        ranges: the parameters to spread and their ranges (default ``RATE_RANGES``; a fit's
            own, ``fit_ranges``).
    """
    totals = []
    for params in parameter_sets(base, num_sets, seed, ranges):
        totals.append(np.asarray(totals_of(params), dtype=np.float64))
        if progress is not None:
            progress(1)
    return total_sd(np.asarray(own_sd, dtype=np.float64), np.stack(totals))


def season_rate_bands(obs, num_cells: int, params: ModelParams, filter: str, own_sd: np.ndarray,
                      num_sets: int = 16, seed: int = 0, include_unobserved: bool = True,
                      fill: str = "model", plan=None, progress: Callable[[int], None] | None = None,
                      ranges: dict[str, tuple[float, float]] | None = None, first: str = "model",
                      down_time_gap: float = UNTRACKED_GAP_DAYS) -> np.ndarray:
    """``rate_bands`` of a season's daily totals as ``beefilter replay`` counts them: filtered
    (``replay``), or smoothed where ``plan`` (``schedule.plan_replay`` of the season) is given.
    ``fill``: ``"model"`` (``premap.model_fill`` at each set) or a name of ``UNOBSERVED_FILLS``;
    ``first``: a newly mapped cell's belief (``premap.resolve_first``), at each set;
    ``down_time_gap`` as ``replay``'s (a given ``plan`` has its own down-times)."""
    from .premap import resolve_fill, resolve_first
    from .replay import expected_totals, replay
    from .schedule import default_days

    days = default_days(obs.t)

    def totals_of(p: ModelParams) -> np.ndarray:
        starts = resolve_first(first, obs, num_cells, p, filter)
        if plan is None:
            result = replay(obs, num_cells, p, filter=filter, first=starts, down_time_gap=down_time_gap)
            daily, observed = result.daily_class_prob, result.daily_observed
        else:
            from .smoother import run_smoother

            sm = run_smoother(plan, p, filter=filter, first=starts)
            daily, observed = sm.smoothed_daily_class_prob, sm.filtered.daily_observed
        f = resolve_fill(fill, obs, days, observed, p, filter, smoothed=plan is not None)
        return expected_totals(daily, observed, include_unobserved, f)[0]

    return rate_bands(totals_of, params, own_sd, num_sets, seed, progress, ranges)
