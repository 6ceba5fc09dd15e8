"""Cold start: ``beefilter replay`` as a user runs it, a fresh process per run, end to end.

For each season size (synthetic streams as ``benchmarks/replay.py``'s: B/C/E mixed, irregular
times, daily snapshots), the season file is written first (not timed), then:

- ``cold`` / ``warm``: wall time of ``beefilter replay S.h5 -o B.h5 -q --no-fit`` in a fresh process,
  with an empty cache (JAX's compiled programs, ``beefilter.cache``, and the compiled replay's
  model tables, ``beefilter.tables_cache``) and with the cache the cold run left;
  the native kernels are built beforehand, as after installation;
- a breakdown of one warm run, from a profile of that same command in a child process
  (``python -m cProfile``, which slows the Python-heavy phases, tracing above all): read and
  validate (``read_season``), the validation ``replay`` repeats, the model tables
  (``model_tables``), the kernel (the compiled replay's calls), the totals (the premap fill and
  Eq. 7-8), the write (``write_beliefs``) and the rest (the interpreter, the imports, parsing);
- the default route on the default simulated season (``beefilter simulate``'s, 2 800 cells):
  ``beefilter replay S.h5 -o B.h5 -q``, which fits the season first, cold and warm, beside the
  same with ``--no-fit``;
- fresh processes: ``python -c pass``, ``import numpy, h5py``, ``beefilter --help``,
  ``beefilter params`` and the imports a replay needs;
- the in-process ``replay()`` (compiled replay, best of 2) and the per-cell float64 reference
  of the tests on 100 cells, as rows per second.

Ends with one JSON line.

    python benchmarks/cli.py [--sizes 40000 400000] [--per-cell 50] [--season CELLS:ROWS_PER_CELL ...]
"""
from __future__ import annotations

import argparse
import json
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from common import best_of, command_seconds, machine  # noqa: E402
from reference import reference_replay  # noqa: E402
from replay import stream  # noqa: E402

from beefilter import ModelParams, Observations, native, replay  # noqa: E402
from beefilter.season import Season, write_season  # noqa: E402

# phase -> (file suffix, function name) of the functions whose cumulative time it is
PHASES = {"read_validate": ("beefilter/season.py", "read_season"),
          "validate_again": ("beefilter/observations.py", "validate"),
          "tables": ("beefilter/native/replay.py", "model_tables"),
          "kernel": ("beefilter/native/replay.py", "replay_native"),
          "totals": ("beefilter/cli_replay.py", "_filtered_totals"),
          "write": ("beefilter/season.py", "write_beliefs")}


def synthetic_season(n: int, per_cell: int) -> Season:
    """``benchmarks/replay.py``'s stream of ``n`` cells on a square grid of cells."""
    obs = stream(n, per_cell)
    side = int(np.ceil(np.sqrt(n)))
    xy = np.stack([np.arange(n) % side, np.arange(n) // side], axis=1) * 5.4
    return Season(xy.astype(np.float64), np.full(n, 2.6), obs)


def run_cli(season: Path, out: Path, env: dict, profile: Path | None = None, fit: bool = False) -> float:
    cmd = [sys.executable] + (["-m", "cProfile", "-o", str(profile)] if profile else []) + \
          ["-m", "beefilter.cli", "replay", str(season), "-o", str(out), "-q"] + ([] if fit else ["--no-fit"])
    return command_seconds(cmd, env)


def breakdown(profile: Path, wall: float) -> dict[str, float]:
    """Seconds per phase (``PHASES``) of a profiled run of ``wall`` seconds."""
    stats = pstats.Stats(str(profile)).stats
    got = {}
    for phase, (suffix, name) in PHASES.items():
        got[phase] = sum(v[3] for (file, _, func), v in stats.items() if file.endswith(suffix) and func == name)
    # validate runs inside read_season and again in replay(): the second call's share
    suffix, name = PHASES["validate_again"]
    got["validate_again"] = sum(c[3] for (file, _, func), v in stats.items() if file.endswith(suffix) and func == name
                                for (cfile, _, cfunc), c in v[4].items()
                                if cfile.endswith("beefilter/replay.py") and cfunc == "replay")
    # replay_native's time holds the tables'
    out = {"read_validate": got["read_validate"], "validate_again": got["validate_again"], "tables": got["tables"],
           "kernel": got["kernel"] - got["tables"], "totals": got["totals"], "write": got["write"]}
    out["rest"] = wall - sum(out.values())  # the interpreter, imports, parsing, tracing elsewhere
    return out


def process_seconds(code: str, repeats: int = 3) -> float:
    """Shortest wall time of a fresh ``python -c code``."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - t)
    return best


def fresh_cache(root: Path) -> dict:
    """The environment of a run whose cache folder ``root`` holds the kernels already built (as
    after installation) and no compiled JAX programs yet."""
    root.mkdir()
    for so in native.cache_dir().glob("kernels-*.so"):
        shutil.copy2(so, root / so.name)
    # JAX's own cache folder, if the caller set one, would take the place of beefilter's
    return {"BEEFILTER_CACHE": str(root), "BEEFILTER_COMPILATION_CACHE": "1", "JAX_COMPILATION_CACHE_DIR": ""}


def default_route(tmp: Path) -> dict:
    """Seconds of ``beefilter replay`` on the default simulated season, cold and warm, with its
    default fit and with ``--no-fit``."""
    from beefilter.simulate import SeasonConfig, simulate_season

    season, _ = simulate_season(SeasonConfig(), seed=0)
    path, out = tmp / "default.h5", tmp / "default.beliefs.h5"
    write_season(path, season)
    env = fresh_cache(tmp / "cache-default")
    got = {"cells": season.num_cells, "rows": len(season.observations)}
    got["fit_cold_s"] = run_cli(path, out, env, fit=True)
    got["fit_warm_s"] = run_cli(path, out, env, fit=True)
    env = fresh_cache(tmp / "cache-default-nofit")
    got["no_fit_cold_s"] = run_cli(path, out, env)
    got["no_fit_warm_s"] = run_cli(path, out, env)
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[40_000, 400_000])
    ap.add_argument("--per-cell", type=int, default=50)
    ap.add_argument("--season", nargs="*", default=["34558:218"], metavar="CELLS:ROWS_PER_CELL",
                    help="further seasons (default one of 7.5 million rows, 34 558 cells)")
    args = ap.parse_args()
    if not native.available():
        raise SystemExit(f"the compiled kernels are needed: {native.unavailable_reason()}")
    shapes = [(n, args.per_cell) for n in args.sizes] + [tuple(int(x) for x in s.split(":")) for s in args.season]
    info = machine()
    print("machine:", info)
    ref_rate = None
    results = []
    start = process_seconds("pass")
    imports = process_seconds("import jax, beefilter.cli, beefilter.cli_replay, beefilter.native.replay, "
                              "beefilter.premap, beefilter.season")
    bare = process_seconds("import numpy, h5py")
    helps = process_seconds("from beefilter.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass")
    with tempfile.TemporaryDirectory() as tmp:  # season and beliefs files: hundreds of MB at 400 000 cells
        tmp = Path(tmp)
        params_s = process_seconds(f"from beefilter.cli import main\nmain(['params', '-o', {str(tmp / 'p.json')!r}])")
        for n, per_cell in shapes:
            season = synthetic_season(n, per_cell)
            obs = season.observations
            path, out = tmp / f"s{n}.h5", tmp / f"b{n}.h5"
            write_season(path, season)
            env_jax = fresh_cache(tmp / f"cache{n}")
            cold = run_cli(path, out, env_jax)
            warm = min(run_cli(path, out, env_jax) for _ in range(2))
            prof = tmp / f"p{n}.prof"
            profiled = run_cli(path, out, env_jax, prof)
            parts = breakdown(prof, profiled)
            replay(obs, n, filter="generative")
            inproc = best_of(lambda: replay(obs, n, filter="generative"), 2)
            if ref_rate is None:
                sub = obs.cell < 100
                small = Observations.from_arrays(obs.t[sub], obs.cell[sub], obs.sensor[sub], obs.score[sub],
                                                 obs.position_confidence[sub])
                t = time.perf_counter()
                reference_replay(ModelParams().to_dict(), 100, small.t, small.cell, small.sensor, small.score,
                                 small.position_confidence, np.arange(1.0, 26.0))
                ref_rate = len(small) / (time.perf_counter() - t)
            m = len(obs)
            results.append({"cells": n, "rows": m, "cold_s": cold, "warm_s": warm, "warm_rows_per_s": m / warm,
                            "profiled_s": profiled, "breakdown_s": parts, "in_process_s": inproc,
                            "in_process_rows_per_s": m / inproc, "warm_over_in_process": warm / inproc,
                            "warm_over_reference": m / warm / ref_rate})
            print(f"done {n} cells, {m} rows", flush=True)
        route = default_route(tmp)
    print(f"\nfresh processes, best of 3: python -c pass {start:.2f} s; import numpy, h5py {bare:.2f} s; "
          f"beefilter --help {helps:.2f} s ({helps / bare:.1f}x); beefilter params {params_s:.2f} s "
          f"({params_s / bare:.1f}x); everything replay imports {imports:.2f} s")
    print(f"per-cell float64 reference (the paper's filter, 100 cells): {ref_rate:.3g} rows/s")
    print(f"{'cells':>8} {'rows':>10} {'cold s':>7} {'warm s':>7} {'rows/s':>9} {'in-proc s':>9} "
          f"{'x in-proc':>9} {'x ref':>6} | a profiled warm run, s: " + " / ".join(results[0]["breakdown_s"]))
    for r in results:
        b = " / ".join(f"{v:.2f}" for v in r["breakdown_s"].values())
        print(f"{r['cells']:>8} {r['rows']:>10} {r['cold_s']:>7.2f} {r['warm_s']:>7.2f} {r['warm_rows_per_s']:>9.3g} "
              f"{r['in_process_s']:>9.2f} {r['warm_over_in_process']:>9.1f} {r['warm_over_reference']:>6.0f} | {b}")
    print(f"\nthe default route, beefilter replay S.h5 -o B.h5 on the default simulated season ({route['cells']} "
          f"cells, {route['rows']} rows): {route['fit_cold_s']:.1f} s cold, {route['fit_warm_s']:.1f} s warm, "
          f"its fit included; --no-fit {route['no_fit_cold_s']:.1f} s cold, {route['no_fit_warm_s']:.1f} s warm "
          f"({route['fit_warm_s'] / route['no_fit_warm_s']:.0f}x)")
    print(json.dumps({"benchmark": "cli", "machine": info, "filter": "generative (the CLI default)",
                      "python_start_s": start, "numpy_h5py_import_s": bare, "help_s": helps,
                      "help_over_numpy_h5py": helps / bare, "params_s": params_s,
                      "params_over_numpy_h5py": params_s / bare, "replay_imports_s": imports,
                      "reference_rows_per_s": ref_rate, "results": results, "default_route": route}))


if __name__ == "__main__":
    main()
