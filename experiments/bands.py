"""How often the truth lies inside the daily totals' ±2 sd bands, with Eq. 8 alone and with the
rates' uncertainty (``beefilter.bands``, ``beefilter replay --rate-bands K``), in every simulated
world (``beefilter.worlds``).

The default filter of ``beefilter replay`` (the generative model's) at its default parameters,
filtered and smoothed; cells not yet observed counted as ``premap.model_fill``.  Scored over
days >= 3, as ``experiments.robustness`` scores the totals.  With ``--fitted``, each season is first
fitted as ``beefilter fit S.h5 -o P.json`` fits it (unsupervised, L-BFGS, one Newton step, block
standard errors on 50 mm squares) and replayed at its fit, the rates spread over ±2 block standard
errors (``bands.fit_ranges``): what ``beefilter replay --params P.json --rate-bands K`` reports.

    python -m experiments.bands [--seeds 2] [--sets 16] [--worlds paper field ...] [--filtered-only] [--fitted]

Writes experiments/results/bands.md (bands_fitted.md); its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter.bands import fit_ranges, season_rate_bands
from beefilter.cache import enable_compilation_cache
from beefilter.cli import DEFAULT_BLOCK_MM
from beefilter.model import DEFAULT_MODEL, get_model
from beefilter.params import atomic_write_text
from beefilter.premap import model_fill
from beefilter.replay import expected_totals
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import simulate_season
from beefilter.smoother import run_smoother
from beefilter.worlds import WORLD_NAMES, world_config

from .provenance import host
from .robustness import BROOD, FIRST_DAY, default_fit

RESULTS = Path(__file__).resolve().parent / "results"


def aligned(days: np.ndarray, true_t: np.ndarray, true: np.ndarray, *per_day: np.ndarray) -> list[np.ndarray]:
    """The true totals and each ``(D, 4)`` of ``per_day`` on the days >= 3 both have."""
    _, i_est, i_true = np.intersect1d(days, true_t, return_indices=True)
    keep = days[i_est] >= FIRST_DAY
    return [true[i_true][keep]] + [a[i_est][keep] for a in per_day]


def coverage(days: np.ndarray, est: np.ndarray, sd: np.ndarray, true_t: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``(4,)`` % of days >= 3 whose true total lies within ±2 ``sd`` of ``est`` (both ``(D, 4)``)."""
    t, e, s = aligned(days, true_t, true, est, sd)
    return (np.abs(e - t) <= 2 * s).mean(axis=0) * 100


def fitted_params(season):
    """The season's parameters and their ±2 block-SE ranges, fitted as ``beefilter fit`` does."""
    res = default_fit(season.observations, season.num_cells, get_model(DEFAULT_MODEL).default_params(),
                      standard_errors=True)
    return res.params, fit_ranges(res.params, res.errors.blocked([season.xy], DEFAULT_BLOCK_MM))


def run_season(world: str, seed: int, sets: int, smoothed: bool, fitted: bool = False) -> list[dict]:
    """Coverage of both bands for one season, filtered (and smoothed): one row per pass."""
    season, truth = simulate_season(world_config(world), seed=seed)
    obs, n = season.observations, season.num_cells
    params, ranges = fitted_params(season) if fitted else (get_model(DEFAULT_MODEL).default_params(), None)
    days = default_days(obs.t)
    plan = plan_replay(obs, n, days)
    sm = run_smoother(plan, params, filter=DEFAULT_MODEL)
    observed = sm.filtered.daily_observed
    rows = []
    passes = [("filtered", sm.filtered.daily_class_prob, None)]
    if smoothed:
        passes.append(("smoothed", sm.smoothed_daily_class_prob, plan))
    for name, daily, pass_plan in passes:
        fill = model_fill(obs, days, observed, params, DEFAULT_MODEL, smoothed=pass_plan is not None)
        est, sd = expected_totals(daily, observed, fill=fill)
        rates = season_rate_bands(obs, n, params, DEFAULT_MODEL, sd, sets, seed=seed, plan=pass_plan, ranges=ranges)
        rows.append({"world": world, "seed": seed, "pass": name,
                     "eq8_coverage_pct": coverage(days, est, sd, truth.daily_t, truth.daily_counts).tolist(),
                     "rates_coverage_pct": coverage(days, est, rates, truth.daily_t, truth.daily_counts).tolist(),
                     "eq8_halfwidth_pct": _halfwidth(days, sd, truth), "rates_halfwidth_pct": _halfwidth(days, rates, truth),
                     "error_pct": _error(days, est, truth)})
    return rows


def _halfwidth(days: np.ndarray, sd: np.ndarray, truth) -> list[float]:
    """Mean 2 sd over days >= 3 as % of the mean true total, per class."""
    keep = days >= FIRST_DAY
    mean_true = np.maximum(truth.daily_counts[truth.daily_t >= FIRST_DAY].mean(axis=0), 1.0)
    return (2 * sd[keep].mean(axis=0) / mean_true * 100).tolist()


def _error(days: np.ndarray, est: np.ndarray, truth) -> list[float]:
    """Mean absolute error of the totals over days >= 3 as % of the mean true total, per class."""
    t, e = aligned(days, truth.daily_t, truth.daily_counts, est)
    return (np.abs(e - t).mean(axis=0) / np.maximum(t.mean(axis=0), 1.0) * 100).tolist()


def table(rows: list[dict], worlds: list[str]) -> list[str]:
    """Means over seeds: coverage and half-width of each band, egg / larva / capped."""
    out = ["| world | pass | coverage %, Eq. 8 | coverage %, with the rates | 2 sd as % of the total, Eq. 8 "
           "| the same, with the rates | totals error % |", "|---|---|---|---|---|---|---|"]
    for w in worlds:
        for p in ("filtered", "smoothed"):
            sel = [r for r in rows if r["world"] == w and r["pass"] == p]
            if not sel:
                continue
            cells = [" / ".join(f"{np.mean([r[key][k] for r in sel]):.{digits}f}" for k in BROOD)
                     for key, digits in (("eq8_coverage_pct", 0), ("rates_coverage_pct", 0),
                                         ("eq8_halfwidth_pct", 1), ("rates_halfwidth_pct", 1), ("error_pct", 1))
                     if all(key in r for r in sel)]
            out.append(f"| {w} | {p} | " + " | ".join(cells) + " |")
    return out


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--sets", type=int, default=16, help="parameter sets per band (beefilter.bands)")
    ap.add_argument("--worlds", nargs="+", default=list(WORLD_NAMES), choices=WORLD_NAMES)
    ap.add_argument("--filtered-only", action="store_true", help="skip the smoothed pass (about 5x faster)")
    ap.add_argument("--fitted", action="store_true",
                    help="fit each season first and spread its rates over ±2 block standard errors")
    ap.add_argument("--out", type=Path, help="default results/bands.md (bands_fitted.md with --fitted)")
    args = ap.parse_args(argv)
    out = args.out or RESULTS / ("bands_fitted.md" if args.fitted else "bands.md")
    t0 = time.perf_counter()
    rows = []
    for w, s in tqdm([(w, s) for w in args.worlds for s in range(args.seeds)], desc="world x seed"):
        rows += run_season(w, s, args.sets, not args.filtered_only, args.fitted)
    wall = time.perf_counter() - t0
    machine = host()
    command = (f"python -m experiments.bands --seeds {args.seeds} --sets {args.sets}"
               + ("" if args.worlds == list(WORLD_NAMES) else " --worlds " + " ".join(args.worlds))
               + (" --filtered-only" if args.filtered_only else "") + (" --fitted" if args.fitted else ""))
    spread = (f"each season's own unsupervised fit, the rates spread over ±2 block standard errors ({DEFAULT_BLOCK_MM:g} mm) "
              f"in {args.sets} parameter sets (`beefilter.bands.fit_ranges`)" if args.fitted else
              f"its default parameters, the rates spread over {args.sets} parameter sets of "
              "`beefilter.bands.RATE_RANGES`")
    lines = [f"# Band coverage across simulated worlds ({args.seeds} seeds each)", "",
             f"Command: `{command}`; {time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min. The {DEFAULT_MODEL} "
             f"filter at {spread}; bands ±2 sd of Eq. 8 alone and with the spread of the totals over the sets; "
             f"days ≥ {FIRST_DAY:g}; means over seeds, egg / larva / capped brood.", ""] + table(rows, args.worlds)
    atomic_write_text(out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps({"experiment": "bands", "seconds": wall, "rows": rows}))


if __name__ == "__main__":
    main()
