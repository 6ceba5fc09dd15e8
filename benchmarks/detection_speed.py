"""Cell detection speed on the real observation-hive images (``../shared/data/real-comb``):
``detect_cells_hough`` end to end (pitch estimate, filters, Circle Hough Transform) per image,
and its pitch estimate's wide Gaussian high-pass by FFT (``pitch._gaussian_blur``) beside
OpenCV's image-domain ``GaussianBlur`` of the same sigma, best of 3.

    python benchmarks/detection_speed.py   # not detection.py, which would shadow the package

Ends with one line of JSON.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import best_of, machine  # noqa: E402

from detection.hough import detect_cells_hough, to_gray  # noqa: E402
from detection.pitch import _gaussian_blur, estimate_pitch  # noqa: E402

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-comb"


def main() -> None:
    info = machine()
    print("machine:", info)
    rows = []
    for path in sorted(REAL.glob("*.png")):
        image = cv2.imread(str(path))
        gray = to_gray(image)
        g = gray.astype(np.float32)
        sigma = (min(200, min(gray.shape) // 2 - 1)) / 2.0  # estimate_pitch's high-pass
        diff = float(np.abs(cv2.GaussianBlur(g, (0, 0), sigma) - _gaussian_blur(g, sigma)).max())
        rows.append({"image": path.name, "shape": list(image.shape[:2]), "cells": len(detect_cells_hough(image)),
                     "detect_s": best_of(lambda: detect_cells_hough(image)),
                     "pitch_s": best_of(lambda: estimate_pitch(gray)),
                     "blur_fft_s": best_of(lambda: _gaussian_blur(g, sigma)),
                     "blur_image_domain_s": best_of(lambda: cv2.GaussianBlur(g, (0, 0), sigma)),
                     "blur_max_difference": diff})
    print(f"{'image':<22} {'pixels':>11} {'cells':>6} {'detect s':>9} {'pitch s':>8} {'blur FFT s':>10} "
          f"{'blur cv2 s':>10} {'max diff':>9}")
    for r in rows:
        print(f"{r['image']:<22} {r['shape'][1]:>5}x{r['shape'][0]:<5} {r['cells']:>6} {r['detect_s']:>9.3f} "
              f"{r['pitch_s']:>8.3f} {r['blur_fft_s']:>10.3f} {r['blur_image_domain_s']:>10.3f} {r['blur_max_difference']:>9.4f}")
    print(json.dumps({"benchmark": "detection", "machine": info, "results": rows}))


if __name__ == "__main__":
    main()
