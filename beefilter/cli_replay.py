"""``beefilter replay``: season files to beliefs files, filtered or smoothed, with their daily totals."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .misfit import BANDS, load_shares, reported_sd, way_of
from .params import season_fitted
from .untracked import UNTRACKED_GAP_DAYS

# below this many cells with rows the default route replays at the given parameters: the fit
# stops on the 30 % of cells it holds out, and fewer than 60 cells would judge its 21 rates
MIN_FIT_CELLS = 200


def replay_files(seasons: list[Path], outputs: list[Path], params_path: Path | None,
                 include_unobserved: bool = True, quiet: bool = False, smooth: bool = False,
                 timelines: list[Path] | None = None, filter: str | None = None,
                 fill: str = "model", rate_sets: int = 0, first: str | None = None,
                 compression: str = "none", fit: bool | None = False, down_time_gap: float | None = None,
                 band: str = "misfit") -> None:
    """Replay several season files, each to its own beliefs file, with one compiled shape.

    With ``smooth`` the beliefs files also get ``/smoothed`` (class probabilities given the
    whole season) and ``/timeline`` (Viterbi brood episodes); ``timelines`` writes the latter
    as CSV tables too.  ``filter``: a model name of ``beefilter.model`` (``replay.replay``;
    default ``model.DEFAULT_MODEL``); the smoother and the Viterbi path run every model.
    ``fill``: what the daily totals count for a cell not yet observed: ``"model"``, the model's
    own belief (``premap.model_fill``), or a name of ``replay.UNOBSERVED_FILLS``.  ``rate_sets``
    > 0 also writes the totals' sd with the rates' uncertainty (``bands.season_rate_bands``
    over that many parameter sets) as ``counts_std_rates``.  ``first``: a newly mapped cell's
    belief, ``"model"`` (``BroodModel.first``) or ``"premap"`` (``premap.first_beliefs``: from the
    scans that imaged it before without a detection; ``premap.resolve_first``); None: ``"premap"``
    at a season's unsupervised fit (``fit``, or ``params_path`` of one), else ``"model"``.  ``compression``:
    of the class probabilities in the beliefs files (``season.COMPRESSIONS``).  ``fit``: replay
    each season at the generative model's parameters fitted to that season first
    (``fitted_to_season``; from ``params_path`` where given), its rate bands over the fit's own
    block standard errors; None, ``beefilter replay``'s default: the same for each season with at
    least ``MIN_FIT_CELLS`` cells with rows where the model is the generative one and no
    ``params_path`` is given, the others replayed at the parameters (said on stderr).
    ``down_time_gap``: a gap longer than this (days) between consecutive rows of a season is a
    robot down-time (``beefilter.untracked``; None: the default, ``inf``: none).
    ``band``: ``"misfit"`` writes the totals' sd with the model's misfit (``beefilter.misfit``, the
    shares calibrated for this filter at default or fitted parameters) as ``counts_std``, Eq. 8's
    alone as ``counts_std_eq8``; ``"eq8"`` Eq. 8's alone as both."""
    from . import native
    from .model import DEFAULT_MODEL, get_model
    from .params import load_params
    from .premap import resolve_fill, resolve_first
    from .replay import expected_totals, replay, run_plan
    from .schedule import belief_rows, default_chunk_size, default_days, plan_replay
    from .season import read_season, write_beliefs
    from .untracked import untracked_windows

    filter = filter or DEFAULT_MODEL
    gap = UNTRACKED_GAP_DAYS if down_time_gap is None else float(down_time_gap)

    if fit and get_model(filter).name != "generative":
        raise ValueError(f"--fit fits the generative model (the unsupervised objective), not --filter {filter}")
    params = load_params(params_path) if params_path else get_model(filter).default_params()
    ranges = None
    if rate_sets > 0 and params_path:  # a fit's own standard errors, where it recorded them
        from .bands import fit_ranges, ranges_in_file

        ranges = fit_ranges(params, ranges_in_file(params_path) or {}) or None  # none: RATE_RANGES
    loaded = [read_season(p) for p in seasons]  # validate everything before any work
    if not quiet:
        _report_down_times(loaded, seasons, params, filter, gap)
    fits = [_fits_season(s, p, fit, get_model(filter).name, params_path, quiet) for s, p in zip(loaded, seasons)]
    # per season: (parameters, band ranges, fit summary), the first belief and the misfit shares
    settings = [fitted_to_season(s, params, rate_sets > 0, quiet, gap) if own else (params, ranges, None)
                for s, own in zip(loaded, fits)]
    fitted = [own or (params_path is not None and season_fitted(params_path)) for own in fits]
    firsts = [first or ("premap" if f else "model") for f in fitted]
    shares_of = {f: _misfit_shares(band, filter, f, quiet, fill == "model" and include_unobserved)
                 for f in sorted(set(fitted))}
    all_shares = [shares_of[f] for f in fitted]
    segments = 8
    bar = tqdm(total=len(loaded) * segments, desc="replay", unit="piece", disable=quiet)
    if not smooth and native.available():  # the compiled replay: no plans, no compiled shapes
        for season, path, out, (params, ranges, fitted), first, shares in zip(
                loaded, seasons, outputs, settings, firsts, all_shares):
            starts = resolve_first(first, season.observations, season.num_cells, params, filter)
            result = replay(season.observations, season.num_cells, params, filter=filter, segments=segments,
                            progress=lambda f: bar.update(1), first=starts, down_time_gap=gap)
            counts, std, eq8, rates = _filtered_totals(season, result, params, filter, include_unobserved, fill,
                                                       rate_sets, ranges, quiet, first, gap, shares)
            write_beliefs(out, result, counts, std, params.to_dict(), season_path=str(path), filter=filter,
                          counts_std_rates=rates, first_belief=first, compression=compression, fit=fitted,
                          down_time_gap=gap, counts_std_eq8=eq8, misfit=shares and shares.to_dict())
        bar.close()
        return
    max_cells = max(s.num_cells for s in loaded)
    chunk = default_chunk_size(max_cells)
    plans = [plan_replay(s.observations, s.num_cells, default_days(s.observations.t), chunk_size=chunk,
                         windows=untracked_windows(s.observations.t, gap)) for s in loaded]
    num_chunks = max(p.chunks.cell.shape[0] for p in plans)
    num_chunks = -(-num_chunks // segments) * segments
    rows = belief_rows(max_cells)
    from .replay import pad_plan

    for i, (season, plan, path, out) in enumerate(zip(loaded, plans, seasons, outputs)):
        (params, ranges, fitted), first, shares = settings[i], firsts[i], all_shares[i]
        plan = pad_plan(plan, num_chunks)
        days = default_days(season.observations.t)
        smoothed = table = None
        starts = resolve_first(first, season.observations, season.num_cells, params, filter)
        if smooth:
            from .smoother import run_smoother
            from .viterbi import timeline, viterbi

            sm = run_smoother(plan, params, filter=filter, first=starts)
            result = sm.filtered
            bar.update(segments // 2)
            table = timeline(viterbi(plan, params, slot_gates=sm.slot_gates, filter=filter, first=starts))
            s_fill = resolve_fill(fill, season.observations, days, result.daily_observed, params, filter,
                                  smoothed=True)
            s_counts, s_eq8 = expected_totals(sm.smoothed_daily_class_prob, result.daily_observed,
                                              include_unobserved, s_fill)
            s_std = reported_sd(shares, "smoothed", s_eq8, s_counts, days, _start(season))
            smoothed = {"class_prob": sm.smoothed_class_prob, "daily_class_prob": sm.smoothed_daily_class_prob,
                        "daily_counts": s_counts, "daily_counts_std": s_std, "daily_counts_std_eq8": s_eq8}
            s_rates = _rate_sd(season, params, filter, s_std, rate_sets, include_unobserved, fill, quiet, plan,
                               ranges, first, gap)
            if s_rates is not None:
                smoothed["daily_counts_std_rates"] = s_rates
            bar.update(segments - segments // 2)
        else:
            result = run_plan(plan, params, rows=rows, segments=segments, progress=lambda f: bar.update(1),
                              filter=filter, first=starts)
        result = dataclasses.replace(result, daily_t=days)
        counts, std, eq8, rates = _filtered_totals(season, result, params, filter, include_unobserved, fill,
                                                   rate_sets, ranges, quiet, first, gap, shares)
        write_beliefs(out, result, counts, std, params.to_dict(), season_path=str(path),
                      smoothed=smoothed, timeline=table, filter=filter, counts_std_rates=rates, first_belief=first,
                      compression=compression, fit=fitted, down_time_gap=gap, counts_std_eq8=eq8,
                      misfit=shares and shares.to_dict())
        if table is not None and timelines:
            write_timeline_csv(timelines[i], table)
    bar.close()


def _fits_season(season, path: Path, fit: bool | None, filter: str, params_path: Path | None,
                 quiet: bool) -> bool:
    """Whether ``season`` (read from ``path``) is replayed at its own fit: ``fit`` where given, else
    (the default route) where the model is the generative one, no parameter file is given and
    the season has at least ``MIN_FIT_CELLS`` cells with rows; each default decision said on stderr."""
    import sys

    if fit is not None:
        return fit
    if filter != "generative" or params_path is not None:
        return False
    cells = int(np.unique(season.observations.cell).size)
    if cells < MIN_FIT_CELLS:
        if not quiet:
            print(f"{path}: {cells} cells with rows, fewer than {MIN_FIT_CELLS} to fit the season's own rates "
                  "on: replayed at the default parameters (--fit to fit anyway)", file=sys.stderr)
        return False
    if not quiet:
        print(f"{path}: fitting the generative model to the season first, half a minute to a minute per 3 000 cells "
              "(--no-fit: replay at the default parameters)", file=sys.stderr)
    return True


def fitted_to_season(season, init, standard_errors: bool, quiet: bool = False, down_time_gap: float | None = None):
    """``(parameters, band ranges, summary)``: the generative model's parameters fitted to
    ``season`` itself from ``init``, as ``beefilter fit S.h5 -o P.json`` fits them
    (``fit.season_fit_config``); with ``standard_errors``, the ranges of ``--rate-bands`` from
    their block standard errors (``cli.DEFAULT_BLOCK_MM``; None without); and what the beliefs
    file records of the fit (its ``fit`` attribute, as a parameter file's ``fit``); ``down_time_gap``
    as ``replay_files``'s."""
    from .bands import fit_ranges
    from .cli import DEFAULT_BLOCK_MM
    from .fit import fit, fit_summary, season_fit_config, season_labels

    labels = season_labels(season.observations, season.annotations)
    config = season_fit_config(standard_errors=standard_errors)
    if down_time_gap is not None:
        config = dataclasses.replace(config, down_time_gap=down_time_gap)
    res = fit([(season.observations, season.num_cells, labels)], config, init, progress=not quiet)
    ranges = None
    if standard_errors and res.errors is not None:
        ranges = fit_ranges(res.params, res.errors.blocked([season.xy], DEFAULT_BLOCK_MM)) or None
    if not quiet:
        print(f"fitted to the season: best step {res.best_step}, validation log-likelihood per observation "
              f"{res.before['loglik_per_obs']:.4f} -> {res.after['loglik_per_obs']:.4f}")
    return res.params, ranges, fit_summary(res, config)


def _rate_sd(season, params, filter: str, own_sd, rate_sets: int, include_unobserved: bool, fill: str,
             quiet: bool, plan=None, ranges=None, first: str = "model", down_time_gap: float = UNTRACKED_GAP_DAYS):
    """The daily totals' sd with the rates' uncertainty (``bands.season_rate_bands``, over
    ``ranges`` or ``bands.RATE_RANGES``), filtered or, given ``plan``, smoothed; None when
    ``rate_sets`` is 0."""
    if rate_sets <= 0:
        return None
    from .bands import season_rate_bands

    what = "smoothed" if plan is not None else "filtered"
    with tqdm(total=rate_sets, desc=f"rate bands, {what}", unit="set", disable=quiet) as bar:
        return season_rate_bands(season.observations, season.num_cells, params, filter, own_sd, rate_sets,
                                 include_unobserved=include_unobserved, fill=fill, plan=plan,
                                 progress=bar.update, ranges=ranges, first=first, down_time_gap=down_time_gap)


def _filtered_totals(season, result, params, filter: str, include_unobserved: bool, fill: str,
                     rate_sets: int, ranges, quiet: bool, first: str = "model",
                     down_time_gap: float = UNTRACKED_GAP_DAYS, shares=None):
    """The filtered daily totals written to ``/daily``: counts, their sd with the model's misfit
    ``shares`` (``misfit.MisfitShares``; Eq. 8's alone where None), Eq. 8's sd (Eq. 7-8, cells
    not yet observed counted as ``fill``) and the sd with the rates' uncertainty besides (None
    without ``rate_sets``)."""
    from .premap import resolve_fill
    from .replay import daily_counts

    unseen = resolve_fill(fill, season.observations, result.daily_t, result.daily_observed, params, filter)
    counts, eq8 = daily_counts(result, include_unobserved, unseen)
    std = reported_sd(shares, "filtered", eq8, counts, result.daily_t, _start(season))
    return counts, std, eq8, _rate_sd(season, params, filter, std, rate_sets, include_unobserved, fill, quiet,
                                 ranges=ranges, first=first, down_time_gap=down_time_gap)


def _start(season) -> float:
    """The time of a season's first row (what the misfit's early days count from)."""
    t = season.observations.t
    return float(np.min(t)) if len(t) else 0.0


def _misfit_shares(band: str, filter: str, fitted: bool, quiet: bool, default_fill: bool = True):
    """The misfit shares of replaying with ``filter`` at default or ``fitted`` parameters for
    ``band`` ``"misfit"`` (None for ``"eq8"``, or where none were calibrated, said on stderr).
    They were calibrated with cells not yet observed counted as the model's belief; where
    ``default_fill`` is False the totals count them otherwise, which stderr says too."""
    import sys

    if band not in BANDS:
        raise ValueError(f"band {band!r}: expected one of {BANDS}")
    if band == "eq8":
        return None
    way = way_of(filter, fitted)
    shares = load_shares(way)
    if shares is None and not quiet:
        print(f"no misfit shares calibrated for the {filter} filter at "
              f"{'fitted' if fitted else 'default'} parameters: the bands are Eq. 8's alone", file=sys.stderr)
    if shares is not None and not default_fill and not quiet:
        print("the misfit shares were calibrated with cells not yet observed counted as the model's belief "
              "(--unobserved-fill model, the default); these totals count them otherwise, and may be further off",
              file=sys.stderr)
    return shares


def write_timeline_csv(path: Path, table: dict) -> None:
    """The Viterbi brood episodes as a CSV table (atomically)."""
    from .params import atomic_write_text
    from .viterbi import FATES, TIMELINE_FIELDS

    lines = [",".join(TIMELINE_FIELDS)]
    for row in zip(*(table[k] for k in TIMELINE_FIELDS)):
        cell, lay, cap, end, drone, fate = row
        lines.append(f"{cell},{lay:.3f},{'' if np.isnan(cap) else f'{cap:.3f}'},"
                     f"{'' if np.isnan(end) else f'{end:.3f}'},{int(drone)},{FATES[fate]}")
    atomic_write_text(Path(path), "\n".join(lines) + "\n")


def _report_down_times(loaded, paths, params, filter, gap: float) -> None:
    """Say on stderr which down-times of each season the model gives no day weight
    (``beefilter.untracked``): they are read from the rows, and a user should see them."""
    import sys

    from .model import get_model
    from .untracked import untracked_windows

    if get_model(filter).day_weight(params, np.float32) is None:
        return
    for season, path in zip(loaded, paths):
        windows = untracked_windows(season.observations.t, gap)
        if len(windows):
            print(f"{path}: {len(windows)} gap(s) of more than {gap:g} d between rows "
                  f"({float(np.sum(windows[:, 1] - windows[:, 0])):.2f} d in all) read as robot down-times: "
                  "their days carry no evidence of unseen layings (--down-time-gap to change)", file=sys.stderr)
