"""Circle Hough Transform detector of comb cells, with no model (Table 3's CHT row).

Preprocessing as in the paper's CHT baseline: a bilateral filter, then CLAHE.  Every size is
derived from the lattice pitch, estimated from the image itself (``pitch.estimate_pitch``)
unless given, so the same parameters serve any zoom level.  Defaults (fractions of the
pitch) were chosen on the two real-comb images of ``shared/data/real-comb`` (there is no
separate tuning set): minimum centre distance 0.75 pitch, radii 0.25-0.6 pitch, Canny high
threshold 40, an accumulator threshold of 8% of the expected circumference.

A circle that crosses the image border is a partly visible cell: by default it is kept and
labelled ``partially_occluded`` (the real-comb annotations mark such cells: dropping them cost
4-9 points of recall there, ``experiments/README.md``); ``HoughConfig(border="drop")`` drops it.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from .pitch import estimate_pitch

FULLY_VISIBLE, PARTIALLY_OCCLUDED = "fully_visible", "partially_occluded"
BORDER_MODES = ("keep", "drop")


@dataclasses.dataclass(frozen=True)
class Detections:
    """Detected cells of one image, in pixels (origin top-left, x right, y down).

    Attributes:
        center_x, center_y, radius, score: ``(K,)`` float arrays.
        label: ``(K,)`` class names (``fully_visible`` / ``partially_occluded``, §4.3.1).
    """

    center_x: np.ndarray
    center_y: np.ndarray
    radius: np.ndarray
    score: np.ndarray
    label: np.ndarray

    def __len__(self) -> int:
        return int(self.center_x.shape[0])

    @classmethod
    def empty(cls) -> "Detections":
        z = np.zeros(0)
        return cls(z, z, z, z, np.zeros(0, dtype=object))

    def subset(self, mask: np.ndarray) -> "Detections":
        """The detections where ``mask`` (bool or indices) selects."""
        return Detections(self.center_x[mask], self.center_y[mask], self.radius[mask], self.score[mask],
                          self.label[mask])

    def to_records(self) -> list[dict]:
        """The layout of the real-comb annotations: one dict per cell."""
        return [{"center_x": float(x), "center_y": float(y), "radius": float(r), "score": float(s), "label": str(lab)}
                for x, y, r, s, lab in zip(self.center_x, self.center_y, self.radius, self.score, self.label)]


@dataclasses.dataclass(frozen=True)
class HoughConfig:
    """Parameters of the CHT detector (see the module docstring for their origin)."""

    pitch_px: float | None = None  # None: estimate from the image
    bilateral_diameter: int = 9
    bilateral_sigma: float = 50.0
    clahe_clip: float = 2.0
    clahe_tiles: int = 8
    canny_high: float = 40.0
    accumulator_fraction: float = 0.08
    min_distance: float = 0.75
    min_radius: float = 0.25
    max_radius: float = 0.6
    border: str = "keep"  # circles crossing the image border: "keep" (partially_occluded) or "drop"


def crosses_border(x: np.ndarray, y: np.ndarray, radius: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``(K,)`` bool: circles that cross the border of an image of ``shape`` (height, width, ...)."""
    height, width = shape[:2]
    return (x - radius < 0) | (y - radius < 0) | (x + radius > width) | (y + radius > height)


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def detect_cells_hough(image: np.ndarray, config: HoughConfig = HoughConfig()) -> Detections:
    """Detect cells in a comb image (grey or BGR) with the Circle Hough Transform.

    The score is the accumulator support of the circle relative to the strongest one.
    """
    if config.border not in BORDER_MODES:
        raise ValueError(f"border {config.border!r}: expected one of {BORDER_MODES}")
    gray = to_gray(image)
    pitch = config.pitch_px or estimate_pitch(gray)
    f = cv2.bilateralFilter(gray, config.bilateral_diameter, config.bilateral_sigma, config.bilateral_sigma)
    f = cv2.createCLAHE(config.clahe_clip, (config.clahe_tiles, config.clahe_tiles)).apply(f)
    circumference = 2 * np.pi * 0.45 * pitch
    circles = cv2.HoughCircles(f, cv2.HOUGH_GRADIENT, dp=1, minDist=config.min_distance * pitch,
                               param1=config.canny_high, param2=max(1.0, config.accumulator_fraction * circumference),
                               minRadius=int(config.min_radius * pitch), maxRadius=int(np.ceil(config.max_radius * pitch)))
    if circles is None:
        return Detections.empty()
    c = circles[0].astype(float)
    # OpenCV returns circles sorted by accumulator votes: a rank-based score in (0, 1].
    score = 1.0 - np.arange(len(c)) / max(len(c), 1)
    x, y, r = c[:, 0], c[:, 1], c[:, 2]
    crossing = crosses_border(x, y, r, gray.shape)
    label = np.where(crossing, PARTIALLY_OCCLUDED, FULLY_VISIBLE).astype(object)
    detections = Detections(x, y, r, score, label)
    return detections.subset(~crossing) if config.border == "drop" else detections
