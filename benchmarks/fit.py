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

A second season has tiles that overlap as the paper's scan does (the ``overlap`` world,
``beefilter.worlds``: about 240 rows per cell, 650 000 rows): the unsupervised objective's loss
and gradient in rows per second with its events laid out one per column and by day step
(``sequences.group_days``, what ``fit`` runs), side by side on the same rows, and the
unsupervised L-BFGS fit with its Newton step end to end: in this process (``fit.fit`` with
``fit.season_fit_config``, standard errors included), and as a user runs it, ``beefilter fit
S.h5 -o P.json -q`` in a fresh process with an empty cache (every program compiled), with the
cache that run left, and with ``BEEFILTER_COMPILATION_CACHE=0``.  The bar: at most 60 s, for the
empty cache.  Beside the objective's loss and gradient, dynamax's HMM gradient on the same rows
(one HMM step per row, as a generic HMM takes them), where dynamax is installed (the ``bench``
extra).

    python benchmarks/fit.py [--only nest|overlap]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT.parent))
from cli import fresh_cache  # noqa: E402
from common import best_of, command_seconds, machine  # noqa: E402

from beefilter import ModelParams  # noqa: E402
from beefilter.constrain import from_unconstrained, to_unconstrained  # noqa: E402
from beefilter.fit import FitConfig, fit, season_fit_config  # noqa: E402
from beefilter.model import get_model  # noqa: E402
from beefilter.objectives import unsupervised_loss  # noqa: E402
from beefilter.season import write_season  # noqa: E402
from beefilter.sequences import build_sequences, group_days  # noqa: E402
from beefilter.simulate import simulate_season  # noqa: E402
from beefilter.worlds import world_config  # noqa: E402
from experiments.fitting import TRUTH_CONFIG, annotated  # noqa: E402
from experiments.fitting_diagnosis import ALL_NEST  # noqa: E402

LBFGS = dict(optimizer="lbfgs", steps=100, patience=15)
RUNS = {"Adam (300 steps, patience 40)": dict(steps=300, patience=40),
        "L-BFGS (100 steps, patience 15)": LBFGS,
        "L-BFGS + 1 Newton step": dict(LBFGS, newton_steps=1),
        "L-BFGS + Newton + standard errors": dict(LBFGS, newton_steps=1, standard_errors=True)}


def nest_season() -> dict:
    """Every optimiser on both objectives, one season of about 4 000 cells (module docstring)."""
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
    print(f"season: {season.num_cells} cells, {len(obs)} observations, {int((labels >= 0).sum())} annotated")
    print(f"{'objective':<13} {'optimizer':<32} {'seconds':>8} {'steps':>6} {'best':>5} {'Newton':>6} {'val loglik':>11} {'val CE':>7}")
    for r in results:
        ce = r["val_cross_entropy_after"]
        print(f"{r['objective']:<13} {r['optimizer']:<32} {r['seconds']:>8.1f} {r['steps_run']:>6} {r['best_step']:>5} {r['newton_steps']:>6} "
              f"{r['val_loglik_after']:>11.4f} {ce if ce is None else round(ce, 4)!s:>7}")
    return {"cells": season.num_cells, "observations": len(obs), "results": results}


def overlap_season(seed: int = 0) -> dict:
    """The unsupervised objective on a season with overlapping tiles (module docstring)."""
    season, _ = simulate_season(world_config("overlap"), seed=seed)
    obs, n = season.observations, season.num_cells
    events = build_sequences(obs, n, np.arange(n), np.full(len(obs), -1, np.int8))
    steps = group_days(events)
    bits = max(1, int(events.days.max()).bit_length())
    start = get_model("generative").default_params()
    free = to_unconstrained(start, FitConfig().trainable)
    value_and_grad = jax.jit(jax.value_and_grad(lambda f, seq: unsupervised_loss(from_unconstrained(f, start), seq, bits)))
    layouts = {}
    for name, seq in (("events", events), ("day steps", steps)):
        data = jax.tree_util.tree_map(jax.numpy.asarray, seq)
        t = time.perf_counter()
        loss, _ = value_and_grad(free, data)
        first = time.perf_counter() - t
        seconds = best_of(lambda: jax.block_until_ready(value_and_grad(free, data)), 3)
        layouts[name] = {"columns": int(seq.days.shape[1]), "loss": float(loss), "first_call_s": first,
                         "seconds": seconds, "rows_per_s": len(obs) / seconds}
    peer = dynamax_gradient(events.row >= 0, len(obs))
    t = time.perf_counter()
    # what beefilter fit S.h5 -o P.json runs by default (the unsupervised objective, L-BFGS, one
    # Newton step, the standard errors)
    res = fit([(obs, n, None)], season_fit_config(), init=start, progress=False)
    fit_s = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "overlap.h5"
        write_season(path, season)
        cache = fresh_cache(Path(tmp) / "cache")
        command = {"empty cache": cache, "the cache it left": cache, "BEEFILTER_COMPILATION_CACHE=0":
                   {**cache, "BEEFILTER_COMPILATION_CACHE": "0"}}
        cli_s = {name: fit_command(path, Path(tmp) / "P.json", env) for name, env in command.items()}
    print(f"season (overlap world, seed {seed}): {n} cells, {len(obs)} rows, {len(obs) / n:.0f} rows per cell")
    print(f"{'layout':<10} {'columns':>8} {'first call s':>13} {'loss+grad s':>12} {'rows/s':>10}")
    for name, r in layouts.items():
        print(f"{name:<10} {r['columns']:>8} {r['first_call_s']:>13.2f} {r['seconds']:>12.3f} {r['rows_per_s']:>10.3g}")
    ratio = layouts["day steps"]["rows_per_s"] / layouts["events"]["rows_per_s"]
    print(f"day steps / events: {ratio:.1f}x; losses {layouts['events']['loss']:.6f} / {layouts['day steps']['loss']:.6f}")
    if peer is None:
        print("dynamax's HMM gradient: not measured (dynamax not installed: pip install -e '.[bench]')")
    else:
        print(f"dynamax's HMM gradient on the same rows ({peer['states']} states, one step per row, "
              f"{peer['columns']} columns): {peer['seconds']:.3f} s, {peer['rows_per_s']:.3g} rows/s; the objective "
              f"by day step {layouts['day steps']['rows_per_s'] / peer['rows_per_s']:.1f}x that")
    print(f"unsupervised L-BFGS fit + {len(res.polish.losses) - 1 if res.polish else 0} Newton step(s) + standard "
          f"errors, in this process: {fit_s:.1f} s ({len(res.history)} steps, best {res.best_step})")
    for name, seconds in cli_s.items():
        print(f"beefilter fit S.h5 -o P.json -q, fresh process, {name}: {seconds:.1f} s")
    cold = cli_s["empty cache"]
    print(f"bar 60 s with an empty cache: {'met' if cold <= 60.0 else 'not met'}")
    return {"cells": n, "observations": len(obs), "layouts": layouts, "day_steps_over_events": ratio,
            "fit_seconds": fit_s, "fit_steps": len(res.history), "best_step": res.best_step,
            "command_seconds": cli_s, "bar_seconds": 60.0, "met": cold <= 60.0, "dynamax": peer}


def dynamax_gradient(real: np.ndarray, rows: int) -> dict | None:
    """dynamax's HMM log-likelihood gradient (w.r.t. its transition matrix, the paper's 43-state
    day matrix) over the same rows laid out one per column (``real`` ``(N, T)``: the columns that
    hold a row; each row one HMM step, the padding an uninformative step as dynamax has no
    lengths), vmapped over cells, best of 3; ``None`` where dynamax is not installed.  Its
    emissions are drawn at random: what is timed is the forward pass and its gradient, not the
    sensor rows."""
    try:
        from dynamax.hidden_markov_model.inference import hmm_filter
    except ImportError:
        return None
    from beefilter.transition import build_chain, transition_matrix

    matrix = jnp.asarray(np.asarray(transition_matrix(build_chain(ModelParams())), np.float32))
    k = matrix.shape[0]
    rng = np.random.default_rng(0)
    log_lik = np.log(rng.uniform(0.05, 1.0, real.shape + (k,)).astype(np.float32)) * real[..., None]
    log_lik = jnp.asarray(log_lik)
    grad = jax.jit(jax.grad(lambda a, ll: jnp.sum(jax.vmap(
        lambda x: hmm_filter(jnp.ones(k) / k, a, x).marginal_loglik)(ll))))
    jax.block_until_ready(grad(matrix, log_lik))
    seconds = best_of(lambda: jax.block_until_ready(grad(matrix, log_lik)), 3)
    return {"states": int(k), "columns": int(real.shape[1]), "seconds": seconds, "rows_per_s": rows / seconds}


def fit_command(season: Path, out: Path, env: dict) -> float:
    """Wall seconds of ``beefilter fit SEASON -o OUT -q`` in a fresh process."""
    return command_seconds([sys.executable, "-m", "beefilter.cli", "fit", str(season), "-o", str(out), "-q"], env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("nest", "overlap"))
    args = parser.parse_args()
    print(f"machine: {machine()}")
    figures = {"benchmark": "fit", "machine": machine()}
    if args.only != "overlap":
        figures["nest"] = nest_season()
    if args.only != "nest":
        figures["overlap"] = overlap_season()
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
