"""Running a test script in float64.  JAX fixes its precision when it starts, so a float64
check (finite differences, closed forms) runs in its own process."""
import os
import subprocess
import sys


def run_in_float64(script: str) -> str:
    """Run ``script`` with ``JAX_ENABLE_X64=1``; return its standard output (fails on error)."""
    env = dict(os.environ, JAX_ENABLE_X64="1")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout
