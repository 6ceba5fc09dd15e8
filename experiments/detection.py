"""The CHT detector on the real observation-hive images of shared/data/real-comb (MIT, see its
LICENSE; read in place, never copied).  Centres matched one-to-one (Hungarian) within 15 px.

    python -m experiments.detection

Writes experiments/results/detection.md (no image is written: the images stay in shared/).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from detection.evaluate import match_centres
from detection.hough import detect_cells_hough
from detection.pitch import estimate_pitch

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-comb"
RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    rows = []
    for image_path in sorted(REAL.glob("*.png")):
        image = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
        marked = np.array([[c["center_x"], c["center_y"]] for c in json.loads(image_path.with_suffix(".json").read_text())])
        det = detect_cells_hough(image)
        centres = np.stack([det.center_x, det.center_y], 1)
        m = match_centres(centres, marked, tolerance=15)
        rows.append((image_path.name, estimate_pitch(image), m))
    lines = ["# CHT detector on the real-comb images", "", "Command: `python -m experiments.detection`; match within 15 px.", "",
             "| image | pitch estimate (px) | marked | detected | recall | precision | F1 | mean error (px) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, pitch, m in rows:
        lines.append(f"| {name} | {pitch:.0f} | {m['marked']} | {m['detected']} | {m['recall']:.3f} | {m['precision']:.3f} | "
                     f"{m['f1']:.3f} | {m['mean_error_px']:.1f} |")
    lines += ["", "Reference: a published untuned CHT recipe reaches about 0.80 recall / 0.85 precision on these images.", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "detection.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
