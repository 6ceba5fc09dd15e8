"""Every evaluation of the paper on simulated seasons, side by side with the paper's numbers.

    python -m experiments.run_all [--seeds 5]

Per seed: simulate a season (default `SeasonConfig`), annotate it as §5.4 does (a capped
sighting = a C image of a truly capped, unoccluded cell), replay it, and run: the annotation
check, Table 9, the ablation with its permutation test (Fig. 12), the capping delay (§5.6.3),
capping forecasts (Fig. 13, the season's estimated egg-cannibalism rate fed back into the
model), the egg-cannibalism classification (Fig. 15), the comb totals against the truth
(Fig. 16) and the final map (Fig. 14), the laying rate and the brood-nest compactness.
Writes experiments/results/*.md and *.png, and prints the summary tables.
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

from beefilter import ModelParams, daily_counts, replay  # noqa: E402
from beefilter.report import CLASS_COLORS  # noqa: E402
from beefilter.schedule import default_days, plan_replay  # noqa: E402
from beefilter.simulate import SeasonConfig, simulate_season  # noqa: E402
from beefilter.states import CLASS_NAMES, class_probs  # noqa: E402

from beefilter import annotate as A  # noqa: E402
from . import cannibalism as K  # noqa: E402
from .comb_state import brood_compactness, laying_rate, totals_error  # noqa: E402
from .evaluation import ABLATIONS, ablation, capping_delay, daily_beliefs, forecast_capping, permutation_test  # noqa: E402
from .metrics import per_class_metrics  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def run_seed(seed: int, params: ModelParams) -> dict:
    cfg = SeasonConfig()
    season, truth = simulate_season(cfg, seed=seed)
    obs, n = season.observations, season.num_cells
    sighting = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
    ann, rows = A.annotate(obs, sighting)
    acc = A.label_accuracy(ann.label, truth.obs_class[rows])
    days = default_days(obs.t)
    plan = plan_replay(obs, n, days)
    result = replay(obs, n, params)
    keep = ann.label < 4
    table9 = per_class_metrics(ann.label[keep], result.posterior_class_prob[rows[keep]])
    abl = ablation(obs, n, rows, ann.label, params)
    perm = permutation_test(ann.label[keep], abl["EBC"]["pred"], abl["EB"]["pred"], num_perm=2000, seed=seed)
    starts = A.capped_sequence_starts(obs, sighting)
    delay = capping_delay(days, result.daily_class_prob, starts)
    events = K.classify_layings(obs, days, result.daily_class_prob, end_t=cfg.days)
    rate = K.cannibalism_rate(events["outcome"])
    fc_params = params.replace(egg_cannibalism=min(max(rate, 1e-3), 0.99))  # §5.6.4: rate fed back
    fc = forecast_capping(days, daily_beliefs(plan, fc_params), result.daily_observed, starts, fc_params)
    counts, _ = daily_counts(result)
    final_cls = np.asarray(class_probs(result.final_state)).argmax(1)
    true_final = truth.daily_counts[-1]
    from beefilter.simulate import class_at
    true_cls_final = class_at(truth.layings, np.arange(n), np.full(n, days[-1]))
    developed = events["outcome"] == K.DEVELOPED
    return {
        "seed": seed, "cells": n, "observations": len(obs), "annotation_accuracy": acc,
        "table9": {k: table9[k].tolist() for k in ("precision", "recall", "f1", "support")},
        "ablation_f1": {k: v["f1"].tolist() for k, v in abl.items()},
        "perm_delta_f1": perm["delta_f1"].tolist(), "perm_p": perm["p_value"].tolist(), "perm_n": perm["n"].tolist(),
        "capping_delay": {k: v for k, v in delay.items() if k != "diffs"}, "_delay_diffs": delay["diffs"],
        "_interval": (events["capping_t"][developed] - events["t"][developed]).tolist(),
        "forecast": {h: {k: v[k] for k in ("n", "hit_ratio", "mean_error")} for h, v in fc.items()},
        "forecast_errors": {h: v["errors"] for h, v in fc.items()},
        "layings_outcomes": np.bincount(events["outcome"], minlength=4).tolist(),
        "cannibalism_rate": rate, "true_cannibalism_rate": truth.egg_cannibalism_rate,
        "lay_to_cap_days": [float(np.mean(events["capping_t"][developed] - events["t"][developed])),
                            float(np.std(events["capping_t"][developed] - events["t"][developed]))],
        "totals_mae_last10": totals_error(counts, truth.daily_counts[: len(counts)], 10).tolist(),
        "final_est": np.bincount(final_cls, minlength=4).tolist(), "final_true": true_final.tolist(),
        "laying_rate_est": float(laying_rate(obs, days).mean()),
        "laying_rate_true": float(np.sum((truth.layings["t_lay"] >= 0)) / cfg.days),
        "compactness_est": brood_compactness(season.xy, final_cls),
        "compactness_true": brood_compactness(season.xy, true_cls_final),
        "_plot": (days, counts, truth.daily_counts, season.xy, final_cls) if seed == 0 else None,
    }


def _ms(v) -> str:
    v = np.asarray(v, float)
    return f"{np.nanmean(v):.3f} ± {np.nanstd(v):.3f}"


def tables(runs: list[dict]) -> str:
    L = [f"# The paper's evaluations on {len(runs)} simulated seasons (seeds 0-{len(runs) - 1})", "",
         "Command: `python -m experiments.run_all --seeds %d`. Mean ± sd over seeds." % len(runs), ""]
    L += ["## Annotation scheme (§5.4) vs the simulator's truth", "", "| label | agrees with truth | images per season |",
          "|---|---|---|"]
    for name in ("other", "egg", "larva", "capped_brood", "any_open_brood"):
        L.append(f"| {name} | {_ms([r['annotation_accuracy'][name] for r in runs])} | "
                 f"{np.mean([r['annotation_accuracy']['n_' + name] for r in runs]):.0f} |")
    paper9 = {"precision": [98.5, 72.9, 77.7, 100.0], "recall": [98.5, 68.8, 86.8, 99.1], "f1": [98.5, 70.8, 82.0, 99.5]}
    L += ["", "## Table 9: filtered classification at annotated observations (all sensors)", "",
          "| class | paper P / R / F1 | here P | here R | here F1 |", "|---|---|---|---|---|"]
    for k, name in enumerate(CLASS_NAMES):
        p = "/".join(f"{paper9[m][k] / 100:.3f}" for m in ("precision", "recall", "f1"))
        L.append(f"| {name} | {p} | " + " | ".join(_ms([r["table9"][m][k] for r in runs]) for m in ("precision", "recall", "f1")) + " |")
    L += ["", "## Fig. 12: sensor ablation, per-class F1", "", "| sensors | " + " | ".join(CLASS_NAMES) + " |",
          "|---|---|---|---|---|"]
    for a in ABLATIONS:
        L.append(f"| {a} | " + " | ".join(_ms([r["ablation_f1"][a][k] for r in runs]) for k in range(4)) + " |")
    paper_perm = {"other": (0.026, "<0.001"), "egg": (0.024, "0.194"), "larva": (0.341, "<0.001"), "capped_brood": (0.128, "<0.001")}
    L += ["", "Permutation test EBC vs EB (2 000 paired permutations per seed):", "",
          "| class | paper ΔF1 (p) | here ΔF1 | here p (max over seeds) | n per season |", "|---|---|---|---|---|"]
    for k, name in enumerate(CLASS_NAMES):
        d, p = paper_perm[name]
        L.append(f"| {name} | {d} ({p}) | {_ms([r['perm_delta_f1'][k] for r in runs])} | "
                 f"{max(r['perm_p'][k] for r in runs):.4f} | {np.mean([r['perm_n'][k] for r in runs]):.0f} |")
    cd = [r["capping_delay"] for r in runs]
    L += ["", "## §5.6.3: capping delay", "", "| | paper | here |", "|---|---|---|",
          f"| capping events detected within 3 days | 0.968 (61 of 63) | {_ms([c['detected_share'] for c in cd])} "
          f"(of {np.mean([c['sequences'] for c in cd]):.0f} per season) |",
          f"| mean difference estimated − observed (days) | 0.14 ± 0.78 | {_ms([c['mean_diff'] for c in cd])} "
          f"(sd within season {_ms([c['sd_diff'] for c in cd])}) |"]
    L += ["", "## Fig. 13: forecasting capping (egg-cannibalism rate fed back)", "",
          "| days ahead | hit ratio | mean error (days, rounded to zero) | sequences |", "|---|---|---|---|"]
    for h in range(9, -1, -1):
        L.append(f"| {h} | {_ms([r['forecast'][h]['hit_ratio'] for r in runs])} | "
                 f"{_ms([r['forecast'][h]['mean_error'] for r in runs])} | {np.mean([r['forecast'][h]['n'] for r in runs]):.0f} |")
    L.append("")
    L.append("Paper: hit ratio grows as capping approaches, almost 70% six days ahead and 96.8% at day 0; until one day "
             "before, predictions are on average a day early.")
    oc = np.array([r["layings_outcomes"] for r in runs])
    L += ["", "## Fig. 15 / §5.7.1: egg cannibalism", "", "| | paper | here |", "|---|---|---|",
          f"| egg-laying events classified | 2 136 | {oc.sum(1).mean():.0f} per side |"]
    for i, name in enumerate(K.OUTCOMES):
        paper = {"developed": "1 466", "cannibalised": "670", "false_positive": "75", "excluded": "—"}[name]
        L.append(f"| {name} | {paper} | {oc[:, i].mean():.0f} ± {oc[:, i].std():.0f} |")
    L += [f"| cannibalism rate | 0.314 | {_ms([r['cannibalism_rate'] for r in runs])} |",
          f"| simulator's true rate | — | {_ms([r['true_cannibalism_rate'] for r in runs])} |",
          f"| laying to capping (developed), days | 8.3 ± 1.0 | {_ms([r['lay_to_cap_days'][0] for r in runs])} "
          f"(sd within season {_ms([r['lay_to_cap_days'][1] for r in runs])}) |"]
    L += ["", "## Fig. 16 / Fig. 14: comb state", "", "| class | MAE of expected total vs truth, last 10 days | "
          "final map (most likely class) | true final count |", "|---|---|---|---|"]
    for k, name in enumerate(CLASS_NAMES):
        L.append(f"| {name} | {_ms([r['totals_mae_last10'][k] for r in runs])} | {_ms([r['final_est'][k] for r in runs])} | "
                 f"{_ms([r['final_true'][k] for r in runs])} |")
    L += ["", "## Beyond the paper", "", "| | estimated | truth |", "|---|---|---|",
          f"| egg-laying rate per day (integrated E events vs eggs laid) | {_ms([r['laying_rate_est'] for r in runs])} | "
          f"{_ms([r['laying_rate_true'] for r in runs])} |",
          f"| brood-nest compactness (share of brood neighbours of brood cells, final map) | "
          f"{_ms([r['compactness_est'] for r in runs])} | {_ms([r['compactness_true'] for r in runs])} |", ""]
    return "\n".join(L)


def figures(runs: list[dict]) -> None:
    x = np.arange(4)
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, a in enumerate(ABLATIONS):
        f = np.array([r["ablation_f1"][a] for r in runs])
        ax.bar(x + (i - 1.5) * 0.2, np.nanmean(f, 0), 0.2, yerr=np.nanstd(f, 0), label=a)
    ax.set_xticks(x, CLASS_NAMES)
    ax.set_ylabel("F1")
    ax.set_title("Sensor ablation (Fig. 12)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "ablation.png", dpi=110)
    plt.close(fig)
    hs = list(range(9, -1, -1))
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.bar([str(h) for h in hs], [np.mean([r["forecast"][h]["hit_ratio"] for r in runs]) for h in hs])
    a.set_xlabel("days ahead")
    a.set_ylabel("hit ratio (±3 days)")
    a.set_title("Forecasting capping (Fig. 13)")
    b.boxplot([np.concatenate([r["forecast_errors"][h] for r in runs]) for h in hs], tick_labels=[str(h) for h in hs])
    b.set_xlabel("days ahead")
    b.set_ylabel("error [days]")
    fig.tight_layout()
    fig.savefig(RESULTS / "forecast.png", dpi=110)
    plt.close(fig)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    oc = np.array([r["layings_outcomes"] for r in runs])
    a.bar(K.OUTCOMES, oc.mean(0), yerr=oc.std(0))
    a.set_title("Egg-laying events by outcome (Fig. 15), per season")
    b.hist(np.concatenate([r["_interval"] for r in runs]), bins=np.arange(6.5, 13.25, 0.25))
    b.set_xlabel("laying to estimated capping [days], developed eggs")
    fig.tight_layout()
    fig.savefig(RESULTS / "cannibalism.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(np.concatenate([r["_delay_diffs"] for r in runs]), bins=np.arange(-3, 3.25, 0.25))
    ax.set_xlabel("first estimated − first observed capping [days]")
    ax.set_title("Capping delay (§5.6.3)")
    fig.tight_layout()
    fig.savefig(RESULTS / "capping_delay.png", dpi=110)
    plt.close(fig)
    days, counts, true, xy, cls = runs[0]["_plot"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.5))
    for k, name in enumerate(CLASS_NAMES):
        a.plot(days, counts[:, k], color=CLASS_COLORS[k], label=name)
        a.plot(days, true[: len(days), k], color=CLASS_COLORS[k], ls=":")
        b.scatter(xy[cls == k, 0], xy[cls == k, 1], s=4, color=CLASS_COLORS[k], label=name)
    a.set_yscale("log")
    a.set_title("Expected totals (solid) vs truth (dotted), seed 0 (Fig. 16)")
    a.legend(fontsize=8)
    b.set_aspect("equal")
    b.set_title("Final map, seed 0 (Fig. 14)")
    fig.tight_layout()
    fig.savefig(RESULTS / "comb_state.png", dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    runs = [run_seed(s, ModelParams()) for s in tqdm(range(args.seeds), desc="seeds")]
    RESULTS.mkdir(exist_ok=True)
    text = tables(runs)
    (RESULTS / "paper_evaluations.md").write_text(text)
    figures(runs)
    print(text)
    print(json.dumps({"experiment": "run_all", "runs": [{k: v for k, v in r.items() if not k.startswith("_")}
                                                        for r in runs]}, default=float))


if __name__ == "__main__":
    main()
