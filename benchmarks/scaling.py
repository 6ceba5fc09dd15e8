"""Scaling of the engine with the number of cells, with parameter batches, and of a gradient step.

Each point runs in its own process so that its peak memory (max RSS) is its own.  Rows:

* ``fixed-step``: ``filter_fixed_step`` on N cells x 10 days (final beliefs and log-likelihood,
  no history), N from 1e3 to 2e6, on its default backend (compiled where it builds);
* ``replay``: ``replay`` of N cells with ~50 observations each over 25 days and daily snapshots
  (the workload of ``replay.py``), N from 1e3 to 2e6, on its default backend; the row also
  gives the bytes of the stream and of the outputs, so that peak RSS minus both is the
  replay's own working memory (plus the interpreter's);
* ``sweep``: one simulated season (~2 800 cells) replayed under B parameter sets at once
  (``batch.replay_sweep``), B = 1, 4, 16;
* ``gradient``: one value-and-grad step of the supervised fitting objective on N annotated
  cell sequences (simulated seasons, cells sampled with replacement).

    python benchmarks/scaling.py          # writes benchmarks/scaling.png

Ends with one JSON line.
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def point(kind: str, size: int) -> dict:
    """Run one measurement in this process (called in a child process)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from beefilter import ModelParams
    rng = np.random.default_rng(0)
    if kind == "fixed-step":
        from beefilter.fixed_step import filter_fixed_step
        from beefilter.transition import build_chain
        steps = 10
        lik = jnp.asarray(rng.uniform(0.05, 1.0, (steps, size, 43)).astype(np.float32))
        init = jnp.full((size, 43), 1 / 43, jnp.float32)
        chain = build_chain(ModelParams())
        run = lambda: jax.block_until_ready(filter_fixed_step(init, chain, lik, keep="last"))  # noqa: E731
        work = size * steps
    elif kind == "replay":
        from beefilter import replay
        from replay import stream

        obs = stream(size)
        res = replay(obs, size)
        stream_bytes = sum(getattr(obs, f).nbytes for f in ("t", "cell", "sensor", "score", "position_confidence"))
        out_bytes = sum(getattr(res, f).nbytes for f in ("posterior_class_prob", "integrated", "log_normalizer",
                                                        "daily_class_prob", "daily_observed", "final_state",
                                                        "final_clock"))
        del res
        run = lambda: replay(obs, size)  # noqa: E731
        work = len(obs)
    elif kind == "sweep":
        from beefilter.batch import replay_sweep
        from beefilter.schedule import default_days, plan_replay
        from beefilter.simulate import simulate_season
        season, _ = simulate_season(seed=0)
        plan = plan_replay(season.observations, season.num_cells, default_days(season.observations.t))
        sets = [ModelParams(egg_cannibalism=0.05 + 0.3 * i / max(size, 1)) for i in range(size)]
        run = lambda: replay_sweep(plan, sets)  # noqa: E731
        work = len(season.observations) * size
    else:
        from beefilter.annotate import annotate
        from beefilter.constrain import from_unconstrained, to_unconstrained
        from beefilter.objectives import supervised_loss
        from beefilter.sequences import build_sequences
        from beefilter.simulate import simulate_season
        season, truth = simulate_season(seed=0)
        obs = season.observations
        sight = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
        ann, rows = annotate(obs, sight)
        labels = np.full(len(obs), -1, np.int8)
        labels[rows] = ann.label
        cells = rng.integers(0, season.num_cells, size)
        seq = build_sequences(obs, season.num_cells, cells, labels)
        bits = int(seq.days.max()).bit_length()
        free = to_unconstrained(ModelParams())
        step = jax.jit(jax.value_and_grad(lambda f: supervised_loss(from_unconstrained(f, ModelParams()), seq, bits)))
        run = lambda: jax.block_until_ready(step(free))  # noqa: E731
        work = int(seq.valid.sum())
    run()
    best = min((lambda t: (run(), time.perf_counter() - t)[1])(time.perf_counter()) for _ in range(2))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # MiB (Linux reports KiB)
    row = {"kind": kind, "size": size, "seconds": best, "per_second": work / best, "peak_rss_mib": rss}
    if kind == "replay":
        row.update(stream_mib=stream_bytes / 2**20, outputs_mib=out_bytes / 2**20,
                   belief_array_mib=size * 43 * 4 / 2**20)
    return row


def main() -> None:
    if len(sys.argv) == 3:
        print(json.dumps(point(sys.argv[1], int(sys.argv[2]))))
        return
    plan = [("fixed-step", n) for n in (1_000, 10_000, 100_000, 1_000_000, 2_000_000)]
    plan += [("replay", n) for n in (1_000, 10_000, 100_000, 1_000_000, 2_000_000)]
    plan += [("sweep", b) for b in (1, 4, 16)] + [("gradient", n) for n in (300, 1_000, 3_000)]
    rows = []
    for kind, size in plan:
        out = subprocess.run([sys.executable, __file__, kind, str(size)], capture_output=True, text=True)
        if out.returncode != 0:
            rows.append({"kind": kind, "size": size, "error": out.stderr.strip().splitlines()[-1]})
        else:
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"done {kind} {size}", file=sys.stderr, flush=True)
    sys.path.insert(0, str(HERE))
    from common import machine

    units = {"fixed-step": "cell-steps/s", "replay": "observations/s", "sweep": "observations x parameter sets / s", "gradient": "events/s"}
    print(f"machine: {machine()}")
    print(f"{'kind':<11} {'size':>9} {'seconds':>8} {'throughput':>12} {'unit':<34} {'peak RSS MiB':>12}")
    for r in rows:
        if "error" in r:
            print(f"{r['kind']:<11} {r['size']:>9} failed: {r['error']}")
            continue
        extra = (f"  (stream {r['stream_mib']:.0f} MiB, outputs {r['outputs_mib']:.0f} MiB, (N, 43) beliefs "
                 f"{r['belief_array_mib']:.0f} MiB)" if r["kind"] == "replay" else "")
        print(f"{r['kind']:<11} {r['size']:>9} {r['seconds']:>8.3f} {r['per_second']:>12.3g} {units[r['kind']]:<34} "
              f"{r['peak_rss_mib']:>12.0f}{extra}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    for ax, kind in zip(axes, ("fixed-step", "replay", "sweep", "gradient")):
        pts = [r for r in rows if r["kind"] == kind and "error" not in r]
        ax.plot([r["size"] for r in pts], [r["per_second"] for r in pts], "o-")
        ax2 = ax.twinx()
        ax2.plot([r["size"] for r in pts], [r["peak_rss_mib"] for r in pts], "s--", color="gray")
        ax2.set_ylabel("peak RSS [MiB]", color="gray")
        ax.set_xscale("log")
        ax.set_xlabel({"fixed-step": "cells", "replay": "cells", "sweep": "parameter sets", "gradient": "cell sequences"}[kind])
        ax.set_ylabel(units[kind])
        ax.set_title(kind)
    fig.tight_layout()
    fig.savefig(HERE / "scaling.png", dpi=110)
    print(json.dumps({"benchmark": "scaling", "machine": machine(), "results": rows}))


if __name__ == "__main__":
    main()
