"""Replay throughput: observations integrated per second at N = 4 000, 40 000, 400 000 cells.

About 50 observations per cell over 25 days (B/C/E mixed, irregular times), with daily
snapshots, the way `beefilter replay` runs.  Times: `plan` (host: waves, clocks, chunks),
`device` (the jitted scan, compiled beforehand) and `total` (plan + device + scatter back).
The per-cell float64 reference of the tests runs on a subset in the same process; the
ratio is engine total throughput over the reference's.  `parallel` is
`beefilter.parallel.replay_parallel` (cells in one group per core, planned in threads) end to
end, on the one CPU device of this process and, in a child process started with
`XLA_FLAGS=--xla_force_host_platform_device_count=<cores>`, sharded over one device per core
(each timed after a first, compiling call).  The device scan of the generative model's filter
(``replay(filter="generative")``) is timed beside the paper's, on the same plan.

`native` is ``replay(backend="native")`` end to end (validation, the compiled replay of
``beefilter.native.replay`` over the time-ordered stream, fresh output arrays), best of 2,
for the paper's filter and the generative one; it needs no plan.  Ends with one JSON line.

    python benchmarks/replay.py [--sizes 4000 40000 400000]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from common import best_of, machine  # noqa: E402
from reference import reference_replay  # noqa: E402

from beefilter import Gates, ModelParams, Observations, native, replay  # noqa: E402
from beefilter.model import get_model  # noqa: E402
from beefilter.replay import _scan_chunks_jit, run_plan  # noqa: E402
from beefilter.schedule import Chunks, belief_rows, default_days, plan_replay  # noqa: E402


def stream(n: int, per_cell: int = 50, days: float = 25.0, seed: int = 0) -> Observations:
    rng = np.random.default_rng(seed)
    m = n * per_cell
    t = np.sort(rng.uniform(0, days, m))
    sensor = rng.choice(3, m, p=[0.5, 0.47, 0.03])
    return Observations.from_arrays(t, rng.integers(0, n, m), sensor, rng.random(m), rng.random(m))


def parallel_seconds(sizes: list[int]) -> list[float]:
    """End-to-end seconds of ``replay_parallel`` per size (after a compiling call)."""
    from beefilter.parallel import replay_parallel

    out = []
    for n in sizes:
        obs = stream(n)
        replay_parallel(obs, n)
        t = time.perf_counter()
        replay_parallel(obs, n)
        out.append(time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[4000, 40000, 400000])
    ap.add_argument("--reference-cells", type=int, default=100)
    ap.add_argument("--parallel-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.parallel_only:
        print(json.dumps(parallel_seconds(args.sizes)))
        return
    params = ModelParams()
    rows = []
    # The reference: one cell, one event at a time, float64.
    ref_obs = stream(args.reference_cells, seed=1)
    t = time.perf_counter()
    reference_replay(params.to_dict(), args.reference_cells, ref_obs.t, ref_obs.cell, ref_obs.sensor,
                     ref_obs.score, ref_obs.position_confidence, default_days(ref_obs.t))
    ref_rate = len(ref_obs) / (time.perf_counter() - t)
    for n in args.sizes:
        obs = stream(n)
        days = default_days(obs.t)
        t = time.perf_counter()
        plan = plan_replay(obs, n, days)
        plan_s = time.perf_counter() - t
        chunks = Chunks(*(jax.numpy.asarray(a) for a in plan.chunks))
        b0 = np.full((belief_rows(n), 43), 1 / 43, np.float32)

        def device(filter="paper"):
            jax.block_until_ready(_scan_chunks_jit(params, Gates(), jax.numpy.asarray(b0), chunks,
                                                   model=get_model(filter)))

        device()  # compile
        device_s = best_of(device, 2)
        device("generative")
        generative_s = best_of(lambda: device("generative"), 2)
        t = time.perf_counter()
        run_plan(plan, params)
        run_s = time.perf_counter() - t
        m = len(obs)
        native_s = native_gen_s = float("nan")
        if native.available():
            replay(obs, n, params, backend="native")
            native_s = best_of(lambda: replay(obs, n, params, backend="native"), 2)
            native_gen_s = best_of(lambda: replay(obs, n, params, backend="native", filter="generative"), 2)
        rows.append({"cells": n, "observations": m, "native_total_s": native_s, "native_obs_per_s": m / native_s,
                     "native_generative_total_s": native_gen_s, "native_generative_obs_per_s": m / native_gen_s,
                     "native_over_xla_total": (plan_s + run_s) / native_s,
                     "native_over_reference": m / native_s / ref_rate, "events_with_snapshots": int((plan.out_index >= 0).sum()),
                     "plan_s": plan_s, "device_s": device_s, "total_s": plan_s + run_s,
                     "device_obs_per_s": m / device_s, "total_obs_per_s": m / (plan_s + run_s),
                     "generative_device_s": generative_s, "generative_over_paper_device": generative_s / device_s,
                     "ratio_total_vs_reference": m / (plan_s + run_s) / ref_rate})
        print(f"done N={n}", file=sys.stderr, flush=True)
    import os
    import subprocess

    cores = os.cpu_count() or 1
    one_device = parallel_seconds(args.sizes)
    child = subprocess.run([sys.executable, __file__, "--parallel-only", "--sizes", *map(str, args.sizes)],
                           env=dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={cores}"),
                           capture_output=True, text=True, check=True)
    sharded = json.loads(child.stdout.strip().splitlines()[-1])
    for r, a, b in zip(rows, one_device, sharded):
        r.update(parallel_s=a, parallel_obs_per_s=r["observations"] / a, parallel_sharded_s=b,
                 parallel_sharded_obs_per_s=r["observations"] / b, parallel_groups=cores)
    print(f"machine: {machine()}")
    print(f"reference (per cell, float64, {args.reference_cells} cells): {ref_rate:.3g} obs/s")
    print(f"{'cells':>8} {'obs':>10} {'plan s':>7} {'device s':>9} {'total s':>8} "
          f"{'device obs/s':>13} {'total obs/s':>12} {'x reference':>11} {'parallel s':>10} {'sharded s':>9} "
          f"{'sharded obs/s':>13}")
    for r in rows:
        print(f"{r['cells']:>8} {r['observations']:>10} {r['plan_s']:>7.2f} {r['device_s']:>9.2f} "
              f"{r['total_s']:>8.2f} {r['device_obs_per_s']:>13.3g} {r['total_obs_per_s']:>12.3g} "
              f"{r['ratio_total_vs_reference']:>11.0f} {r['parallel_s']:>10.2f} {r['parallel_sharded_s']:>9.2f} "
              f"{r['parallel_sharded_obs_per_s']:>13.3g}")
    print(f"{'cells':>8} {'native s':>9} {'native obs/s':>13} {'x xla total':>11} {'x reference':>11} "
          f"{'generative s':>12} {'generative obs/s':>16}")
    for r in rows:
        print(f"{r['cells']:>8} {r['native_total_s']:>9.2f} {r['native_obs_per_s']:>13.3g} "
              f"{r['native_over_xla_total']:>11.1f} {r['native_over_reference']:>11.0f} "
              f"{r['native_generative_total_s']:>12.2f} {r['native_generative_obs_per_s']:>16.3g}")
    if len(rows) > 1:
        fall = 1 - rows[-1]["native_obs_per_s"] / rows[-2]["native_obs_per_s"]
        print(f"native: {rows[-2]['native_obs_per_s']:.3g} obs/s at N={rows[-2]['cells']}, "
              f"{rows[-1]['native_obs_per_s']:.3g} at N={rows[-1]['cells']} ({fall:+.0%} fall)")
    for r in rows:
        print(f"N={r['cells']}: the generative model's filter (replay(filter='generative')) on the device "
              f"{r['generative_device_s']:.2f} s, {r['generative_over_paper_device']:.2f}x the paper's filter")
    print(json.dumps({"benchmark": "replay", "machine": machine(), "reference_obs_per_s": ref_rate,
                      "native": native.available(), "results": rows}))


if __name__ == "__main__":
    main()
