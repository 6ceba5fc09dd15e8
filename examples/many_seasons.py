"""Many seasons at once (``replay_seasons``): the season axis of one compiled program, sharded
over the available devices.  Each season here is a different world of ``beefilter.worlds``.

    python examples/many_seasons.py [--worlds paper literature crowded downtime]
"""
from __future__ import annotations

import argparse

from beefilter import daily_counts
from beefilter.batch import replay_seasons
from beefilter.schedule import default_days, plan_replay
from beefilter.simulate import simulate_season
from beefilter.states import CLASS_NAMES
from beefilter.worlds import world_config


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=["paper", "literature", "crowded", "downtime"])
    ap.add_argument("--days", type=float, default=25.0)
    args = ap.parse_args(argv)
    seasons = [simulate_season(world_config(w, days=args.days), seed=i) for i, w in enumerate(args.worlds)]
    # one chunk size for all, so that the seasons stack into one program
    plans = [plan_replay(s.observations, s.num_cells, default_days(s.observations.t), chunk_size=2048)
             for s, _ in seasons]
    results = replay_seasons(plans, filter="generative")
    out = {}
    print(f"{'world':<12}" + "".join(f"{n:>14}" for n in CLASS_NAMES) + "   (last day: expected / true)")
    for w, (_, truth), r in zip(args.worlds, seasons, results):
        counts = daily_counts(r)[0]
        last = min(len(counts), len(truth.daily_counts)) - 1
        out[w] = counts[last]
        print(f"{w:<12}" + "".join(f"{counts[last, k]:>8.0f} / {truth.daily_counts[last, k]:<4.0f}" for k in range(4)))
    return out


if __name__ == "__main__":
    main()
