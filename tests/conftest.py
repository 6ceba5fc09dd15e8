"""Tests compile in memory only: ``beefilter.cli.main`` would otherwise turn on JAX's
persistent compilation cache in the user's cache folder for the rest of the test process
(``beefilter.cache``); tests/test_cold_start.py turns it on in processes of its own."""
import os

os.environ.setdefault("BEEFILTER_COMPILATION_CACHE", "0")
