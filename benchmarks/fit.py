"""Fitting time for one season of about 4 000 cells, side by side: Adam and L-BFGS, both
objectives, in one run; L-BFGS followed by one Newton step (``beefilter.newton``, what the
fitting experiments run); and that again with the standard errors (``beefilter.uncertainty``),
whose extra time is the difference between the last two rows.

Workload: one simulated season of the fitting experiment's colony
(``experiments.fitting.TRUTH_CONFIG``) on a comb side that is brood nest throughout, so that
nearly every cell enters the map (~3 700 cells; the default side maps ~2 700), annotated on
30% of its cells as §5.4 describes.  Each fit is timed end to end as a user runs it
(``beefilter.fit.fit``: sequence layout, compilation, the optimiser loop with early stopping,
the validation metrics before and after).  The bar: under two minutes.

    python benchmarks/fit.py
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT.parent))
from common import machine  # noqa: E402

from beefilter.fit import FitConfig, fit  # noqa: E402
from experiments.fitting import TRUTH_CONFIG, annotated  # noqa: E402
from experiments.fitting_diagnosis import ALL_NEST  # noqa: E402

LBFGS = dict(optimizer="lbfgs", steps=100, patience=15)
RUNS = {"Adam (300 steps, patience 40)": dict(steps=300, patience=40),
        "L-BFGS (100 steps, patience 15)": LBFGS,
        "L-BFGS + 1 Newton step": dict(LBFGS, newton_steps=1),
        "L-BFGS + Newton + standard errors": dict(LBFGS, newton_steps=1, standard_errors=True)}


def main() -> None:
    season, _, labels, _ = annotated(0, 0.3, dataclasses.replace(TRUTH_CONFIG, layout=ALL_NEST))
    obs = season.observations
    results = []
    for objective in ("supervised", "unsupervised"):
        for name, knobs in RUNS.items():
            t = time.perf_counter()
            res = fit([(obs, season.num_cells, labels)], FitConfig(objective=objective, **knobs), progress=False)
            seconds = time.perf_counter() - t
            results.append({"objective": objective, "optimizer": name, "seconds": seconds,
                            "steps_run": len(res.history), "best_step": res.best_step,
                            "newton_steps": len(res.polish.losses) - 1 if res.polish else 0,
                            "train_loss_after_newton": res.polish.losses[-1] if res.polish else None,
                            "val_loglik_after": res.after["loglik_per_obs"],
                            "val_cross_entropy_after": res.after.get("cross_entropy")})
    print(f"machine: {machine()}")
    print(f"season: {season.num_cells} cells, {len(obs)} observations, {int((labels >= 0).sum())} annotated")
    print(f"{'objective':<13} {'optimizer':<32} {'seconds':>8} {'steps':>6} {'best':>5} {'Newton':>6} {'val loglik':>11} {'val CE':>7}")
    for r in results:
        ce = r["val_cross_entropy_after"]
        print(f"{r['objective']:<13} {r['optimizer']:<32} {r['seconds']:>8.1f} {r['steps_run']:>6} {r['best_step']:>5} {r['newton_steps']:>6} "
              f"{r['val_loglik_after']:>11.4f} {ce if ce is None else round(ce, 4)!s:>7}")
    print(json.dumps({"benchmark": "fit", "machine": machine(), "cells": season.num_cells,
                      "observations": len(obs), "results": results}))


if __name__ == "__main__":
    main()
