"""Cost of smoothing (and of the Viterbi path) relative to filtering, side by side.

Workloads: a simulated season (the default `beefilter demo` season, ~2 800 cells) and the
synthetic 40 000-cell stream of `replay.py`.  Each pass is compiled first and timed best of 3
on the same plan; the ratio smoothing / filtering is the bar (at most 3x).

    python benchmarks/smoother.py
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import best_of, machine  # noqa: E402
from replay import stream  # noqa: E402

from beefilter import ModelParams  # noqa: E402
from beefilter.replay import run_plan  # noqa: E402
from beefilter.schedule import default_days, plan_replay  # noqa: E402
from beefilter.simulate import SeasonConfig, simulate_season  # noqa: E402
from beefilter.smoother import run_smoother  # noqa: E402
from beefilter.viterbi import viterbi  # noqa: E402


def main() -> None:
    params = ModelParams()
    season, _ = simulate_season(SeasonConfig(), seed=0)
    workloads = [("simulated season", season.observations, season.num_cells),
                 ("synthetic 40k cells", stream(40000), 40000)]
    rows = []
    for name, obs, n in workloads:
        plan = plan_replay(obs, n, default_days(obs.t))
        passes = {"filter": lambda: run_plan(plan, params), "smooth": lambda: run_smoother(plan, params),
                  "viterbi": lambda: viterbi(plan, params)}
        times = {}
        for key, fn in passes.items():
            fn()  # compile
            times[key] = best_of(fn, 3)
        rows.append({"workload": name, "cells": n, "observations": len(obs), **{f"{k}_s": v for k, v in times.items()},
                     "smooth_over_filter": times["smooth"] / times["filter"],
                     "viterbi_over_filter": times["viterbi"] / times["filter"]})
    print(f"machine: {machine()}")
    print(f"{'workload':<22} {'cells':>6} {'obs':>9} {'filter s':>9} {'smooth s':>9} {'viterbi s':>10} "
          f"{'smooth/filter':>13} {'viterbi/filter':>14}")
    for r in rows:
        print(f"{r['workload']:<22} {r['cells']:>6} {r['observations']:>9} {r['filter_s']:>9.2f} "
              f"{r['smooth_s']:>9.2f} {r['viterbi_s']:>10.2f} {r['smooth_over_filter']:>13.2f} "
              f"{r['viterbi_over_filter']:>14.2f}")
    print(json.dumps({"benchmark": "smoother", "machine": machine(), "results": rows}))


if __name__ == "__main__":
    main()
