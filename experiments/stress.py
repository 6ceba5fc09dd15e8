"""Seasons beyond the family of worlds, replayed as a user replays them.

The worlds of ``beefilter.worlds`` are what the model's changes were judged on and what the
bands' misfit shares were calibrated on (``experiments.robustness``, ``experiments.misfit``),
so a score on them is not a score on a hive the project never saw.  Each variant here starts
from ``field`` (every departure of the family at once) and sets one more of the simulator's
knobs to a value no world has: a longer season, sparser scans, a colony that eats more of its
brood, weaker classifiers, a smaller queen, more spread in development, more bees on the comb,
and all of the family's departures together.  No model change was judged on them and no share of
the bands (``beefilter.misfit``) calibrated on them.

Each season is written to a season file and replayed in a fresh process by the command line,
as a new user would run it: ``beefilter replay S.h5 -o B.h5 --smooth`` (the default route: the
season's own fit, each newly mapped cell from premap, the misfit bands) and ``beefilter replay
S.h5 -o P.h5 --filter paper --no-fit --smooth`` (the paper's filter).  Scores against the
simulator's truth, days >= 3: F1 per class at every observation, filtered and smoothed; the
daily totals' mean absolute error as % of the mean true total; the share of days whose truth
lies inside the reported ±2 sd bands (``/daily/counts_std``); and the lines of the robustness
issue's acceptance (totals within 8 % filtered and 6 % smoothed, smoothed F1 at least filtered
- 0.5, bands covering >= 90 % of days, filtered F1 at least the paper filter's - 1).

    python -m experiments.stress [--seeds 1] [--variants NAME ...] [--keep DIR]

Writes experiments/results/stress.md; its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from beefilter.misfit import EARLY_DAYS
from beefilter.params import atomic_write_text
from beefilter.season import read_beliefs, write_season
from beefilter.simulate import simulate_season
from beefilter.worlds import WORLDS, world_config

from .metrics import per_class_metrics
from .misfit import coverage, signed_error
from .provenance import host
from .robustness import BROOD, FIRST_DAY

RESULTS = Path(__file__).resolve().parent / "results"


class Variant(NamedTuple):
    """A season beyond the family: ``field`` with ``changes`` on top, and what they stand for."""

    changes: dict
    assumes: str


VARIANTS: dict[str, Variant] = {
    "long_season": Variant(dict(days=45.0), "a 45-day season; every world's is the paper's 25"),
    "sparse_scans": Variant(dict(full_scans=37), "37 full scans, one every 16 h where every world has 73"),
    "cannibal": Variant(dict(egg_cannibalism=0.5, larva_cannibalism=0.08),
                        "a colony that eats half its eggs and 8 % of its larvae (the worlds: 29 % and 3 %)"),
    "weak_sensors": Variant(dict(b_recall_egg=0.55, b_recall_larva=0.7, c_recall=0.85),
                            "classifiers trained on another hive: B finds 55 % of eggs and 70 % of larvae, "
                            "C 85 % of capped cells (the worlds: 70, 82 and 92 %)"),
    "small_colony": Variant(dict(eggs_per_day=30.0), "a queen laying 30 eggs a day on the side (the worlds: 75)"),
    "spread": Variant(dict(duration_sd=1.0), "development spread of 1 d per stage (field: 0.5 d)"),
    "busy_comb": Variant(dict(occlusion_nest=0.75), "bees cover 75 % of the nest's cells at a look (the worlds: 50 %)"),
    "everything": Variant({**WORLDS["correlated"].changes, **WORLDS["crowded"].changes},
                          "field with the correlated classifier errors and the crowded queen besides"),
}
WAYS = {"default route": [], "paper filter": ["--filter", "paper", "--no-fit"]}


def variant_config(name: str):
    """The ``SeasonConfig`` of variant ``name``: ``field``'s with the variant's changes."""
    return world_config("field", **VARIANTS[name].changes)


def replay_file(season_path: Path, out: Path, extra: list[str]) -> float:
    """Run ``beefilter replay SEASON -o OUT --smooth EXTRA -q`` in a fresh process; its seconds.

    Raises:
        RuntimeError: with the command's stderr, when it fails.
    """
    cmd = [sys.executable, "-m", "beefilter.cli", "replay", str(season_path), "-o", str(out), "--smooth", "-q", *extra]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    return time.perf_counter() - t0


def beliefs_scores(beliefs, truth, start: float) -> dict:
    """Per pass: F1 per class, totals error % and reported-band coverage % per class (days >= 3),
    and the totals' signed error % in the first ``misfit.EARLY_DAYS`` after ``start`` (the
    season's first row) and after."""
    out = {}
    days, i_est, i_true = np.intersect1d(beliefs.daily_t, truth.daily_t, return_indices=True)
    keep = days >= FIRST_DAY
    true = truth.daily_counts[i_true][keep]
    passes = {"filtered": (beliefs.posterior_class_prob, beliefs.counts, beliefs.counts_std),
              "smoothed": (beliefs.smoothed["class_prob"], beliefs.smoothed["daily_counts"],
                           beliefs.smoothed["daily_counts_std"])}
    for name, (post, counts, std) in passes.items():
        block = np.stack([counts[i_est][keep], std[i_est][keep], true])
        err = np.abs(block[0] - true).mean(axis=0) / np.maximum(true.mean(axis=0), 1.0) * 100
        early, late = signed_error(block, days[keep] - start)
        out[name] = {"f1": per_class_metrics(truth.obs_class, post)["f1"].tolist(),
                     "totals_error_pct": err.tolist(),
                     "band_coverage_pct": coverage(block, np.zeros(4)).tolist(),  # the sd as reported
                     "signed_error_early_pct": early, "signed_error_late_pct": late}
    return out


def run_variant(name: str, seed: int, folder: Path) -> dict:
    """Simulate one season of variant ``name``, replay it each way of ``WAYS``; one row."""
    season, truth = simulate_season(variant_config(name), seed=seed)
    path = folder / f"{name}-{seed}.h5"
    write_season(path, season)
    row = {"variant": name, "seed": seed, "cells": season.num_cells,
           "rows_per_cell": len(season.observations) / season.num_cells, "ways": {}}
    start = float(np.min(season.observations.t))
    for way, extra in WAYS.items():
        out = folder / f"{name}-{seed}-{way.replace(' ', '_')}.h5"
        seconds = replay_file(path, out, extra)
        row["ways"][way] = {"seconds": seconds, **beliefs_scores(read_beliefs(out), truth, start)}
    return row


def _mean(rows: list[dict], *keys) -> np.ndarray:
    def get(r):
        for k in keys:
            r = r[k]
        return r
    return np.mean([get(r) for r in rows], axis=0)


def acceptance(rows: list[dict]) -> dict[str, list[str]]:
    """Per line of the robustness issue's acceptance, the variants where the default route misses
    it (means over seeds; the bands season by season)."""
    d = "default route"
    misses: dict[str, list[str]] = {"filtered totals <= 8 %": [], "smoothed totals <= 6 %": [],
                                    "smoothed F1 >= filtered - 0.5": [], "bands cover >= 90 % of days": [],
                                    "filtered F1 >= paper filter's - 1": []}
    for v in dict.fromkeys(r["variant"] for r in rows):
        vr = [r for r in rows if r["variant"] == v]
        f_err, s_err = (_mean(vr, "ways", d, p, "totals_error_pct") for p in ("filtered", "smoothed"))
        # a class never called has no precision (NaN F1): it scores 0 against a way that calls it
        f1, s1, p1 = (np.nan_to_num(_mean(vr, "ways", w, p, "f1")) for w, p in
                      ((d, "filtered"), (d, "smoothed"), ("paper filter", "filtered")))
        met = {"filtered totals <= 8 %": all(f_err[k] <= 8 for k in BROOD),
               "smoothed totals <= 6 %": all(s_err[k] <= 6 for k in BROOD),
               "smoothed F1 >= filtered - 0.5": bool(np.all(s1 * 100 >= f1 * 100 - 0.5)),
               "bands cover >= 90 % of days": all(r["ways"][d][p]["band_coverage_pct"][k] >= 90
                                                   for r in vr for p in ("filtered", "smoothed") for k in BROOD),
               "filtered F1 >= paper filter's - 1": bool(np.all(f1 * 100 >= p1 * 100 - 1))}
        for line, ok in met.items():
            if not ok:
                misses[line].append(v)
    return misses


def covered_seasons(rows: list[dict], way: str = "default route") -> tuple[int, int]:
    """How many season × pass rows of ``way`` have every brood class's truth inside the reported
    bands on >= 90 % of days, and how many there are."""
    cov = [r["ways"][way][p]["band_coverage_pct"] for r in rows for p in ("filtered", "smoothed")]
    return sum(all(c[k] >= 90 for k in BROOD) for c in cov), len(cov)


def table(rows: list[dict]) -> list[str]:
    """Markdown: per variant and way, means over seeds of F1, totals error and band coverage."""
    out = ["| variant | way | pass | F1 other / egg / larva / capped | totals err % egg / larva / capped "
           f"| signed err % egg / larva / capped, first {EARLY_DAYS:g} d; after "
           "| reported ±2 sd coverage % egg / larva / capped | replay s |", "|---|---|---|---|---|---|---|---|"]
    for v in dict.fromkeys(r["variant"] for r in rows):
        vr = [r for r in rows if r["variant"] == v]
        for way in WAYS:
            for p in ("filtered", "smoothed"):
                f1 = _mean(vr, "ways", way, p, "f1") * 100
                err = _mean(vr, "ways", way, p, "totals_error_pct")
                signed = [_mean(vr, "ways", way, p, f"signed_error_{part}_pct") for part in ("early", "late")]
                cov = _mean(vr, "ways", way, p, "band_coverage_pct")
                secs = _mean(vr, "ways", way, "seconds")
                out.append(f"| {v} | {way} | {p} | " + " / ".join(f"{x:.1f}" for x in f1) + " | "
                           + " / ".join(f"{err[k]:.1f}" for k in BROOD) + " | "
                           + "; ".join(" / ".join(f"{e[k]:+.1f}" for k in BROOD) for e in signed) + " | "
                           + " / ".join(f"{cov[k]:.0f}" for k in BROOD) + f" | {secs:.0f} |")
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--keep", type=Path, help="keep the season and beliefs files here (default: a temporary folder)")
    ap.add_argument("--out", type=Path, default=RESULTS / "stress.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name, seed in tqdm([(v, s) for v in args.variants for s in range(args.seeds)], desc="variant x seed"):
            rows.append(run_variant(name, seed, folder))
    wall = time.perf_counter() - t0
    machine = host()
    checks = acceptance(rows)
    covered, seasons = covered_seasons(rows)
    lines = ["# Seasons beyond the family of worlds", "",
             f"Command: `python -m experiments.stress --seeds {args.seeds}"
             + ("" if args.variants == list(VARIANTS) else " --variants " + " ".join(args.variants)) + "`; "
             f"{time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min. Each season `field` with one more "
             "change; replayed by `beefilter replay S.h5 -o B.h5 --smooth` (default route) and `--filter paper "
             f"--no-fit` (paper filter) in fresh processes; means over seeds, days ≥ {FIRST_DAY:g}.", "",
             "| variant | rows per cell | what it assumes beyond field |", "|---|---|---|"]
    for v in args.variants:
        vr = [r for r in rows if r["variant"] == v]
        lines.append(f"| {v} | {np.mean([r['rows_per_cell'] for r in vr]):.0f} | {VARIANTS[v].assumes} |")
    lines += ["", *table(rows), "", "Acceptance lines of the robustness issue, default route: "
              + "; ".join(f"{k}: " + ("met in every variant" if not bad else "**missed** in " + ", ".join(bad))
                          for k, bad in checks.items())
              + f". The reported bands cover the truth on >= 90 % of days in {covered} of {seasons} season × pass "
              "rows of the default route."]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps({"experiment": "stress", "seconds": wall, "missed": checks,
                      "covered_season_rows": [covered, seasons], "rows": rows}))


if __name__ == "__main__":
    main()
