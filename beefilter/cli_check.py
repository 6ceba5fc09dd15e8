"""``beefilter check``: the model check of ``beefilter.check`` on a season and its beliefs file."""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from .cli import add_down_time_gap

EXIT_MISFIT = 1  # only with --strict


def check_files(season_path: Path, beliefs_path: Path, params_path: Path | None = None, draws: int = 20,
                seed: int = 0, tolerance: float = 0.05, quiet: bool = False, down_time_gap: float | None = None):
    """Check ``season_path`` against seasons drawn from the model with the beliefs file's
    parameters (or ``params_path``'s) and down-time gap (or ``down_time_gap``); return the
    ``check.CheckRow`` list."""
    from tqdm import tqdm

    from .check import check_season
    from .params import load_params, params_from_dict
    from .season import read_beliefs, read_season

    season = read_season(season_path)
    beliefs = read_beliefs(beliefs_path)
    if beliefs.final_state.shape[0] != season.num_cells:
        raise ValueError(f"{beliefs_path}: /final/state has {beliefs.final_state.shape[0]} cells but "
                         f"{season_path} has {season.num_cells}")
    params = (load_params(params_path) if params_path is not None
              else params_from_dict(beliefs.parameters, f"{beliefs_path}: attribute 'parameters'"))
    gap = beliefs.down_time_gap if down_time_gap is None else down_time_gap
    with tqdm(total=draws, desc="check", unit="season", disable=quiet) as bar:
        return check_season(season.observations, season.num_cells, params, draws, seed, tolerance,
                            progress=bar.update, down_time_gap=gap)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None  # JSON has no NaN


def _cmd_check(args) -> int:
    from .check import format_check
    from .params import atomic_write_text

    rows = check_files(Path(args.season), Path(args.beliefs), args.params, args.draws, args.seed,
                       args.tolerance, args.quiet, args.down_time_gap)
    print(format_check(rows))
    if args.output:
        doc = {"season": str(args.season), "beliefs": str(args.beliefs), "draws": args.draws, "seed": args.seed,
               "tolerance": args.tolerance,
               "statistics": [{"name": r.statistic.name, "about": r.statistic.about, "unit": r.statistic.unit,
                               "season": _finite(r.season), "model_mean": _finite(r.model_mean),
                               "model_low": _finite(r.model_low), "model_high": _finite(r.model_high),
                               "misfit": r.flagged, "reading": r.reading} for r in rows]}
        atomic_write_text(Path(args.output), json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.output}")
    return EXIT_MISFIT if args.strict and any(r.flagged for r in rows) else 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``check`` to the ``beefilter`` command line."""
    c = sub.add_parser("check", help="model check: the season's statistics against seasons drawn from the model")
    c.add_argument("season", help="season file")
    c.add_argument("beliefs", help="beliefs file of that season (its parameters are the model checked)")
    c.add_argument("--params", type=Path, help="check these parameters instead of the beliefs file's")
    c.add_argument("--draws", type=int, default=20, help="seasons drawn from the model (default 20)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--tolerance", type=float, default=0.05,
                   help="relative difference below which a statistic is never a misfit (default 0.05)")
    c.add_argument("-o", "--output", help="also write the comparison as JSON")
    c.add_argument("--strict", action="store_true", help=f"exit {EXIT_MISFIT} when any statistic misfits")
    add_down_time_gap(c, "the one the beliefs file was replayed with")
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_check)
