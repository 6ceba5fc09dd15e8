"""Many replays at once: a batch of seasons sharded over devices, and parameter sweeps.

``replay_seasons`` pads the plans of several seasons to one shape, stacks them on a leading
*season* axis and runs the replay scan under ``vmap``; with more than one device the season
axis is sharded over a 1-D ``jax.sharding.Mesh`` (``NamedSharding``), so each device replays
its share of seasons and nothing crosses devices.  ``replay_sweep`` replays one season under
a batch of parameter sets at once (``vmap`` over a ``ModelParams`` whose leaves are ``(B,)``
arrays), the sweep a researcher runs while tuning.

Both return exactly what ``replay.run_plan`` returns per season / parameter set (the
tests compare them).

Several hosts: after ``jax.distributed.initialize`` (and, on CPUs, the ``gloo`` collectives),
``jax.devices()`` lists every process's devices; each process calls ``replay_seasons`` with
the same plans, supplies only its own shards (``jax.make_array_from_callback``), and the
results are gathered to every process (``multihost_utils.process_allgather``).
``examples/multihost_replay.py`` is a runnable example.
"""
from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import states as S
from .model import PAPER, BroodModel, get_model
from .params import Gates, ModelParams
from .replay import ReplayResult, _scan_chunks, final_beliefs, pad_plan, result_from_slots
from .schedule import Chunks, Plan, belief_rows, empty_chunks, widened


@partial(jax.jit, static_argnames=("gates", "model"))
def _seasons_jit(params: ModelParams, gates: Gates, beliefs, chunks, model: BroodModel = PAPER):
    return jax.vmap(lambda b, c: _scan_chunks(params, gates, b, c, model=model))(beliefs, chunks)


@partial(jax.jit, static_argnames=("gates", "model"))
def _sweep_jit(param_batch: ModelParams, gates: Gates, beliefs, chunks, model: BroodModel = PAPER):
    return jax.vmap(lambda p: _scan_chunks(p, gates, beliefs, chunks, model=model))(param_batch)


def replay_seasons(plans: list[Plan], params: ModelParams | None = None, gates: Gates = Gates(),
                   devices=None, filter: str | BroodModel = "paper") -> list[ReplayResult]:
    """Replay planned seasons together, the season axis sharded over ``devices`` (default: all).

    The plans must share a chunk size (plan them with the same ``chunk_size``).  ``filter``:
    the model (``beefilter.model``) or its name, as in ``replay.run_plan``.
    """
    model = get_model(filter)
    params = model.default_params() if params is None else params
    if len({p.chunks.cell.shape[1] for p in plans}) != 1:
        raise ValueError("plans must share one chunk_size")
    devices = list(jax.devices() if devices is None else devices)
    num = -(-len(plans) // len(devices)) * len(devices)  # a multiple of the device count
    chunks_n = max(p.chunks.cell.shape[0] for p in plans)
    rows = belief_rows(max(p.num_cells for p in plans))
    padded = [pad_plan(p, chunks_n) for p in plans]
    # Seasons that only fill the last device's share: every slot is padding (the dummy row).
    width = max(p.chunks.untracked.shape[-1] for p in padded)
    filler = empty_chunks(chunks_n, padded[0].chunks.cell.shape[1], rows - 1, width)
    stacked = [widened(p.chunks, width) for p in padded] + [filler] * (num - len(padded))
    chunks = Chunks(*(np.stack(field) for field in zip(*stacked)))
    beliefs = np.full((num, rows, S.NUM_STATES), 1.0 / S.NUM_STATES, np.float32)
    mesh = Mesh(np.asarray(devices), ("seasons",))
    shard = NamedSharding(mesh, PartitionSpec("seasons"))
    # Each process hands over only the shards of its own devices (all of them on one host).
    put = lambda a: jax.make_array_from_callback(a.shape, shard, lambda index: a[index])  # noqa: E731
    chunks, beliefs = Chunks(*(put(np.asarray(a)) for a in chunks)), put(beliefs)
    carry, (cls, integ, log_z, _) = _seasons_jit(params, gates, beliefs, chunks, model)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        carry, cls, integ, log_z = multihost_utils.process_allgather((carry, cls, integ, log_z), tiled=True)
    final = final_beliefs(*carry, model)
    cls, integ, log_z = (np.asarray(a) for a in (cls, integ, log_z))
    return [result_from_slots(padded[i], cls[i], integ[i], log_z[i], final[i]) for i in range(len(plans))]


def stack_params(param_sets: list[ModelParams]) -> ModelParams:
    """One ``ModelParams`` whose leaves are ``(B,)`` arrays, for ``replay_sweep``."""
    fields = [f.name for f in dataclasses.fields(ModelParams)]
    return ModelParams(**{k: jnp.asarray([float(getattr(p, k)) for p in param_sets], jnp.float32) for k in fields})


def replay_sweep(plan: Plan, param_sets: list[ModelParams], gates: Gates = Gates(),
                 filter: str | BroodModel = "paper") -> list[ReplayResult]:
    """Replay one planned season under every parameter set at once (``vmap`` over parameters),
    under the model ``filter`` (``beefilter.model``, or its name)."""
    model = get_model(filter)
    rows = belief_rows(plan.num_cells)
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    beliefs = jnp.full((rows, S.NUM_STATES), 1.0 / S.NUM_STATES, jnp.float32)
    carry, (cls, integ, log_z, _) = _sweep_jit(stack_params(param_sets), gates, beliefs, chunks, model)
    final = final_beliefs(*carry, model)
    cls, integ, log_z = (np.asarray(a) for a in (cls, integ, log_z))
    return [result_from_slots(plan, cls[i], integ[i], log_z[i], final[i]) for i in range(len(param_sets))]
