"""The CHT detector on the real observation-hive images of shared/data/real-comb (MIT, see its
LICENSE; read in place, never copied).  Centres matched one-to-one (Hungarian) within 15 px.

    python -m experiments.detection

Also cross-validates the detector's parameters honestly: a grid of HoughConfig values is
scored on one image, the best (by F1) is applied to the other, both ways (``cross_validate``).
Writes experiments/results/detection.md (no image is written: the images stay in shared/).
"""
from __future__ import annotations

import itertools
import json
from pathlib import Path

import cv2
import numpy as np

from detection.evaluate import match_centres
from detection.hough import HoughConfig, detect_cells_hough
from detection.pitch import estimate_pitch

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-comb"
RESULTS = Path(__file__).resolve().parent / "results"


# The grid of the cross-validation: the defaults' neighbours in each of the three thresholds
# that decide which circles are kept.
GRID = {"canny_high": (30.0, 40.0, 50.0), "accumulator_fraction": (0.06, 0.08, 0.10), "min_distance": (0.7, 0.75, 0.8)}


def _score(image, marked, config: HoughConfig) -> dict:
    det = detect_cells_hough(image, config)
    return match_centres(np.stack([det.center_x, det.center_y], 1), marked, tolerance=15)


def cross_validate(images: list[tuple[str, np.ndarray, np.ndarray]]) -> list[dict]:
    """For each image: the grid's best configuration on every other image (by F1), scored on
    this one. ``images``: ``(name, grey image, marked centres (K, 2))``."""
    pitches = {name: estimate_pitch(img) for name, img, _ in images}
    configs = [dict(zip(GRID, values)) for values in itertools.product(*GRID.values())]
    f1 = {(name, i): _score(img, marked, HoughConfig(pitch_px=pitches[name], **c))["f1"]
          for name, img, marked in images for i, c in enumerate(configs)}
    out = []
    for name, img, marked in images:
        for train, _, _ in images:
            if train == name:
                continue
            best = max(range(len(configs)), key=lambda i: f1[(train, i)])
            m = _score(img, marked, HoughConfig(pitch_px=pitches[name], **configs[best]))
            out.append({"tuned_on": train, "scored_on": name, "config": configs[best], **m})
    return out


def main() -> None:
    rows, images, dropped = [], [], []
    for image_path in sorted(REAL.glob("*.png")):
        image = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
        marked = np.array([[c["center_x"], c["center_y"]] for c in json.loads(image_path.with_suffix(".json").read_text())])
        det = detect_cells_hough(image)
        centres = np.stack([det.center_x, det.center_y], 1)
        m = match_centres(centres, marked, tolerance=15)
        rows.append((image_path.name, estimate_pitch(image), m))
        images.append((image_path.name, image, marked))
        dropped.append((image_path.name, _score(image, marked, HoughConfig(border="drop"))))
    lines = ["# CHT detector on the real-comb images", "", "Command: `python -m experiments.detection`; match within 15 px.", "",
             "| image | pitch estimate (px) | marked | detected | recall | precision | F1 | mean error (px) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, pitch, m in rows:
        lines.append(f"| {name} | {pitch:.0f} | {m['marked']} | {m['detected']} | {m['recall']:.3f} | {m['precision']:.3f} | "
                     f"{m['f1']:.3f} | {m['mean_error_px']:.1f} |")
    lines += ["", "Reference: a published untuned CHT recipe reaches about 0.80 recall / 0.85 precision on these images.", "",
              "## Cells cut by the image border dropped (`HoughConfig(border=\"drop\")`)", "",
              "| image | detected | recall | precision | F1 |", "|---|---|---|---|---|"]
    for name, m in dropped:
        lines.append(f"| {name} | {m['detected']} | {m['recall']:.3f} | {m['precision']:.3f} | {m['f1']:.3f} |")
    lines += ["", "## Cross-validated: tuned on one image, scored on the other", "",
              "Grid: " + ", ".join(f"{k} {v}" for k, v in GRID.items()) + " (27 configurations; the best by F1 on the "
              "tuning image).", "",
              "| tuned on | scored on | canny_high | accumulator_fraction | min_distance | recall | precision | F1 |",
              "|---|---|---|---|---|---|---|---|"]
    for r in cross_validate(images):
        c = r["config"]
        lines.append(f"| {r['tuned_on']} | {r['scored_on']} | {c['canny_high']:g} | {c['accumulator_fraction']:g} | "
                     f"{c['min_distance']:g} | {r['recall']:.3f} | {r['precision']:.3f} | {r['f1']:.3f} |")
    lines.append("")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "detection.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
