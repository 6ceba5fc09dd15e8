"""Settings of every test process (and the subprocesses they start, which inherit them).

Tests compile in memory only: ``beefilter.cli.main`` would otherwise turn on JAX's
persistent compilation cache in the user's cache folder for the rest of the test process
(``beefilter.cache``); tests/test_cold_start.py turns it on in processes of its own.

Tests compile with XLA's backend optimisation off: the suite is bound by compiling, not by
running (a default ``beefilter fit`` of a small season: 53 of its 62 s in XLA), and at level
0 it took 6 min 53 s against 9 min 15 s at the default, on 2 cores, every test passing.  The
level changes the machine code, not the program or its float32 arithmetic; what users run is
compiled at the default level, so tests/test_default_compiler.py compares the main kernels
compiled that way with the same kernels compiled here.
"""
import os

os.environ.setdefault("BEEFILTER_COMPILATION_CACHE", "0")
OPT_FLAG = "--xla_backend_optimization_level"
if OPT_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {OPT_FLAG}=0".strip()
