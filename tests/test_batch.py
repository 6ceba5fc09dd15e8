"""Batched replays: seasons sharded over 4 (host) devices and parameter sweeps equal the
single replay of each, within float32 rounding."""
import os
import subprocess
import sys
import textwrap

import numpy as np

from beefilter import ModelParams, Observations
from beefilter.batch import replay_sweep
from beefilter.replay import run_plan
from beefilter.schedule import default_days, plan_replay

SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from beefilter import Observations
    from beefilter.batch import replay_seasons
    from beefilter.replay import run_plan
    from beefilter.schedule import default_days, plan_replay
    rng = np.random.default_rng(0)
    plans = []
    for s in range(5):  # 5 seasons on 4 devices: the last device's share is padded
        n, m = 40 + 15 * s, 800 + 100 * s
        t = np.sort(rng.uniform(0, 12, m))
        obs = Observations.from_arrays(t, rng.integers(0, n, m), rng.integers(0, 3, m), rng.random(m), rng.random(m))
        plans.append(plan_replay(obs, n, default_days(t), chunk_size=32))
    results = replay_seasons(plans)
    for plan, got in zip(plans, results):
        want = run_plan(plan)
        for f in ("posterior_class_prob", "daily_class_prob", "final_state"):
            np.testing.assert_allclose(getattr(got, f), getattr(want, f), atol=1e-5)
        np.testing.assert_array_equal(got.integrated, want.integrated)
    from beefilter.parallel import replay_parallel
    from beefilter.replay import replay
    n, m = 90, 2000
    t = np.sort(rng.uniform(0, 8, m))
    obs = Observations.from_arrays(t, rng.integers(0, n, m), rng.integers(0, 3, m), rng.random(m), rng.random(m))
    for model in ("paper", "generative"):  # 4 groups, 4 devices
        got = replay_parallel(obs, n, chunk_size=16, filter=model)
        want = replay(obs, n, chunk_size=16, filter=model, backend="xla")
        for f in ("posterior_class_prob", "daily_class_prob", "final_state", "final_clock"):
            np.testing.assert_allclose(getattr(got, f), getattr(want, f), atol=1e-6)
    # rows a third of a day apart, but a day and more apart within each group of cells: the
    # down-times are the whole comb's (beefilter.untracked), none here
    from beefilter.untracked import untracked_windows
    t = np.arange(0.1, 10.0, 1 / 3)
    obs = Observations.from_arrays(t, np.arange(t.size) % 12, np.full(t.size, 0), np.full(t.size, 0.9), np.ones(t.size))
    assert len(untracked_windows(t)) == 0
    got = replay_parallel(obs, 12, chunk_size=16, filter="generative")
    want = replay(obs, 12, chunk_size=16, filter="generative", backend="xla")
    np.testing.assert_allclose(got.log_normalizer, want.log_normalizer, atol=1e-5)
    print("ok")
""")


def test_seasons_sharded_over_four_devices_equal_single_runs():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_parameter_sweep_equals_single_runs():
    rng = np.random.default_rng(1)
    n, m = 30, 600
    t = np.sort(rng.uniform(0, 10, m))
    obs = Observations.from_arrays(t, rng.integers(0, n, m), rng.integers(0, 3, m), rng.random(m), rng.random(m))
    plan = plan_replay(obs, n, default_days(t))
    sets = [ModelParams(), ModelParams(egg_cannibalism=0.4, uncertainty=0.1), ModelParams(worker_drone_ratio=3.0)]
    for model in ("paper", "long_run", "generative"):  # every model of beefilter.model
        for p, got in zip(sets, replay_sweep(plan, sets, filter=model)):
            want = run_plan(plan, p, filter=model)
            np.testing.assert_allclose(got.posterior_class_prob, want.posterior_class_prob, atol=1e-5)
            np.testing.assert_allclose(got.final_state, want.final_state, atol=1e-5)
    assert not np.allclose(replay_sweep(plan, sets)[0].posterior_class_prob,
                           replay_sweep(plan, sets)[1].posterior_class_prob)


def test_multihost_example_two_processes_equal_single_runs():
    import socket
    from pathlib import Path

    with socket.socket() as s:  # a free port for the coordinator
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    example = Path(__file__).resolve().parents[1] / "examples" / "multihost_replay.py"
    out = subprocess.run([sys.executable, str(example), "--launch-local", "2", "--port", str(port), "--seasons", "3",
                          "--days", "4"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = [line for line in out.stdout.splitlines() if line.startswith("process")]
    assert len(lines) == 2 and all("3 seasons on 4 devices (2 here)" in line for line in lines)


def test_parallel_replay_of_cell_groups_equals_replay():
    from beefilter.parallel import replay_parallel
    from beefilter.replay import replay

    rng = np.random.default_rng(3)
    n, m = 57, 3000
    t = np.sort(rng.uniform(0, 9, m))
    obs = Observations.from_arrays(t, rng.integers(0, n - 2, m), rng.integers(0, 3, m), rng.random(m), rng.random(m))
    want = replay(obs, n, chunk_size=16, backend="xla")  # the same scan, cell groups apart
    for groups in (1, 3, 5):
        got = replay_parallel(obs, n, groups=groups, chunk_size=16)
        for f in ("posterior_class_prob", "integrated", "log_normalizer", "daily_t", "daily_class_prob",
                  "daily_observed", "final_state", "final_clock"):
            np.testing.assert_allclose(getattr(got, f), getattr(want, f), atol=1e-6, err_msg=f)
