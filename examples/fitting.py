"""Fit the model's rates to a season: the unsupervised objective (the generative model's
likelihood of the observations, no labels), then replay with the fitted parameters.

    python examples/fitting.py [--days 25] [--steps 60]
"""
from __future__ import annotations

import argparse

from beefilter import replay
from beefilter.fit import FitConfig, fit
from beefilter.model import get_model
from beefilter.simulate import SeasonConfig, simulate_season


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=25.0)
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)
    season, truth = simulate_season(SeasonConfig(days=args.days), seed=0)
    start = get_model("generative").default_params()
    config = FitConfig(objective="unsupervised", optimizer="lbfgs", steps=args.steps, patience=10,
                       trainable=("egg_emergence", "open_detection", "nest_share"))
    result = fit([(season.observations, season.num_cells, None)], config, start, progress=False)
    for name in config.trainable:
        print(f"{name:<16} {getattr(start, name):.3f} -> {getattr(result.params, name):.3f}")
    # the held-out cells' log-likelihood per observation, under the generative model
    print(f"validation log-likelihood per row {result.before['loglik_per_obs']:.4f} -> "
          f"{result.after['loglik_per_obs']:.4f}")
    fitted = replay(season.observations, season.num_cells, result.params, filter="generative")
    return {"params": result.params, "before": result.before, "after": result.after, "replay": fitted}


if __name__ == "__main__":
    main()
