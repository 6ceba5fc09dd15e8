"""A tiny rendered hive for the ``map`` command's end-to-end tests: tiles, manifest, queen frames."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from beefilter.comb import hex_lattice
from detection.scans import hive_to_pixel

IMAGE_PX = (480, 270)
MM_PER_PX = 0.1  # 5.3 mm pitch -> 53 px, like the real-comb images


def render_tile(cells: np.ndarray, capped: np.ndarray, camera: np.ndarray, rng, bees: int = 0) -> np.ndarray:
    """One tile: dark open cells, lighter capped ones, and ``bees`` bees (grey ellipses about
    two cells long) over them, so that a detector misses the cells they cover."""
    img = np.full(IMAGE_PX[::-1], 200, np.uint8)
    for (u, v), cap in zip(hive_to_pixel(cells, camera, IMAGE_PX, MM_PER_PX), capped):
        if -30 < u < IMAGE_PX[0] + 30 and -30 < v < IMAGE_PX[1] + 30:
            cv2.circle(img, (int(round(u)), int(round(v))), 22, 170 if cap else 60, -1)
    for _ in range(bees):
        centre = (int(rng.uniform(0, IMAGE_PX[0])), int(rng.uniform(0, IMAGE_PX[1])))
        cv2.ellipse(img, centre, (60, 30), float(rng.uniform(0, 180)), 0, 360, 120, -1)
    img = cv2.add(img, rng.normal(0, 6, img.shape).clip(0, 255).astype(np.uint8))
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def write_hive(folder: Path, scans: int = 4, odometry_sd: float = 0.3, seed: int = 0, queen: bool = True,
               bees: int = 0):
    """A 90 x 50 mm comb seen by 3 x 3 tiles per scan, ``bees`` bees on each tile; returns
    (manifest path, true cells, laying cell)."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    cells = hex_lattice(90, 50, 5.3)
    capped = rng.random(len(cells)) < 0.1
    footprint = np.array(IMAGE_PX) * MM_PER_PX
    xs, ys = np.linspace(footprint[0] / 2, 90 - footprint[0] / 2, 3), np.linspace(footprint[1] / 2, 50 - footprint[1] / 2, 3)
    rows = []
    for s in range(scans):
        for k, (y, x) in enumerate((y, x) for y in ys for x in xs):
            nominal = np.array([x, y])
            actual = nominal + rng.normal(0, odometry_sd, 2)
            name = f"scan{s:02d}_tile{k:02d}.png"
            cv2.imwrite(str(folder / name), render_tile(cells, capped, actual, rng, bees))
            rows.append({"scan": s, "tile": k, "time": round(s * 0.4 + k * 5e-5, 6), "x_mm": x, "y_mm": y,
                         "image": name, "mm_per_px": MM_PER_PX})
    with open(folder / "tiles.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    spec = {"format": "beefilter.scans", "version": 1, "tiles": "tiles.csv",
            "hive": {"width": 90, "height": 50, "margin": 10}, "side": 0}
    laying = int(np.argmin(np.linalg.norm(cells - [45, 25], axis=1)))
    if queen:
        # the queen walks for 3 s, then stops 4 s with her abdomen over the laying cell (10 frames/s)
        heading = 30.0
        h = np.deg2rad(heading)
        thorax = cells[laying] + 4.0 * np.array([-np.sin(h), np.cos(h)])
        frames = []
        for i in range(70):
            t = 1.0 + i / 10.0
            pos = thorax + (np.array([0.0, 3.0 - t]) * 2.0 if t < 4.0 else 0.0)
            name = f"queen{i:03d}.png"
            cv2.imwrite(str(folder / name), np.full((64, 64, 3), 40, np.uint8))
            frames.append({"time": t / 86400.0, "x_mm": pos[0], "y_mm": pos[1], "heading_deg": heading, "image": name})
        with open(folder / "queen.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(frames[0]))
            w.writeheader()
            w.writerows(frames)
        spec["queen"] = "queen.csv"
    path = folder / "manifest.json"
    path.write_text(json.dumps(spec))
    return path, cells, laying
