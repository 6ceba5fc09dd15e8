"""Where a comb image is in focus: the share of fine detail in the image's local structure.

A comb photographed through the glass of an observation hive is sharp only where it lies in
the camera's depth of field: where it bulges toward the glass or curves away at the frame, its
cells blur into soft light and dark blobs that the circle transform still takes for cells,
and the annotators of the real-comb images left such parts unmarked
(``experiments/README.md``, detection).  Blur removes fine detail and keeps coarse
structure, whatever the contrast, so the measure is a ratio of two band energies around
each pixel, over a window of ``window`` pitches:

    sharpness = mean (Laplacian of the image at pitch / 27)^2 / mean (Laplacian at pitch / 6)^2

(about the width of a cell wall and of a cell's interior).  Its level depends on the camera
and the comb, so a detection is judged against the image's own: ``relative_sharpness`` is
the sharpness at each point over its median over all the points.  Blur is a property of a region
of the comb, not of one cell: a dark open cell in focus holds little fine detail of its own, and
two such cells of one real image fell below half the median.  So ``regional_sharpness`` judges
a cell by the median over it and its lattice neighbours, and the lattice detector drops the
cells where that is below ``LatticeConfig.min_sharpness``: an image sharp all over loses nothing,
and one mostly out of focus keeps its blurred cells, since its typical cell is one.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

FINE, COARSE = 1.0 / 27.0, 1.0 / 6.0  # the two Laplacian scales, in pitches


def sharpness_map(gray: np.ndarray, pitch: float, window: float = 1.5) -> np.ndarray:
    """``(H, W)`` float32: the ratio of fine to coarse band energy around each pixel of the
    grey image ``gray`` ``(H, W)`` (module docstring), averaged over ``window`` pitches."""
    g = gray.astype(np.float32)
    size = int(round(window * pitch)) | 1

    def band_energy(sigma: float) -> np.ndarray:
        lap = cv2.Laplacian(cv2.GaussianBlur(g, (0, 0), max(sigma, 0.5)), cv2.CV_32F)
        return cv2.blur(lap * lap, (size, size))

    coarse = band_energy(COARSE * pitch)
    return band_energy(FINE * pitch) / np.maximum(coarse, 1e-6 * max(float(coarse.mean()), 1e-12))


def relative_sharpness(gray: np.ndarray, points: np.ndarray, pitch: float, window: float = 1.5) -> np.ndarray:
    """``(K,)`` the sharpness at each of ``points`` ``(K, 2)`` (x, y pixels) over its median
    over the points: 1 is as sharp as the image's typical cell."""
    points = np.asarray(points, float).reshape(-1, 2)
    if len(points) == 0:
        return np.zeros(0)
    s = sharpness_map(gray, pitch, window)
    x = np.clip(np.rint(points[:, 0]).astype(int), 0, gray.shape[1] - 1)
    y = np.clip(np.rint(points[:, 1]).astype(int), 0, gray.shape[0] - 1)
    at = s[y, x].astype(float)
    return at / max(float(np.median(at)), 1e-12)


def regional_sharpness(gray: np.ndarray, points: np.ndarray, pitch: float, window: float = 1.5,
                       radius: float = 1.3) -> np.ndarray:
    """``(K,)`` the median ``relative_sharpness`` over each of ``points`` ``(K, 2)`` and the
    points within ``radius`` pitches of it (a cell and its lattice neighbours)."""
    points = np.asarray(points, float).reshape(-1, 2)
    rel = relative_sharpness(gray, points, pitch, window)
    if len(points) == 0:
        return rel
    near = cKDTree(points).query_ball_point(points, radius * pitch)
    return np.array([np.median(rel[group]) for group in near])
