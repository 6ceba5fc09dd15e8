"""The comb lattice's pitch (centre-to-centre cell spacing, pixels) estimated from an image.

A hexagonal lattice of cells makes the image's autocorrelation peak at distance ``pitch`` in
six directions.  Illumination is removed with a wide Gaussian high-pass, the autocorrelation
is computed by FFT (Wiener-Khinchin), and the pitch is the strongest peak, over all
directions, beyond the central lobe.
"""
from __future__ import annotations

import cv2
import numpy as np


def estimate_pitch(gray: np.ndarray, min_px: int = 8, max_px: int = 200) -> float:
    """Cell pitch in pixels of a grey comb image ``(H, W)``.

    Args:
        min_px, max_px: the range searched (the central lobe ends before ``min_px``).

    Raises:
        ValueError: when the image is smaller than two pitches or shows no periodic structure.
    """
    if gray.ndim != 2 or min(gray.shape) < 2 * min_px:
        raise ValueError(f"image of shape {gray.shape} is too small to estimate a cell pitch")
    max_px = int(min(max_px, min(gray.shape) // 2 - 1))
    g = gray.astype(np.float32)
    g = g - cv2.GaussianBlur(g, (0, 0), max_px / 2.0)
    spectrum = np.abs(np.fft.fft2(g)) ** 2
    ac = np.fft.fftshift(np.real(np.fft.ifft2(spectrum)))
    if ac.max() <= 0:
        raise ValueError("image has no contrast")
    h, w = ac.shape
    yy, xx = np.indices(ac.shape)
    radius = np.hypot(yy - h // 2, xx - w // 2).astype(int)
    profile = np.full(max_px + 2, -np.inf)
    np.maximum.at(profile, np.minimum(radius.ravel(), max_px + 1), ac.ravel())
    profile = profile[: max_px + 1]
    rising = np.flatnonzero(np.diff(profile[min_px:]) > 0)
    if rising.size == 0:
        raise ValueError("no periodic structure found in the image")
    start = min_px + int(rising[0])
    return float(start + np.argmax(profile[start:]))
