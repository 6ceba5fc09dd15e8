"""Recovery of the rates across worlds: how often the fit's 95 % intervals hold the simulated truth.

For every world of ``beefilter.worlds`` and seed: the season is fitted as ``beefilter fit S.h5
-o P.json`` fits it by default (the unsupervised objective, L-BFGS, one
Newton step), and each rate's estimate ± 1.96 standard errors (robust, and the block sandwich
on 50 mm squares) is checked against the world's truth in the model's terms
(``experiments.fitting.true_transition`` for the brood's rates, ``true_process`` for how rows
arise).  Where a world departs from the chain, the truth is what the season's own brood did
(its share of eggs eaten, its laying rate per empty nest cell-day), which the chain can hold
only as well as its fixed stage lengths let it: the table shows the estimate beside it.

    python -m experiments.recovery [--seeds 1] [--worlds paper field ...] [--block-mm 50]

Writes experiments/results/recovery.md; its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter.cache import enable_compilation_cache
from beefilter.cli import DEFAULT_BLOCK_MM
from beefilter.model import get_model
from beefilter.params import atomic_write_text
from beefilter.simulate import simulate_season
from beefilter.worlds import WORLD_NAMES, world_config

from .fitting import true_process, true_transition
from .robustness import default_fit

RESULTS = Path(__file__).resolve().parent / "results"
# the rates whose truth the simulator states in the model's terms
RATES = ("egg_cannibalism", "larva_cannibalism", "capped_cannibalism", "egg_emergence", "worker_drone_ratio",
         "open_detection", "storage_detection", "nest_share", "laying_seen", "false_candidate_rate")


def run_season(world: str, seed: int, block_mm: float) -> dict:
    """One world's season fitted with standard errors; estimates, errors and truth per rate."""
    cfg = world_config(world)
    season, truth = simulate_season(cfg, seed=seed)
    obs, n = season.observations, season.num_cells
    t0 = time.perf_counter()
    res = default_fit(obs, n, get_model("generative").default_params(), standard_errors=True)
    blocked = res.errors.blocked([season.xy], block_mm)
    unsettled = res.errors.unsettled(blocked)
    true = {**true_transition(truth, cfg, season), **true_process(season, truth, cfg)}
    return {"world": world, "seed": seed, "seconds": time.perf_counter() - t0,
            "rates": {k: {"estimate": float(getattr(res.params, k)), "se": float(res.errors.robust[k]),
                          "se_blocks": float(blocked[k]), "truth": float(true[k]),
                          "remaining": float(res.errors.remaining[k]), "unsettled": k in unsettled}
                      for k in RATES}}


def _covered(r: dict, key: str) -> bool | None:
    """Whether estimate ± 1.96 ``key`` holds the truth; None where the error is undetermined."""
    se = r[key]
    return None if not math.isfinite(se) else abs(r["estimate"] - r["truth"]) <= 1.96 * se


def tables(runs: list[dict], worlds: list[str], block_mm: float) -> list[str]:
    """Per world and rate, estimate ± block SE against the truth; and the coverage per rate."""
    lines = ["| rate | " + " | ".join(worlds) + " |", "|---|" + "---|" * len(worlds)]
    for k in RATES:
        cells = []
        for w in worlds:
            sel = [r["rates"][k] for r in runs if r["world"] == w]
            marks = "".join({True: "", False: "*", None: "?"}[_covered(x, "se_blocks")]
                            + ("~" if x.get("unsettled") else "") for x in sel)
            est = np.mean([x["estimate"] for x in sel])
            se = np.mean([x["se_blocks"] for x in sel])
            cells.append(f"{est:.3g} ± {1.96 * se:.2g} ({np.mean([x['truth'] for x in sel]):.3g}){marks}")
        lines.append(f"| `{k}` | " + " | ".join(cells) + " |")
    lines += ["", f"| rate | robust SE: held / determined | {block_mm:g} mm blocks: held / determined | unsettled "
              "(blocks) | misses of the blocks' interval among the unsettled |", "|---|---|---|---|---|"]
    for k in RATES:
        out = []
        for key in ("se", "se_blocks"):
            marks = [_covered(r["rates"][k], key) for r in runs]
            held, known = sum(m is True for m in marks), sum(m is not None for m in marks)
            out.append(f"{held} / {known}")
        unsettled = [r["rates"][k] for r in runs if r["rates"][k].get("unsettled")]
        out.append(f"{len(unsettled)} / {len(runs)}")
        out.append(f"{sum(_covered(x, 'se_blocks') is False for x in unsettled)} / {len(unsettled)}")
        lines.append(f"| `{k}` | " + " | ".join(out) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--worlds", nargs="+", default=list(WORLD_NAMES), choices=WORLD_NAMES)
    ap.add_argument("--block-mm", type=float, default=DEFAULT_BLOCK_MM)
    ap.add_argument("--out", type=Path, default=RESULTS / "recovery.md")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    jobs = [(w, s) for w in args.worlds for s in range(args.seeds)]
    runs = [run_season(w, s, args.block_mm) for w, s in tqdm(jobs, desc="world x seed")]
    wall = time.perf_counter() - t0
    machine = f"{platform.machine()}, {len(__import__('os').sched_getaffinity(0))} cores"
    lines = [f"# Recovery of the rates across worlds ({args.seeds} seed(s) each)", "",
             f"Command: `python -m experiments.recovery --seeds {args.seeds}"
             + ("" if args.worlds == list(WORLD_NAMES) else " --worlds " + " ".join(args.worlds))
             + f" --block-mm {args.block_mm:g}`; {time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min. "
             "Each season fitted as `beefilter fit S.h5 -o P.json --block-mm "
             f"{args.block_mm:g}` fits it. Per world: the estimate ± 1.96 block standard errors (the truth in "
             "brackets; * where the interval misses it, ? where the error is undetermined, ~ where the fit stopped "
             "more than a block standard error short of its minimum along the rate, `ParameterErrors.unsettled`), "
             "means over seeds.",
             "", ] + tables(runs, args.worlds, args.block_mm)
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps({"experiment": "recovery", "seconds": wall, "runs": runs}))


if __name__ == "__main__":
    main()
