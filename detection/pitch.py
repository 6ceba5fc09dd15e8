"""The comb lattice's pitch (centre-to-centre cell spacing, pixels) estimated from an image.

A hexagonal lattice of cells makes the image's autocorrelation peak at distance ``pitch`` in
six directions.  Illumination is removed with a wide Gaussian high-pass, the autocorrelation is computed by FFT (Wiener-Khinchin), and the pitch is the strongest peak, over all
directions, beyond the central lobe.
"""
from __future__ import annotations

import cv2
import numpy as np


# Images whose smaller side is at least this are searched at half resolution first: the FFTs
# of a 1700 x 1300 image took 0.4 s of a detection; a pitch of at least 4 * min_px pixels is
# still 2 * min_px at half resolution, well clear of the central lobe.
_COARSE_SIDE = 1024


def estimate_pitch(gray: np.ndarray, min_px: int = 8, max_px: int = 200) -> float:
    """Cell pitch in pixels of a grey comb image ``(H, W)``, to a fraction of a pixel (the
    autocorrelation's radial profile interpolated at its peak).

    Args:
        min_px, max_px: the range searched (the central lobe ends before ``min_px``).

    Raises:
        ValueError: when the image is smaller than two pitches or shows no periodic structure.
    """
    if gray.ndim != 2 or min(gray.shape) < 2 * min_px:
        raise ValueError(f"image of shape {gray.shape} is too small to estimate a cell pitch")
    if min(gray.shape) >= _COARSE_SIDE:
        half = cv2.resize(gray, (gray.shape[1] // 2, gray.shape[0] // 2), interpolation=cv2.INTER_AREA)
        coarse = 2.0 * _pitch_at(half, min_px, max_px // 2)
        if coarse >= 4 * min_px:
            return coarse
    return _pitch_at(gray, min_px, max_px)


def _pitch_at(gray: np.ndarray, min_px: int, max_px: int) -> float:
    max_px = int(min(max_px, min(gray.shape) // 2 - 1))
    g = gray.astype(np.float32)
    h, w = g.shape
    g = g - _gaussian_blur(g, max_px / 2.0)
    spectrum = np.abs(np.fft.rfft2(g)) ** 2
    ac = np.fft.fftshift(np.fft.irfft2(spectrum, s=g.shape))
    if ac.max() <= 0:
        raise ValueError("image has no contrast")
    r = max_px + 1  # the lags searched: a window around zero lag
    window = ac[h // 2 - r:h // 2 + r + 1, w // 2 - r:w // 2 + r + 1]
    yy, xx = np.indices(window.shape)
    radius = np.hypot(yy - r, xx - r).astype(int)
    profile = np.full(max_px + 2, -np.inf)
    np.maximum.at(profile, np.minimum(radius.ravel(), max_px + 1), window.ravel())
    profile = profile[: max_px + 1]
    rising = np.flatnonzero(np.diff(profile[min_px:]) > 0)
    if rising.size == 0:
        raise ValueError("no periodic structure found in the image")
    start = min_px + int(rising[0])
    # the lattice's autocorrelation peaks at the pitch, then at sqrt(3) and 2 pitches with
    # much the same height: the pitch is the first peak of at least half the highest one
    # (the highest alone picked a harmonic on small or half-capped cells)
    tail = profile[start:]
    local = np.flatnonzero((tail[1:-1] >= tail[:-2]) & (tail[1:-1] >= tail[2:])) + 1
    strong = local[tail[local] >= 0.5 * tail.max()] if local.size else local
    peak = start + (int(strong[0]) if strong.size else int(np.argmax(tail)))
    if start < peak < max_px:  # a parabola through the peak and its two neighbours
        a, b, c = profile[peak - 1], profile[peak], profile[peak + 1]
        if a - 2 * b + c < 0:
            return float(peak + 0.5 * (a - c) / (a - 2 * b + c))
    return float(peak)


def _gaussian_blur(g: np.ndarray, sigma: float) -> np.ndarray:
    """``cv2.GaussianBlur(g, (0, 0), sigma)`` (mirrored border, ``BORDER_REFLECT_101``) by FFT:
    for the wide blur of the high-pass, a second per 1700 x 1300 image in the image domain."""
    pad = int(np.ceil(4 * sigma))  # OpenCV's kernel reaches 4 sd for float images
    py, px = min(pad, g.shape[0] - 1), min(pad, g.shape[1] - 1)
    padded = cv2.copyMakeBorder(g, py, py, px, px, cv2.BORDER_REFLECT_101)
    f2 = np.fft.fftfreq(padded.shape[0])[:, None] ** 2 + np.fft.rfftfreq(padded.shape[1])[None, :] ** 2
    blurred = np.fft.irfft2(np.fft.rfft2(padded) * np.exp(-2.0 * (np.pi * sigma) ** 2 * f2), s=padded.shape)
    return blurred[py:py + g.shape[0], px:px + g.shape[1]].astype(np.float32)
