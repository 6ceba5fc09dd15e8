"""A fixed-step filter: every cell observed once per day, the workload of generic HMM tools.

Where the observation process is regular (a benchmark, a daily camera) the replay's waves
are unnecessary: all ``B`` cells step together, one prediction and one likelihood weighting
per day, normalised with a running log normaliser as dynamax does.  The prediction is the
dense ``(B, 43) @ (43, 43)`` product with ``transition_matrix(chain)``: on XLA:CPU the matmul
is faster than the path form's gather (``predict_one_day``, ``O(43)`` per cell).
Differentiable; ``keep="last"`` drops the ``(T, B, 43)`` history.

``filter_fixed_step_into`` writes the history into a caller's buffer, donated and handed
back, instead of a fresh array.  On the CPU a fresh 344 MB output (B = 100 000, T = 20) is
first-touched page by page, about 5x slower than writing touched memory here
(benchmarks/kernel_variants.py), which costs more than the filter;
a batch loop that passes the previous call's buffer back in skips it (benchmarks/peers.py).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .transition import Chain, transition_matrix


def _observe(beliefs: jnp.ndarray, lik: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Weight ``(B, 43)`` beliefs by likelihood rows and normalise (an all-zero row stays zero);
    returns the beliefs and each row's log normaliser."""
    joint = beliefs * lik
    z = jnp.sum(joint, axis=-1, keepdims=True)
    safe = jnp.where(z > 0, z, 1.0)
    return joint / safe, jnp.log(safe[:, 0])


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
    matrix = transition_matrix(chain).astype(initial_probs.dtype)
    first, ll0 = _observe(initial_probs, likelihoods[0])

    def step(carry, lik):
        b, ll = carry
        b, lz = _observe(b @ matrix, lik)
        return (b, ll + lz), (b if keep == "all" else None)

    (last, ll), hist = jax.lax.scan(step, (first, ll0), likelihoods[1:])
    if keep == "all":
        return jnp.concatenate([first[None], hist]), ll
    return last, ll


@partial(jax.jit, donate_argnums=3)
def filter_fixed_step_into(initial_probs: jnp.ndarray, chain: Chain, likelihoods: jnp.ndarray, out: jnp.ndarray):
    """``filter_fixed_step(..., keep="all")`` written into ``out`` ``(T, B, 43)`` float32.

    ``out`` is donated: do not use it after the call; use the returned buffer (for instance as
    the next call's ``out``).  Returns ``(filtered, marginal_loglik)`` like ``filter_fixed_step``.
    """
    matrix = transition_matrix(chain).astype(initial_probs.dtype)
    first, ll0 = _observe(initial_probs, likelihoods[0])
    out = jax.lax.dynamic_update_slice(out, first[None].astype(out.dtype), (0, 0, 0))

    def step(t, carry):
        b, ll, buf = carry
        b, lz = _observe(b @ matrix, likelihoods[t])
        return b, ll + lz, jax.lax.dynamic_update_slice(buf, b[None], (t, 0, 0))

    _, ll, out = jax.lax.fori_loop(1, likelihoods.shape[0], step, (first, ll0, out))
    return out, ll
