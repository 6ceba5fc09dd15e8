"""A fixed-step filter: every cell observed once per day, the workload of generic HMM tools.

Where the observation process is regular (a benchmark, a daily camera) the replay's waves
are unnecessary: all ``B`` cells step together, one ``predict_one_day`` (path form, ``O(43)``
per cell) and one likelihood weighting per day, normalised with a running log normaliser
as dynamax does.  Differentiable; ``keep="last"`` drops the ``(T, B, 43)`` history.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .transition import Chain, predict_one_day


@partial(jax.jit, static_argnames=("keep",))
def filter_fixed_step(initial_probs: jnp.ndarray, chain: Chain, likelihoods: jnp.ndarray, keep: str = "all"):
    """Filter ``B`` cells over ``T`` daily steps.

    Args:
        initial_probs: ``(B, 43)`` beliefs before the first observation (the first step observes
            them directly, as dynamax's ``hmm_filter`` does with ``initial_probs``).
        chain: the transition model.
        likelihoods: ``(T, B, 43)`` ``p(z_t | state)`` rows (not logs).
        keep: ``"all"`` returns the filtered beliefs of every step, ``"last"`` only the final ones.

    Returns:
        ``(filtered, marginal_loglik)``: ``(T, B, 43)`` (or ``(B, 43)``) and ``(B,)``.
    """
    def observe(b, lik):
        joint = b * lik
        z = jnp.sum(joint, axis=-1, keepdims=True)
        safe = jnp.where(z > 0, z, 1.0)
        return joint / safe, jnp.log(safe[:, 0])

    first, ll0 = observe(initial_probs, likelihoods[0])

    def step(carry, lik):
        b, ll = carry
        b, lz = observe(predict_one_day(b, chain), lik)
        return (b, ll + lz), (b if keep == "all" else None)

    (last, ll), hist = jax.lax.scan(step, (first, ll0), likelihoods[1:])
    if keep == "all":
        return jnp.concatenate([first[None], hist]), ll
    return last, ll
