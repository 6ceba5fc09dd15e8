"""Replay a simulated season with the default brood model and compare its daily totals and its
per-observation classes with the simulator's truth.

    python examples/replay_and_counts.py [--world field] [--days 25]
"""
from __future__ import annotations

import argparse

import numpy as np

from beefilter import daily_counts, replay
from beefilter.simulate import simulate_season
from beefilter.states import CLASS_NAMES
from beefilter.worlds import world_config


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="paper")
    ap.add_argument("--days", type=float, default=25.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    season, truth = simulate_season(world_config(args.world, days=args.days), seed=args.seed)
    # the command line's default model; replay() itself defaults to the paper's filter
    result = replay(season.observations, season.num_cells, filter="generative")
    counts, sd = daily_counts(result)  # (D, 4) each: Eq. 7 and Eq. 8
    predicted = result.posterior_class_prob.argmax(axis=1)
    accuracy = {name: float(np.mean(predicted[truth.obs_class == k] == k)) for k, name in enumerate(CLASS_NAMES)}
    last = min(len(counts), len(truth.daily_counts)) - 1
    print(f"{season.num_cells} cells, {len(season.observations)} observations, world {args.world}")
    print(f"{'class':<14}{'expected':>10}{'± sd':>8}{'true':>8}{'recall':>8}")
    for k, name in enumerate(CLASS_NAMES):
        print(f"{name:<14}{counts[last, k]:>10.1f}{sd[last, k]:>8.1f}{truth.daily_counts[last, k]:>8.0f}"
              f"{accuracy[name]:>8.3f}")
    return {"counts": counts, "sd": sd, "recall": accuracy}


if __name__ == "__main__":
    main()
