"""The season viewer at scale: page size, build time, load time and the time to change the day
in headless Chromium, for simulated seasons of many combs side by side.

A season of ``k`` combs is ``k`` simulated ``paper``-world seasons (seeds 0..k-1, 2 806 cells
each) laid out on a grid, replayed by ``beefilter replay`` (with ``--smooth`` unless
``--no-smooth``) and written by ``beefilter view``; the page is then opened from disk in
Debian's Chromium and the day stepped through ``window.beefilterView.setDay`` (the slider's own
handler), timing each redraw inside the page (``performance.now``).

    python benchmarks/view.py --combs 12 143 --no-smooth-above 40000

Ends with one line of JSON.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from beefilter.observations import Observations  # noqa: E402
from beefilter.season import Season, write_season  # noqa: E402
from beefilter.simulate import SeasonConfig, simulate_season  # noqa: E402
from beefilter.view import headless_chromium  # noqa: E402


def many_combs(k: int) -> Season:
    """``k`` simulated seasons as one: combs on a grid 450 x 250 mm apart, rows merged by time."""
    seasons = [simulate_season(SeasonConfig(), seed=s) for s in range(k)]
    cols = int(np.ceil(np.sqrt(k)))
    xy, radius, t, cell, sensor, score, conf = [], [], [], [], [], [], []
    offset = 0
    for j, (season, _) in enumerate(seasons):
        xy.append(season.xy + np.array([450.0 * (j % cols), -250.0 * (j // cols)]))
        radius.append(season.radius)
        o = season.observations
        t.append(o.t), cell.append(o.cell + offset), sensor.append(o.sensor), score.append(o.score)
        conf.append(o.position_confidence)
        offset += season.num_cells
    t = np.concatenate(t)
    order = np.argsort(t, kind="stable")
    obs = Observations.from_arrays(t[order], np.concatenate(cell)[order], np.concatenate(sensor)[order],
                                   np.concatenate(score)[order], np.concatenate(conf)[order])
    return Season(np.concatenate(xy), np.concatenate(radius), obs, np.zeros(offset, np.int8))


def browser_timings(page: Path, steps: int = 24) -> dict:
    driver = headless_chromium(browser_log=True)
    try:
        driver.set_page_load_timeout(600)
        t0 = time.perf_counter()
        driver.get(page.as_uri())
        while not driver.execute_script("return !!(window.beefilterView && window.beefilterView.ready)"):
            if driver.execute_script("return window.beefilterView ? window.beefilterView.errors : []"):
                raise RuntimeError(driver.execute_script("return window.beefilterView.errors"))
            time.sleep(0.02)
        ready = time.perf_counter() - t0
        ms = driver.execute_script("""
            const v = window.beefilterView, out = [];
            for (let s = 0; s < arguments[0]; s++) {
              const t = performance.now(); v.setDay(s % v.D); out.push(performance.now() - t);
            }
            return out;""", steps)
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    ms = np.asarray(ms[2:])  # the first redraws compile the page's loops
    return {"load_s": ready, "day_change_ms_median": float(np.median(ms)), "day_change_ms_max": float(ms.max()),
            "console_errors": len(errors)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--combs", type=int, nargs="+", default=[12])
    ap.add_argument("--no-smooth-above", type=int, default=40_000,
                    help="replay without --smooth above this many cells (the smoother's memory)")
    args = ap.parse_args()
    info = machine()
    print("machine:", info)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k in args.combs:
            season = many_combs(k)
            s, b, v = tmp / f"s{k}.h5", tmp / f"b{k}.h5", tmp / f"v{k}.html"
            write_season(s, season)
            smooth = season.num_cells <= args.no_smooth_above
            cmd = [sys.executable, "-m", "beefilter.cli", "replay", str(s), "-o", str(b), "-q", "--no-fit"] + \
                (["--smooth"] if smooth else [])
            subprocess.run(cmd, check=True)
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "beefilter.cli", "view", str(b), "-o", str(v)], check=True,
                           stdout=subprocess.DEVNULL)
            build = time.perf_counter() - t0
            row = {"cells": season.num_cells, "rows": len(season.observations), "days": 25, "smoothed": smooth,
                   "page_mb": v.stat().st_size / 1e6, "view_command_s": build, **browser_timings(v)}
            rows.append(row)
            print(f"done {row['cells']} cells", flush=True)
    print(f"{'cells':>8} {'rows':>9} {'smoothed':>8} {'page MB':>8} {'view s':>7} {'load s':>7} "
          f"{'day ms (median)':>15} {'day ms (max)':>12} {'errors':>6}")
    for r in rows:
        print(f"{r['cells']:>8} {r['rows']:>9} {str(r['smoothed']):>8} {r['page_mb']:>8.1f} {r['view_command_s']:>7.1f} "
              f"{r['load_s']:>7.2f} {r['day_change_ms_median']:>15.1f} {r['day_change_ms_max']:>12.1f} {r['console_errors']:>6}")
    print(json.dumps({"benchmark": "view", "machine": info, "results": rows}))


if __name__ == "__main__":
    main()
