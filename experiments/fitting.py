"""Learning the brood model from data (issue: fitting), on simulated seasons whose true
parameters differ clearly from the paper's.

Truth: per-stage egg cannibalism 0.35 (paper 0.05), drone share 1:8 (paper 1:20), an
open-brood classifier with recall 0.65 (paper 0.776).  A training season is annotated on
30% of its cells as §5.4 describes; the parameters are fitted (supervised on those
annotations; unsupervised on all observations) and scored on a *different* season of the
same colony (another seed), annotated the same way: held-out cells.

    python -m experiments.fitting [--seeds 3]

Writes experiments/results/fitting.md.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from beefilter import ModelParams
from beefilter.annotate import annotate
from beefilter.comb import CombLayout
from beefilter.fit import FitConfig, evaluate, fit
from beefilter.sequences import build_sequences
from beefilter.simulate import SeasonConfig, simulate_season
from beefilter.states import CLASS_NAMES

RESULTS = Path(__file__).resolve().parent / "results"
TRUTH_CONFIG = SeasonConfig(egg_cannibalism=0.35, b_recall_egg=0.65, b_recall_larva=0.65,
                            layout=CombLayout(drone_share=1.0 / 9.0))
TRANSITION = ("egg_cannibalism", "larva_cannibalism", "capped_cannibalism", "egg_emergence", "worker_drone_ratio")


def annotated(seed: int, share: float = 0.3):
    season, truth = simulate_season(TRUTH_CONFIG, seed=seed)
    obs = season.observations
    rng = np.random.default_rng(seed)
    cells = rng.choice(season.num_cells, int(share * season.num_cells), replace=False)
    sighting = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
    ann, rows = annotate(obs, sighting, cells)
    labels = np.full(len(obs), -1, np.int8)
    labels[rows] = ann.label
    return season, truth, labels, cells


def true_transition(truth, cfg: SeasonConfig) -> dict[str, float]:
    """The simulated colony's transition parameters in the model's terms."""
    lay = truth.layings
    drones = lay["drone"].sum()
    other_days = truth.daily_counts[:, 0].sum()
    laid = np.sum((lay["t_lay"] >= truth.daily_t[0]) & (lay["t_lay"] < truth.daily_t[-1]))
    return {"egg_cannibalism": cfg.egg_cannibalism, "larva_cannibalism": cfg.larva_cannibalism,
            "capped_cannibalism": cfg.capped_cannibalism,
            "egg_emergence": float(laid / other_days),  # per-day chance that an "other" cell gets an egg
            "worker_drone_ratio": float((len(lay["drone"]) - drones) / max(drones, 1))}


def run_seed(seed: int, steps: int) -> dict:
    train_season, train_truth, train_labels, _ = annotated(2 * seed)
    test_season, _, test_labels, test_cells = annotated(2 * seed + 1)
    tobs, n = test_season.observations, test_season.num_cells
    test_seq = build_sequences(tobs, n, test_cells, test_labels)
    bits = max(1, int(test_seq.days.max()).bit_length())
    out = {"seed": seed, "truth": true_transition(train_truth, TRUTH_CONFIG),
           "default": evaluate(ModelParams(), test_seq, bits)}
    for objective in ("supervised", "unsupervised"):
        t = time.perf_counter()
        res = fit([(train_season.observations, train_season.num_cells, train_labels)],
                  FitConfig(objective=objective, steps=steps, patience=60), progress=False)
        out[objective] = {"seconds": time.perf_counter() - t, "best_step": res.best_step,
                          "params": res.params.to_dict(), "test": evaluate(res.params, test_seq, bits)}
    out["cells"] = train_season.num_cells
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    runs = [run_seed(s, args.steps) for s in tqdm(range(args.seeds), desc="seeds")]

    def ms(v):
        v = np.asarray(v, float)
        return f"{np.nanmean(v):.3f} ± {np.nanstd(v):.3f}"

    L = [f"# Fitting on simulated seasons ({args.seeds} train/test season pairs)", "",
         f"Command: `python -m experiments.fitting --seeds {args.seeds}`. Truth: egg cannibalism 0.35 per stage, "
         "drone share 1:8, open-brood recall 0.65; 30% of cells annotated (§5.4); scored on another season.", "",
         "## Transition parameters", "", "| parameter | paper default | truth | supervised fit | unsupervised fit |",
         "|---|---|---|---|---|"]
    d = ModelParams().to_dict()
    for k in TRANSITION:
        L.append(f"| {k} | {d[k]:.4g} | {ms([r['truth'][k] for r in runs])} | "
                 f"{ms([r['supervised']['params'][k] for r in runs])} | {ms([r['unsupervised']['params'][k] for r in runs])} |")
    L += ["", "## Held-out per-class F1 (annotated cells of the test season)", "",
          "| class | default | supervised fit | unsupervised fit |", "|---|---|---|---|"]
    for c, name in enumerate(CLASS_NAMES):
        L.append(f"| {name} | {ms([r['default']['f1'][c] for r in runs])} | {ms([r['supervised']['test']['f1'][c] for r in runs])} "
                 f"| {ms([r['unsupervised']['test']['f1'][c] for r in runs])} |")
    L += ["", f"Fit time per season (~{np.mean([r['cells'] for r in runs]):.0f} cells): supervised "
          f"{ms([r['supervised']['seconds'] for r in runs])} s, unsupervised {ms([r['unsupervised']['seconds'] for r in runs])} s.", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fitting.md").write_text("\n".join(L))
    print("\n".join(L))
    print(json.dumps({"experiment": "fitting", "runs": runs}, default=float))


if __name__ == "__main__":
    main()
