"""Where the replay kernel's time goes: variants of one scan step, side by side in one run.

A synthetic plan of W = 75 waves in which every cell has an event (about what ``replay.py``'s
workload gives with daily snapshots), chunks of 8 192 rows.  Rows: the engine's step
(``replay._scan_chunks``) on chunks of contiguous rows, on the same rows in random order and
sorted-but-sparse order; and a stripped step (slice, dense prediction, normalise, write back)
with and without per-step outputs.  Also the cost of first-touching fresh memory against
touched memory (a 344 MB fill), which limits every large fresh output on this machine, and
the normalisation of 100 000 beliefs in each layout: ``(B, 43)`` summed along rows,
``(43, B)`` summed over the leading axis, and ``(43, B)`` normalised through a ``(1, 43)``
product (``fixed_step``'s state-major layout).

    python benchmarks/kernel_variants.py [--cells 400000]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from beefilter import ModelParams  # noqa: E402
from beefilter import states as S  # noqa: E402
from beefilter.filter import update  # noqa: E402
from beefilter.params import Gates  # noqa: E402
from beefilter.replay import _scan_chunks_jit  # noqa: E402
from beefilter.schedule import Chunks  # noqa: E402
from beefilter.transition import build_chain, transition_matrix  # noqa: E402

WAVES, C = 75, 8192


def best(fn, make_arg, repeats: int = 2) -> float:
    jax.block_until_ready(fn(make_arg()))
    out = float("inf")
    for _ in range(repeats):
        arg = make_arg()
        t = time.perf_counter()
        jax.block_until_ready(fn(arg))
        out = min(out, time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400_000)
    n = ap.parse_args().cells
    rows = -(-n // C) * C
    num_chunks = WAVES * rows // C
    events = num_chunks * C
    rng = np.random.default_rng(0)
    params, gates = ModelParams(), Gates()
    days = rng.integers(0, 2, (num_chunks, C)).astype(np.int32)
    first = np.zeros((num_chunks, C), bool)
    first[: rows // C] = True
    fields = (jnp.asarray(days), jnp.asarray(first), jnp.asarray(rng.random((num_chunks, C)) < 0.66),
              jnp.asarray(rng.integers(0, 3, (num_chunks, C)).astype(np.int32)),
              jnp.asarray(rng.random((num_chunks, C)).astype(np.float32)),
              jnp.asarray(rng.random((num_chunks, C)).astype(np.float32)),
              jnp.zeros((num_chunks, C), bool),  # no repeated E rows
              jnp.zeros((num_chunks, C, 0), bool))  # no down-times
    contiguous = np.tile(np.arange(rows).reshape(-1, C), (WAVES, 1)).astype(np.int32)
    perm = np.concatenate([rng.permutation(n), np.arange(n, rows)])
    shuffled = np.tile(perm.reshape(-1, C), (WAVES, 1)).astype(np.int32)
    layouts = {"engine step, contiguous rows": contiguous, "engine step, random row order": shuffled,
               "engine step, sorted sparse rows": np.sort(shuffled, axis=1)}
    seconds = {}
    for name, cells in layouts.items():
        chunks = Chunks(jnp.asarray(cells), *fields)
        seconds[name] = best(lambda b, ch=chunks: _scan_chunks_jit(params, gates, b, ch),
                             lambda: jnp.full((rows + 64, S.NUM_STATES), 1 / S.NUM_STATES, jnp.float32))

    matrix = transition_matrix(build_chain(params))
    class_matrix = jnp.asarray(S.CLASS_MATRIX, jnp.float32)
    starts = jnp.asarray(np.tile(np.arange(rows // C) * C, WAVES).astype(np.int32))
    lik = jnp.linspace(0.5, 1.0, S.NUM_STATES)

    def stripped(outputs: bool):
        @partial(jax.jit, donate_argnums=0)
        def run(beliefs):
            def step(beliefs, x):
                start, d, is_obs = x
                r = jax.lax.dynamic_slice_in_dim(beliefs, start, C, axis=0)
                prior = jnp.where((d > 0)[:, None], r @ matrix, r)
                post = update(prior, jnp.broadcast_to(lik, prior.shape), is_obs, params.uncertainty).beliefs
                beliefs = jax.lax.dynamic_update_slice_in_dim(beliefs, post, start, axis=0)
                return beliefs, (post @ class_matrix if outputs else None)
            return jax.lax.scan(step, beliefs, (starts, fields[0], fields[2]))
        return run

    for outputs in (True, False):
        seconds[f"stripped step, {'with' if outputs else 'without'} outputs"] = best(
            stripped(outputs), lambda: jnp.full((rows, S.NUM_STATES), 1 / S.NUM_STATES, jnp.float32))

    size = 86_000_000  # 344 MB of float32
    t = time.perf_counter()
    a = np.empty(size, np.float32)
    a.fill(1.0)
    fresh = time.perf_counter() - t
    t = time.perf_counter()
    a.fill(2.0)
    touched = time.perf_counter() - t

    norm = normalisations()

    print(f"machine: {machine()}")
    print(f"{n} cells, {WAVES} waves, chunks of {C}: {events} events")
    print(f"{'variant':<40} {'s':>7} {'events/s':>10} {'ns/event':>9}")
    for name, s in seconds.items():
        print(f"{name:<40} {s:>7.2f} {events / s:>10.3g} {s / events * 1e9:>9.0f}")
    print(f"fill 344 MB: fresh memory {fresh:.3f} s, touched memory {touched:.3f} s ({fresh / touched:.0f}x)")
    print("weight 100 000 beliefs by likelihoods and normalise:")
    for name, s in norm.items():
        print(f"  {name:<44} {s * 1e3:>7.2f} ms")
    print(json.dumps({"benchmark": "kernel_variants", "machine": machine(), "cells": n, "events": events,
                      "seconds": seconds, "events_per_s": {k: events / s for k, s in seconds.items()},
                      "fill_fresh_s": fresh, "fill_touched_s": touched, "normalise_100k_s": norm}))


def normalisations(cells: int = 100_000, repeats: int = 20) -> dict[str, float]:
    """Best-of time of one weight-and-normalise pass over ``cells`` beliefs, per layout."""
    rng = np.random.default_rng(0)
    b, lik = (jnp.asarray(rng.random((cells, S.NUM_STATES), np.float32)) for _ in range(2))
    bt, likt = jnp.asarray(np.asarray(b).T.copy()), jnp.asarray(np.asarray(lik).T.copy())
    ones = jnp.ones((1, S.NUM_STATES), jnp.float32)
    variants = {
        "(B, 43), sum along rows": (lambda x, l: (lambda j: j / j.sum(-1, keepdims=True))(x * l), b, lik),
        "(43, B), sum over the leading axis": (lambda x, l: (lambda j: j / j.sum(0, keepdims=True))(x * l), bt, likt),
        "(43, B), sum as a (1, 43) product": (lambda x, l: (lambda j: j / (ones @ j))(x * l), bt, likt),
    }
    out = {}
    for name, (fn, x, l) in variants.items():
        f = jax.jit(fn)
        jax.block_until_ready(f(x, l))
        t_best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(f(x, l))
            t_best = min(t_best, time.perf_counter() - t)
        out[name] = t_best
    return out


if __name__ == "__main__":
    main()
