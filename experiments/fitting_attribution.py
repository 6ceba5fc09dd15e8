"""Which observation rows make the unsupervised objective prefer wrong cannibalism rates.

    python -m experiments.fitting_attribution

On one season (seed 0) of ``experiments.fitting.TRUTH_CONFIG``: the true class of the cells
under positive E rows (are E false positives the cause?), and, on the same season without
occlusion (detection recall 1), the per-row change in the ungated log-likelihood
(``objectives.filter_sequences(gated=False)``) when one cannibalism rate moves from its true
value to the value the fit picks, grouped by sensor, thresholded outcome and true class.
Prints the groups whose total change exceeds 20 log-likelihood units.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from beefilter import ModelParams
from beefilter.objectives import filter_sequences
from beefilter.sequences import build_sequences
from beefilter.simulate import simulate_season
from beefilter.states import CLASS_NAMES

from .fitting import TRUTH_CONFIG


def main() -> None:
    season, truth = simulate_season(TRUTH_CONFIG, seed=0)
    obs = season.observations
    e = (obs.sensor == 2) & (obs.score > 0.5)
    counts = np.bincount(truth.obs_class[e], minlength=4)
    print(f"positive E rows: {e.sum()}; true class: " + ", ".join(f"{n} {c}" for n, c in zip(CLASS_NAMES, counts)))

    cfg = dataclasses.replace(TRUTH_CONFIG, occlusion_nest=0.0, occlusion_elsewhere=0.0, detection_recall=1.0)
    season, truth = simulate_season(cfg, seed=0)
    obs = season.observations
    seq = build_sequences(obs, season.num_cells, np.arange(season.num_cells), np.full(len(obs), -1, np.int8))
    bits = max(1, int(seq.days.max()).bit_length())
    truthlike = ModelParams(egg_cannibalism=0.35, larva_cannibalism=0.03, capped_cannibalism=0.005,
                            egg_emergence=0.04, worker_drone_ratio=11.5)
    log_z = {}
    for name, p in [("truth-like", truthlike), ("capped 0.996", truthlike.replace(capped_cannibalism=0.996)),
                    ("larva 0.93", truthlike.replace(larva_cannibalism=0.93))]:
        log_z[name] = np.asarray(filter_sequences(p, seq, bits, gated=False)[1])
    cls = np.where(seq.row >= 0, truth.obs_class[np.maximum(seq.row, 0)], -1)
    outcome = seq.score > 0.5
    for alt in ("capped 0.996", "larva 0.93"):
        delta = log_z[alt] - log_z["truth-like"]
        print(f"{alt} instead of the truth: total change {delta[seq.valid].sum():+.1f}")
        for s in range(3):
            for o in (False, True):
                for c in range(4):
                    m = seq.valid & (seq.sensor == s) & (outcome == o) & (cls == c)
                    if m.any() and abs(delta[m].sum()) > 20:
                        print(f"   sensor {'BCE'[s]}, outcome {int(o)}, true {CLASS_NAMES[c]}: "
                              f"{m.sum()} rows, {delta[m].sum():+.1f}")


if __name__ == "__main__":
    main()
