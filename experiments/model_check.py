"""``beefilter check`` in every simulated world (``beefilter.worlds``): which statistics each
world's departures make misfit, with one set of parameters for all.

The parameters are the model being checked: by default the generative model's, or a file (``--params``,
e.g. a fit of the paper world: ``beefilter fit S.h5 --objective unsupervised --train b_noise
c_noise -o P.json``).  A statistic the `paper` world already flags is the model's misfit of the
paper world; one flagged only elsewhere is that world's departure.

    python -m experiments.model_check [--params P.json] [--seeds 2] [--worlds paper field ...]

Writes experiments/results/model_check.md; its last output line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tqdm import tqdm

from beefilter.check import STATISTICS, check_season
from beefilter.model import get_model
from beefilter.params import ModelParams, atomic_write_text, load_params
from beefilter.simulate import simulate_season
from beefilter.worlds import WORLD_NAMES, world_config

from .provenance import host

RESULTS = Path(__file__).resolve().parent / "results"


def check_world(world: str, seed: int, params: ModelParams, draws: int = 20) -> dict:
    """The check of one simulated season: per statistic, the season's value, the model's mean
    and whether it misfits."""
    season, _ = simulate_season(world_config(world), seed=seed)
    rows = check_season(season.observations, season.num_cells, params, draws=draws, seed=seed)
    return {"world": world, "seed": seed,
            "statistics": {r.statistic.name: {"season": r.season, "model_mean": r.model_mean, "misfit": r.flagged}
                           for r in rows}}


def table(results: list[dict], worlds: list[str]) -> list[str]:
    """Markdown: a row per statistic, a column per world; a cell holds season / model mean, in
    bold where it misfits (every seed's value where seeds disagree)."""
    lines = ["| statistic | " + " | ".join(worlds) + " |", "|---" * (len(worlds) + 1) + "|"]
    for stat in STATISTICS:
        cells = []
        for w in worlds:
            parts = []
            for r in (x for x in results if x["world"] == w):
                s = r["statistics"][stat.name]
                text = f"{s['season']:.3g} / {s['model_mean']:.3g}"
                parts.append(f"**{text}**" if s["misfit"] else text)
            cells.append("; ".join(parts))
        lines.append(f"| {stat.name} ({stat.unit}) | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", type=Path, help="parameter JSON (default: the generative model's defaults)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--worlds", nargs="+", default=list(WORLD_NAMES), choices=WORLD_NAMES)
    ap.add_argument("--out", type=Path, default=RESULTS / "model_check.md")
    args = ap.parse_args(argv)
    params = load_params(args.params) if args.params else get_model("generative").default_params()
    t0 = time.perf_counter()
    jobs = [(w, s) for w in args.worlds for s in range(args.seeds)]
    results = [check_world(w, s, params, args.draws) for w, s in tqdm(jobs, desc="world x seed")]
    wall = time.perf_counter() - t0
    machine = host()
    command = ("python -m experiments.model_check" + (f" --params {args.params}" if args.params else "")
               + f" --seeds {args.seeds}" + ("" if args.worlds == list(WORLD_NAMES) else " --worlds " + " ".join(args.worlds))
               + ("" if args.draws == ap.get_default("draws") else f" --draws {args.draws}")
               + ("" if args.out == ap.get_default("out") else f" --out {args.out}"))
    misfits = {w: sorted({n for r in results if r["world"] == w for n, s in r["statistics"].items() if s["misfit"]})
               for w in args.worlds}
    lines = [f"# Model check across simulated worlds ({args.seeds} seeds each)", "",
             f"Command: `{command}`; {time.strftime('%Y-%m-%d')}, {machine}, {wall / 60:.1f} min; "
             f"{args.draws} seasons drawn from the model per season.  Parameters: "
             + (f"`{args.params}`" if args.params else "the generative model's defaults") + ".", "",
             "Each cell: the season's value / the mean of the seasons drawn from the model, in bold where "
             "`beefilter check` calls it a misfit; one entry per seed.", ""] + table(results, args.worlds)
    lines += ["", "## Misfits per world (any seed)", "", "| world | misfit statistics |", "|---|---|"]
    lines += [f"| {w} | {', '.join(m) or 'none'} |" for w, m in misfits.items()]
    atomic_write_text(args.out, "\n".join(lines) + "\n")  # makes the folder, renames into place
    print("\n".join(lines))
    print(json.dumps({"experiment": "model_check", "seconds": wall, "misfits": misfits}))


if __name__ == "__main__":
    main()
