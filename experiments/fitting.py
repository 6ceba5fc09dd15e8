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
from beefilter import states as S
from beefilter.annotate import annotate
from beefilter.cache import enable_compilation_cache
from beefilter.comb import NEST, CombLayout
from beefilter.choices import LIKELIHOOD_OBJECTIVES, OBJECTIVES
from beefilter.constrain import DEFAULT_TRAINABLE
from beefilter.fit import FitConfig, evaluate, fit
from beefilter.generative import pooled_emergence
from beefilter.params import PARAM_NAMES, Gates
from beefilter.sensors import resets_clock
from beefilter.sequences import build_sequences
from beefilter.simulate import (FATE_CAPPED, FATE_EGG, FATE_EMERGED, FATE_LARVA, SeasonConfig, class_at,
                               simulate_season)
from beefilter.states import CLASS_NAMES
from beefilter.untracked import in_windows, untracked_windows

RESULTS = Path(__file__).resolve().parent / "results"
TRUTH_CONFIG = SeasonConfig(egg_cannibalism=0.35, b_recall_egg=0.65, b_recall_larva=0.65,
                            layout=CombLayout(drone_share=1.0 / 9.0))
TRANSITION = ("egg_cannibalism", "larva_cannibalism", "capped_cannibalism", "egg_emergence", "worker_drone_ratio")
EXTRA_TRANSITION = ("early_emergence",)  # not in the paper's chain: fitted only when asked (--train)
BLOCK_MM = (25.0, 50.0)  # block sandwich sides, mm (a simulated side is 416 x 214 mm)


def add_train_option(ap: argparse.ArgumentParser, help: str) -> None:
    """``--train NAME ...``: parameters frozen by default that a script fits as well."""
    ap.add_argument("--train", nargs="*", default=[], choices=sorted(set(PARAM_NAMES) - set(DEFAULT_TRAINABLE)),
                    help=help)


def extra_trained(names: list[str]) -> tuple[tuple[str, ...], tuple[str, ...], str, str]:
    """What ``--train names`` adds: ``(extra, rows, command suffix, file suffix)``: the names
    once each, the table rows (``TRANSITION`` and the extra transition parameters), the flags
    as typed and ``_<name>`` per name for the results file."""
    extra = tuple(dict.fromkeys(names))
    rows = TRANSITION + tuple(k for k in extra if k in EXTRA_TRANSITION)
    return extra, rows, "".join(f" --train {k}" for k in extra), "".join(f"_{k}" for k in extra)


def annotated(seed: int, share: float = 0.3, cfg: SeasonConfig = TRUTH_CONFIG, perfect: bool = False):
    """A simulated season of ``cfg`` with ``share`` of its cells annotated as §5.4 describes;
    returns the season, its truth, ``(M,)`` labels (-1 where none) and the annotated cells.

    ``perfect``: the same rows, labelled with the simulator's class instead of §5.4's
    (which cannot see a brood removed before capping without an E row): what the
    supervised objective does with labels that hold no protocol bias."""
    season, truth = simulate_season(cfg, seed=seed)
    obs = season.observations
    rng = np.random.default_rng(seed)
    cells = rng.choice(season.num_cells, int(share * season.num_cells), replace=False)
    sighting = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
    ann, rows = annotate(obs, sighting, cells)
    labels = np.full(len(obs), -1, np.int8)
    labels[rows] = truth.obs_class[rows] if perfect else ann.label
    return season, truth, labels, cells


def hatched_in_season(lay: dict, cfg: SeasonConfig) -> np.ndarray:
    """``(L,)`` the layings whose egg hatches into a larva during the season."""
    return (lay["t_larva"] >= 0) & (lay["t_larva"] < cfg.days) & (lay["fate"] != FATE_EGG)


def true_transition(truth, cfg: SeasonConfig, season=None) -> dict[str, float]:
    """The simulated colony's transition parameters in the model's terms, counted on the
    transitions the season holds (as the fit sees them).

    Egg emergence is the chance per day that an empty cell *of the brood nest* gets an egg,
    as the generative model has it (storage cells beside the nest, ``generative``);
    ``egg_emergence_all`` spreads the layings over every cell's empty days, as the paper's
    single rate does.  The worker:drone ratio is that of the eggs that hatch into larvae
    during the season.  The queen's walk visits the drone cells in bouts, so the ratio
    drifts: ``worker_drone_ratio_all`` counts every egg whose brood the season shows, laid up
    to 24 days before it began, as the previous sessions' tables did.  Early emergence (with
    ``season``, whose rows set the filter's day grid): see ``early_emergence``.
    """
    lay = truth.layings
    other_days = truth.daily_counts[:, 0].sum()
    nest = np.flatnonzero(truth.cell_zone == NEST)
    grid = class_at(lay, np.tile(nest, len(truth.daily_t)), np.repeat(truth.daily_t, len(nest)))
    nest_other_days = np.sum(grid == S.OTHER)
    laid = np.sum((lay["t_lay"] >= truth.daily_t[0]) & (lay["t_lay"] < truth.daily_t[-1]))
    hatched = hatched_in_season(lay, cfg)

    def ratio(sel):
        drones = np.sum(sel & lay["drone"])
        return float((np.sum(sel) - drones) / max(drones, 1))

    return {"egg_cannibalism": cfg.egg_cannibalism, "larva_cannibalism": cfg.larva_cannibalism,
            "capped_cannibalism": cfg.capped_cannibalism,
            "early_emergence": early_emergence(lay, season, cfg) if season is not None else float("nan"),
            "egg_emergence": float(laid / nest_other_days),  # per-day chance that an empty nest cell gets an egg
            "egg_emergence_all": float(laid / other_days),
            "worker_drone_ratio": ratio(hatched),
            "worker_drone_ratio_all": ratio(np.ones_like(hatched))}


def emerged_in_season(lay: dict, cfg: SeasonConfig) -> np.ndarray:
    """``(L,)`` the layings whose adult emerges during the season."""
    return (lay["fate"] == FATE_EMERGED) & (lay["t_end"] >= 0) & (lay["t_end"] < cfg.days)


def early_emergence(lay: dict, season, cfg: SeasonConfig, gates: Gates = Gates()) -> float:
    """The chain's ``early_emergence`` that the world's development times amount to, on the
    filter's own day grid.

    The filter's clock steps whole days from the cell's last positive E row (or its first
    row), so its brood starts at the laying when the laying's E row came, and otherwise at
    the first grid step after it.  From that start ``s`` the chain leaves a worker cell at
    ``s + 3 + 5 + 13`` (drone ``s + 3 + 7 + 14``), and with ``early_emergence`` a day sooner.
    The simulated times jitter (``SeasonConfig.duration_sd``) and the grid lags unseen
    layings, so the world's cell is already empty on the share ``clip(s + nominal - exit, 0,
    1)`` of the chain's last capped day: its mean over the adults that emerge in the season
    (laid after their cell's first row) is the rate a chain matching those exits would have.
    """
    obs = season.observations
    first = np.full(season.num_cells, np.inf)
    np.minimum.at(first, obs.cell, obs.t)
    positive = resets_clock(obs.sensor, obs.score, gates)
    sel = emerged_in_season(lay, cfg) & (lay["t_lay"] >= first[lay["cell"]])
    start = np.empty(int(sel.sum()))
    reset_t, reset_cell = obs.t[positive], obs.cell[positive]
    for j, (c, t) in enumerate(zip(lay["cell"][sel], lay["t_lay"][sel])):
        resets = reset_t[(reset_cell == c) & (reset_t <= t)]
        ref = max(first[c], resets.max()) if len(resets) else first[c]
        start[j] = t if ref == t else ref + np.ceil(t - ref)
    nominal = cfg.egg_days + np.where(lay["drone"][sel], cfg.larva_days[1] + cfg.capped_days[1],
                                      cfg.larva_days[0] + cfg.capped_days[0])
    return float(np.mean(np.clip(start + nominal - lay["t_end"][sel], 0.0, 1.0))) if sel.any() else float("nan")


def true_events(truth, cfg: SeasonConfig) -> dict[str, int]:
    """How many of each transition the season holds: the evidence behind each estimate
    (layings in the season whose stage began before its end; drone larvae hatched in it)."""
    lay = truth.layings
    start = lay["t_lay"] >= 0
    larva = start & (lay["t_larva"] < cfg.days)
    capped = start & (lay["t_capped"] < cfg.days)
    return {"egg_cannibalism": int(np.sum(start & (lay["fate"] == FATE_EGG))),
            "larva_cannibalism": int(np.sum(larva & (lay["fate"] == FATE_LARVA))),
            "capped_cannibalism": int(np.sum(capped & (lay["fate"] == FATE_CAPPED))),
            "egg_emergence": int(np.sum(start & (lay["t_lay"] < cfg.days))),
            "worker_drone_ratio": int(np.sum(hatched_in_season(lay, cfg) & lay["drone"])),
            "early_emergence": int(np.sum(emerged_in_season(lay, cfg)))}


def true_process(season, truth, cfg: SeasonConfig) -> dict[str, float]:
    """The simulated season's observation process in the generative model's terms
    (``generative``): detection of open nest cells and of storage cells apart; the share of
    layings seen and the false candidates per cell-day while the robot was running, outside the
    down-times read from the season's rows (``untracked.untracked_windows``), which the model
    gives no weight."""
    obs, lay = season.observations, truth.layings
    image = obs.sensor <= 1
    nest = truth.cell_zone == NEST
    open_img = image & (truth.obs_class != 3) & nest[obs.cell]
    storage_img = image & ~nest[obs.cell]
    windows = untracked_windows(obs.t)
    in_season = (lay["t_lay"] >= 0) & (lay["t_lay"] < cfg.days) & ~in_windows(lay["t_lay"], windows)
    tracked_days = cfg.days - float(np.sum(np.clip(windows[:, 1], 0, cfg.days) - np.clip(windows[:, 0], 0, cfg.days)))
    e_rows = obs.sensor == 2
    false = e_rows & ~truth.obs_correct_cell
    noise = ModelParams().b_noise
    return {"open_detection": float(np.mean(obs.sensor[open_img] == 0)),
            "storage_detection": float(np.mean(obs.sensor[storage_img] == 0)) if storage_img.any() else float("nan"),
            "nest_share": float(np.mean(nest)),
            "laying_seen": float(np.mean(lay["detected"][in_season])),
            "false_candidate_rate": float(false.sum() / (season.num_cells * tracked_days)),
            "b_open_given_brood": (cfg.b_recall_egg - noise / 2) / (1 - noise)}


def scores(params: ModelParams, seqs: dict, bits: int, paper: ModelParams | None = None) -> dict:
    """Held-out metrics against the §5.4 annotations and against the simulator's truth, for
    the paper's filter (with ``paper`` where given) and for the generative model's filter
    (``evaluate(model="generative")``)."""
    out = {k: evaluate(params if paper is None else paper, seq, bits) for k, seq in seqs.items()}
    out.update({f"{k}, generative filter": evaluate(params, seq, bits, model="generative") for k, seq in seqs.items()})
    return out


def run_seed(seed: int, steps: int, trainable: tuple[str, ...] = DEFAULT_TRAINABLE,
             perfect_labels: bool = False) -> dict:
    train_season, train_truth, train_labels, _ = annotated(2 * seed, perfect=perfect_labels)
    test_season, test_truth, test_labels, test_cells = annotated(2 * seed + 1)
    tobs, n = test_season.observations, test_season.num_cells
    seqs = {"annotations": build_sequences(tobs, n, test_cells, test_labels),
            "truth": build_sequences(tobs, n, test_cells, test_truth.obs_class.astype(np.int8))}
    bits = max(1, int(seqs["truth"].days.max()).bit_length())
    out = {"seed": seed, "truth": true_transition(train_truth, TRUTH_CONFIG, train_season),
           "events": true_events(train_truth, TRUTH_CONFIG), "default": scores(ModelParams(), seqs, bits),
           "process": true_process(train_season, train_truth, TRUTH_CONFIG)}
    for objective in OBJECTIVES:
        t = time.perf_counter()
        res = fit([(train_season.observations, train_season.num_cells, train_labels)],
                  FitConfig(objective=objective, optimizer="lbfgs", steps=steps, patience=15, newton_steps=1,
                            standard_errors=True, trainable=trainable),
                  progress=False)
        seconds = time.perf_counter() - t
        # The paper's filter has no storage cells: it reads the generative fit's pooled rate.
        pooled = pooled_emergence(res.params)
        paper = res.params.replace(egg_emergence=pooled) if objective in LIKELIHOOD_OBJECTIVES else None
        out[objective] = {"seconds": seconds, "best_step": res.best_step, "params": res.params.to_dict(),
                          "newton_train_losses": list(res.polish.losses),
                          "pooled_egg_emergence": pooled, "se": res.errors.robust,
                          "se_blocks": {f"{side:g}": res.errors.blocked([train_season.xy], side) for side in BLOCK_MM},
                          "test": scores(res.params, seqs, bits, paper)}
    out["cells"] = train_season.num_cells
    return out


def main() -> None:
    enable_compilation_cache()  # the fits of seasons of about one size share their compiled programs
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=100, help="L-BFGS iterations at most")
    add_train_option(ap, "fit these beside the default parameters (results/fitting_<names>.md)")
    ap.add_argument("--labels", choices=("annotations", "truth"), default="annotations",
                    help="label the training season's annotated rows as §5.4 does, or with the simulator's "
                         "class (results/fitting_truth_labels.md); the test season keeps §5.4's")
    args = ap.parse_args()
    extra, rows, flags, suffix = extra_trained(args.train)
    perfect = args.labels == "truth"
    runs = [run_seed(s, args.steps, DEFAULT_TRAINABLE + extra, perfect)
            for s in tqdm(range(args.seeds), desc="seeds")]
    command = f"python -m experiments.fitting --seeds {args.seeds}{flags}" + (" --labels truth" if perfect else "")
    out_name = "fitting" + suffix + ("_truth_labels" if perfect else "")

    def ms(v):
        v = np.asarray(v, float)
        return f"{np.nanmean(v):.3f} ± {np.nanstd(v):.3f}"

    L = [f"# Fitting on simulated seasons ({args.seeds} train/test season pairs)", "",
         f"Command: `{command}`. Truth: egg cannibalism 0.35 per stage, "
         "drone share 1:8, open-brood recall 0.65; 30% of cells annotated (§5.4"
         + ("'s rows, labelled with the simulator's class" if perfect else "") + "); scored on another season. "
         "L-BFGS (`optax.lbfgs`), early stopping on a validation split, then one Newton step on the "
         "training loss (`beefilter.newton`).", "",
         "## Transition parameters (mean ± sd over seeds; relative error of the mean fit)", "",
         "| parameter | paper default | truth | " + " | ".join(f"{o} fit | error" for o in OBJECTIVES) + " |",
         "|---|---|---|" + "---|---|" * len(OBJECTIVES)]
    d = ModelParams().to_dict()
    for k in rows:
        truth = np.mean([r["truth"][k] for r in runs])
        cells = []
        for obj in OBJECTIVES:
            v = [r[obj]["params"][k] for r in runs]
            cells += [ms(v), f"{np.mean(v) / truth - 1:+.0%}"]
        L.append(f"| {k} | {d[k]:.4g} | {ms([r['truth'][k] for r in runs])} | " + " | ".join(cells) + " |")
    truth = np.mean([r["truth"]["egg_emergence_all"] for r in runs])
    cells = []
    for obj in OBJECTIVES:
        v = [r[obj]["pooled_egg_emergence"] if obj in LIKELIHOOD_OBJECTIVES else r[obj]["params"]["egg_emergence"]
             for r in runs]
        cells += [ms(v), f"{np.mean(v) / truth - 1:+.0%}"]
    L.append(f"| egg_emergence pooled over all cells | {d['egg_emergence']:.4g} | "
             f"{ms([r['truth']['egg_emergence_all'] for r in runs])} | " + " | ".join(cells) + " |")
    L += ["", "egg_emergence is the brood nest's rate (the generative model's storage cells are never laid in); "
          "the supervised fit is the paper's filter, whose single rate is compared on the last row with the "
          "layings per empty day of every cell, and so are the likelihood fits' pooled rates "
          "(`generative.pooled_emergence`), which their paper's-filter scores below use. The joint fit: "
          "the unsupervised objective with the annotations as a sensor of the true state that knows the "
          "labelling protocol (`beefilter.labels`)."]
    L += ["", "## The observation process (likelihood fits against the training season)", "",
          "| parameter | default | truth | " + " | ".join(f"{o} fit" for o in LIKELIHOOD_OBJECTIVES) + " |",
          "|---|---|---|" + "---|" * len(LIKELIHOOD_OBJECTIVES)]
    for k in ("nest_share", "open_detection", "storage_detection", "laying_seen", "false_candidate_rate"):
        L.append(f"| {k} | {d[k]:.4g} | {ms([r['process'][k] for r in runs])} | "
                 + " | ".join(ms([r[o]['params'][k] for r in runs]) for o in LIKELIHOOD_OBJECTIVES) + " |")
    L += ["", "Worker:drone truth: the eggs that hatch into larvae during the season. Counted over every egg "
          "whose brood the season shows (laid up to 24 days before it began) it is "
          f"{ms([r['truth']['worker_drone_ratio_all'] for r in runs])}: the queen visits the drone cells in bouts."]
    L += ["", "## How well one season determines them (robust standard errors, `beefilter.uncertainty`)", "",
          "Events: how many of the transition the training season holds (cannibalised eggs, larvae, capped "
          f"cells; layings; drone larvae{'; adults emerged' if 'early_emergence' in rows else ''}). SE: the "
          "sandwich standard error on the training cells, mean over seeds; on blocks: the block sandwich on "
          "square blocks of that side (cells in different blocks independent, `ParameterErrors.blocked`). "
          "Covered: seeds whose fit ± 1.96 SE holds the truth.", "",
          "| parameter | events | unsupervised SE | SE / truth | covered | "
          + " | ".join(f"{b:g} mm blocks: SE / truth | covered" for b in BLOCK_MM) + " | supervised SE | covered "
          "| joint SE | covered |",
          "|---|---|---|---|---|" + "---|---|" * len(BLOCK_MM) + "---|---|---|---|"]
    for k in rows:
        ev = [r["events"][k] for r in runs]
        row = [f"{np.mean(ev):.0f} ± {np.std(ev):.0f}"]
        tru = np.asarray([r["truth"][k] for r in runs])

        def covered(est, se):
            hit = int(np.sum(np.abs(est - tru) <= 1.96 * se))
            return f"{hit} of {len(runs)}" + ("" if np.isfinite(se).all() else f" ({int(np.sum(~np.isfinite(se)))} undetermined)")

        for obj in ("unsupervised", "supervised", "joint"):
            se = np.asarray([r[obj]["se"][k] for r in runs], float)
            est = np.asarray([r[obj]["params"][k] for r in runs])
            row += [f"{np.nanmean(se):.3g}"] + ([f"{np.nanmean(se / tru):.0%}"] if obj == "unsupervised" else [])
            row += [covered(est, se)]
            if obj == "unsupervised":
                for b in BLOCK_MM:
                    sb = np.asarray([r[obj]["se_blocks"][f"{b:g}"][k] for r in runs], float)
                    row += [f"{np.nanmean(sb / tru):.0%}", covered(est, sb)]
        L.append(f"| {k} | " + " | ".join(row) + " |")
    for against in ("annotations", "truth", "annotations, generative filter", "truth, generative filter"):
        which = "" if "generative" in against else " (the paper's filter: the likelihood fits with their pooled egg emergence)"
        L += ["", f"## Held-out per-class F1 against the {against}{which} (annotated cells of the test season)", "",
              "| class | default | " + " | ".join(f"{o} fit" for o in OBJECTIVES) + " |",
              "|---|---|" + "---|" * len(OBJECTIVES)]
        for c, name in enumerate(CLASS_NAMES):
            f1 = [[(r[m] if m == "default" else r[m]["test"])[against]["f1"][c] for r in runs]
                  for m in ("default",) + OBJECTIVES]
            L.append(f"| {name} | " + " | ".join(ms(v) for v in f1) + " |")
    L += ["", f"Fit and standard errors per season (~{np.mean([r['cells'] for r in runs]):.0f} cells): "
          + ", ".join(f"{o} {ms([r[o]['seconds'] for r in runs])} s" for o in OBJECTIVES) + ".", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{out_name}.md").write_text("\n".join(L))
    print("\n".join(L))
    print(json.dumps({"experiment": "fitting", "runs": runs}, default=float))


if __name__ == "__main__":
    main()
