"""One season under many parameter sets at once (``replay_sweep``: ``vmap`` over the
parameters): how the expected egg total moves with the brood nest's laying rate.

    python examples/sweep.py [--rates 0.05 0.1 0.15 0.2 0.3]
"""
from __future__ import annotations

import argparse
import dataclasses

from beefilter import daily_counts
from beefilter.batch import replay_sweep
from beefilter.model import get_model
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import SeasonConfig, simulate_season
from beefilter.states import EGG


def main(argv: list[str] | None = None) -> list[float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[0.05, 0.1, 0.15, 0.2, 0.3])
    ap.add_argument("--days", type=float, default=25.0)
    args = ap.parse_args(argv)
    season, truth = simulate_season(SeasonConfig(days=args.days), seed=0)
    obs = season.observations
    plan = plan_replay(obs, season.num_cells, default_days(obs.t))
    base = get_model("generative").default_params()
    sets = [dataclasses.replace(base, egg_emergence=r) for r in args.rates]
    results = replay_sweep(plan, sets, filter="generative")
    eggs = [float(daily_counts(r)[0][:, EGG].mean()) for r in results]
    print(f"true mean egg total: {truth.daily_counts[:, EGG].mean():.1f}")
    for r, e in zip(args.rates, eggs):
        print(f"egg_emergence {r:<5}  mean expected egg total {e:8.1f}")
    return eggs


if __name__ == "__main__":
    main()
