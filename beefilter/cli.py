"""The ``beefilter`` command line: simulate, replay, report, view, demo, params, fit, check, detect, map.

Exit codes: 0 success, 1 a misfit found by ``check --strict``, 2 bad input (the message names the file, dataset and row),
130 interrupted (no output file is left half-written: every write is atomic).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .misfit import BANDS
from .untracked import UNTRACKED_GAP_DAYS

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130
DEFAULT_BLOCK_MM = 50.0  # fit's block standard errors: about 9 cells of 5.4 mm across


def _positive_days(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number of days (inf for none)")
    return value


def add_down_time_gap(p: argparse.ArgumentParser, default: str) -> None:
    """``--down-time-gap DAYS``, for every command whose model reads the robot's down-times."""
    p.add_argument("--down-time-gap", type=_positive_days, default=None, metavar="DAYS",
                   help="a gap of more than DAYS between consecutive rows of a season is a robot down-time "
                        "(no scans, no queen tracking), whose days carry no evidence of unseen layings "
                        f"(beefilter.untracked; default {default}); inf: none.  Raise it for a robot "
                        "that pauses that long in normal operation")


def _cmd_params(args) -> int:
    from .choices import MODEL_DEFAULT_CHANGES
    from .params import ModelParams, load_params, save_params

    if args.check:
        p = load_params(args.check)
        print(f"{args.check}: valid; {sum(1 for _ in p.to_dict())} parameters")
        return EXIT_OK
    params = ModelParams().replace(**MODEL_DEFAULT_CHANGES[args.filter])  # the model's, without JAX
    source = "Janota et al., §4.4.1 and Tables 6-8"
    if params != ModelParams():
        source += f"; the {args.filter} model's own defaults where they differ (beefilter.model)"
    save_params(params, args.output, extra={"source": source, "filter": args.filter})
    print(f"wrote the default parameters of the {args.filter} filter to {args.output}")
    return EXIT_OK


def _cmd_simulate(args) -> int:
    from .annotate import annotate
    from .season import write_season
    from .simulate import simulate_season, write_truth
    from .worlds import world_config

    given = {"days": args.days, "full_scans": args.scans, "eggs_per_day": args.eggs_per_day}
    cfg = world_config(args.world, **{k: v for k, v in given.items() if v is not None})
    season, truth = simulate_season(cfg, seed=args.seed)
    season = dataclasses.replace(season, side=season.side * 0 + args.side)
    if args.annotate > 0:  # §5.4's scheme on a share of the cells, capped sightings from the truth
        obs = season.observations
        rng = np.random.default_rng(args.seed)
        cells = rng.choice(season.num_cells, int(round(args.annotate * season.num_cells)), replace=False)
        sighting = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
        season = dataclasses.replace(season, annotations=annotate(obs, sighting, cells)[0])
    write_season(args.output, season)
    truth_path = args.truth or Path(args.output).with_suffix(".truth.h5")
    write_truth(truth_path, truth)
    print(f"wrote {args.output} ({season.num_cells} cells, {len(season.observations)} observations) "
          f"and {truth_path}")
    return EXIT_OK


def _cmd_replay(args) -> int:
    seasons = [Path(p) for p in args.seasons]
    if args.output and len(args.output) == len(seasons):
        outputs = [Path(o) for o in args.output]
    elif args.out_dir:
        outputs = [Path(args.out_dir) / f"{p.stem}.beliefs.h5" for p in seasons]
    else:
        raise ValueError(f"give one -o per season ({len(seasons)}) or --out-dir")
    timelines = None
    if args.timeline:
        if len(args.timeline) != len(seasons):
            raise ValueError(f"give one --timeline per season ({len(seasons)})")
        timelines = [Path(p) for p in args.timeline]
    t0 = time.perf_counter()
    from .cli_replay import replay_files
    from .params import load_params, params_down_time_gap, params_filter

    filter, gap = args.filter, args.down_time_gap
    if args.params:  # the filter and down-time gap the parameter file was fitted with, where it says
        load_params(args.params)
        filter = params_filter(args.params) if filter is None else filter
        gap = params_down_time_gap(args.params) if gap is None else gap
    replay_files(seasons, outputs, args.params, not args.exclude_unobserved, args.quiet,
                 smooth=args.smooth or timelines is not None, timelines=timelines, filter=filter,
                 fill=args.unobserved_fill, rate_sets=args.rate_bands, first=args.first_belief,
                 compression=args.compression, fit=args.fit, down_time_gap=gap, band=args.band)
    for o in outputs:
        print(f"wrote {o}")
    print(f"replayed {len(seasons)} season(s) in {time.perf_counter() - t0:.1f} s")
    return EXIT_OK


def _cmd_fit(args) -> int:
    from .cli_fit import fit_files

    fit_files(args)
    return EXIT_OK


def report_files(beliefs_path: Path, season_path: Path | None, truth_path: Path | None, out_dir: Path) -> str:
    """Write totals.png, comb_map.png and summary.txt for a beliefs file; return the summary."""
    import h5py

    from .params import atomic_write_text
    from .report import plot_comb_map, plot_totals, summary_text
    from .season import read_beliefs_with_season

    beliefs, season, _ = read_beliefs_with_season(beliefs_path, season_path)
    truth_t = truth_counts = None
    if truth_path is not None and Path(truth_path).exists():
        with h5py.File(truth_path, "r") as f:
            truth_t, truth_counts = f["daily/t"][()], f["daily/counts"][()]
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_totals(beliefs, out_dir / "totals.png", truth_t, truth_counts)
    plot_comb_map(beliefs, season, out_dir / "comb_map.png")
    text = summary_text(beliefs, season)
    atomic_write_text(out_dir / "summary.txt", text)
    return text


def _cmd_report(args) -> int:
    text = report_files(Path(args.beliefs), args.season, args.truth, Path(args.out_dir))
    print(text, end="")
    print(f"figures and summary in {args.out_dir}/")
    return EXIT_OK


def _cmd_view(args) -> int:
    from .view import write_view

    stats = write_view(Path(args.out), Path(args.beliefs), args.season, args.truth,
                       tuple(args.region) if args.region else None)
    print(f"{args.out}: {stats['cells']} cells, {stats['days']} day boundaries, {stats['bytes'] / 1e6:.1f} MB; "
          f"open it in a browser (no network needed)")
    return EXIT_OK


DEMO_RATE_SETS = 8  # parameter sets of the demo's rate bands (beefilter.bands)


def _cmd_demo(args) -> int:
    from .cli_replay import replay_files
    from .season import write_season
    from .simulate import SeasonConfig, simulate_season, write_truth
    from .view import write_view

    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)

    steps = tqdm(total=3, desc="demo", unit="step")
    t0 = time.perf_counter()
    season, truth = simulate_season(SeasonConfig(), seed=args.seed)
    write_season(out / "season.h5", season)
    write_truth(out / "season.truth.h5", truth)
    steps.update(1)
    # the totals' bands with the rates' uncertainty: Eq. 8's alone miss the truth on most days
    # replay's default route: the season's own fit first, then the bands over its standard errors
    replay_files([out / "season.h5"], [out / "beliefs.h5"], None, quiet=True, rate_sets=DEMO_RATE_SETS, fit=None)
    steps.update(1)
    text = report_files(out / "beliefs.h5", out / "season.h5", out / "season.truth.h5", out)
    write_view(out / "view.html", out / "beliefs.h5", out / "season.h5", out / "season.truth.h5")
    steps.update(1)
    steps.close()
    print(text, end="")
    print(f"true egg-cannibalism rate of the simulated season: {truth.egg_cannibalism_rate:.3f}")
    print(f"done in {time.perf_counter() - t0:.1f} s: {out}/season.h5, beliefs.h5, totals.png, "
          f"comb_map.png, summary.txt, view.html")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    # names only (beefilter.choices): --help and argument errors import no JAX
    from .choices import DEFAULT_FROZEN, DEFAULT_MODEL, FIRST_BELIEFS, MODEL_NAMES, OBJECTIVES, WORLD_NAMES

    p = argparse.ArgumentParser(prog="beefilter", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a season: season file + ground-truth file")
    s.add_argument("-o", "--output", default="season.h5", help="season file to write (default season.h5)")
    s.add_argument("--truth", type=Path, help="truth file (default: OUTPUT with .truth.h5)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--world", default="paper", choices=WORLD_NAMES, metavar="NAME",
                   help="simulated world (docs/worlds.md): " + ", ".join(WORLD_NAMES) + " (default paper)")
    s.add_argument("--days", type=float, help="season length in days (default: the world's, 25, §3.4)")
    s.add_argument("--scans", type=int, help="full scans in the season (default: the world's, 73; 103 on side 1)")
    s.add_argument("--eggs-per-day", type=float, help="queen's laying rate on this side (default: the world's)")
    s.add_argument("--side", type=int, default=0, help="comb side recorded in /cells/side")
    s.add_argument("--annotate", type=float, default=0.0, metavar="SHARE",
                   help="annotate this share of the cells as §5.4 does (for 'beefilter fit')")
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("replay", help="replay season file(s) through the filter into beliefs file(s)")
    r.add_argument("seasons", nargs="+", help="season file(s)")
    r.add_argument("-o", "--output", action="append", help="beliefs file, once per season")
    r.add_argument("--out-dir", help="write DIR/<season>.beliefs.h5 for each season instead")
    r.add_argument("--params", type=Path, help="parameter JSON (see 'beefilter params')")
    r.add_argument("--filter", choices=MODEL_NAMES, default=None,
                   help=f"the brood model (beefilter.model; default: the one --params names as its filter, as "
                        f"'beefilter fit' and 'beefilter params' write it, else {DEFAULT_MODEL}, the best across the "
                        "simulated worlds): generative, the generative model's (every outcome, detection modelled, storage cells "
                        "beside the brood nest; what the unsupervised fit scores); paper, the paper's gated filter; or "
                        "long_run, the same with the chain's long-run first belief for a newly mapped cell")
    r.add_argument("--exclude-unobserved", action="store_true",
                   help="daily totals without cells not yet observed (default: counted, see --unobserved-fill)")
    r.add_argument("--unobserved-fill", choices=("model", "states", "classes"), default="model",
                   help="how the daily totals count a cell not yet observed: 'model' (default), the model's belief "
                        "of a cell imaged on every scan but not yet detected open (beefilter.premap: mostly capped "
                        "brood); 'states', uniform over the 43 states (§4.4.1); 'classes', 0.25 per class (§5.7.2)")
    r.add_argument("--first-belief", choices=FIRST_BELIEFS, default=None,
                   help="a newly mapped cell's belief at its first row: 'model' (the default at "
                        "parameters not fitted to the season), the model's own (BroodModel.first); 'premap' (the "
                        "default at the season's own fit, replay's default, or with --params from an unsupervised "
                        "'beefilter fit'), the model's belief of a cell imaged on every earlier scan without a "
                        "detection (beefilter.premap.first_beliefs: mapped late, it has most often just emerged from "
                        "capped brood), only as good as the model's rates: at the "
                        "season's own fit it cut the filtered totals' error in 7 of 8 simulated worlds, at the "
                        "paper's rates it raised the larva totals' where nectar is back-filled "
                        "(experiments/README.md, robustness)")
    r.add_argument("--rate-bands", type=int, default=0, metavar="K",
                   help="also write the daily totals' sd with the model's uncertainty about its rates: the season "
                        "replayed under K parameter sets over beefilter.bands.RATE_RANGES (e.g. 16; K times the "
                        "replay's time), as /daily/counts_std_rates (and /smoothed/daily_counts_std_rates)")
    r.add_argument("--band", choices=BANDS, default="misfit",
                   help="the daily totals' sd written as /daily/counts_std: 'misfit' (default), Eq. 8's with the "
                        "model's own misfit, an sd of a share of each total calibrated across the simulated worlds "
                        "for this filter at default or fitted parameters (beefilter.misfit; the truth inside ±2 sd "
                        "on most days of a world left out of the calibration, experiments/README.md; calibrated with "
                        "--unobserved-fill model); 'eq8', Eq. 8's alone, the paper's band (written as "
                        "/daily/counts_std_eq8 either way)")
    r.add_argument("--compression", choices=("none", "gzip", "lzf"), default="none",
                   help="of the class probabilities in the beliefs file: none (default; float32 beliefs "
                        "compress by 10-15 %% and gzip writes 25 times slower, beefilter.season.COMPRESSIONS), "
                        "gzip (with the shuffle filter) or lzf; per-day chunks when compressed")
    r.add_argument("--fit", action=argparse.BooleanOptionalAction, default=None,
                   help="first fit the generative model's parameters to each season itself, as 'beefilter fit S.h5 "
                        "-o P.json' does with no options (no labels needed; from --params where given), then replay "
                        "it at them, each newly mapped cell from --first-belief premap unless told otherwise; "
                        "--rate-bands then spans the fit's own block standard errors.  The default for the "
                        "generative filter without --params, for a season with at least 200 cells with rows: "
                        "F1 up in every class of every simulated world and the totals' error down in all but one "
                        "(experiments/README.md, robustness).  About a minute per season of 2 800 cells on 2 cores; "
                        "--no-fit replays at the default parameters (the paper's tables), as large batches may want")
    r.add_argument("--smooth", action="store_true",
                   help="also smooth (beliefs given the whole season) and write Viterbi brood timelines")
    add_down_time_gap(r, f"the one --params was fitted with, else {UNTRACKED_GAP_DAYS:g} d; recorded in the beliefs "
                         "file for 'beefilter check'")
    r.add_argument("--timeline", action="append", help="write the Viterbi timeline CSV (implies --smooth), once per season")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_replay)

    q = sub.add_parser("report", help="figures (totals, comb map) and a summary from a beliefs file")
    q.add_argument("beliefs")
    q.add_argument("--season", type=Path, help="season file (default: the one recorded in the beliefs file)")
    q.add_argument("--truth", type=Path, help="simulator truth file to overlay")
    q.add_argument("-o", "--out-dir", default="report")
    q.set_defaults(func=_cmd_report)

    v = sub.add_parser("view", help="one self-contained HTML page to scrub through the comb day by day")
    v.add_argument("beliefs")
    v.add_argument("--season", type=Path, help="season file (default: the one recorded in the beliefs file)")
    v.add_argument("--truth", type=Path, help="simulator truth file to show")
    v.add_argument("--region", type=float, nargs=4, metavar=("X0", "Y0", "X1", "Y1"),
                   help="only the cells whose centres lie in this rectangle (mm): smaller pages of large combs")
    v.add_argument("-o", "--out", default="view.html")
    v.set_defaults(func=_cmd_view)

    d = sub.add_parser("demo", help="simulate, replay, report and view into one folder")
    d.add_argument("-o", "--out-dir", default="demo")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_cmd_demo)

    f = sub.add_parser("fit", help="fit the model's parameters by gradient on season file(s)")
    f.add_argument("seasons", nargs="+", help="season file(s); the supervised and joint objectives need /annotations")
    f.add_argument("-o", "--output", required=True, help="parameter JSON to write (what --params reads)")
    f.add_argument("--objective", choices=OBJECTIVES, default="unsupervised",
                   help="unsupervised (default): the generative model's likelihood of the observations, for "
                        "replay's default filter, no labels needed; joint: the same likelihood with the "
                        "/annotations as a sensor that knows §5.4's labelling protocol (beefilter.labels); "
                        "supervised: the paper's filter's cross-entropy at the /annotations "
                        "(experiments/README.md, robustness and fitting)")
    f.add_argument("--params", type=Path, help="starting parameters (default: the generative model's, beefilter params; the paper's for --objective supervised)")
    f.add_argument("--freeze", nargs="*", help="parameters to keep fixed, of those fitted by default")
    f.add_argument("--train", nargs="*", help="parameters to fit beside the default ones (frozen by default: "
                   f"{', '.join(DEFAULT_FROZEN)})")
    f.add_argument("--steps", type=int, default=300)
    f.add_argument("--patience", type=int, default=40, help="early stopping on the validation loss")
    f.add_argument("--min-gain", type=float, metavar="NATS",
                   help="a step that lowers the validation loss per row by no more than this is no progress "
                        "for --patience (default 1e-5 for the likelihood objectives, whose Newton step crosses "
                        "the flat valleys the optimiser crawls along; 1e-6 for the supervised one)")
    f.add_argument("--optimizer", choices=("adam", "lbfgs"),
                   help="adam (configurable step size) or lbfgs (optax.lbfgs: far fewer steps on one season); "
                        "default lbfgs for the unsupervised objective, adam for the supervised one")
    f.add_argument("--learning-rate", type=float, default=0.05, help="Adam's step size")
    f.add_argument("--val-fraction", type=float, default=0.3, help="share of cells held out")
    f.add_argument("--class-weighted", action="store_true", help="weight labels by inverse frequency")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--newton-steps", type=int, default=1,
                   help="Newton steps on the training loss after the optimiser (0: none); the "
                        "unsupervised objective's flat valleys leave early stopping short of the optimum")
    f.add_argument("--standard-errors", action=argparse.BooleanOptionalAction, default=True,
                   help="report each fitted parameter's robust (sandwich) standard error, and record it in "
                        "the parameter file for replay --rate-bands (default)")
    f.add_argument("--block-mm", type=float, metavar="MM",
                   help=f"also the block sandwich's standard errors on square blocks of MM mm (default "
                        f"{DEFAULT_BLOCK_MM:g}; 0: none): cells in different blocks taken as independent, not "
                        "every cell; what replay --rate-bands reads first")
    add_down_time_gap(f, f"{UNTRACKED_GAP_DAYS:g} d")
    f.add_argument("-q", "--quiet", action="store_true")
    f.set_defaults(func=_cmd_fit)

    from detection.cli import add_commands

    from .cli_check import add_commands as add_check

    add_commands(sub)
    add_check(sub)

    a = sub.add_parser("params", help="write a filter's default parameters as JSON, or check a file")
    a.add_argument("-o", "--output", default="params.json")
    a.add_argument("--filter", choices=MODEL_NAMES, default=DEFAULT_MODEL,
                   help=f"whose defaults (default {DEFAULT_MODEL}): the paper's, but the generative model's "
                        "egg_emergence is the brood nest's rate")
    a.add_argument("--check", type=Path, help="validate this parameter file instead")
    a.set_defaults(func=_cmd_params)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .cache import enable_compilation_cache

    enable_compilation_cache()  # a second run compiles nothing the first one compiled
    try:
        return args.func(args)
    except ValueError as e:
        print(f"beefilter {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"beefilter {args.command}: interrupted; no partial output was written", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
