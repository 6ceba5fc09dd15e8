"""Calibrate the model-misfit share of the daily totals' bands (``beefilter.misfit``) across the
simulated worlds, and measure how often the truth lies inside the bands on a world left out of
the calibration.

Each way a user replays a season (``beefilter.misfit.WAYS``: every filter at its defaults, and
the generative filter at the season's own fit with each cell's first belief from premap, what
``replay --fit`` and ``replay --params P.json`` of a fit run), filtered and smoothed, is replayed
on every world and seed.  For each (way, pass, class, part of the season: the first
``misfit.EARLY_DAYS`` after the season's first row, and the rest) the misfit share is the smallest
sd, as a share of the estimated total, that puts the truth within ±2
``sqrt(Eq. 8² + (share · total)²)`` on at least 90 % of that part's days >= 3 in every season
of every calibration world (``misfit.calibrate_split``, each season a block: the bands are to
hold for each season, so a world's seeds are not pooled, where one seed's misses would hide
behind another's margin).

Coverage is scored leave-one-world-out: the share that scores a world is calibrated on the other
worlds only, so it measures what a season of a hive outside the calibration gets.  ``--write``
stores the shares calibrated on every world in ``beefilter/misfit.json`` (what ``replay`` reads).

    python -m experiments.misfit [--seeds 3] [--fitted-seeds 3] [--worlds ...] [--ways ...] [--cache DIR] [--write]
                                 [--new-seeds K]

``--new-seeds K`` also scores K more seeds of every world, seasons outside the calibration, with
the shares calibrated on every world (what ``replay`` would report for them).  Writes
experiments/results/misfit.md (misfit_new_seeds.md with ``--new-seeds``); its last output line is
one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter.cache import enable_compilation_cache
from beefilter.misfit import (COVERAGE, EARLY_DAYS, WAYS, calibrate_split, misfit_file_record, misfit_sd,
                              shares_by_day, write_misfit)
from beefilter.model import get_model
from beefilter.params import atomic_write_text
from beefilter.premap import model_fill, resolve_first
from beefilter.replay import expected_totals
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import simulate_season
from beefilter.smoother import run_smoother
from beefilter.worlds import WORLD_NAMES, world_config

from .bands import aligned
from .provenance import host
from .robustness import BROOD, FIRST_DAY, default_fit

RESULTS = Path(__file__).resolve().parent / "results"
PASSES = ("filtered", "smoothed")
KEYS = PASSES + ("since",)
CLASS_NAMES = ("other", "egg", "larva", "capped")


def replay_way(season, way: str) -> tuple[np.ndarray, object, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """``season`` replayed the way ``way`` (``misfit.WAYS``; ``"generative, fitted"`` is the
    default route: the season's own fit, premap first beliefs).

    Returns:
        ``(days, smoothed, passes)``: the daily snapshot times ``(D,)``, ``run_smoother``'s result,
        and per pass (``"filtered"``, ``"smoothed"``) its daily class probabilities ``(D, N, 4)``
        and the fill of the cells not yet observed ``(D, N, 4)`` (``premap.model_fill``).
    """
    filter, fitted = WAYS[way]
    obs, n = season.observations, season.num_cells
    params = get_model(filter).default_params()
    if fitted:
        params = default_fit(obs, n, params).params
    first = resolve_first("premap" if fitted else "model", obs, n, params, filter)
    days = default_days(obs.t)
    sm = run_smoother(plan_replay(obs, n, days), params, filter=filter, first=first)
    observed = sm.filtered.daily_observed
    passes = {name: (daily, model_fill(obs, days, observed, params, filter, smoothed=name == "smoothed"))
              for name, daily in (("filtered", sm.filtered.daily_class_prob),
                                  ("smoothed", sm.smoothed_daily_class_prob))}
    return days, sm, passes


def season_totals(world: str, seed: int, way: str) -> dict[str, np.ndarray]:
    """Per pass ``(3, D, 4)``: the estimated totals, their Eq. 8 sd and the true totals, on the
    days >= 3 that both have, of one season replayed the way ``way`` (``misfit.WAYS``); and
    ``"since"`` ``(D,)``: each of those days' time since the season's first row."""
    season, truth = simulate_season(world_config(world), seed=seed)
    days, sm, passes = replay_way(season, way)
    observed = sm.filtered.daily_observed
    out = {"since": aligned(days, truth.daily_t, truth.daily_counts, days)[1] - float(np.min(season.observations.t))}
    for name, (daily, fill) in passes.items():
        est, sd = expected_totals(daily, observed, fill=fill)
        true, est, sd = aligned(days, truth.daily_t, truth.daily_counts, est, sd)
        out[name] = np.stack([est, sd, true])
    return out


def cached_totals(world: str, seed: int, way: str, cache: Path | None) -> tuple[dict[str, np.ndarray], bool]:
    """``season_totals``, read from and written to ``cache`` where given; and whether it was read."""
    path = None if cache is None else cache / f"{way.replace(', ', '_')}-{world}-{seed}.npz"
    if path is not None and path.exists():
        with np.load(path) as z:
            return {p: z[p] for p in KEYS}, True
    out = season_totals(world, seed, way)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **out)
        os.replace(tmp, path)
    return out, False


def coverage(block: np.ndarray, share: np.ndarray) -> np.ndarray:
    """``(4,)`` % of days whose truth lies within ±2 sd; ``block`` ``(3, D, 4)`` as
    ``season_totals`` gives, the sd Eq. 8's with the misfit ``share`` ``(4,)`` or ``(D, 4)``."""
    est, sd, true = block
    return (np.abs(true - est) <= 2 * misfit_sd(sd, est, share)).mean(axis=0) * 100


def halfwidth(block: np.ndarray, share: np.ndarray) -> np.ndarray:
    """``(4,)`` mean 2 sd as % of the mean true total."""
    est, sd, true = block
    return 2 * misfit_sd(sd, est, share).mean(axis=0) / np.maximum(true.mean(axis=0), 1.0) * 100


def signed_error(block: np.ndarray, since: np.ndarray) -> list[list[float]]:
    """``(2, 4)`` mean of estimate minus truth as % of the mean true total, over the days before
    ``EARLY_DAYS`` after the season's first row and over those after (NaN where there are none);
    ``block`` ``(3, D, 4)`` as ``season_totals`` gives, ``since`` ``(D,)``."""
    est, _, true = block
    scale = np.maximum(true.mean(axis=0), 1.0)
    early = np.asarray(since) < EARLY_DAYS
    return [((est - true)[m].mean(axis=0) / scale * 100).tolist() if m.any() else [float("nan")] * 4
            for m in (early, ~early)]


def analyse(data: dict, worlds: list[str]) -> dict:
    """Shares calibrated on every season of every world, and per (way, pass, world) the coverage
    (its seeds' days pooled, and each season's) and half-width with the share calibrated on the
    seasons of the other worlds (leave-one-world-out) and with Eq. 8 alone.

    ``data[way][world]``: a list over seeds of ``season_totals``' dicts."""
    shares, scores = {}, []
    for way, by_world in data.items():
        shares[way] = {}
        present = [w for w in worlds if w in by_world]
        since = {w: np.concatenate([s["since"] for s in by_world[w]]) for w in present}

        def calibrate(on: list[str], p: str) -> np.ndarray:
            # every season a block of its own: the bands are to cover each season, not a world's pool
            seasons = [s for v in on for s in by_world[v]]
            return calibrate_split([s[p] for s in seasons], [s["since"] for s in seasons])

        for p in PASSES:
            blocks = {w: np.concatenate([s[p] for s in by_world[w]], axis=1) for w in present}
            shares[way][p] = calibrate(present, p)
            for w, block in blocks.items():
                others = [v for v in present if v != w]
                held_out = calibrate(others, p) if others else shares[way][p]
                scores.append({"way": way, "pass": p, "world": w, "held_out_share": held_out.tolist(),
                               "coverage_pct": coverage(block, shares_by_day(held_out, since[w])).tolist(),
                               "season_coverage_pct": [coverage(s[p], shares_by_day(held_out, s["since"])).tolist()
                                                       for s in by_world[w]],
                               "signed_error_pct": signed_error(block, since[w]),
                               "eq8_coverage_pct": coverage(block, np.zeros(4)).tolist(),
                               "halfwidth_pct": halfwidth(block, shares_by_day(held_out, since[w])).tolist(),
                               "eq8_halfwidth_pct": halfwidth(block, np.zeros(4)).tolist()})
    return {"shares": {w: {p: s.tolist() for p, s in v.items()} for w, v in shares.items()}, "scores": scores}


def score_new_seeds(shares: dict, data: dict, worlds: list[str]) -> list[dict]:
    """Per (way, pass, world) the coverage of seasons not in the calibration (``data`` as
    ``analyse`` takes it) with the ``shares`` calibrated on every world (``analyse``'s)."""
    scores = []
    for way, by_world in data.items():
        for w in (w for w in worlds if w in by_world):
            since = np.concatenate([s["since"] for s in by_world[w]])
            for p in PASSES:
                block = np.concatenate([s[p] for s in by_world[w]], axis=1)
                share = np.asarray(shares[way][p])
                scores.append({"way": way, "pass": p, "world": w,
                               "coverage_pct": coverage(block, shares_by_day(share, since)).tolist(),
                               "season_coverage_pct": [coverage(s[p], shares_by_day(share, s["since"])).tolist()
                                                       for s in by_world[w]]})
    return scores


def new_seeds_table(scores: list[dict], seeds: str) -> list[str]:
    """Markdown: per way how many (world, pass) rows and (world, pass, class) cells of the new
    seeds are covered on >= COVERAGE of days, and the rows that are not."""
    out = [f"## Seasons outside the calibration: seed(s) {seeds}, the shares calibrated on every world", "",
           "| way | rows with every brood class ≥ 90 % | cells ≥ 90 % "
           "| season × pass rows with every brood class ≥ 90 % | rows that miss (egg / larva / capped %) |",
           "|---|---|---|---|---|"]
    for way in dict.fromkeys(r["way"] for r in scores):
        rows = [r for r in scores if r["way"] == way]
        ok = [all(r["coverage_pct"][k] >= COVERAGE * 100 for k in BROOD) for r in rows]
        cells = sum(r["coverage_pct"][k] >= COVERAGE * 100 for r in rows for k in BROOD)
        miss = "; ".join(f"{r['world']} {r['pass']} " + " / ".join(f"{r['coverage_pct'][k]:.0f}" for k in BROOD)
                         for r, good in zip(rows, ok) if not good)
        seasons = [c for r in rows for c in r["season_coverage_pct"]]
        met_seasons = sum(all(c[k] >= COVERAGE * 100 for k in BROOD) for c in seasons)
        out.append(f"| {way} | {sum(ok)} of {len(rows)} | {cells} of {3 * len(rows)} | {met_seasons} of {len(seasons)} "
                   f"| {miss or 'none'} |")
    return out


def tables(result: dict, worlds: list[str]) -> list[str]:
    """Markdown: the shares, then per way the held-out coverage table, egg / larva / capped."""
    out = [f"| way | pass | share other / egg / larva / capped, days < {EARLY_DAYS:g} | the same, after |",
           "|---|---|---|---|"]
    for way, by_pass in result["shares"].items():
        for p, s in by_pass.items():
            out.append(f"| {way} | {p} | " + " | ".join(" / ".join(f"{x:.3f}" for x in row) for row in s) + " |")
    for way in result["shares"]:
        rows = [r for r in result["scores"] if r["way"] == way]
        met = sum(all(r["coverage_pct"][k] >= COVERAGE * 100 for k in BROOD) for r in rows)
        seasons = [c for r in rows for c in r["season_coverage_pct"]]
        met_seasons = sum(all(c[k] >= COVERAGE * 100 for k in BROOD) for c in seasons)
        out += ["", f"**{way}** ({met} of {len(rows)} world × pass rows with every brood class covered on "
                f"≥ {COVERAGE:.0%} of days, held out; {met_seasons} of {len(seasons)} season × pass rows):", "",
                "| world | pass | coverage %, held out | coverage %, Eq. 8 | 2 sd as % of the total, held out "
                "| the same, Eq. 8 | held-out shares egg / larva / capped, early; late "
                "| signed error % egg / larva / capped, early; late |", "|---|---|---|---|---|---|---|---|"]
        for w in worlds:
            for r in (r for r in rows if r["world"] == w):
                cells = [" / ".join(f"{r[key][k]:.{d}f}" for k in BROOD) for key, d in
                         (("coverage_pct", 0), ("eq8_coverage_pct", 0), ("halfwidth_pct", 1),
                          ("eq8_halfwidth_pct", 1))]
                cells.append("; ".join(" / ".join(f"{row[k]:.3f}" for k in BROOD) for row in r["held_out_share"]))
                cells.append("; ".join(" / ".join(f"{row[k]:+.1f}" for k in BROOD) for row in r["signed_error_pct"]))
                out.append(f"| {w} | {r['pass']} | " + " | ".join(cells) + " |")
    return out


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per world of the ways at default parameters")
    ap.add_argument("--fitted-seeds", type=int, default=3, help="seeds per world of the self-fitted way")
    ap.add_argument("--worlds", nargs="+", default=list(WORLD_NAMES), choices=WORLD_NAMES)
    ap.add_argument("--ways", nargs="+", default=list(WAYS), choices=list(WAYS))
    ap.add_argument("--cache", type=Path, help="keep each season's totals here (reruns read them)")
    ap.add_argument("--new-seeds", type=int, default=0, metavar="K",
                    help="also score K more seeds of every world, outside the calibration, with its shares")
    ap.add_argument("--write", action="store_true", help="store the shares in beefilter/misfit.json")
    ap.add_argument("--out", type=Path, help="default results/misfit.md (misfit_new_seeds.md with --new-seeds)")
    args = ap.parse_args(argv)
    if args.write and args.new_seeds:
        ap.error("--write stores the calibration's shares; run it without --new-seeds")
    t0 = time.perf_counter()
    calibrated = {way: args.fitted_seeds if WAYS[way][1] else args.seeds for way in args.ways}  # seeds 0..n-1
    jobs = [(way, w, s) for way in args.ways for w in args.worlds for s in range(calibrated[way])]
    data: dict = {}
    read = 0
    for way, w, s in tqdm(jobs, desc="way x world x seed"):
        totals, cached = cached_totals(w, s, way, args.cache)
        data.setdefault(way, {}).setdefault(w, []).append(totals)
        read += cached
    result = analyse(data, args.worlds)
    new_data: dict = {}
    new_jobs = [(way, w, s) for way in args.ways for w in args.worlds
                for s in range(calibrated[way], calibrated[way] + args.new_seeds)]
    for way, w, s in tqdm(new_jobs, desc="new seeds", disable=not new_jobs):
        totals, cached = cached_totals(w, s, way, args.cache)
        new_data.setdefault(way, {}).setdefault(w, []).append(totals)
        read += cached
    if new_data:
        result["new_seed_scores"] = score_new_seeds(result["shares"], new_data, args.worlds)
    wall = time.perf_counter() - t0
    machine = host()
    command = (f"python -m experiments.misfit --seeds {args.seeds} --fitted-seeds {args.fitted_seeds}"
               + ("" if args.worlds == list(WORLD_NAMES) else " --worlds " + " ".join(args.worlds))
               + ("" if args.ways == list(WAYS) else " --ways " + " ".join(f"'{w}'" for w in args.ways))
               + (f" --new-seeds {args.new_seeds}" if args.new_seeds else ""))
    lines = ["# Model-misfit bands across simulated worlds", "",
             f"Command: `{command}`; {time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min"
             + (f" ({read} of {len(jobs) + len(new_jobs)} seasons' totals read from `--cache`)" if read else "") + f". Days ≥ {FIRST_DAY:g}; "
             f"bands ±2 sqrt(Eq. 8² + (share · total)²); each share (one for the days before {EARLY_DAYS:g} d "
             f"after the season's first row, one after) the smallest that covers the truth on ≥ {COVERAGE:.0%} "
             "of those days in every season of every calibration world; coverage of each world with the shares "
             "calibrated on the others.", ""] + tables(result, args.worlds)
    if new_data:
        seeds = ", ".join((f"{calibrated[way]}" if args.new_seeds == 1 else
                           f"{calibrated[way]}-{calibrated[way] + args.new_seeds - 1}") + f" ({way})" for way in args.ways)
        lines += [""] + new_seeds_table(result["new_seed_scores"], seeds)
    atomic_write_text(args.out or RESULTS / ("misfit_new_seeds.md" if args.new_seeds else "misfit.md"),
                      "\n".join(lines) + "\n")
    if args.write:
        write_misfit(misfit_file_record(result["shares"], command, machine, args.worlds, calibrated))
    print("\n".join(lines))
    print(json.dumps({"experiment": "misfit", "seconds": wall, **result}))


if __name__ == "__main__":
    main()
