"""Where the daily totals' error comes from: the cells the map holds, or those it does not hold yet.

A daily total (Eq. 7) adds two kinds of cell: those with a row by that day, counted by their
filtered or smoothed beliefs, and those not yet observed, counted by the model's fill
(``beefilter.premap.model_fill``: mostly brood capped before the robot began).  Their errors
have different causes and need different fixes, so this experiment splits each day's signed
error exactly in two (``split_error``: the two parts add up to the total's error):

- *mapped*: the mapped cells' summed class probabilities minus their true classes;
- *fill*: the fill of the cells not yet observed minus their true classes.

Each part is reported as % of the season's mean true total, over its first 8.3 days
(``misfit.EARLY_DAYS``) and after.  For capped brood it also counts the mapped cells that are
truly capped but that the pass holds as another class (P(capped) < 0.5), and how long before
that day they were capped: a recently capped cell held as larva is the delay of C's evidence that
§4.4.3 describes, not a miscount of the chain.

Every season is replayed the default route's way (``experiments.misfit.replay_way``'s
``"generative, fitted"``: the season's own fit, premap first beliefs, the generative filter and its
smoother).
Seasons: the worlds of ``beefilter.worlds`` (``--worlds``) and the variants of
``experiments.stress`` (``--variants``), each with ``--set`` changes to the simulator on top, so
one departure can be removed to see what it costs (e.g. ``--variants busy_comb --set
occlusion_persistence=0``: bees no longer kept between a scan's overlapping images).

    python -m experiments.totals_sources [--seeds 1] [--worlds ...] [--variants ...] [--set NAME=VALUE ...] [--out PATH]

Writes experiments/results/totals_sources.md (``--out``); its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter import states as S
from beefilter.cache import enable_compilation_cache
from beefilter.misfit import EARLY_DAYS
from beefilter.params import atomic_write_text
from beefilter.simulate import class_at, simulate_season
from beefilter.worlds import WORLD_NAMES, world_config

from .misfit import replay_way
from .provenance import host
from .robustness import BROOD, FIRST_DAY
from .stress import VARIANTS

RESULTS = Path(__file__).resolve().parent / "results"
PASSES = ("filtered", "smoothed")
PARTS = ("mapped", "fill")


def split_error(prob: np.ndarray, observed: np.ndarray, fill: np.ndarray, true_class: np.ndarray,
                true_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One day's totals error in its two parts.

    Args:
        prob: ``(N, 4)`` the pass's class probabilities of every cell.
        observed: ``(N,)`` bool, the cells with a row by that day.
        fill: ``(N, 4)`` what the totals count for a cell not yet observed.
        true_class: ``(N,)`` every cell's true class that day.
        true_counts: ``(4,)`` the true totals (every map cell).

    Returns:
        ``(mapped, fill)`` ``(4,)`` each: estimate minus truth over the observed cells and over
        the others; their sum is the total's error.
    """
    observed = np.asarray(observed, bool)
    true_mapped = np.bincount(np.asarray(true_class)[observed], minlength=S.NUM_CLASSES)
    mapped = np.asarray(prob, np.float64)[observed].sum(axis=0) - true_mapped
    unmapped = np.asarray(fill, np.float64)[~observed].sum(axis=0) - (np.asarray(true_counts) - true_mapped)
    return mapped, unmapped


def mass_by_truth(prob: np.ndarray, observed: np.ndarray, true_class: np.ndarray) -> np.ndarray:
    """``(4, 4)`` the mapped cells' summed probability of class ``j`` over the cells truly of class
    ``i`` (row ``i``): column ``j`` less row ``j``'s total is ``split_error``'s mapped part of ``j``."""
    observed = np.asarray(observed, bool)
    onehot = np.eye(S.NUM_CLASSES)[np.asarray(true_class)[observed]]
    return onehot.T @ np.asarray(prob, np.float64)[observed]


def held_elsewhere(prob: np.ndarray, observed: np.ndarray, true_class: np.ndarray,
                   capped_since: np.ndarray) -> tuple[int, float]:
    """Mapped cells truly capped that a pass holds as another class (P(capped) < 0.5), and their
    mean days since capping (nan if none).  ``capped_since``: ``(N,)`` days since each cell's
    capping (read where the cell is capped)."""
    held = np.asarray(observed, bool) & (np.asarray(true_class) == S.CAPPED) & (np.asarray(prob)[:, S.CAPPED] < 0.5)
    return int(held.sum()), float(np.mean(capped_since[held])) if held.any() else float("nan")


def capped_age(layings: dict, n: int, t: float) -> np.ndarray:
    """``(N,)`` days since each cell's brood was capped, at ``t`` (nan where none is capped)."""
    age = np.full(n, np.nan)
    now = (layings["t_capped"] <= t) & (t < layings["t_end"])
    age[layings["cell"][now]] = t - layings["t_capped"][now]
    return age


def season_sources(config, seed: int) -> dict:
    """Per pass: ``since`` ``(D,)`` days since the season's first row, ``mapped`` and ``fill``
    ``(D, 4)`` the two parts of the error, ``true`` ``(D, 4)`` the true totals, ``confusion``
    ``(D, 4, 4)`` (``mass_by_truth``), ``held`` and ``held_age`` ``(D,)`` (``held_elsewhere``); over
    the days >= 3 the truth has."""
    season, truth = simulate_season(config, seed=seed)
    n = season.num_cells
    days, sm, passes = replay_way(season, "generative, fitted")
    observed = sm.filtered.daily_observed
    start = float(np.min(season.observations.t))
    # the truth of each scored day, shared by both passes: (snapshot, true totals, classes, capped ages)
    scored = []
    for d, t in enumerate(days):
        j = np.flatnonzero(truth.daily_t == t)
        if t >= FIRST_DAY and j.size:
            scored.append((d, t, truth.daily_counts[j[0]], class_at(truth.layings, np.arange(n), np.full(n, t)),
                           capped_age(truth.layings, n, t)))
    out = {}
    for name, (daily, fill) in passes.items():
        rows = {k: [] for k in ("since", "mapped", "fill", "true", "confusion", "held", "held_age")}
        for d, t, true_counts, true_class, age in scored:
            prob = np.asarray(daily[d])
            mapped, unmapped = split_error(prob, observed[d], fill[d], true_class, true_counts)
            held, held_age = held_elsewhere(prob, observed[d], true_class, age)
            confusion = mass_by_truth(prob, observed[d], true_class)
            for k, v in zip(rows, (t - start, mapped, unmapped, true_counts, confusion, held, held_age)):
                rows[k].append(v)
        out[name] = {k: np.asarray(v, np.float64) for k, v in rows.items()}
    return out


def summarise(block: dict) -> dict:
    """Each part's mean signed error as % of the mean true total, early and late (``(3,)`` over
    egg, larva, capped); the mapped egg part's terms (``egg_early``, ``egg_late``: egg mass on
    cells truly other, larva and capped, and minus the mass missing on true eggs; they add up to
    the mapped egg part); and the capped cells held as another class per day with their age."""
    early = block["since"] < EARLY_DAYS
    mean = np.maximum(block["true"].mean(axis=0), 1.0)
    out = {}
    egg = block["confusion"][:, :, S.EGG] / mean[S.EGG] * 100  # (D, 4) egg mass by true class
    missed = (block["confusion"][:, S.EGG, :].sum(axis=1) / mean[S.EGG] * 100) - egg[:, S.EGG]
    terms = np.stack([egg[:, S.OTHER], egg[:, S.LARVA], egg[:, S.CAPPED], -missed], axis=1)
    for when, keep in (("early", early), ("late", ~early)):
        out[f"egg_{when}"] = [float(x) for x in terms[keep].mean(axis=0)] if keep.any() else [float("nan")] * 4
    for part in PARTS:
        rel = block[part] / mean * 100
        for when, keep in (("early", early), ("late", ~early)):
            out[f"{part}_{when}"] = [float(x) for x in rel[keep].mean(axis=0)[list(BROOD)]] if keep.any() else [float("nan")] * 3
    out["held"] = float(block["held"].mean())
    out["held_age"] = float(np.nanmean(block["held_age"])) if np.isfinite(block["held_age"]).any() else float("nan")
    return out


def _fmt(values) -> str:
    return " / ".join(f"{v:+.1f}" for v in values)


def table(rows: list[dict]) -> list[str]:
    """The results table: one line per season source and pass, means over its seeds."""
    lines = ["| season | pass | mapped, early: egg / larva / capped | fill, early | mapped, after | fill, after "
             "| mapped egg: on other / larva / capped cells / missed on eggs, early; after "
             "| capped held as another class, cells a day (days since capping) |", "|---|---|---|---|---|---|---|---|"]
    for source in dict.fromkeys(r["source"] for r in rows):
        for p in PASSES:
            group = [r[p] for r in rows if r["source"] == source]
            m = {k: np.mean([g[k] for g in group], axis=0) for k in group[0]}
            lines.append(f"| {source} | {p} | {_fmt(m['mapped_early'])} | {_fmt(m['fill_early'])} | "
                         f"{_fmt(m['mapped_late'])} | {_fmt(m['fill_late'])} | {_fmt(m['egg_early'])}; "
                         f"{_fmt(m['egg_late'])} | {m['held']:.1f} ({m['held_age']:.2f}) |")
    return lines


def parse_set(items: list[str]) -> dict:
    """``NAME=VALUE`` pairs as simulator changes (numbers; ``SeasonConfig`` checks the names)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected NAME=VALUE")
        try:
            out[name] = int(value) if value.lstrip("-").isdigit() else float(value)
        except ValueError:
            raise SystemExit(f"--set {item!r}: {value!r} is not a number") from None
    return out


def sources(worlds: list[str], variants: list[str], changes: dict) -> list[tuple[str, object]]:
    """``(label, SeasonConfig)`` of every season source asked for."""
    extra = ", " + ", ".join(f"{k}={v}" for k, v in changes.items()) if changes else ""
    out = [(f"{w}{extra}", world_config(w, **changes)) for w in worlds]
    out += [(f"stress {v}{extra}", world_config("field", **{**VARIANTS[v].changes, **changes})) for v in variants]
    return out


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--worlds", nargs="*", default=list(WORLD_NAMES), choices=WORLD_NAMES, metavar="WORLD")
    ap.add_argument("--variants", nargs="*", default=[], choices=list(VARIANTS), metavar="VARIANT",
                    help="seasons of experiments.stress as well")
    ap.add_argument("--set", nargs="+", default=[], metavar="NAME=VALUE",
                    help="simulator changes on top of every season (beefilter.simulate.SeasonConfig)")
    ap.add_argument("--out", type=Path, default=RESULTS / "totals_sources.md")
    args = ap.parse_args(argv)
    todo = sources(args.worlds, args.variants, parse_set(args.set))
    start, rows = time.perf_counter(), []
    for (label, config), seed in tqdm([(s, seed) for s in todo for seed in range(args.seeds)], desc="seasons"):
        result = season_sources(config, seed)
        rows.append({"source": label, "seed": seed, **{p: summarise(result[p]) for p in PASSES}})
    minutes = (time.perf_counter() - start) / 60
    command = "python -m experiments.totals_sources " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# Where the daily totals' error comes from", "",
             f"Command: `{command.strip()}`; {time.strftime('%Y-%m-%d')}, {host()}, {minutes:.1f} min. The default "
             f"route; each day's signed error (days >= 3) split into the cells observed by then (mapped) and the "
             f"fill of the others, as % of the mean true total, over the first {EARLY_DAYS} days after the season's "
             f"first row (early) and after; means over seeds 0-{args.seeds - 1}.", ""] + table(rows) + [""]
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))
    print(json.dumps({"command": command.strip(), "minutes": round(minutes, 2), "rows": rows}))


if __name__ == "__main__":
    main()
