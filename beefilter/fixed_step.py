"""A fixed-step filter: every cell observed once per day, the workload of generic HMM tools.

Where the observation process is regular (a benchmark, a daily camera) the replay's waves
are unnecessary: all ``B`` cells step together, one prediction and one likelihood weighting
per day, normalised with a running log normaliser as dynamax does.  The prediction is the
dense ``(B, 43) @ (43, 43)`` product with ``transition_matrix(chain)``: on XLA:CPU the matmul
is faster than the path form's gather (``predict_one_day``, ``O(43)`` per cell).
Differentiable; ``keep="last"`` drops the ``(T, B, 43)`` history.

``filter_fixed_step_into`` writes the history into a caller's buffer, donated and handed
back, instead of a fresh array.  On the CPU a fresh 344 MB output (B = 100 000, T = 20) is
first-touched page by page, 5-39x slower than writing touched memory in two runs here
(benchmarks/kernel_variants.py), which costs more than the filter;
a batch loop that passes the previous call's buffer back in skips it (benchmarks/peers.py).

``layout="states"`` keeps beliefs state-major, ``(43, B)``, and likelihoods and history as
``(T, 43, B)``: the prediction is ``T' @ b``, and every elementwise pass runs along the
cells, contiguous in memory, instead of along rows of 43 floats (not a multiple of the
vector width).  The normaliser is then a ``(1, 43) @ (43, B)`` product: XLA:CPU reduces over
a leading axis about 9x slower than it runs that product (measured in
benchmarks/kernel_variants.py).  Same numbers as ``layout="cells"``, transposed.

``backend="auto"`` (the default) runs the cells layout in float32 on the CPU through the
compiled kernel of ``beefilter.native`` when it could be built: one fused pass per block of
cells through all days, split over the cores, with its own reverse pass for ``jax.grad``
(no forward mode).  Otherwise, and with ``backend="xla"``, it runs the jitted scan below;
``backend="native"`` insists on the kernel.  Both give the same numbers to float32 rounding
(tests/test_native.py).  The kernel splits its cells over the cores itself: inputs sharded over
several devices are gathered for it (the result is replicated); ``backend="xla"`` keeps the
computation sharded.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from . import native
from .native import ops as native_ops
from .transition import Chain, transition_matrix

LAYOUTS = ("cells", "states")


def _native(backend: str, layout: str, dtype) -> bool:
    """Whether this call runs the compiled kernel (decided at trace time)."""
    fits = layout == "cells" and jnp.dtype(dtype) == jnp.float32 and jax.default_backend() == "cpu"
    return native.use_backend(backend, fits, "runs the cells layout in float32 on the CPU only")


def _observe(beliefs: jnp.ndarray, lik: jnp.ndarray, layout: str = "cells") -> tuple[jnp.ndarray, jnp.ndarray]:
    """Weight beliefs (``(B, 43)``, or ``(43, B)`` state-major) by likelihoods and normalise
    (an all-zero belief stays zero); returns the beliefs and each cell's log normaliser."""
    joint = beliefs * lik
    if layout == "states":
        z = jnp.ones((1, joint.shape[0]), joint.dtype) @ joint  # (1, B)
        safe = jnp.where(z > 0, z, 1.0)
        return joint / safe, jnp.log(safe[0])
    z = jnp.sum(joint, axis=-1, keepdims=True)
    safe = jnp.where(z > 0, z, 1.0)
    return joint / safe, jnp.log(safe[:, 0])


def _predictor(chain: Chain, dtype, layout: str):
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {LAYOUTS}")
    matrix = transition_matrix(chain).astype(dtype)
    if layout == "states":
        matrix_t = matrix.T
        return lambda b: matrix_t @ b
    return lambda b: b @ matrix


@partial(jax.jit, static_argnames=("keep", "layout", "backend"))
def filter_fixed_step(initial_probs: jnp.ndarray, chain: Chain, likelihoods: jnp.ndarray, keep: str = "all",
                      layout: str = "cells", backend: str = "auto"):
    """Filter ``B`` cells over ``T`` daily steps.

    Args:
        initial_probs: ``(B, 43)`` beliefs before the first observation (the first step observes
            them directly, as dynamax's ``hmm_filter`` does with ``initial_probs``).
        chain: the transition model.
        likelihoods: ``(T, B, 43)`` ``p(z_t | state)`` rows (not logs).
        keep: ``"all"`` returns the filtered beliefs of every step, ``"last"`` only the final ones.
        layout: ``"cells"`` as above; ``"states"`` takes and returns every belief and
            likelihood array state-major: ``(43, B)`` and ``(T, 43, B)``.
        backend: ``"auto"``, ``"xla"`` or ``"native"`` (see the module docstring).

    Returns:
        ``(filtered, marginal_loglik)``: ``(T, B, 43)`` (or ``(B, 43)``) and ``(B,)``.
    """
    if keep not in ("all", "last"):
        raise ValueError(f"keep {keep!r}: expected 'all' or 'last'")
    if _native(backend, layout, initial_probs.dtype):
        return native_ops.filter(initial_probs, chain, likelihoods, keep_all=keep == "all")
    predict = _predictor(chain, initial_probs.dtype, layout)
    first, ll0 = _observe(initial_probs, likelihoods[0], layout)

    def step(carry, lik):
        b, ll = carry
        b, lz = _observe(predict(b), lik, layout)
        return (b, ll + lz), (b if keep == "all" else None)

    (last, ll), hist = jax.lax.scan(step, (first, ll0), likelihoods[1:])
    if keep == "all":
        return jnp.concatenate([first[None], hist]), ll
    return last, ll


@partial(jax.jit, donate_argnums=3, static_argnames=("layout", "backend"))
def filter_fixed_step_into(initial_probs: jnp.ndarray, chain: Chain, likelihoods: jnp.ndarray, out: jnp.ndarray,
                           layout: str = "cells", backend: str = "auto"):
    """``filter_fixed_step(..., keep="all", layout=layout)`` written into ``out`` float32
    (``(T, B, 43)``, or ``(T, 43, B)`` state-major).

    ``out`` is donated: do not use it after the call; use the returned buffer (for instance as
    the next call's ``out``).  Returns ``(filtered, marginal_loglik)`` like ``filter_fixed_step``.
    Not differentiable on the native backend (use ``filter_fixed_step`` under ``jax.grad``).
    """
    if _native(backend, layout, initial_probs.dtype):
        return native_ops.forward_into(initial_probs, chain, likelihoods, out)
    predict = _predictor(chain, initial_probs.dtype, layout)
    first, ll0 = _observe(initial_probs, likelihoods[0], layout)
    out = jax.lax.dynamic_update_slice(out, first[None].astype(out.dtype), (0, 0, 0))

    def step(t, carry):
        b, ll, buf = carry
        b, lz = _observe(predict(b), likelihoods[t], layout)
        return b, ll + lz, jax.lax.dynamic_update_slice(buf, b[None], (t, 0, 0))

    _, ll, out = jax.lax.fori_loop(1, likelihoods.shape[0], step, (first, ll0, out))
    return out, ll
