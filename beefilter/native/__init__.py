"""The engine's compiled CPU kernels: built from source on first use, then cached.

Two hot paths, each with the same results as its JAX version (tests/test_native*.py):

- ``fixed_step.cc``, an XLA FFI target: the fixed-step filter's day (prediction, weighting,
  normaliser, history write) fused into one pass per block of cells, split over the cores,
  with its reverse pass for gradients (``beefilter.native.ops``, used by
  ``fixed_step.filter_fixed_step``);
- ``replay.cc``, called through ctypes on numpy arrays: the season replay in one pass over the
  time-ordered stream (``beefilter.native.replay``, used by ``replay.replay``).

Both are C++ against the XLA FFI headers that ship with jaxlib, compiled here with the
system's C++ compiler (``$CXX``, else ``c++``) for this CPU (``-march=native``) into
``$BEEFILTER_CACHE`` (default ``~/.cache/beefilter``), keyed by the sources, the flags, jax's
version and the CPU, and written to a temporary file then renamed, so a concurrent or
interrupted build never leaves a half-written library.

Everything that uses them falls back to the pure-JAX kernels when they cannot be built (no
compiler, another platform): ``available()`` says which, ``unavailable_reason()`` why.  Set
``BEEFILTER_NATIVE=0`` to never build or use them, ``BEEFILTER_NATIVE_THREADS`` to cap the cores.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from ..cache import cache_dir

SOURCES = tuple(Path(__file__).with_name(f) for f in ("fixed_step.cc", "replay.cc"))
HEADERS = (Path(__file__).with_name("vec.h"),)
FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread", "-fno-math-errno",
         "-fno-trapping-math", "-fassociative-math", "-fno-signed-zeros")
TARGETS = {"beefilter_fixed_step_forward": "BeefilterFixedStepForward",
           "beefilter_fixed_step_forward_into": "BeefilterFixedStepForwardInto",
           "beefilter_fixed_step_backward": "BeefilterFixedStepBackward"}

_lock = threading.Lock()
_state: dict = {}


class NativeUnavailable(RuntimeError):
    """The compiled kernels cannot be built or loaded here."""


def _cpu_signature() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        keep = [ln for ln in lines if ln.startswith(("model name", "flags"))][:2]
        return "\n".join(keep)
    except OSError:
        return platform.processor()


def _compiler() -> str:
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")
    if not cxx:
        raise NativeUnavailable("no C++ compiler found (set CXX)")
    return cxx


def build() -> Path:
    """Compile the kernels for this machine unless a cached build exists; its path."""
    import jax

    cxx = _compiler()
    include = jax.ffi.include_dir()
    version = subprocess.run([cxx, "--version"], check=False, capture_output=True, text=True).stdout.splitlines()[:1]
    texts = [p.read_text() for p in SOURCES + HEADERS]
    key = hashlib.sha256("\0".join([*texts, " ".join(FLAGS), jax.__version__, cxx, *version,
                                    _cpu_signature()]).encode()).hexdigest()[:16]
    target = cache_dir() / f"kernels-{key}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    print("beefilter: compiling its native kernels for this machine (once, a few seconds)", file=sys.stderr)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        done = subprocess.run([cxx, *FLAGS, f"-I{include}", *map(str, SOURCES), "-o", tmp], check=False, capture_output=True,
                              text=True)
        if done.returncode != 0:
            raise NativeUnavailable(f"compiling {' '.join(map(str, SOURCES))} failed:\n{done.stderr[:3000]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def _load() -> None:
    import jax

    from .. import transition

    lib = ctypes.CDLL(str(build()))
    lib.beefilter_fixed_step_num_states.restype = ctypes.c_int64
    pred = np.zeros(43, np.int64)
    lib.beefilter_fixed_step_predecessors(pred.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)))
    if lib.beefilter_fixed_step_num_states() != 43 or not np.array_equal(pred, transition.PREDECESSOR):
        raise NativeUnavailable(f"{SOURCES[0]}: its path table differs from beefilter.transition.PREDECESSOR")
    for name, symbol in TARGETS.items():
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, symbol)), platform="cpu")
    _state["lib"] = lib


def available() -> bool:
    """Whether the compiled kernels are built, checked and registered (builds them once)."""
    with _lock:
        if "ok" not in _state:
            if os.environ.get("BEEFILTER_NATIVE", "1") == "0":
                _state["ok"], _state["why"] = False, "disabled by BEEFILTER_NATIVE=0"
            else:
                try:
                    _load()
                    _state["ok"], _state["why"] = True, ""
                except (NativeUnavailable, OSError, AttributeError) as err:
                    _state["ok"], _state["why"] = False, str(err)
        return _state["ok"]


def library() -> ctypes.CDLL:
    """The loaded kernel library (after ``available()`` returned True)."""
    return _state["lib"]


def unavailable_reason() -> str:
    """Why ``available()`` is False ('' when it is True)."""
    available()
    return _state["why"]


BACKENDS = ("auto", "xla", "native")


def use_backend(backend: str, fits: bool = True, requirement: str = "") -> bool:
    """Whether a call with ``backend=`` (one of ``BACKENDS``) runs a compiled kernel.

    ``fits``: whether the call's inputs suit the kernel (``requirement`` says what it needs,
    for the error when ``"native"`` is asked of inputs that do not).  ``"auto"`` uses the
    kernel where it fits and is available; ``"native"`` insists; ``"xla"`` never uses it.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}: expected one of {BACKENDS}")
    if backend == "xla":
        return False
    if backend == "native":
        if not fits:
            raise ValueError(f"backend='native' {requirement}")
        if not available():
            raise RuntimeError(f"backend='native': {unavailable_reason()}")
        return True
    return fits and available()
