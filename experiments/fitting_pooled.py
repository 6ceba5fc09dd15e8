"""Bias or chance: the unsupervised fit on the fitting experiment's three training seasons at
once, with robust standard errors.

    python -m experiments.fitting_pooled [--train early_emergence]

One season holds a few dozen cannibalised larvae and a handful of cannibalised capped cells,
so a single season's estimate can miss by chance (``experiments.fitting``'s standard
errors).  Pooling seasons 0, 2 and 4 of ``experiments.fitting.TRUTH_CONFIG`` (the training
seasons of its three seeds) shrinks the standard errors by about sqrt(3); a miss that stays
many standard errors wide is a bias of the model on this world, not bad luck.  The cell
sandwich takes cells as independent, and the queen's bouts and the drone strip are not; the
block sandwich on 50 mm blocks (``ParameterErrors.blocked``) does not.  Writes
experiments/results/fitting_pooled.md (``fitting_pooled_<names>.md`` with ``--train``).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from beefilter.cache import enable_compilation_cache
from beefilter.constrain import DEFAULT_TRAINABLE
from beefilter.fit import FitConfig, fit
from beefilter.simulate import simulate_season

from .fitting import TRUTH_CONFIG, add_train_option, extra_trained, true_events, true_transition

BLOCK_MM = 50.0

RESULTS = Path(__file__).resolve().parent / "results"
SEEDS = (0, 2, 4)


def main() -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    ap = argparse.ArgumentParser()
    add_train_option(ap, "fit these beside the default parameters (results/fitting_pooled_<names>.md)")
    extra, rows, flags, suffix = extra_trained(ap.parse_args().train)
    seasons, truths, events, cell_xy = [], [], [], []
    for seed in SEEDS:
        season, truth = simulate_season(TRUTH_CONFIG, seed=seed)
        seasons.append((season.observations, season.num_cells, None))
        cell_xy.append(season.xy)
        truths.append(true_transition(truth, TRUTH_CONFIG, season))
        events.append(true_events(truth, TRUTH_CONFIG))
    t = time.perf_counter()
    res = fit(seasons, FitConfig(objective="unsupervised", optimizer="lbfgs", steps=100, patience=15,
                                 newton_steps=1, standard_errors=True, trainable=DEFAULT_TRAINABLE + extra),
              progress=False)
    seconds = time.perf_counter() - t
    e = res.errors
    blocked = e.blocked(cell_xy, BLOCK_MM)
    lines = ["# Unsupervised fit on three seasons at once", "",
             f"Command: `python -m experiments.fitting_pooled{flags}`; seasons {', '.join(map(str, SEEDS))} of the fitting "
             f"experiment's world, {sum(s[1] for s in seasons)} cells; {e.num_sequences} training cells; "
             f"L-BFGS best step {res.best_step}, then one Newton step (training loss "
             f"{res.polish.losses[0]:.7f} -> {res.polish.losses[-1]:.7f} per observation); "
             f"{seconds:.0f} s with the standard errors.", "",
             f"| parameter | truth (mean of the seasons) | fit | robust SE | error | error / SE | SE on {BLOCK_MM:g} mm "
             "blocks | error / block SE | events |",
             "|---|---|---|---|---|---|---|---|---|"]
    for k in rows:
        truth = float(np.mean([tr[k] for tr in truths]))
        fit_k, se = e.estimate[k], e.robust[k]
        lines.append(f"| {k} | {truth:.4g} | {fit_k:.4g} | {se:.2g} | {fit_k / truth - 1:+.0%} | "
                     f"{(fit_k - truth) / se:+.1f} | {blocked[k]:.2g} | {(fit_k - truth) / blocked[k]:+.1f} | "
                     f"{sum(ev[k] for ev in events)} |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"fitting_pooled{suffix}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
