"""Where the filtered egg F1 is lost: egg rows whose laying the queen tracking saw, and the others.

    python -m experiments.egg_recall [--seeds 1] [--worlds paper literature ...]

A laying with an E row tells the filter the cell holds an egg from then on; a laying the robot did
not see is, for three days, an open cell like an empty one (B does not tell an egg from a larva or
an empty cell well: Table 6).  So the filtered egg recall splits in two: on the rows of eggs whose
laying gave an E row (``truth.layings["detected"]``) and on the rest.  For each world, the default
route (the generative filter at the season's own fit, premap first beliefs;
``experiments.robustness``) beside the paper's filter with §5.5.2's gates at the paper's
parameters: the share of egg rows whose laying was seen, egg recall on both kinds of row, egg
precision and F1.  Writes experiments/results/egg_recall.md.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from beefilter import Gates
from beefilter import states as S
from beefilter.cache import enable_compilation_cache
from beefilter.model import get_model
from beefilter.params import PAPER_GATES, atomic_write_text
from beefilter.premap import first_beliefs
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import latest_laying, simulate_season
from beefilter.smoother import run_smoother
from beefilter.worlds import WORLD_NAMES, world_config

from .metrics import per_class_metrics
from .robustness import self_fit

RESULTS = Path(__file__).resolve().parent / "results"
WAYS = ("default route", "paper filter, paper gates")


def laying_seen_rows(layings: dict, cell: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(M,)`` bool: whether the laying behind each row (the cell's latest laying at or before
    ``t``, ``simulate.latest_laying``) gave an E row.  ``cell``, ``t``: ``(M,)``; rows with no
    laying before them are False."""
    j, ok = latest_laying(layings, np.asarray(cell), np.asarray(t))
    return ok & np.asarray(layings["detected"], bool)[j]


def egg_scores(true_class: np.ndarray, prob: np.ndarray, seen: np.ndarray) -> dict[str, float]:
    """Egg recall on the rows of seen and of unseen layings, egg precision and F1 (%).
    ``true_class``: ``(M,)``; ``prob``: ``(M, 4)``; ``seen``: ``(M,)`` bool."""
    pred_egg = np.argmax(prob, axis=1) == S.EGG
    egg = true_class == S.EGG
    whole = per_class_metrics(true_class, prob)
    return {"seen_share": float(seen[egg].mean()) * 100,
            "recall_seen": float(pred_egg[egg & seen].mean()) * 100,
            "recall_unseen": float(pred_egg[egg & ~seen].mean()) * 100,
            "precision": float(whole["precision"][S.EGG]) * 100,
            "f1": float(whole["f1"][S.EGG]) * 100}


def run_world(world: str, seed: int) -> list[dict]:
    season, truth = simulate_season(world_config(world), seed=seed)
    obs, n = season.observations, season.num_cells
    days = default_days(obs.t)
    seen = laying_seen_rows(truth.layings, np.asarray(obs.cell), np.asarray(obs.t))
    params = self_fit(obs, n, get_model("generative").default_params())
    generative = run_smoother(plan_replay(obs, n, days, Gates()), params, Gates(), "generative",
                              first_beliefs(obs, n, params, "generative"))
    paper = run_smoother(plan_replay(obs, n, days, PAPER_GATES), get_model("paper").default_params(),
                         PAPER_GATES, "paper", None)
    return [{"world": world, "seed": seed, "way": way,
             **egg_scores(truth.obs_class, np.asarray(sm.filtered.posterior_class_prob), seen)}
            for way, sm in zip(WAYS, (generative, paper))]


def report(rows: list[dict], worlds: list[str], seeds: int, minutes: float) -> list[str]:
    lines = ["# Filtered egg recall on the rows of seen and unseen layings", "",
             f"Command: `python -m experiments.egg_recall --seeds {seeds}`; {time.strftime('%Y-%m-%d')}, "
             f"{platform.machine()}, {minutes:.1f} minutes. Means over seeds 0-{seeds - 1}; %.", "",
             "| world | way | egg rows of seen layings | egg recall, seen layings | egg recall, unseen | egg precision "
             "| egg F1 |", "|---|---|---|---|---|---|---|"]
    for world in worlds:
        for way in WAYS:
            group = [r for r in rows if r["world"] == world and r["way"] == way]
            m = {k: np.mean([r[k] for r in group]) for k in ("seen_share", "recall_seen", "recall_unseen", "precision", "f1")}
            lines.append(f"| {world} | {way} | {m['seen_share']:.1f} | {m['recall_seen']:.1f} | {m['recall_unseen']:.1f} | "
                         f"{m['precision']:.1f} | {m['f1']:.1f} |")
    return lines + [""]


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--worlds", nargs="+", default=[w for w in WORLD_NAMES if w != "correlated"],
                        choices=WORLD_NAMES, metavar="WORLD")
    parser.add_argument("--out", type=Path, default=RESULTS / "egg_recall.md")
    args = parser.parse_args(argv)
    start, rows = time.perf_counter(), []
    for world in args.worlds:
        for seed in range(args.seeds):
            rows += run_world(world, seed)
            print(f"{world} seed {seed} done", flush=True)
    lines = report(rows, args.worlds, args.seeds, (time.perf_counter() - start) / 60)
    atomic_write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
