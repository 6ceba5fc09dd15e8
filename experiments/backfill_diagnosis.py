"""What the default route's egg total in the ``backfill`` world comes from: the season's own fit
on seasons of the world with one departure changed, and the fit without back-filled nectar's own
capping rate.

    python -m experiments.backfill_diagnosis [--seeds 1]

Each variant simulates the ``backfill`` world (``docs/worlds.md``) with one of its departures
changed, fits the generative model to the season as ``beefilter replay`` does by default
(``experiments.robustness.self_fit``), and replays it from each cell's premap first belief. The
world itself is also fitted with ``backfill_capping`` frozen at 0 (``beefilter fit --freeze
backfill_capping``): back-filled nectar never capped, so only ``honey_capping``, the rate of the
comb's old storage cells, can explain a back-filled cell that is no longer detected. Scores
are those of ``experiments.robustness`` (totals error over days >= 3, % of the mean true total;
F1 of the filtered pass). Writes experiments/results/backfill_diagnosis.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import platform
import time
from pathlib import Path

import numpy as np

from beefilter import Gates
from beefilter.cache import enable_compilation_cache
from beefilter.model import get_model
from beefilter.params import atomic_write_text
from beefilter.premap import first_beliefs, model_fill
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import simulate_season
from beefilter.smoother import run_smoother
from beefilter.worlds import world_config

from .metrics import per_class_metrics
from .robustness import self_fit, totals_scores

RESULTS = Path(__file__).resolve().parent / "results"
WORLD = "backfill"
# departures of the world changed, one at a time (SeasonConfig fields)
VARIANTS = {
    "the backfill world": {},
    "back-filled honey never capped in the season": {"backfill_capping_days": np.inf},
    "no cleaning time before a cell is laid in again": {"cleaning_extra_days": 0.0},
    "back-filling anywhere in the nest, not only at its rim": {"backfill_rim": 0.0},
}
# the world's own fit with these parameters frozen at their defaults (``beefilter fit --freeze``)
FROZEN = ("backfill_capping",)
SHOWN = ("egg_emergence", "backfill_share", "backfill_capping", "honey_capping", "nest_share", "laying_seen")


def replay_scores(season, truth, params) -> dict:
    """Filtered and smoothed totals error (egg, larva, capped) and filtered F1 (4 classes) of the
    generative filter at ``params`` from each cell's premap first belief."""
    obs, n = season.observations, season.num_cells
    days = default_days(obs.t)
    first = first_beliefs(obs, n, params, "generative")
    sm = run_smoother(plan_replay(obs, n, days, Gates()), params, Gates(), "generative", first)
    observed = sm.filtered.daily_observed
    out = {"f1": (per_class_metrics(truth.obs_class, np.asarray(sm.filtered.posterior_class_prob))["f1"] * 100).tolist()}
    for name, daily, smoothed in (("filtered", sm.filtered.daily_class_prob, False),
                                  ("smoothed", sm.smoothed_daily_class_prob, True)):
        fill = model_fill(obs, days, observed, params, "generative", smoothed=smoothed)
        out[name] = totals_scores(days, daily, observed, truth.daily_t, truth.daily_counts, fill)["totals_error_pct"][1:]
    return out


def run(seeds: int) -> list[dict]:
    rows = []
    for seed in range(seeds):
        for variant, changes in VARIANTS.items():
            season, truth = simulate_season(dataclasses.replace(world_config(WORLD), **changes), seed=seed)
            for frozen in ((), FROZEN) if not changes else ((),):
                params = self_fit(season.observations, season.num_cells, get_model("generative").default_params(),
                                  frozen)
                rows.append({"seed": seed, "variant": variant, "frozen": ", ".join(frozen),
                             "fitted": {k: float(getattr(params, k)) for k in SHOWN},
                             **replay_scores(season, truth, params)})
            print(f"seed {seed}: {variant} done", flush=True)
    return rows


def report(rows: list[dict], seeds: int, minutes: float) -> list[str]:
    lines = ["# The default route in the backfill world", "",
             f"Command: `python -m experiments.backfill_diagnosis --seeds {seeds}`; {time.strftime('%Y-%m-%d')}, "
             f"{platform.machine()}, {minutes:.1f} minutes. Means over seeds 0-{seeds - 1}.", "",
             "| season | rates | " + " | ".join(SHOWN) + " | filtered totals error % egg / larva / capped | "
             "smoothed | filtered F1 other / egg / larva / capped |",
             "|---|---|" + "---|" * len(SHOWN) + "---|---|---|"]
    keys = list(dict.fromkeys((r["variant"], r["frozen"]) for r in rows))
    for variant, frozen in keys:
        group = [r for r in rows if (r["variant"], r["frozen"]) == (variant, frozen)]
        mean = lambda key: np.mean([r[key] for r in group], axis=0)
        rates = " | ".join(f"{np.mean([r['fitted'][k] for r in group]):.3f}" for k in SHOWN)
        lines.append(f"| {variant} | {('its own fit, ' + frozen + ' frozen at 0') if frozen else 'its own fit'} | {rates} | "
                     + " / ".join(f"{v:.1f}" for v in mean("filtered")) + " | "
                     + " / ".join(f"{v:.1f}" for v in mean("smoothed")) + " | "
                     + " / ".join(f"{v:.1f}" for v in mean("f1")) + " |")
    return lines + [""]


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS / "backfill_diagnosis.md")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    rows = run(args.seeds)
    lines = report(rows, args.seeds, (time.perf_counter() - start) / 60)
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
