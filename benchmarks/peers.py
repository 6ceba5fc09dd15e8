"""The engine against its peers on one fixed-step workload, side by side in one run.

Workload: B cells x T days, every cell observed every day, the paper's transition matrix,
random likelihood rows.  Each peer runs in this process and produces the full filtered
beliefs; each is checked against a float64 reference on 50 cells before timing.  Peers:
dynamax's ``hmm_filter`` under ``jit(vmap)`` (its public API), hmmlearn's C++ forward pass
(``_hmmc.forward_scaling``, per cell), a batched numpy loop and a per-cell numpy loop (the
slow per-cell peers are timed on a subset: their rate does not depend on B).  Ceilings of
this machine, measured in the same run: a large float32 matmul (flops) and a large copy
(memory bandwidth), turned into cell-steps per second of a dense (B,43)@(43,43) step.
Gradients: the log-likelihood's gradient with respect to the transition parameters, the
engine (its own reverse pass on the default backend; autodiff of the scan on the XLA one) vs
dynamax (w.r.t. its transition matrix).

    python benchmarks/peers.py [--cells 100000 --steps 20]

The engine runs on its default backend (``filter_fixed_step``'s ``backend="auto"``: the compiled
kernel of ``beefilter.native`` where it builds) and, side by side, on its pure-JAX scan
(``backend="xla"``).  Each is also run with its history written into a reused buffer
(``filter_fixed_step_into``: no fresh pages to fault in).  The scan is also run in a child
process started with ``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>``, with the
cells sharded over one host device per core (``jax.sharding``), the way ``beefilter.batch``
spreads seasons; the compiled kernel shares its cells out over the cores itself.

Needs the benchmark extras: pip install dynamax hmmlearn.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import best_of, machine  # noqa: E402

from beefilter import ModelParams  # noqa: E402
from beefilter.native import available as native_available, unavailable_reason as native_reason  # noqa: E402
from beefilter.fixed_step import filter_fixed_step, filter_fixed_step_into  # noqa: E402
from beefilter.transition import build_chain, transition_matrix  # noqa: E402

K = 43


def reference(init, T, lik):
    """float64, one cell at a time."""
    out = np.zeros(lik.shape, np.float64)
    for i in range(lik.shape[1]):
        b = init[i] * lik[0, i]
        out[0, i] = b / b.sum()
        for t in range(1, lik.shape[0]):
            b = (out[t - 1, i] @ T) * lik[t, i]
            out[t, i] = b / b.sum()
    return out


def per_cell_numpy(init, T, lik):
    out = np.empty(lik.shape, np.float32)
    for i in range(lik.shape[1]):
        b = init[i] * lik[0, i]
        b /= b.sum()
        out[0, i] = b
        for t in range(1, lik.shape[0]):
            b = (b @ T) * lik[t, i]
            b /= b.sum()
            out[t, i] = b
    return out


def batched_numpy(init, T, lik):
    out = np.empty(lik.shape, np.float32)
    b = init * lik[0]
    b /= b.sum(1, keepdims=True)
    out[0] = b
    for t in range(1, lik.shape[0]):
        b = (b @ T) * lik[t]
        b /= b.sum(1, keepdims=True)
        out[t] = b
    return out


def sharded_engine(B: int, T_: int) -> dict:
    """Child mode: the engine into a reused buffer, cells sharded over all (host) devices, in
    both layouts."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    mesh = Mesh(np.asarray(jax.devices()), ("cells",))
    rng = np.random.default_rng(0)
    chain = build_chain(ModelParams())
    lik = rng.uniform(0.05, 1.0, (T_, B, K)).astype(np.float32)
    init = np.full((B, K), 1.0 / K, np.float32)
    out = {"devices": len(jax.devices())}
    full = np.asarray(filter_fixed_step(jnp.asarray(init), chain, jnp.asarray(lik), backend="xla")[0])
    for layout, to_layout, spec in (("cells", lambda a: a, P(None, "cells", None)),
                                    ("states", lambda a: np.ascontiguousarray(np.swapaxes(a, -1, -2)), P(None, None, "cells"))):
        steps = NamedSharding(mesh, spec)
        lik_d = jax.device_put(to_layout(lik), steps)
        init_d = jax.device_put(to_layout(init), NamedSharding(mesh, P(*spec[1:])))
        holder = [jax.device_put(np.zeros(lik_d.shape, np.float32), steps)]

        def run_into():
            holder[0], _ = filter_fixed_step_into(init_d, chain, lik_d, holder[0], layout=layout, backend="xla")
            jax.block_until_ready(holder[0])

        run_into()
        got = np.asarray(holder[0])
        got = got if layout == "cells" else np.swapaxes(got, -1, -2)
        out[layout] = {"rate": B * T_ / best_of(run_into, 3), "max_diff_vs_unsharded": float(np.abs(got - full).max())}
        holder.clear()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--slow-cells", type=int, default=2000, help="subset for the per-cell peers")
    ap.add_argument("--sharded-engine-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.sharded_engine_only:
        print(json.dumps(sharded_engine(args.cells, args.steps)))
        return
    from dynamax.hidden_markov_model.inference import hmm_filter
    from hmmlearn import _hmmc

    B, T_ = args.cells, args.steps
    rng = np.random.default_rng(0)
    params = ModelParams()
    chain = build_chain(params)
    T = np.asarray(transition_matrix(chain), np.float32)
    lik = rng.uniform(0.05, 1.0, (T_, B, K)).astype(np.float32)
    init = np.full((B, K), 1.0 / K, np.float32)
    rates, check = {}, {}
    ref = reference(init[:50].astype(np.float64), T.astype(np.float64), lik[:, :50].astype(np.float64))

    # the engine, on its default backend and on the pure-JAX scan
    lik_j, init_j = jnp.asarray(lik), jnp.asarray(init)
    for key, backend in (("engine", "auto"), ("engine_xla", "xla")):
        run = lambda b=backend: jax.block_until_ready(filter_fixed_step(init_j, chain, lik_j, backend=b))  # noqa: E731
        out = np.asarray(run()[0])
        check[key] = float(np.abs(out[:, :50] - ref).max())
        rates[key] = B * T_ / best_of(run, 3)
        del out
        # writing into its previous output (a batch loop's steady state: no fresh pages)
        holder = [jnp.zeros((T_, B, K), jnp.float32)]

        def run_into(b=backend):
            holder[0], ll = filter_fixed_step_into(init_j, chain, lik_j, holder[0], backend=b)
            jax.block_until_ready(holder[0])

        run_into()
        check[key + "_reused_buffer"] = float(np.abs(np.asarray(holder[0])[:, :50] - ref).max())
        rates[key + "_reused_buffer"] = B * T_ / best_of(run_into, 3)
        holder.clear()  # frees the buffer
    # state-major: (43, B) beliefs, (T, 43, B) likelihoods and history, into a reused buffer
    lik_s = jnp.asarray(np.ascontiguousarray(lik.transpose(0, 2, 1)))
    init_s = jnp.asarray(np.ascontiguousarray(init.T))
    holder = [jnp.zeros((T_, K, B), jnp.float32)]

    def run_states():
        holder[0], ll = filter_fixed_step_into(init_s, chain, lik_s, holder[0], layout="states")
        jax.block_until_ready(holder[0])

    run_states()
    check["engine_states_reused_buffer"] = float(np.abs(np.asarray(holder[0])[:, :, :50].transpose(0, 2, 1) - ref).max())
    rates["engine_states_reused_buffer"] = B * T_ / best_of(run_states, 3)
    holder.clear()
    # what the layout costs a caller holding (T, B, 43) arrays: one transpose in, one out
    swap = jax.jit(lambda a: jnp.swapaxes(a, -1, -2))
    jax.block_until_ready(swap(lik_j))
    transpose_s = best_of(lambda: jax.block_until_ready(swap(lik_j)), 3)
    rates["engine_states_with_transposes"] = B * T_ / (B * T_ / rates["engine_states_reused_buffer"] + 2 * transpose_s)
    check["engine_states_with_transposes"] = check["engine_states_reused_buffer"]
    import os
    import subprocess

    cores = os.cpu_count() or 1
    child = subprocess.run([sys.executable, __file__, "--sharded-engine-only", "--cells", str(B), "--steps", str(T_)],
                           env=dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={cores}"),
                           capture_output=True, text=True, check=True)
    sharded = json.loads(child.stdout.strip().splitlines()[-1])
    rates["engine_xla_sharded_reused_buffer"] = sharded["cells"]["rate"]
    check["engine_xla_sharded_reused_buffer"] = check["engine_xla_reused_buffer"] + sharded["cells"]["max_diff_vs_unsharded"]
    rates["engine_states_sharded_reused_buffer"] = sharded["states"]["rate"]
    check["engine_states_sharded_reused_buffer"] = check["engine_xla_reused_buffer"] + sharded["states"]["max_diff_vs_unsharded"]

    # dynamax, vmapped over cells (its layout: (B, T, K) log-likelihoods)
    log_lik = jnp.asarray(np.log(lik).transpose(1, 0, 2))
    dyn = jax.jit(jax.vmap(lambda ll: hmm_filter(jnp.ones(K) / K, jnp.asarray(T), ll).filtered_probs))
    d = np.asarray(jax.block_until_ready(dyn(log_lik)))
    check["dynamax"] = float(np.abs(d[:50].transpose(1, 0, 2) - ref).max())
    rates["dynamax"] = B * T_ / best_of(lambda: jax.block_until_ready(dyn(log_lik)), 2)
    del d

    # hmmlearn, per cell (C++ forward pass with scaling)
    sub = args.slow_cells
    lik64 = lik[:, :sub].astype(np.float64)
    start, T64 = np.full(K, 1.0 / K), T.astype(np.float64)

    def hmml():
        return [_hmmc.forward_scaling(start, T64, lik64[:, i].copy())[1] for i in range(sub)]

    h = hmml()
    check["hmmlearn"] = float(np.abs(np.stack(h[:50], 1) - ref).max())
    rates["hmmlearn"] = sub * T_ / best_of(hmml, 2)
    rates["per_cell_numpy"] = sub * T_ / best_of(lambda: per_cell_numpy(init[:sub], T, lik[:, :sub]), 1)
    check["per_cell_numpy"] = float(np.abs(per_cell_numpy(init[:50], T, lik[:, :50]) - ref).max())
    rates["batched_numpy"] = B * T_ / best_of(lambda: batched_numpy(init, T, lik), 2)
    check["batched_numpy"] = float(np.abs(batched_numpy(init[:50], T, lik[:, :50]) - ref).max())

    # gradients of the log-likelihood w.r.t. the transition parameters
    from beefilter.constrain import from_unconstrained, to_unconstrained

    free = to_unconstrained(params, ("egg_cannibalism", "larva_cannibalism", "capped_cannibalism",
                                      "egg_emergence", "worker_drone_ratio"))

    for key, layout, backend, i0, l0 in (("engine_grad", "cells", "auto", init_j, lik_j),
                                         ("engine_xla_grad", "cells", "xla", init_j, lik_j),
                                         ("engine_states_grad", "states", "xla", init_s, lik_s)):
        def eng_ll(fr, layout=layout, backend=backend, i0=i0, l0=l0):
            chain_f = build_chain(from_unconstrained(fr, params))
            return jnp.sum(filter_fixed_step(i0, chain_f, l0, keep="last", layout=layout, backend=backend)[1])

        eg = jax.jit(jax.grad(eng_ll))
        jax.block_until_ready(eg(free))
        rates[key] = B * T_ / best_of(lambda: jax.block_until_ready(eg(free)), 2)
    del lik_s
    dyn_ll = jax.jit(jax.grad(lambda A: jnp.sum(jax.vmap(lambda ll: hmm_filter(jnp.ones(K) / K, A, ll).marginal_loglik)(log_lik))))
    A = jnp.asarray(T)
    jax.block_until_ready(dyn_ll(A))
    rates["dynamax_grad"] = B * T_ / best_of(lambda: jax.block_until_ready(dyn_ll(A)), 2)

    # ceilings of this machine
    n = 4096
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda x: x @ x)
    jax.block_until_ready(mm(a))
    flops = 2 * n ** 3 / best_of(lambda: jax.block_until_ready(mm(a)), 3)
    big = np.ones(256 * 1024 * 1024 // 4, np.float32)
    dst = np.empty_like(big)
    bandwidth = 2 * big.nbytes / best_of(lambda: np.copyto(dst, big), 3)
    dense_ceiling = flops / (2 * K * K)
    memory_ceiling = bandwidth / (2 * K * 4)  # read the likelihood row, write the belief row
    native = "native" if native_available() else "xla (no native kernel: " + native_reason() + ")"
    figures = {
        "cells": B, "steps": T_, "engine_backend": native, "cell_steps_per_s": rates,
        "max_abs_error_vs_float64": check,
        "ratio_vs_dynamax": rates["engine"] / rates["dynamax"],
        "ratio_vs_per_cell": rates["engine"] / rates["per_cell_numpy"],
        "fraction_of_dense_ceiling": rates["engine"] / dense_ceiling,
        "fraction_of_memory_ceiling": rates["engine"] / memory_ceiling,
        "grad_ratio_vs_dynamax": rates["engine_grad"] / rates["dynamax_grad"],
        "ratio_vs_dynamax_reused_buffer": rates["engine_reused_buffer"] / rates["dynamax"],
        "ratio_vs_per_cell_reused_buffer": rates["engine_reused_buffer"] / rates["per_cell_numpy"],
        "fraction_of_dense_ceiling_reused_buffer": rates["engine_reused_buffer"] / dense_ceiling,
        "fraction_of_memory_ceiling_reused_buffer": rates["engine_reused_buffer"] / memory_ceiling,
        "ratio_vs_hmmlearn": rates["engine"] / rates["hmmlearn"],
        "ratio_vs_batched_numpy": rates["engine"] / rates["batched_numpy"],
        "xla_ratio_vs_dynamax": rates["engine_xla"] / rates["dynamax"],
        "xla_ratio_vs_dynamax_reused_buffer": rates["engine_xla_reused_buffer"] / rates["dynamax"],
        "xla_ratio_vs_dynamax_sharded": rates["engine_xla_sharded_reused_buffer"] / rates["dynamax"],
        "xla_ratio_vs_dynamax_states_sharded": rates["engine_states_sharded_reused_buffer"] / rates["dynamax"],
        "xla_grad_ratio_vs_dynamax": rates["engine_xla_grad"] / rates["dynamax_grad"],
        "native_over_xla": rates["engine"] / rates["engine_xla"],
        "native_over_xla_reused_buffer": rates["engine_reused_buffer"] / rates["engine_xla_reused_buffer"],
        "native_over_xla_grad": rates["engine_grad"] / rates["engine_xla_grad"],
        "sharded_devices": sharded["devices"],
        "sgemm_gflops": flops / 1e9, "copy_gb_per_s": bandwidth / 1e9,
        "dense_ceiling_cell_steps_per_s": dense_ceiling, "memory_ceiling_cell_steps_per_s": memory_ceiling,
    }
    # the bars, for each way of running the engine that produces the full filtered beliefs
    figures["bars"] = {
        mode: {"x_dynamax": rates[key] / rates["dynamax"], "x_per_cell": rates[key] / rates["per_cell_numpy"],
               "fraction_of_dense_ceiling": rates[key] / dense_ceiling,
               "grad_x_dynamax": rates["engine_grad"] / rates["dynamax_grad"],
               "met": bool(rates[key] >= 10 * rates["dynamax"] and rates[key] >= 50 * rates["per_cell_numpy"]
                           and rates[key] >= 0.3 * dense_ceiling and rates["engine_grad"] >= 3 * rates["dynamax_grad"])}
        for mode, key in (("fresh_output", "engine"), ("reused_buffer", "engine_reused_buffer"))}
    print(f"machine: {machine()}")
    print(f"workload: {B} cells x {T_} days, full filtered beliefs; engine backend: {native}")
    print(f"{'peer':<37} {'cell-steps/s':>13} {'engine x':>9} {'max err':>9}")
    for k in ("engine", "engine_reused_buffer", "engine_xla", "engine_xla_reused_buffer",
              "engine_xla_sharded_reused_buffer", "engine_states_reused_buffer", "engine_states_with_transposes",
              "engine_states_sharded_reused_buffer", "dynamax", "hmmlearn", "batched_numpy", "per_cell_numpy"):
        print(f"{k:<37} {rates[k]:>13.3g} {rates['engine'] / rates[k]:>9.1f} {check[k]:>9.1e}")
    for k in ("engine_grad", "engine_xla_grad", "engine_states_grad"):
        print(f"{k:<37} {rates[k]:>13.3g} {rates[k] / rates['dynamax_grad']:>9.1f}  (x dynamax grad)")
    print(f"{'dynamax grad':<37} {rates['dynamax_grad']:>13.3g}")
    print(f"ceilings: sgemm {flops / 1e9:.0f} GFLOP/s -> dense step {dense_ceiling:.3g} cell-steps/s; "
          f"copy {bandwidth / 1e9:.0f} GB/s -> {memory_ceiling:.3g} cell-steps/s (likelihood in, belief out)")
    print(f"engine: {figures['ratio_vs_dynamax']:.1f}x dynamax, {figures['ratio_vs_per_cell']:.0f}x the per-cell loop, "
          f"{figures['fraction_of_dense_ceiling']:.0%} of the dense ceiling, "
          f"{figures['fraction_of_memory_ceiling']:.0%} of the memory ceiling, gradient "
          f"{figures['grad_ratio_vs_dynamax']:.1f}x dynamax's; into a reused buffer "
          f"{figures['ratio_vs_dynamax_reused_buffer']:.1f}x dynamax, "
          f"{figures['fraction_of_dense_ceiling_reused_buffer']:.0%} of the dense ceiling")
    print("bars (10x dynamax, 50x per cell, 30% of the dense ceiling, gradient 3x dynamax's) met: "
          + ", ".join(f"{mode} {'yes' if b['met'] else 'no'}" for mode, b in figures["bars"].items()))
    print(json.dumps({"benchmark": "peers", "machine": machine(), **figures}))


if __name__ == "__main__":
    main()
