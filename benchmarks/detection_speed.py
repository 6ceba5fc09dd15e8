"""Cell detection speed on the real observation-hive images (``../shared/data/real-comb``), best
of 3 per image: the lattice detector ``detect_cells_lattice`` (the default of ``beefilter
detect`` and ``map``) and the CHT alone ``detect_cells_hough``, each end to end (pitch
estimate, filters, Circle Hough Transform, lattice, out-of-focus gate), the lattice detector
without its out-of-focus gate and the gate's sharpness map alone, the pitch estimate alone, and its wide
Gaussian high-pass by FFT (``pitch._gaussian_blur``) beside OpenCV's image-domain
``GaussianBlur`` of the same sigma.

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
from detection.focus import sharpness_map  # noqa: E402
from detection.lattice import LatticeConfig, detect_cells_lattice  # noqa: E402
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
        pitch = estimate_pitch(gray)
        diff = float(np.abs(cv2.GaussianBlur(g, (0, 0), sigma) - _gaussian_blur(g, sigma)).max())
        rows.append({"image": path.name, "shape": list(image.shape[:2]),
                     "lattice_cells": len(detect_cells_lattice(image)), "cht_cells": len(detect_cells_hough(image)),
                     "lattice_s": best_of(lambda: detect_cells_lattice(image)),
                     "lattice_no_gate_s": best_of(lambda: detect_cells_lattice(image, LatticeConfig(min_sharpness=0.0))),
                     "sharpness_map_s": best_of(lambda: sharpness_map(gray, pitch, LatticeConfig().focus_window)),
                     "cht_s": best_of(lambda: detect_cells_hough(image)),
                     "pitch_s": best_of(lambda: estimate_pitch(gray)),
                     "blur_fft_s": best_of(lambda: _gaussian_blur(g, sigma)),
                     "blur_image_domain_s": best_of(lambda: cv2.GaussianBlur(g, (0, 0), sigma)),
                     "blur_max_difference": diff})
    print(f"{'image':<22} {'pixels':>11} {'lattice cells':>13} {'lattice s':>9} {'no gate s':>9} {'gate map s':>10} "
          f"{'CHT cells':>9} {'CHT s':>6} {'pitch s':>8} {'blur FFT s':>10} {'blur cv2 s':>10} {'max diff':>9}")
    for r in rows:
        print(f"{r['image']:<22} {r['shape'][1]:>5}x{r['shape'][0]:<5} {r['lattice_cells']:>13} {r['lattice_s']:>9.3f} "
              f"{r['lattice_no_gate_s']:>9.3f} {r['sharpness_map_s']:>10.3f} "
              f"{r['cht_cells']:>9} {r['cht_s']:>6.3f} {r['pitch_s']:>8.3f} {r['blur_fft_s']:>10.3f} "
              f"{r['blur_image_domain_s']:>10.3f} {r['blur_max_difference']:>9.4f}")
    print(json.dumps({"benchmark": "detection", "machine": info, "results": rows}))


if __name__ == "__main__":
    main()
