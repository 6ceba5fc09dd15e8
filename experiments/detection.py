"""Cell detection on the real observation-hive images of shared/data/real-comb (MIT, see its
LICENSE; read in place) and on rendered combs.  Centres matched one-to-one
(Hungarian) within 15 px on the real images, within a quarter pitch on rendered ones.

    python -m experiments.detection

Both detectors: the CHT alone (``detection.hough``) and the lattice detector
(``detection.lattice``, the default of ``beefilter detect`` and ``beefilter map``).  Each is
cross-validated honestly: a grid of its parameters is scored on one image, the best (by F1)
is applied to the other, both ways (``cross_validate``).  On rendered combs
(``detection.render``) both are scored at 0.5x-2x zoom, rotated, under- and over-exposed,
with more bees and more capped cells, 3 seeds each.  Writes experiments/results/detection.md
(no image is written there: the images stay in shared/).  ``--overlay DIR`` draws, for each real
image, where the lattice detector at its defaults agrees with the marks and where it errs, into
DIR, a folder of the user's, with the images' LICENSE beside the drawings (they show the images).
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from detection.evaluate import match_centres, matched_pairs
from detection.hough import HoughConfig, detect_cells_hough
from detection.lattice import FAINT, INFERRED, LatticeConfig, detect_cells_lattice
from detection.pitch import estimate_pitch
from detection.render import Condition, render_comb

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-comb"
RESULTS = Path(__file__).resolve().parent / "results"

# The grids of the cross-validation: each detector's defaults and their neighbours in the
# parameters that decide which circles are kept (and, for the lattice, where its centres go).
HOUGH_GRID = {"canny_high": (30.0, 40.0, 50.0), "accumulator_fraction": (0.06, 0.08, 0.10),
              "min_distance": (0.7, 0.75, 0.8)}
LATTICE_GRID = {"accumulator_fraction": (0.04, 0.05, 0.06), "seed_neighbours": (3, 4, 5), "weak_snap": (0.2, 0.25, 0.3),
                "centre_pull": (0.0, 1.0, 3.0)}
# the out-of-focus gate (detection.focus) set by hand, and the same grid with the gate tuned too:
# an image sharp all over cannot tell its value
GATE_GRID = {**LATTICE_GRID, "min_sharpness": (0.0, 0.5)}

CONDITIONS = {
    "base (45 px, 6 bees)": Condition(),
    "0.5x zoom": Condition(pitch=22.5),
    "2x zoom": Condition(pitch=90.0, size=(1200, 1600)),
    "rotated 10 deg": Condition(angle=10.0),
    "rotated 25 deg": Condition(angle=25.0),
    "under-exposed (x0.5)": Condition(gain=0.5),
    "over-exposed (x1.3 + 20)": Condition(gain=1.3, offset=20.0),
    "no bees": Condition(bees=0),
    "15 bees": Condition(bees=15),
    "half the cells capped": Condition(capped_share=0.5),
    "top quarter out of focus": Condition(out_of_focus=0.25),
}


def _hough(config: dict, pitch: float):
    return lambda image: detect_cells_hough(image, HoughConfig(pitch_px=pitch, **config))


def _lattice(config: dict, pitch: float):
    return lambda image: detect_cells_lattice(image, LatticeConfig(hough=HoughConfig(pitch_px=pitch), **config))


DETECTORS = {"hough": (_hough, HOUGH_GRID), "lattice": (_lattice, LATTICE_GRID),
             "lattice, out-of-focus gate tuned too": (_lattice, GATE_GRID)}


def _centres(det) -> np.ndarray:
    return np.stack([det.center_x, det.center_y], 1)


def cross_validate(images: list[tuple[str, np.ndarray, np.ndarray]], detector: str) -> list[dict]:
    """For each image: the grid's best configuration on every other image (by F1; of equal F1, the
    one with more parameters at their defaults: a value the tuning image cannot tell apart stays
    the default), scored on this one.  ``images``: ``(name, grey image, marked centres (K, 2))``."""
    make, grid = DETECTORS[detector]
    defaults = HoughConfig() if detector == "hough" else LatticeConfig()
    pitches = {name: estimate_pitch(img) for name, img, _ in images}
    configs = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    scores = {(name, i): match_centres(_centres(make(c, pitches[name])(img)), marked, tolerance=15)
              for name, img, marked in images for i, c in enumerate(configs)}
    out = []
    for name, _, _ in images:
        for train, _, _ in images:
            if train != name:
                best = max(range(len(configs)), key=lambda i: (
                    scores[(train, i)]["f1"], sum(v == getattr(defaults, k) for k, v in configs[i].items())))
                out.append({"tuned_on": train, "scored_on": name, "config": configs[best], **scores[(name, best)]})
    return out


def real_image_rows(images, border: str = "keep") -> list[dict]:
    """Each detector at its defaults on each image: scores, seconds, and where its false
    detections lie (more than 0.75 pitch from every marked cell: where the annotation marks none)."""
    rows = []
    for name, img, marked in images:
        pitch = estimate_pitch(img)
        hough = HoughConfig(border=border)
        for detector, fn in (("hough", lambda im: detect_cells_hough(im, hough)),
                             ("lattice", lambda im: detect_cells_lattice(im, LatticeConfig(hough=hough))),
                             ("lattice, no out-of-focus gate",
                              lambda im: detect_cells_lattice(im, LatticeConfig(hough=hough, min_sharpness=0.0)))):
            start = time.perf_counter()
            det = fn(img)
            seconds = time.perf_counter() - start
            m = match_centres(_centres(det), marked, tolerance=15)
            far = cKDTree(marked).query(_centres(det))[0] > 0.75 * pitch
            labels = {lab: int((det.label == lab).sum()) for lab in (FAINT, INFERRED)}
            rows.append({"image": name, "detector": detector, "pitch": pitch, "seconds": seconds,
                         "far_from_marked": int(far.sum()), **labels, **m})
    return rows


def synthetic_rows(seeds: int = 3) -> list[dict]:
    """Both detectors at their defaults on every rendered condition: recall of the cells in focus
    that no bee covers, precision against every cell in focus (a detection at a covered cell's
    centre is a cell; one in the blurred band is not, as the real images are marked)."""
    rows = []
    for name, condition in CONDITIONS.items():
        for detector, fn in (("hough", detect_cells_hough), ("lattice", detect_cells_lattice)):
            recall, precision = [], []
            for seed in range(seeds):
                comb = render_comb(condition, seed)
                found = _centres(fn(comb.image))
                tolerance = 0.25 * condition.pitch
                recall.append(match_centres(found, comb.centres[comb.visible & comb.in_focus], tolerance)["recall"])
                precision.append(match_centres(found, comb.centres[comb.in_focus], tolerance)["precision"])
            r, p = float(np.mean(recall)), float(np.mean(precision))
            rows.append({"condition": name, "detector": detector, "recall": r, "precision": p,
                         "f1": 2 * r * p / (r + p) if r + p else 0.0, **dataclasses.asdict(condition)})
    return rows


def _read_images():
    images = []
    for path in sorted(REAL.glob("*.png")):
        marked = np.array([[c["center_x"], c["center_y"]] for c in json.loads(path.with_suffix(".json").read_text())])
        images.append((path.name, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), marked))
    return images


def report(images) -> list[str]:
    """The markdown of results/detection.md."""
    lines = ["# Cell detection on the real-comb images and on rendered combs", "",
             "Command: `python -m experiments.detection`; real images matched within 15 px.", "",
             "## Real images, each detector at its defaults", "",
             "| image | detector | marked | detected | recall | precision | F1 | error (px) | false, > 0.75 pitch from "
             "every marked cell | faint / inferred | seconds |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in real_image_rows(images):
        extra = f"{r[FAINT]} / {r[INFERRED]}" if r["detector"].startswith("lattice") else ""
        false = r["detected"] - r["true_positives"]
        lines.append(f"| {r['image']} | {r['detector']} | {r['marked']} | {r['detected']} | {r['recall']:.3f} | "
                     f"{r['precision']:.3f} | {r['f1']:.3f} | {r['mean_error_px']:.1f} | {r['far_from_marked']} of "
                     f"{false} | {extra} | {r['seconds']:.2f} |")
    lines += ["", "## Cells cut by the image border dropped (`border=\"drop\"`)", "",
              "| image | detector | detected | recall | precision | F1 |", "|---|---|---|---|---|---|"]
    for r in real_image_rows(images, border="drop"):
        lines.append(f"| {r['image']} | {r['detector']} | {r['detected']} | {r['recall']:.3f} | {r['precision']:.3f} | "
                     f"{r['f1']:.3f} |")
    for detector, (_, grid) in DETECTORS.items():
        lines += ["", f"## Cross-validated, {detector}: tuned on one image, scored on the other", "",
                  "Grid: " + ", ".join(f"{k} {v}" for k, v in grid.items()) +
                  f" ({int(np.prod([len(v) for v in grid.values()]))} configurations; the best by F1 on the tuning "
                  "image).", "",
                  "| tuned on | scored on | " + " | ".join(grid) + " | recall | precision | F1 |",
                  "|---|---|" + "---|" * len(grid) + "---|---|---|"]
        for r in cross_validate(images, detector):
            values = " | ".join(f"{r['config'][k]:g}" for k in grid)
            lines.append(f"| {r['tuned_on']} | {r['scored_on']} | {values} | {r['recall']:.3f} | {r['precision']:.3f} | "
                         f"{r['f1']:.3f} |")
    lines += ["", "## Rendered combs (`detection.render`), 3 seeds, each detector at its defaults", "",
              "Recall of the cells in focus that no bee covers; precision against every cell in focus.", "",
              "| condition | CHT recall / precision / F1 | lattice recall / precision / F1 |", "|---|---|---|"]
    rows = synthetic_rows()
    for name in CONDITIONS:
        h, lat = (next(r for r in rows if r["condition"] == name and r["detector"] == d) for d in ("hough", "lattice"))
        lines.append(f"| {name} | {h['recall']:.3f} / {h['precision']:.3f} / {h['f1']:.3f} | "
                     f"{lat['recall']:.3f} / {lat['precision']:.3f} / {lat['f1']:.3f} |")
    return lines + [""]


# BGR colours of the overlay
MATCHED, FALSE, MISSED = (255, 0, 0), (0, 0, 255), (0, 255, 255)


def error_overlay(image: np.ndarray, detected: np.ndarray, marked: np.ndarray, tolerance: float = 15.0,
                  scale: float = 0.6) -> np.ndarray:
    """``image`` (grey, ``(H, W)``) in colour, scaled by ``scale``: a blue ring at each detection
    matched to a marked cell, a red ring at each false detection, a yellow dot at each marked
    cell no detection matched.  ``detected``: ``(D, 2)``; ``marked``: ``(G, 2)`` pixel centres."""
    det_i, mark_i = matched_pairs(detected, marked, tolerance)
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    radius = max(int(round(0.35 * estimate_pitch(image))), 4)
    matched = np.zeros(len(detected), bool)
    matched[det_i] = True
    for xy, ok in zip(np.asarray(detected), matched):
        cv2.circle(out, tuple(int(round(v)) for v in xy), radius, MATCHED if ok else FALSE, 3)
    for j in sorted(set(range(len(marked))) - set(mark_i)):
        cv2.circle(out, tuple(int(round(v)) for v in marked[j]), max(radius // 3, 3), MISSED, -1)
    return cv2.resize(out, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


def write_overlays(images, folder: Path) -> list[Path]:
    """``error_overlay`` of the lattice detector at its defaults for each real image, as
    ``folder/<image>_errors.png``, with the images' LICENSE.txt copied beside them."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(REAL / "LICENSE.txt", folder / "LICENSE.txt")
    paths = []
    for name, img, marked in images:
        path = folder / f"{Path(name).stem}_errors.png"
        cv2.imwrite(str(path), error_overlay(img, _centres(detect_cells_lattice(img)), marked))
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--overlay", type=Path, metavar="DIR",
                        help="also draw each real image's matched, false and missed cells into DIR")
    args = parser.parse_args(argv)
    images = _read_images()
    if args.overlay is not None:
        for path in write_overlays(images, args.overlay):
            print(f"wrote {path}")
    lines = report(images)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "detection.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
