"""The spatial map's acceptance (§4.3, §5.2) on synthetic detections of a full comb side.

    python -m experiments.mapping [--scans 73] [--seed 0] [--no-first]

One 420 x 220 mm side on a 5.3 mm hexagonal lattice, 462 overlapping tiles per scan
(``detection.scans.paper_tile_grid``), odometry noise 0.5 mm per tile and axis plus a slow
drift, 30% of cells missed and 5% false detections per tile, 73 scans
(``SyntheticScanConfig``).  The initial map is built from the first 20 scans, the other 53
update it.  A map cell's identity is the true cell within ``G / 2`` = 2.2 mm of it.
Measured: the initial map's recall, duplicates (a second map cell on a true cell), spurious
cells (no true cell within 2.2 mm) and position RMSE; the share of later true detections that
land on the map cell of their own cell; the detection-to-cell distances of Fig. A.18; times.
The paper's anchoring of Eq. 1 (``anchor="first"``) is run too, for comparison.

Writes experiments/results/mapping.md and mapping_distances.png.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from beefilter.comb import hex_lattice
from detection.cellmap import CellMap, MapConfig
from detection.initial_map import build_initial_map
from detection.map_update import update_map
from detection.scans import SyntheticScanConfig, paper_tile_grid, simulate_scans

RESULTS = Path(__file__).resolve().parent / "results"
HALF_CELL = 2.2


def map_quality(cells: CellMap, truth: np.ndarray) -> dict[str, float]:
    d, k = cKDTree(truth).query(cells.xy)
    ok = d < HALF_CELL
    distinct = np.unique(k[ok]).size
    return {"cells": len(cells), "recall": distinct / len(truth), "duplicates": (ok.sum() - distinct) / len(cells),
            "spurious": float((~ok).mean()), "rmse_mm": float(np.sqrt(np.mean(d[ok] ** 2)))}


def run(scans, grid, truth, config: MapConfig, updates: bool) -> dict:
    t = time.perf_counter()
    cells, assignment = build_initial_map(scans[:config.n_init], grid, config)
    out = {"init_s": time.perf_counter() - t, "initial": map_quality(cells, truth)}
    d, k = cKDTree(truth).query(cells.xy)
    got, real = np.concatenate(assignment), np.concatenate([s.truth for s in scans[:config.n_init]])
    ok = (real >= 0) & (got >= 0)
    out["init_assignment"] = float(((k[got[ok]] == real[ok]) & (d[got[ok]] < HALF_CELL)).sum() / (real >= 0).sum())
    if not updates:
        return out
    right = total = 0
    times, distances = [], []
    for s in range(config.n_init, len(scans)):
        t = time.perf_counter()
        u = update_map(cells, scans[s], s, grid.footprint, config)
        times.append(time.perf_counter() - t)
        cells = u.cells
        d, k = cKDTree(truth).query(cells.xy)
        real = scans[s].truth >= 0
        a = u.assignment[real]
        right += int(((a >= 0) & (k[np.maximum(a, 0)] == scans[s].truth[real]) & (d[np.maximum(a, 0)] < HALF_CELL)).sum())
        total += int(real.sum())
        distances.append(u.distance[np.isfinite(u.distance)])
    settled = cells.take(np.flatnonzero(cells.born <= len(scans) - 1 - config.grace_scans))
    out.update(update_s=float(np.mean(times)), update_max_s=float(np.max(times)), later_correct=right / total,
               final=map_quality(cells, truth), final_settled=map_quality(settled, truth),
               distances=np.concatenate(distances))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=73)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-first", action="store_true", help="skip the paper-anchoring comparison")
    args = ap.parse_args(argv)
    truth = hex_lattice(420, 220, 5.3)
    grid = paper_tile_grid()
    synth = SyntheticScanConfig(scans=args.scans)
    scans = simulate_scans(truth, grid, synth, seed=args.seed)
    print(f"{len(truth)} cells, {grid.num_tiles} tiles, {args.scans} scans, "
          f"{np.mean([len(s) for s in scans]):.0f} detections per scan")
    main_run = run(scans, grid, truth, MapConfig(), updates=True)
    first = None if args.no_first else run(scans, grid, truth, MapConfig(anchor="first"), updates=False)
    q = np.quantile(main_run["distances"], [0.5, 0.9, 0.99, 0.999])
    lines = ["# Spatial map on synthetic detections of a full comb side", "",
             f"Command: `python -m experiments.mapping --scans {args.scans} --seed {args.seed}`.", "",
             f"{len(truth)} true cells; 462 tiles of {grid.footprint[0]:.1f} x {grid.footprint[1]:.1f} mm; "
             f"odometry {synth.odometry_sd} mm/tile/axis + drift {synth.drift_sd} mm/tile random walk; "
             f"{synth.miss:.0%} missed, {synth.false_share:.0%} false detections per tile; "
             f"detection noise {synth.position_sd} mm; {args.scans} scans, the first 20 build the initial map.", "",
             "| initial map (20 scans) | anchor | cells | recall | duplicates | spurious | RMSE (mm) | detections on their cell | time (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in [("mean (default)", main_run), ("first (paper's Eq. 1 gauge)", first)]:
        if r is None:
            continue
        i = r["initial"]
        lines.append(f"| | {name} | {i['cells']} | {i['recall']:.4f} | {i['duplicates']:.4f} | {i['spurious']:.4f} | "
                     f"{i['rmse_mm']:.3f} | {r['init_assignment']:.4f} | {r['init_s']:.0f} |")
    f, fs = main_run["final"], main_run["final_settled"]
    lines += ["", "| updates (scans 21-73) | value |", "|---|---|",
              f"| later true detections on their own cell | {main_run['later_correct']:.5f} |",
              f"| update time per scan, mean / max (s) | {main_run['update_s']:.2f} / {main_run['update_max_s']:.2f} |",
              f"| final map: cells, recall, duplicates, spurious | {f['cells']}, {f['recall']:.4f}, {f['duplicates']:.4f}, {f['spurious']:.4f} |",
              f"| final map without cells still in their grace period | {fs['cells']}, {fs['recall']:.4f}, {fs['duplicates']:.4f}, {fs['spurious']:.4f} |",
              f"| detection-to-cell distance quantiles 50/90/99/99.9% (mm, Fig. A.18) | "
              f"{q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} / {q[3]:.2f} |", "",
              "Young cells (added by an update and not yet judged, see `MapConfig.min_hit_rate`) are mostly "
              "false detections; they are removed once judged, and `beefilter map` judges the remaining ones at "
              "the end of the season.", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "mapping.md").write_text("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.hist(main_run["distances"], bins=np.linspace(0, HALF_CELL, 45), color="tab:blue")
    ax.axvline(HALF_CELL, color="k", ls="--", lw=1)
    ax.set_xlabel("detection to map cell (mm)")
    ax.set_ylabel("detections")
    ax.set_title("Fig. A.18 analogue: synthetic side, scans 21-73")
    fig.tight_layout()
    fig.savefig(RESULTS / "mapping_distances.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
