"""``beefilter fit``: season files to a parameter file, with the fit's standard errors."""
from __future__ import annotations

import math

from .choices import LIKELIHOOD_OBJECTIVES
from .cli import DEFAULT_BLOCK_MM


def fit_config(args, trainable: tuple[str, ...]):
    """The ``FitConfig`` of ``beefilter fit``'s arguments (with none, ``fit.season_fit_config``)."""
    from .fit import SEASON_MIN_GAIN, FitConfig

    # L-BFGS for the unsupervised objective unless told otherwise: a dozen smooth parameters,
    # where it reached a better likelihood in under half Adam's time (benchmarks/fit.py)
    optimizer = args.optimizer or ("lbfgs" if args.objective in LIKELIHOOD_OBJECTIVES else "adam")
    if args.min_gain is not None and not args.min_gain >= 0:
        raise ValueError(f"--min-gain {args.min_gain:g}: expected a gain >= 0")
    min_gain = args.min_gain if args.min_gain is not None else (
        SEASON_MIN_GAIN if args.objective in LIKELIHOOD_OBJECTIVES else FitConfig.min_gain)
    return FitConfig(objective=args.objective, trainable=trainable, steps=args.steps, patience=args.patience,
                     min_gain=min_gain, learning_rate=args.learning_rate,
                     optimizer="lbfgs" if optimizer == "lbfgs" else None,
                     val_fraction=args.val_fraction, class_weighted=args.class_weighted, seed=args.seed,
                     newton_steps=args.newton_steps, standard_errors=args.standard_errors,
                     **({} if args.down_time_gap is None else {"down_time_gap": args.down_time_gap}))


def fit_files(args) -> None:
    """``beefilter fit``: fit the parameters on the season files of ``args`` and write them (``args.output``)."""
    from .constrain import DEFAULT_TRAINABLE
    from .fit import fit, fit_summary, season_labels
    from .generative import pooled_emergence
    from .model import get_model
    from .params import ModelParams, PARAM_NAMES, load_params, save_params
    from .season import read_season
    from .states import CLASS_NAMES

    # the unsupervised objective is the generative model's likelihood: start from its defaults
    default = get_model("generative").default_params() if args.objective in LIKELIHOOD_OBJECTIVES else ModelParams()
    init = load_params(args.params) if args.params else default
    frozen, extra = set(args.freeze or []), list(args.train or [])
    for flag, names in (("--freeze", frozen), ("--train", extra)):
        unknown = sorted(set(names) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(f"{flag}: unknown parameter(s) {', '.join(unknown)}")
    both = sorted(frozen & set(extra))
    if both:
        raise ValueError(f"--train and --freeze both name {', '.join(both)}")
    trainable = tuple(n for n in DEFAULT_TRAINABLE if n not in frozen)
    trainable += tuple(n for n in dict.fromkeys(extra) if n not in trainable)
    if args.block_mm is not None and not (args.standard_errors and args.block_mm >= 0):
        raise ValueError("--block-mm needs the standard errors (not --no-standard-errors) and a block side >= 0")
    # cells 50 mm apart as independent by default: the queen lays in bouts, so neighbouring cells'
    # histories are not independent and every-cell errors are too small (experiments/README.md, recovery)
    block_mm = (DEFAULT_BLOCK_MM if args.block_mm is None else args.block_mm) if args.standard_errors else 0.0
    seasons, cell_xy = [], []
    for path in args.seasons:
        s = read_season(path)
        seasons.append((s.observations, s.num_cells, season_labels(s.observations, s.annotations)))
        cell_xy.append(s.xy)
    cfg = fit_config(args, trainable)
    res = fit(seasons, cfg, init, progress=not args.quiet)
    summary = {"seasons": [str(p) for p in args.seasons], **fit_summary(res, cfg)}
    if res.polish is not None:
        summary["newton_train_losses"] = list(res.polish.losses)
    if res.errors is not None:  # JSON has no NaN: an undetermined parameter's error is null
        summary["standard_errors"] = {k: (v if math.isfinite(v) else None) for k, v in res.errors.robust.items()}
    blocked = res.errors.blocked(cell_xy, block_mm) if res.errors is not None and block_mm > 0 else None
    if blocked is not None:
        summary["block_mm"] = block_mm
        summary["block_standard_errors"] = {k: (v if math.isfinite(v) else None) for k, v in blocked.items()}
    unsettled = at_edge = ()
    if res.errors is not None:  # where the fit stopped short of the minimum its errors assume
        unsettled, at_edge = res.errors.unsettled(blocked), res.errors.at_edge(blocked)
        summary["remaining_step"] = {k: (v if math.isfinite(v) else None) for k, v in res.errors.remaining.items()}
        summary["unsettled"] = list(unsettled)
        summary["at_edge"] = list(at_edge)
    likelihood = cfg.objective in LIKELIHOOD_OBJECTIVES
    if likelihood:  # the paper's filter has no storage cells
        summary["pooled_egg_emergence"] = pooled_emergence(res.params)
    # which filter the parameters are for: the supervised loss scores the paper's gated filter,
    # the unsupervised one the generative model (beefilter.objectives); replay --params reads it
    fitted_for = "generative" if likelihood else "paper"
    save_params(res.params, args.output, extra={"filter": fitted_for, "fit": summary})
    print(f"validation ({cfg.val_fraction:.0%} of cells), before -> after, best step {res.best_step}"
          + (f" and {len(res.polish.losses) - 1} Newton step(s)" if res.polish is not None else "") + ":")
    print(f"  log-likelihood per observation: {res.before['loglik_per_obs']:.4f} -> {res.after['loglik_per_obs']:.4f}")
    if "cross_entropy" in res.before:
        print(f"  cross-entropy at annotations:   {res.before['cross_entropy']:.4f} -> {res.after['cross_entropy']:.4f}")
        for k, name in enumerate(CLASS_NAMES):
            print(f"  F1 {name:<13} {res.before['f1'][k]:.3f} -> {res.after['f1'][k]:.3f}")
    if res.errors is not None:
        print(f"fitted parameters, robust standard error ({res.errors.num_sequences} training cells)"
              + (f", and on {block_mm:g} mm blocks" if blocked is not None else "") + ":")

        def shown(se):
            return f"{se:.2g}" if math.isfinite(se) else "undetermined"

        for k in res.errors.names:
            print(f"  {k:<22} {res.errors.estimate[k]:.4g} +- {shown(res.errors.robust[k])}"
                  + (f"  (blocks: +- {shown(blocked[k])})" if blocked is not None else "")
                  + (f"  {'at its edge' if k in at_edge else 'unsettled'}: {res.errors.remaining[k]:+.2g} to the "
                     "minimum" if k in unsettled else ""))
        settling = [k for k in unsettled if k not in at_edge]
        if settling:
            print(f"unsettled: the fit stopped more than one standard error short of the loss's minimum along "
                  f"{', '.join(settling)}; their intervals are not 95 % intervals (more --newton-steps settle most)")
        if at_edge:
            print(f"at its edge: the loss's minimum along {', '.join(at_edge)} lies at the edge of its range, which "
                  "a fitted rate approaches but never reaches; read the estimate as that edge, without an interval")
    if likelihood:
        print(f"these are the generative model's parameters (replay's default --filter generative).  Its "
              f"egg_emergence ({res.params.egg_emergence:.4g}) is the brood nest's; the paper's filter, which has "
              f"no storage cells, would read the pooled {summary['pooled_egg_emergence']:.4g}")
    print(f"wrote {args.output}")
