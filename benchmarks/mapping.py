"""Speed of the spatial map on a full synthetic comb side (462 tiles, ~33 000 detections a scan).

Side by side in one run: the initial map from 20 scans (Algorithms 2-3) and map updates with
later scans (Algorithm 4), against the bars (2 minutes, 2 s per scan); and Algorithm 1 as the
mapping runs it (candidate translations binned at 0.5 mm, pair-count prescreen) against every
candidate tried, both with the same fixed-point refinement, on the same per-tile image pairs.

    python benchmarks/mapping.py [--updates 10]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from beefilter.comb import hex_lattice  # noqa: E402
from detection.cellmap import MapConfig  # noqa: E402
from detection.initial_map import build_initial_map  # noqa: E402
from detection.map_update import update_map  # noqa: E402
from detection.registration import register  # noqa: E402
from detection.scans import SyntheticScanConfig, paper_tile_grid, simulate_scans  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=10)
    args = ap.parse_args(argv)
    grid = paper_tile_grid()
    scans = simulate_scans(hex_lattice(420, 220, 5.3), grid, SyntheticScanConfig(scans=20 + args.updates), seed=0)
    config = MapConfig()

    t = time.perf_counter()
    cells, _ = build_initial_map(scans[:20], grid, config)
    init_s = time.perf_counter() - t
    update_s = []
    for s in range(20, len(scans)):
        t = time.perf_counter()
        cells = update_map(cells, scans[s], s, grid.footprint, config).cells
        update_s.append(time.perf_counter() - t)

    # Algorithm 1 on the 190 image pairs of 5 tile locations, both ways
    pairs = [(scans[i].xy[scans[i].of_tile(k)], scans[j].xy[scans[j].of_tile(k)])
             for k in (40, 150, 230, 310, 420) for i in range(20) for j in range(i + 1, 20)]
    t = time.perf_counter()
    fast = [register(a, b, 4.4, shift_resolution=0.5, pair_share=0.5) for a, b in pairs]
    fast_s = (time.perf_counter() - t) / len(pairs)
    t = time.perf_counter()
    literal = [register(a, b, 4.4) for a, b in pairs]
    literal_s = (time.perf_counter() - t) / len(pairs)
    agree = np.mean([np.linalg.norm(f.translation - g.translation) < 1e-6 for f, g in zip(fast, literal)])

    rows = [("initial map, 20 scans (s)", init_s, 120.0),
            ("update, one scan: mean (s)", float(np.mean(update_s)), 2.0),
            ("update, one scan: max (s)", float(np.max(update_s)), 2.0)]
    print(f"machine: {machine()}")
    print(f"{grid.num_tiles} tiles, {np.mean([len(s) for s in scans]):.0f} detections per scan, {len(cells)} cells")
    print(f"{'what':<32} {'time':>9} {'bar':>7} {'time/bar':>9}")
    for name, value, bar in rows:
        print(f"{name:<32} {value:>9.2f} {bar:>7.1f} {value / bar:>9.2f}")
    print(f"Algorithm 1 per image pair: as mapped {fast_s * 1e3:.2f} ms, every candidate {literal_s * 1e3:.2f} ms "
          f"(ratio {literal_s / fast_s:.1f}x); the same translation on {agree:.1%} of {len(pairs)} pairs")
    print(json.dumps({"benchmark": "mapping", "machine": machine(), "initial_map_s": init_s,
                      "update_mean_s": float(np.mean(update_s)), "update_max_s": float(np.max(update_s)),
                      "register_ms": fast_s * 1e3, "register_every_candidate_ms": literal_s * 1e3,
                      "register_speedup": literal_s / fast_s, "register_agreement": float(agree)}))


if __name__ == "__main__":
    main()
