"""Smoothed vs filtered beliefs on simulated seasons (issue: retrospective beliefs).

For each seed: simulate a season, filter and smooth it, take the Viterbi timeline, and
compare against the simulator's truth:

1. per-class F1 of filtered and smoothed class probabilities at every observation;
2. capping-day error of the Viterbi timeline (episode capping time minus true capping time,
   for true cappings inside the season matched to an episode of the same cell);
3. egg-cannibalism rate from the smoothed timelines and from the paper's §5.7.1 procedure
   on the filter's daily estimates, against the simulator's true rate.

    python -m experiments.smoothing [--seeds 5]

Writes experiments/results/smoothing.md and smoothing.png.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from beefilter import ModelParams  # noqa: E402
from beefilter.schedule import default_days, plan_replay  # noqa: E402
from beefilter.simulate import SeasonConfig, simulate_season  # noqa: E402
from beefilter.smoother import run_smoother  # noqa: E402
from beefilter.states import CLASS_NAMES  # noqa: E402
from beefilter.viterbi import timeline, viterbi  # noqa: E402

from .cannibalism import cannibalism_rate, classify_layings, timeline_cannibalism_rate  # noqa: E402
from .metrics import per_class_metrics  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def capping_errors(tl: dict, layings: dict, season_days: float, max_gap: float = 4.0) -> tuple[np.ndarray, int]:
    """Viterbi capping time minus true capping time for true cappings in ``[1, season_days]``.

    A true capping is matched to the episode of the same cell with the nearest capping time
    (within ``max_gap`` days); returns the errors of matched cappings and the number of true ones.
    """
    capped = (layings["t_capped"] < layings["t_end"]) & (layings["t_capped"] >= 1.0) & (
        layings["t_capped"] <= season_days)
    errors = []
    has_cap = ~np.isnan(tl["capping_t"])
    by_cell: dict[int, np.ndarray] = {}
    for c, t in zip(tl["cell"][has_cap], tl["capping_t"][has_cap]):
        by_cell.setdefault(int(c), []).append(t)
    for c, t in zip(layings["cell"][capped], layings["t_capped"][capped]):
        cand = np.asarray(by_cell.get(int(c), []))
        if cand.size:
            e = cand[np.argmin(np.abs(cand - t))] - t
            if abs(e) <= max_gap:
                errors.append(e)
    return np.asarray(errors), int(capped.sum())


def run_seed(seed: int, params: ModelParams) -> dict:
    cfg = SeasonConfig()
    season, truth = simulate_season(cfg, seed=seed)
    obs = season.observations
    plan = plan_replay(obs, season.num_cells, default_days(obs.t))
    sm = run_smoother(plan, params)
    tl = timeline(viterbi(plan, params))
    filt = per_class_metrics(truth.obs_class, sm.filtered.posterior_class_prob)
    smo = per_class_metrics(truth.obs_class, sm.smoothed_class_prob)
    errors, n_true = capping_errors(tl, truth.layings, cfg.days)
    days = default_days(obs.t)
    events = classify_layings(obs, days, sm.filtered.daily_class_prob, end_t=cfg.days)
    return {"seed": seed, "f1_filtered": filt["f1"].tolist(), "f1_smoothed": smo["f1"].tolist(),
            "capping_error": errors.tolist(), "cappings_true": n_true,
            "rate_true": truth.egg_cannibalism_rate, "rate_paper_filtered": cannibalism_rate(events["outcome"]),
            "rate_timeline_smoothed": timeline_cannibalism_rate(tl, 0.0, cfg.days - 13.0)}


def _ms(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"{np.nanmean(v):.3f} ± {np.nanstd(v):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    params = ModelParams()
    runs = [run_seed(s, params) for s in tqdm(range(args.seeds), desc="seeds")]
    f1f = np.array([r["f1_filtered"] for r in runs])
    f1s = np.array([r["f1_smoothed"] for r in runs])
    err = np.concatenate([r["capping_error"] for r in runs])
    matched = np.array([len(r["capping_error"]) / max(r["cappings_true"], 1) for r in runs])
    lines = [f"# Smoothed vs filtered beliefs ({args.seeds} simulated seasons, seeds 0-{args.seeds - 1})", "",
             "Command: `python -m experiments.smoothing --seeds %d`; mean ± sd over seeds." % args.seeds, "",
             "## Per-class F1 at every observation (truth: the simulator)", "",
             "| class | filtered | smoothed |", "|---|---|---|"]
    for k, name in enumerate(CLASS_NAMES):
        lines.append(f"| {name} | {_ms(f1f[:, k])} | {_ms(f1s[:, k])} |")
    lines += ["", "## Capping day of the Viterbi timeline vs the true capping", "",
              f"- true cappings matched to a timeline capping within 4 days: {_ms(matched)} (share per season)",
              f"- error (timeline − truth), days: mean {err.mean():.2f}, sd {err.std():.2f}, "
              f"|error| ≤ 1 day: {np.mean(np.abs(err) <= 1):.3f}, n = {err.size}", "",
              "## Egg-cannibalism rate", "",
              "| source | rate |", "|---|---|",
              f"| simulator truth (eggs laid in [0, T−13] never capped) | {_ms([r['rate_true'] for r in runs])} |",
              f"| §5.7.1 procedure on filtered daily estimates | {_ms([r['rate_paper_filtered'] for r in runs])} |",
              f"| smoothed (Viterbi) timelines, episodes laid in [0, T−13] | "
              f"{_ms([r['rate_timeline_smoothed'] for r in runs])} |", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "smoothing.md").write_text("\n".join(lines))
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(4)
    a.bar(x - 0.2, np.nanmean(f1f, 0), 0.4, yerr=np.nanstd(f1f, 0), label="filtered")
    a.bar(x + 0.2, np.nanmean(f1s, 0), 0.4, yerr=np.nanstd(f1s, 0), label="smoothed")
    a.set_xticks(x, CLASS_NAMES)
    a.set_ylabel("F1")
    a.set_ylim(0, 1)
    a.legend()
    a.set_title("Per-class F1 at observations")
    b.hist(err, bins=np.arange(-4, 4.25, 0.25))
    b.set_xlabel("timeline capping − true capping [days]")
    b.set_title("Viterbi capping-day error")
    fig.tight_layout()
    fig.savefig(RESULTS / "smoothing.png", dpi=110)
    print("\n".join(lines))
    print(json.dumps({"experiment": "smoothing", "runs": runs}))


if __name__ == "__main__":
    main()
