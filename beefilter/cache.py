"""Where beefilter keeps what it builds once per machine: its compiled native kernels
(``beefilter.native``), JAX's compiled programs, and the compiled replay's model tables
(``beefilter.tables_cache``).

Both live under ``$BEEFILTER_CACHE`` (default ``$XDG_CACHE_HOME/beefilter``, else
``~/.cache/beefilter``).  The command line turns on JAX's persistent compilation cache there
(``enable_compilation_cache``), so that a second run of any command compiles none of the
programs the first one compiled: the scan, the smoother, Viterbi, the objectives and the
fixed-step filter alike; so do the experiments that fit many seasons, whose fits share their
programs across seasons of about one size (``sequences.bucketed``).
``BEEFILTER_COMPILATION_CACHE=0`` turns it and the tables' cache off.  The cache is trusted code: keep it in a folder
only you can write to (JAX's own warning).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path


def cache_dir() -> Path:
    """The root of beefilter's caches (not created here)."""
    root = os.environ.get("BEEFILTER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "beefilter")
    return Path(root)


def caching_on() -> bool:
    """Whether beefilter keeps what it builds (JAX's programs, ``tables_cache``'s tables):
    ``BEEFILTER_COMPILATION_CACHE`` is not ``0``."""
    return os.environ.get("BEEFILTER_COMPILATION_CACHE", "1") != "0"


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in ``cache_dir() / "xla"`` for every
    program, however quick its compile (a cold command line compiles tens of small ones);
    its folder, or None where ``BEEFILTER_COMPILATION_CACHE`` is ``0`` or JAX already has a
    cache folder of its own (``JAX_COMPILATION_CACHE_DIR``).

    Before JAX is imported this sets the environment variables JAX reads its options from
    when it is, so a command that never needs JAX (``beefilter params``) does not import it."""
    if not caching_on():
        return None
    folder = cache_dir() / "xla"
    options = {"jax_compilation_cache_dir": str(folder), "jax_persistent_cache_min_compile_time_secs": 0.0,
               "jax_persistent_cache_min_entry_size_bytes": -1}
    if "jax" not in sys.modules:
        given = os.environ.get("JAX_COMPILATION_CACHE_DIR")
        if given:
            return folder if given == str(folder) else None
        os.environ.update({k.upper(): str(v) for k, v in options.items()})
        return folder
    import jax

    if jax.config.jax_compilation_cache_dir:
        return folder if jax.config.jax_compilation_cache_dir == str(folder) else None
    for k, v in options.items():
        jax.config.update(k, v)
    return folder
