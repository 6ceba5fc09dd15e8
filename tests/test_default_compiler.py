"""The kernels as users run them: compiled at XLA's default backend optimisation, where the
rest of the suite compiles at level 0 (tests/conftest.py).  Each kernel (the batched scan of
both models, the smoother, Viterbi, the day-step objective with its gradient) is run on the
same season in a process at the default level and in this one; their outputs agree to float32
rounding, so every check of the suite against its references holds for the default build too."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

OPT_FLAG = "--xla_backend_optimization_level"  # conftest's; not imported, so the subprocess keeps the default


def kernel_outputs() -> dict[str, np.ndarray]:
    """Every kernel's output on one small simulated season."""
    import dataclasses

    import jax

    from beefilter import Gates, replay
    from beefilter.model import get_model
    from beefilter.objectives import unsupervised_terms
    from beefilter.schedule import default_days, plan_replay
    from beefilter.sequences import build_sequences, group_days
    from beefilter.simulate import simulate_season
    from beefilter.smoother import run_smoother
    from beefilter.viterbi import viterbi
    from beefilter.worlds import world_config

    season, _ = simulate_season(dataclasses.replace(world_config("literature"), days=5), seed=3)
    obs, n = season.observations, season.num_cells
    out = {}
    for model in ("paper", "generative"):
        r = replay(obs, n, get_model(model).default_params(), filter=model, backend="xla")
        out[model + "_posterior"] = np.asarray(r.posterior_class_prob)
        out[model + "_daily"] = np.asarray(r.daily_class_prob)
    p = get_model("generative").default_params().replace(scan_echo=0.3, backfill_share=0.1, honey_capping=0.02)
    plan = plan_replay(obs, n, default_days(obs.t), Gates())
    sm = run_smoother(plan, p, Gates(), "generative")
    out["smoothed"] = np.asarray(sm.smoothed_class_prob)
    out["viterbi"] = np.asarray(viterbi(plan, p, Gates(), slot_gates=sm.slot_gates, filter="generative").state)
    seq = build_sequences(obs, n, np.arange(0, n, 5), np.full(len(obs), -1, np.int8))
    bits = int(seq.days.max()).bit_length()
    loss, grad = jax.jit(jax.value_and_grad(lambda q, s: unsupervised_terms(q, s, bits).sum()))(p, group_days(seq))
    out["loss"] = np.asarray(loss)
    out.update({"grad_" + k: np.asarray(v) for k, v in grad.to_dict().items()})
    return out


SCRIPT = ("import os, sys, numpy as np, test_default_compiler as t\n"
          "assert t.OPT_FLAG not in os.environ.get('XLA_FLAGS', '')  # compiled as users compile\n"
          "np.savez(sys.argv[1], **t.kernel_outputs())")


def test_kernels_at_the_default_optimisation_equal_the_tests_build(tmp_path):
    flags = os.environ.get("XLA_FLAGS", "")
    assert f"{OPT_FLAG}=0" in flags  # the suite's own level, which this process compiles at
    env = dict(os.environ, XLA_FLAGS=" ".join(f for f in flags.split() if not f.startswith(OPT_FLAG)))
    path = tmp_path / "default.npz"
    subprocess.run([sys.executable, "-c", SCRIPT, str(path)], check=True, env=env, cwd=Path(__file__).parent)
    with np.load(path) as f:
        users = dict(f)
    tests = kernel_outputs()
    assert users.keys() == tests.keys() and len(users) > 10
    for key, want in tests.items():
        if key == "viterbi":
            # a path is an argmax: equal but where two paths' scores tie to rounding
            assert (users[key] == want).mean() > 0.999, key
        elif key.startswith("grad_") or key == "loss":
            np.testing.assert_allclose(users[key], want, rtol=1e-4, atol=1e-4, err_msg=key)
        else:
            np.testing.assert_allclose(users[key], want, atol=1e-5, err_msg=key)
    assert np.abs(tests["generative_posterior"] - tests["paper_posterior"]).max() > 0.1  # two models, not one
