"""Where the unsupervised fit departs from the truth on the simulator's seasons: the same fit
on simulated worlds with departures from the model removed.

    python -m experiments.fitting_diagnosis

Each row simulates one season (seed 0) of ``experiments.fitting.TRUTH_CONFIG`` with some
features switched off (or one fit with a model feature switched off or added, or of the nest cells
alone), fits the default trainable parameters with the unsupervised objective (L-BFGS,
early stopping, one Newton step), and prints the fitted transition and observation-process
parameters against the season's truth.  Writes experiments/results/fitting_diagnosis.md.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from beefilter import ModelParams, Observations
from beefilter.cache import enable_compilation_cache
from beefilter.comb import NEST, CombLayout
from beefilter.constrain import DEFAULT_TRAINABLE
from beefilter.fit import FitConfig, fit
from beefilter.generative import pooled_emergence
from beefilter.simulate import simulate_season

from .fitting import EXTRA_TRANSITION, TRANSITION, TRUTH_CONFIG, true_process, true_transition

RESULTS = Path(__file__).resolve().parent / "results"
NO_OCCLUSION = dict(occlusion_nest=0.0, occlusion_elsewhere=0.0, detection_recall=1.0)
CLEAN_E = dict(e_right_cell=1.0, dry_laying_share=0.0, e_false_candidate_ratio=0.0)
ALL_NEST = CombLayout(drone_share=1.0 / 9.0, nest_center=(0.5, 0.5), nest_axes=(3.0, 3.0), pollen_band=0.0,
                      honey_line=2.0)
NO_JITTER = {"duration_sd": 0.0}
WORLDS = {
    "the experiment's world": {},
    "the experiment's world, first belief the long-run distribution alone (new_cell_empty = 0)": {},
    "the experiment's world, one kind of cell (nest_share = 1: no storage cells)": {},
    "the experiment's world, its brood-nest cells alone (zones known)": {},
    "the experiment's world, early emergence fitted too (--train early_emergence)": {},
    "no stage-duration jitter": NO_JITTER,
    "no stage-duration jitter, early emergence fitted too": NO_JITTER,
    "no occlusion, detection recall 1": NO_OCCLUSION,
    "clean E (right cell, no dry layings, no false candidates)": CLEAN_E,
    "whole comb brood nest, clean E, no jitter": {"layout": ALL_NEST, **CLEAN_E, **NO_JITTER},
    "... and no cleaning delay before a cell is laid in again": {"layout": ALL_NEST, **CLEAN_E, **NO_JITTER,
                                                                 "cleaning_days": 0.0},
    # Nearly every laying seen: the day grid of nearly every brood starts at its laying.
    "whole comb brood nest, clean E, no jitter, queen tracked 95% of the time, E recall 1":
        {"layout": ALL_NEST, **CLEAN_E, **NO_JITTER, "tracked_share": 0.95, "e_recall": 1.0},
}
PROCESS = ("nest_share", "open_detection", "storage_detection", "laying_seen", "false_candidate_rate",
           "b_open_given_brood")
# Worlds fitted with something other than the default parameters and trainable set.
FIT_CHANGES = {"the experiment's world, first belief the long-run distribution alone (new_cell_empty = 0)":
               (ModelParams(new_cell_empty=0.0), tuple(n for n in DEFAULT_TRAINABLE if n != "new_cell_empty")),
               "the experiment's world, one kind of cell (nest_share = 1: no storage cells)":
               (ModelParams(nest_share=1.0),
                tuple(n for n in DEFAULT_TRAINABLE if n not in ("nest_share", "storage_detection"))),
               "the experiment's world, early emergence fitted too (--train early_emergence)":
               (ModelParams(), DEFAULT_TRAINABLE + ("early_emergence",)),
               "no stage-duration jitter, early emergence fitted too":
               (ModelParams(), DEFAULT_TRAINABLE + ("early_emergence",))}
NEST_ONLY = "the experiment's world, its brood-nest cells alone (zones known)"
COLUMNS = TRANSITION + EXTRA_TRANSITION


def nest_cells(season, truth) -> tuple[Observations, int]:
    """The season's rows of its brood-nest cells only, renumbered: what the fit would see if
    the map knew each cell's zone."""
    nest = truth.cell_zone == NEST
    index = np.cumsum(nest) - 1
    obs = season.observations.take(nest[season.observations.cell])
    return dataclasses.replace(obs, cell=index[obs.cell]), int(nest.sum())


def main() -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    lines = ["# Unsupervised fit on simplified worlds", "", "Command: `python -m experiments.fitting_diagnosis`; "
             "one season (seed 0) per row; fitted / true. L-BFGS with early stopping, then one Newton step "
             "(`beefilter.newton`).", "",
             "| world | " + " | ".join(COLUMNS) + " | egg_emergence pooled | " + " | ".join(PROCESS) + " | s |",
             "|---|" + "---|" * (len(COLUMNS) + len(PROCESS) + 2)]
    for name, changes in WORLDS.items():
        cfg = dataclasses.replace(TRUTH_CONFIG, **changes)
        season, truth = simulate_season(cfg, seed=0)
        t = time.perf_counter()
        init, trainable = FIT_CHANGES.get(name, (ModelParams(), DEFAULT_TRAINABLE))
        obs, n = nest_cells(season, truth) if name == NEST_ONLY else (season.observations, season.num_cells)
        res = fit([(obs, n, None)],
                  FitConfig(objective="unsupervised", optimizer="lbfgs", steps=100, patience=15, newton_steps=1,
                            trainable=trainable),
                  init=init, progress=False)
        p, tr = res.params.to_dict(), {**true_transition(truth, cfg, season), **true_process(season, truth, cfg)}
        if name == NEST_ONLY:
            tr.update(nest_share=1.0, storage_detection=float("nan"), egg_emergence_all=tr["egg_emergence"])
        row = (f"| {name} | " + " | ".join(f"{p[k]:.3f} / {tr[k]:.3f}" for k in COLUMNS)
               + f" | {pooled_emergence(res.params):.3f} / {tr['egg_emergence_all']:.3f}"
               + " | " + " | ".join(f"{p[k]:.3f} / {tr[k]:.3f}" for k in PROCESS) + f" | {time.perf_counter() - t:.0f} |")
        lines.append(row)
        print(row, flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "fitting_diagnosis.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
