"""Replay a batch of seasons sharded over the devices of several processes (``jax.distributed``).

On a cluster, start one process per host with the same arguments except ``--process-id``::

    python examples/multihost_replay.py --coordinator HOST0:12355 --num-processes 2 --process-id 0
    python examples/multihost_replay.py --coordinator HOST0:12355 --num-processes 2 --process-id 1

(or leave the three flags out where ``jax.distributed.initialize()`` detects the cluster
itself, as under SLURM).  To try it on one machine, ``--launch-local 2`` starts the two
processes here, each with ``--local-devices`` CPU devices.  Every process simulates the same
seasons (seeded), ``beefilter.batch.replay_seasons`` shards the season axis over all devices of
all processes, and each process checks its results against a plain single-device replay.
CPUs need the gloo collectives (set below); GPUs use NCCL without it.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys


def worker(args) -> int:
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={args.local_devices}"
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if args.coordinator:
        jax.distributed.initialize(args.coordinator, num_processes=args.num_processes, process_id=args.process_id)
    else:
        jax.distributed.initialize()
    import numpy as np

    from beefilter.batch import replay_seasons
    from beefilter.replay import run_plan
    from beefilter.schedule import default_days, plan_replay
    from beefilter.simulate import SeasonConfig, simulate_season

    plans = []
    for seed in range(args.seasons):
        season, _ = simulate_season(SeasonConfig(days=args.days), seed=seed)
        obs = season.observations
        plans.append(plan_replay(obs, season.num_cells, default_days(obs.t), chunk_size=1024))
    results = replay_seasons(plans)
    worst = 0.0
    for plan, got in zip(plans, results):
        want = run_plan(plan)
        worst = max(worst, float(np.abs(got.posterior_class_prob - want.posterior_class_prob).max()),
                    float(np.abs(got.final_state - want.final_state).max()))
    print(f"process {jax.process_index()}/{jax.process_count()}: {len(plans)} seasons on {jax.device_count()} "
          f"devices ({jax.local_device_count()} here); largest difference from single-device replays {worst:.1e}",
          flush=True)
    jax.distributed.shutdown()
    return 0 if worst < 1e-5 else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coordinator", help="HOST:PORT of process 0")
    ap.add_argument("--num-processes", type=int)
    ap.add_argument("--process-id", type=int)
    ap.add_argument("--local-devices", type=int, default=2, help="CPU devices per process")
    ap.add_argument("--seasons", type=int, default=4)
    ap.add_argument("--days", type=float, default=8.0)
    ap.add_argument("--launch-local", type=int, metavar="P", help="start P processes on this machine")
    ap.add_argument("--port", type=int, default=12355, help="coordinator port for --launch-local")
    args = ap.parse_args(argv)
    if not args.launch_local:
        return worker(args)
    common = [sys.executable, __file__, "--coordinator", f"localhost:{args.port}", "--num-processes",
              str(args.launch_local), "--local-devices", str(args.local_devices), "--seasons", str(args.seasons),
              "--days", str(args.days)]
    procs = [subprocess.Popen(common + ["--process-id", str(i)]) for i in range(args.launch_local)]
    return max(p.wait() for p in procs)


if __name__ == "__main__":
    sys.exit(main())
