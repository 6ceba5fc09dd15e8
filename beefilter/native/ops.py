"""The compiled fixed-step filter as JAX operations (``jax.ffi``), differentiable by its own
reverse pass (``custom_vjp``).

Same contract as ``fixed_step.filter_fixed_step`` in the cells layout, float32 only:
``init (B, 43)``, ``lik (T, B, 43)`` and a ``Chain``.  The reverse pass keeps the filtered
history as its residual (``T x B x 43`` floats, as ``lax.scan``'s autodiff does) and returns
the cotangents of the chain's three vectors, of ``init`` and of the likelihoods; the last two
only where they are differentiated (symbolic zeros), since writing a ``(T, B, 43)`` cotangent
nobody reads would cost as much as the pass itself.  No forward-mode (``jvp``) rule.
Under ``vmap`` the kernel runs once per batch element (``vmap_method="sequential"``).
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ..transition import Chain
from . import available, unavailable_reason

F32 = jnp.float32


def _require(lik: jnp.ndarray, init: jnp.ndarray) -> None:
    if not available():
        raise RuntimeError(f"beefilter's compiled kernels are unavailable: {unavailable_reason()}")
    if lik.ndim != 3 or lik.shape[0] < 1 or lik.shape[2] != 43 or init.shape != lik.shape[1:]:
        raise ValueError(f"likelihoods {lik.shape} and initial beliefs {init.shape}: expected (T >= 1, B, 43) "
                         "and (B, 43)")


def _chain32(chain: Chain) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    return tuple(jnp.asarray(x, F32) for x in chain)


def forward(init: jnp.ndarray, chain: Chain, lik: jnp.ndarray, keep_all: bool) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(history (T, B, 43) or last (B, 43), loglik (B,))``; not differentiable (see ``filter``)."""
    _require(lik, init)
    t, b, k = lik.shape
    shape = (t, b, k) if keep_all else (b, k)
    call = jax.ffi.ffi_call("beefilter_fixed_step_forward",
                            (jax.ShapeDtypeStruct(shape, F32), jax.ShapeDtypeStruct((b,), F32)),
                            vmap_method="sequential")
    return call(init.astype(F32), *_chain32(chain), lik.astype(F32), keep_all=np.int64(keep_all))


def forward_into(init: jnp.ndarray, chain: Chain, lik: jnp.ndarray, out: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``forward(..., keep_all=True)`` with the history written into ``out`` (aliased: donate it)."""
    _require(lik, init)
    if out.shape != lik.shape or out.dtype != F32:
        raise ValueError(f"out {out.shape} {out.dtype}: expected {lik.shape} float32")
    call = jax.ffi.ffi_call("beefilter_fixed_step_forward_into",
                            (jax.ShapeDtypeStruct(lik.shape, F32), jax.ShapeDtypeStruct((lik.shape[1],), F32)),
                            input_output_aliases={5: 0}, vmap_method="sequential")
    return call(init.astype(F32), *_chain32(chain), lik.astype(F32), out)


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _filter(keep_all: bool, init, chain, lik):
    return forward(init, chain, lik, keep_all)


def _filter_fwd(keep_all, init, chain, lik):
    i, l = init.value, lik.value
    c = Chain(*(x.value for x in chain))
    hist, ll = forward(i, c, l, True)
    # Which input cotangents to compute, carried as (static) shapes: residuals are arrays.
    wants = (jnp.zeros((int(init.perturbed),), F32), jnp.zeros((int(lik.perturbed),), F32))
    return ((hist if keep_all else hist[-1]), ll), (i, c, l, hist, wants)


def _filter_bwd(keep_all, res, cts):
    init, chain, lik, hist, (want_init, want_lik) = res
    g_out, g_ll = cts
    none = jnp.zeros((0,), F32)
    g_out = none if isinstance(g_out, SymbolicZero) else g_out.astype(F32)
    g_hist, g_last = (g_out, none) if keep_all else (none, g_out)
    g_ll = none if isinstance(g_ll, SymbolicZero) else g_ll.astype(F32)
    call = jax.ffi.ffi_call("beefilter_fixed_step_backward",
                            (jax.ShapeDtypeStruct(init.shape if want_init.shape[0] else (0,), F32),
                             jax.ShapeDtypeStruct(lik.shape if want_lik.shape[0] else (0,), F32),
                             jax.ShapeDtypeStruct((3, init.shape[-1]), F32)),
                            vmap_method="sequential")
    d_init, d_lik, d_chain = call(init.astype(F32), *_chain32(chain), lik.astype(F32), hist, g_hist, g_last, g_ll)
    d_chain_t = Chain(*(d_chain[i].astype(x.dtype) for i, x in enumerate(chain)))
    d_init = d_init.astype(init.dtype) if want_init.shape[0] else jnp.zeros_like(init)
    d_lik = d_lik.astype(lik.dtype) if want_lik.shape[0] else jnp.zeros_like(lik)
    return d_init, d_chain_t, d_lik


_filter.defvjp(_filter_fwd, _filter_bwd, symbolic_zeros=True)


def filter(init: jnp.ndarray, chain: Chain, lik: jnp.ndarray, keep_all: bool = True) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The fixed-step filter, compiled and differentiable (reverse mode).

    Args:
        init: ``(B, 43)`` beliefs observed at the first step.
        chain: the transition model.
        lik: ``(T, B, 43)`` likelihood rows.
        keep_all: return the ``(T, B, 43)`` history, else the last ``(B, 43)`` beliefs.

    Returns:
        ``(filtered, loglik)`` with ``loglik (B,)``, float32.
    """
    return _filter(bool(keep_all), init, chain, lik)
