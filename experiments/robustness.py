"""Every way a user can run the project, in every simulated world (``beefilter.worlds``),
scored against the simulator's truth.

Ways of running (``METHODS``): the paper's filter with §5.5.2's gates exactly
(``PAPER_GATES``); the same filter with the default gates (which also integrate a
confident C row on a cell already estimated capped, ``Gates.c_if_capped``); the paper's
filter with the chain's long-run first belief (``beefilter.model``'s ``long_run``); and the
generative filter, also with each cell's own first belief from the scans that missed it
(``premap.first_beliefs``, ``replay --first-belief premap``); each at its default parameters,
each filtered, smoothed and its Viterbi timeline taken.  ``--methods ... 'generative filter, self-fitted'`` adds the generative filter at
the parameters of its unsupervised fit on each season itself (about a minute or two per season
here; not in the default run), ``'generative filter, self-fitted, premap first'`` the same with each
cell's first belief from the scans that missed it (``replay --fit --first-belief premap``; one fit
per season serves both).

Scores per world, seed, way and pass (filtered / smoothed):

- F1 per class at every observation (truth: the simulator's class then);
- daily totals (Eq. 7): mean absolute error over days >= 3, as % of the mean true total, cells
  not yet observed counted as the model's belief of a cell imaged but never detected
  (``beefilter.premap``; the fixed fills of ``replay.UNOBSERVED_FILLS`` in a table beside);
- band coverage: share of days >= 3 whose true total lies inside the ±2 sd band (Eq. 8);
- capping delay: first day boundary whose estimate turns capped minus the true capping
  (§5.6.3, but against the true capping, not its first sighting), mean over cappings hit
  within 3 days, and the share hit;
- egg-cannibalism rate from §5.7.1's procedure on the daily estimates (and from the
  Viterbi timelines), minus the true rate.

    python -m experiments.robustness [--seeds 3] [--worlds paper field ...] [--methods NAME ...]
                                     [--set NAME=VALUE ...]

Writes experiments/results/robustness.md; its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter import Gates, ModelParams
from beefilter import states as S
from beefilter.cache import enable_compilation_cache
from beefilter.model import get_model
from beefilter.params import PAPER_GATES, atomic_write_text
from beefilter.premap import first_beliefs, model_fill
from beefilter.replay import expected_totals
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import simulate_season
from beefilter.smoother import run_smoother
from beefilter.viterbi import timeline, viterbi
from beefilter.worlds import WORLD_NAMES, describe, world_config

from .cannibalism import cannibalism_rate, classify_layings, timeline_cannibalism_rate
from .evaluation import capping_delay
from .metrics import per_class_metrics
from .provenance import host
from .smoothing import capping_errors

RESULTS = Path(__file__).resolve().parent / "results"
METHODS = {"paper filter, paper gates": ("paper", PAPER_GATES),
           "paper filter, default gates": ("paper", Gates()),
           "long_run filter": ("long_run", Gates()),
           "generative filter": ("generative", Gates()),
           # each cell's first belief from the scans that missed it (premap.first_beliefs)
           "generative filter, premap first": ("generative", Gates()),
           # the same at the parameters of its unsupervised fit on the season itself (--fit)
           "generative filter, self-fitted": ("generative", Gates()),
           # both: the season's fit and each cell's first belief from it (--fit --first-belief premap)
           "generative filter, self-fitted, premap first": ("generative", Gates())}
FITTED = "generative filter, self-fitted"
FITTED_WAYS = {FITTED, "generative filter, self-fitted, premap first"}  # one fit per season, shared
PREMAP_FIRST = {"generative filter, premap first", "generative filter, self-fitted, premap first"}
BROOD = (S.EGG, S.LARVA, S.CAPPED)
FIRST_DAY = 3.0  # totals and bands are scored from day 3 on: the map is still filling before


def totals_scores(daily_t: np.ndarray, daily_class_prob: np.ndarray, daily_observed: np.ndarray,
                  true_t: np.ndarray, true_counts: np.ndarray, fill: str | np.ndarray = "states") -> dict[str, list[float]]:
    """Totals error (% of the mean true total) and ±2 sd band coverage per class, days >= 3,
    of Eq. 7-8 with cells not yet observed counted as ``replay.daily_counts``'s ``fill``.

    Args:
        daily_t: ``(D,)`` snapshot times; daily_class_prob: ``(D, N, 4)``; daily_observed: ``(D, N)``.
        true_t: ``(D',)`` the truth's days; true_counts: ``(D', 4)``.
    """
    est, sd = expected_totals(daily_class_prob, daily_observed, fill=fill)
    days, i_est, i_true = np.intersect1d(daily_t, true_t, return_indices=True)
    keep = days >= FIRST_DAY
    est, sd, true = est[i_est][keep], sd[i_est][keep], true_counts[i_true][keep]
    err = np.abs(est - true).mean(axis=0) / np.maximum(true.mean(axis=0), 1.0) * 100
    inside = (np.abs(est - true) <= 2 * sd).mean(axis=0) * 100
    return {"totals_error_pct": err.tolist(), "band_coverage_pct": inside.tolist()}


def pass_scores(truth, obs, daily_t, obs_class_prob, daily_class_prob, daily_observed, season_days: float,
                fill: np.ndarray) -> dict:
    """Every score of one pass (filtered or smoothed) of one season, cells not yet observed
    counted as ``fill`` ``(D, N, 4)`` (the model's belief, ``premap.model_fill``);
    ``totals_error_states_pct`` and ``totals_error_classes_pct`` with the fixed fills."""
    f1 = per_class_metrics(truth.obs_class, obs_class_prob)["f1"]
    lay = truth.layings
    capped = (lay["t_capped"] < lay["t_end"]) & (lay["t_capped"] >= FIRST_DAY) & (lay["t_capped"] <= season_days)
    starts: dict[int, list[float]] = {}
    for c, t in zip(lay["cell"][capped], lay["t_capped"][capped]):
        starts.setdefault(int(c), []).append(float(t))
    delay = capping_delay(daily_t, daily_class_prob, {c: np.asarray(v) for c, v in starts.items()})
    events = classify_layings(obs, daily_t, daily_class_prob, end_t=season_days)
    fixed = {name: totals_scores(daily_t, daily_class_prob, daily_observed, truth.daily_t, truth.daily_counts, name)
             for name in ("states", "classes")}
    return {"f1": f1.tolist(),
            **totals_scores(daily_t, daily_class_prob, daily_observed, truth.daily_t, truth.daily_counts, fill),
            "totals_error_states_pct": fixed["states"]["totals_error_pct"],
            "totals_error_classes_pct": fixed["classes"]["totals_error_pct"],
            "capping_delay": delay["mean_diff"], "capping_hit": delay["detected_share"],
            "cannibalism_error": cannibalism_rate(events["outcome"]) - truth.egg_cannibalism_rate}


def run_season(world: str, seed: int, changes: dict | None = None,
               methods: tuple[str, ...] = tuple(METHODS), frozen: tuple[str, ...] = (),
               extra: tuple[str, ...] = ()) -> list[dict]:
    """``methods`` (all by default) and their passes on one season of ``world``, each at its
    model's default parameters (``BroodModel.default_params``) with ``changes``: one row each.
    ``frozen``: parameters the self-fitted way keeps at their value (``beefilter fit --freeze``);
    ``extra``: parameters it fits beside the default ones (``beefilter fit --train``)."""
    cfg = world_config(world)
    season, truth = simulate_season(cfg, seed=seed)
    obs, n = season.observations, season.num_cells
    days = default_days(obs.t)
    rows = []
    base = {"world": world, "seed": seed, "cells": n, "rows_per_cell": len(obs) / n}
    fitted = None  # (parameters, seconds) of the season's one fit
    for name in methods:
        model, gates = METHODS[name]
        params = get_model(model).default_params().replace(**(changes or {}))
        t0 = time.perf_counter()
        if name in FITTED_WAYS:
            if fitted is None:
                fitted = (self_fit(obs, n, params, frozen, extra), time.perf_counter() - t0)
            params = fitted[0]
            base_fit = {"fit_seconds": fitted[1], "fitted": params.to_dict()}
        else:
            base_fit = {}
        first = first_beliefs(obs, n, params, model) if name in PREMAP_FIRST else None
        plan = plan_replay(obs, n, days, gates)
        sm = run_smoother(plan, params, gates, model, first)
        observed = sm.filtered.daily_observed
        passes = {"filtered": (sm.filtered.posterior_class_prob, sm.filtered.daily_class_prob,
                               model_fill(obs, days, observed, params, model, smoothed=False)),
                  "smoothed": (sm.smoothed_class_prob, sm.smoothed_daily_class_prob,
                               model_fill(obs, days, observed, params, model, smoothed=True))}
        tl = timeline(viterbi(plan, params, gates, slot_gates=sm.slot_gates, filter=model, first=first))
        errors, n_true = capping_errors(tl, truth.layings, cfg.days)
        hit = np.abs(errors) <= 3
        path = {"capping_delay": float(errors[hit].mean()) if hit.any() else float("nan"),
                "capping_hit": float(hit.sum() / max(n_true, 1)),
                "cannibalism_error": timeline_cannibalism_rate(tl, 0.0, cfg.days - 13.0) - truth.egg_cannibalism_rate}
        for pass_name, (post, daily, fill) in passes.items():
            rows.append({**base, "method": name, "pass": pass_name,
                         **pass_scores(truth, obs, days, post, daily, observed, cfg.days, fill)})
        rows.append({**base, "method": name, "pass": "viterbi", **path, **base_fit,
                     "seconds": time.perf_counter() - t0})
    return rows


def default_fit(obs, num_cells: int, init: ModelParams, frozen: tuple[str, ...] = (),
                extra: tuple[str, ...] = (), standard_errors: bool = False):
    """The ``FitResult`` of what ``beefilter fit S.h5 -o P.json`` runs on the season itself with
    no options (the unsupervised objective, L-BFGS, its default trainable parameters and steps,
    one Newton step), from ``init``; ``frozen`` as ``--freeze``, ``extra`` as ``--train``;
    ``standard_errors`` also its standard errors (the command's default; the block ones are
    ``result.errors.blocked``)."""
    from beefilter.constrain import DEFAULT_TRAINABLE
    from beefilter.fit import fit, season_fit_config

    trainable = tuple(n for n in DEFAULT_TRAINABLE if n not in frozen)
    trainable += tuple(n for n in dict.fromkeys(extra) if n not in trainable)
    cfg = season_fit_config(trainable, standard_errors)
    return fit([(obs, num_cells, np.full(len(obs), -1, np.int8))], cfg, init, progress=False)


def self_fit(obs, num_cells: int, init: ModelParams, frozen: tuple[str, ...] = (),
             extra: tuple[str, ...] = ()) -> ModelParams:
    """The parameters of ``default_fit``."""
    return default_fit(obs, num_cells, init, frozen, extra).params


def _mean(rows: list[dict], key: str, index: int | None = None) -> float:
    vals = [r[key] if index is None else r[key][index] for r in rows if key in r]
    return float(np.nanmean(vals)) if vals else float("nan")


def summarise(rows: list[dict], worlds: list[str]) -> list[str]:
    """The markdown table (means over seeds) and the acceptance checks of the issue."""
    lines = ["| world | way | pass | F1 other | F1 egg | F1 larva | F1 capped | totals err % egg / larva / capped "
             "| ±2 sd coverage % egg / larva / capped | capping delay d (hit) | cannibalism err |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for w in worlds:
        for m in METHODS:
            for p in ("filtered", "smoothed", "viterbi"):
                sel = [r for r in rows if r["world"] == w and r["method"] == m and r["pass"] == p]
                if not sel:
                    continue
                f1 = " | ".join(f"{100 * _mean(sel, 'f1', k):.1f}" if "f1" in sel[0] else "" for k in range(4))
                tot = " / ".join(f"{_mean(sel, 'totals_error_pct', k):.1f}" for k in BROOD) if "f1" in sel[0] else ""
                cov = " / ".join(f"{_mean(sel, 'band_coverage_pct', k):.0f}" for k in BROOD) if "f1" in sel[0] else ""
                lines.append(f"| {w} | {m} | {p} | {f1} | {tot} | {cov} | {_mean(sel, 'capping_delay'):+.2f} "
                             f"({_mean(sel, 'capping_hit'):.2f}) | {_mean(sel, 'cannibalism_error'):+.3f} |")
    return lines


# what the self-fitted table shows of each fit: the rates the worlds' departures bear on
FITTED_SHOWN = ("honey_capping", "backfill_share", "backfill_capping", "nest_share", "open_detection",
                "storage_detection", "c_capped_given_capped", "c_capped_given_other", "egg_emergence",
                "egg_cannibalism", "laying_seen", "scan_echo")


def fitted_table(rows: list[dict], worlds: list[str]) -> list[str]:
    """The season's one fit (shared by the ``FITTED_WAYS``): values of ``FITTED_SHOWN``, means over seeds."""
    out = ["| world | " + " | ".join(f"`{n}`" for n in FITTED_SHOWN) + " | fit s |",
           "|---|" + "---|" * (len(FITTED_SHOWN) + 1)]
    for w in worlds:
        fits = {r["seed"]: r for r in rows if r["world"] == w and r["method"] in FITTED_WAYS and "fitted" in r}
        sel = list(fits.values())
        if sel:
            vals = " | ".join(f"{np.mean([r['fitted'][n] for r in sel]):.3g}" for n in FITTED_SHOWN)
            out.append(f"| {w} | {vals} | {_mean(sel, 'fit_seconds'):.0f} |")
    return out


def fill_table(rows: list[dict], worlds: list[str], method: str) -> list[str]:
    """Totals error of ``method`` with each fill of cells not yet observed (``daily_counts``)."""
    out = ["| world | filtered, model fill | filtered, states fill | filtered, §5.7.2 classes fill "
           "| smoothed, model fill | smoothed, states fill | smoothed, classes fill |", "|---|---|---|---|---|---|---|"]
    for w in worlds:
        cells = []
        for p in ("filtered", "smoothed"):
            sel = [r for r in rows if r["world"] == w and r["method"] == method and r["pass"] == p]
            for key in ("totals_error_pct", "totals_error_states_pct", "totals_error_classes_pct"):
                cells.append(" / ".join(f"{_mean(sel, key, k):.1f}" for k in BROOD))
        out.append(f"| {w} | " + " | ".join(cells) + " |")
    return out


def acceptance(rows: list[dict], worlds: list[str], method: str, reference: str) -> list[str]:
    """The issue's acceptance checks for ``method``, world by world, as table rows."""
    out = ["| world | totals ≤ 8 % filtered | totals ≤ 6 % smoothed | smoothed F1 ≥ filtered − 0.5 "
           "| coverage ≥ 90 % | filtered F1 ≥ paper gates' − 1 |", "|---|---|---|---|---|---|"]

    def pick(w, m, p):
        return [r for r in rows if r["world"] == w and r["method"] == m and r["pass"] == p]

    def mark(ok: bool, text: str) -> str:
        return f"{'yes' if ok else '**no**'} ({text})"

    for w in worlds:
        f, s, ref = pick(w, method, "filtered"), pick(w, method, "smoothed"), pick(w, reference, "filtered")
        ft = max(_mean(f, "totals_error_pct", k) for k in BROOD)
        st = max(_mean(s, "totals_error_pct", k) for k in BROOD) if s else float("nan")
        gap = min(100 * (_mean(s, "f1", k) - _mean(f, "f1", k)) for k in range(4)) if s else float("nan")
        cov = min(_mean(f + s, "band_coverage_pct", k) for k in BROOD)
        drop = min(100 * (_mean(f, "f1", k) - _mean(ref, "f1", k)) for k in range(4))
        out.append(f"| {w} | {mark(ft <= 8, f'worst {ft:.1f}')} | {mark(st <= 6, f'worst {st:.1f}')} "
                   f"| {mark(gap >= -0.5, f'worst {gap:+.1f}')} | {mark(cov >= 90, f'worst {cov:.0f}')} "
                   f"| {mark(drop >= -1, f'worst {drop:+.1f}')} |")
    return out


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--worlds", nargs="+", default=list(WORLD_NAMES), choices=WORLD_NAMES)
    ap.add_argument("--methods", nargs="+", default=[m for m in METHODS if m not in FITTED_WAYS], choices=list(METHODS),
                    metavar="METHOD", help="ways of running to score (default all but the self-fitted ones, which fit "
                                           f"each season first: {', '.join(METHODS)})")
    ap.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE",
                    help="parameters other than the defaults, for every way (e.g. open_detection=0.905)")
    ap.add_argument("--freeze", nargs="+", default=[], metavar="NAME",
                    help=f"parameters the {FITTED!r} way keeps at their value (as beefilter fit --freeze)")
    ap.add_argument("--train", nargs="+", default=[], metavar="NAME",
                    help=f"parameters the {FITTED!r} way fits beside the default ones (as beefilter fit --train)")
    ap.add_argument("--out", type=Path, default=RESULTS / "robustness.md")
    args = ap.parse_args(argv)
    for flag, names in (("--freeze", args.freeze), ("--train", args.train)):
        unknown = sorted(set(names) - set(ModelParams.__dataclass_fields__))
        if unknown:
            ap.error(f"{flag}: unknown parameter(s) {', '.join(unknown)}")
    changes = {}
    for item in args.set:
        name, _, value = item.partition("=")
        if name not in ModelParams.__dataclass_fields__ or not value:
            ap.error(f"--set {item!r}: expected NAME=VALUE with NAME a field of ModelParams")
        changes[name] = float(value)
    t0 = time.perf_counter()
    rows = []
    jobs = [(w, s) for w in args.worlds for s in range(args.seeds)]
    for w, s in tqdm(jobs, desc="world x seed"):
        rows += run_season(w, s, changes, tuple(args.methods), tuple(args.freeze), tuple(args.train))
    wall = time.perf_counter() - t0
    machine = host()
    lines = [f"# Robustness across simulated worlds ({args.seeds} seeds each)", "",
             f"Command: `python -m experiments.robustness --seeds {args.seeds}"
             + ("" if args.worlds == list(WORLD_NAMES) else " --worlds " + " ".join(args.worlds))
             + ("" if args.methods == [m for m in METHODS if m not in FITTED_WAYS]
                else " --methods " + " ".join(f"'{m}'" for m in args.methods))
             + ("" if not args.set else " --set " + " ".join(args.set))
             + ("" if not args.freeze else " --freeze " + " ".join(args.freeze))
             + ("" if not args.train else " --train " + " ".join(args.train)) + "`; "
             f"{time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min. Means over seeds; every parameter "
             "at its model's default (`BroodModel.default_params`: the paper's, the generative model's "
             "`egg_emergence` 0.15 aside)" + ("" if not changes else " but " + ", ".join(args.set)) + ". Totals and coverage over days ≥ 3, cells not yet observed counted as the "
             "model's belief of a cell imaged but not yet detected (`beefilter.premap`, what `beefilter replay` "
             "counts); capping delay in days (share of true cappings "
             "hit within 3 days).", "", "## Worlds", "", "| world | rows per cell | what it assumes |", "|---|---|---|"]
    for w in args.worlds:
        lines.append(f"| {w} | {_mean([r for r in rows if r['world'] == w], 'rows_per_cell'):.0f} | {describe(w)} |")
    lines += ["", "## Scores", ""] + summarise(rows, args.worlds)
    if FITTED_WAYS & set(args.methods):
        lines += ["", "## Fitted parameters, the season's own fit", ""] + fitted_table(rows, args.worlds)
    for m in args.methods:
        lines += ["", f"## Totals error (egg / larva / capped, %) by the fill of cells not yet observed, {m}",
                  ""] + fill_table(rows, args.worlds, m)
    reference = "paper filter, paper gates"
    for m in args.methods:
        if reference in args.methods:
            lines += ["", f"## Acceptance of the issue, {m}", ""] + acceptance(rows, args.worlds, m, reference)
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps({"experiment": "robustness", "seconds": wall, "rows": rows}))


if __name__ == "__main__":
    main()
