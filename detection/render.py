"""Synthetic comb images with known cell centres, for scoring detectors under conditions the
two real images do not cover: zoom, the lattice's rotation, exposure and bees.

A comb here is a hexagonal lattice of dark open cells and lighter capped ones between light
walls, with bees as darker ellipses over it and Gaussian sensor noise.  It is a caricature
(real capped brood has texture, real bees legs and shadows), so it tests that a detector's
geometry holds up, not its appearance model: ``experiments/detection.py`` scores both
detectors on it and on the real images.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class Condition:
    """One imaging condition.

    Attributes:
        pitch: cell spacing in pixels; angle: the lattice's rotation in degrees;
        gain, offset: exposure (``gain * image + offset``, clipped to 0-255);
        bees: how many bees cover the comb; capped_share: the capped cells' share;
        out_of_focus: the share of the image's height, from its top, where the comb lies
            outside the depth of field (a Gaussian blur of 0.15 pitch before the sensor's
            noise); the real-comb annotators leave such cells unmarked.
    """

    pitch: float = 45.0
    angle: float = 0.0
    gain: float = 1.0
    offset: float = 0.0
    bees: int = 6
    capped_share: float = 0.15
    size: tuple[int, int] = (600, 800)  # (height, width)
    out_of_focus: float = 0.0


@dataclasses.dataclass(frozen=True)
class RenderedComb:
    """A rendered image and its cells.

    Attributes:
        image: ``(H, W)`` uint8.
        centres: ``(K, 2)`` every cell whose centre lies in the image (x, y pixels).
        capped, visible: ``(K,)`` bool: capped cells; cells no bee covers, even in part.
        in_focus: ``(K,)`` bool: cells outside the blurred band (``Condition.out_of_focus``).
    """

    image: np.ndarray
    centres: np.ndarray
    capped: np.ndarray
    visible: np.ndarray
    in_focus: np.ndarray


def lattice_centres(pitch: float, angle_deg: float, size: tuple[int, int], rng) -> np.ndarray:
    """``(K, 2)`` centres of a hexagonal lattice of spacing ``pitch`` rotated by ``angle_deg``
    about a random phase, those inside an image of ``size`` (height, width)."""
    h, w = size
    reach = int(np.ceil(np.hypot(h, w) / pitch)) + 2
    i, j = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1), indexing="ij")
    x = pitch * (i + 0.5 * j)
    y = pitch * (np.sqrt(3.0) / 2.0) * j
    a = np.deg2rad(angle_deg)
    centre = np.array([w / 2.0, h / 2.0]) + rng.uniform(0, pitch, 2)
    xy = np.stack([x.ravel() * np.cos(a) - y.ravel() * np.sin(a), x.ravel() * np.sin(a) + y.ravel() * np.cos(a)], 1)
    xy = xy + centre
    inside = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < w) & (xy[:, 1] < h)
    return xy[inside]


def render_comb(condition: Condition = Condition(), seed: int = 0) -> RenderedComb:
    """A synthetic comb image under ``condition`` (module docstring)."""
    rng = np.random.default_rng(seed)
    h, w = condition.size
    pitch = condition.pitch
    img = np.full((h, w), 200, np.uint8)
    centres = lattice_centres(pitch, condition.angle, (h, w), rng)
    capped = rng.random(len(centres)) < condition.capped_share
    for (x, y), cap in zip(centres, capped):
        cv2.circle(img, (int(round(x)), int(round(y))), int(0.42 * pitch), 170 if cap else 60, -1)
    bee_mask = np.zeros((h, w), np.uint8)
    for _ in range(condition.bees):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        cv2.ellipse(bee_mask, (int(cx), int(cy)), (int(2 * pitch), int(pitch)), rng.uniform(0, 180), 0, 360, 1, -1)
    img[bee_mask > 0] = 120
    band = int(round(condition.out_of_focus * h))
    if band > 0:
        img[:band] = cv2.GaussianBlur(img, (0, 0), 0.15 * pitch)[:band]
    noisy = img.astype(np.float32) + rng.normal(0, 8, (h, w))
    img = np.clip(condition.gain * noisy + condition.offset, 0, 255).astype(np.uint8)
    # a cell a bee covers even in part is not visible: the bees dilated by a cell
    near_bee = cv2.dilate(bee_mask, np.ones((int(pitch * 0.9),) * 2, np.uint8))
    cx = centres[:, 0].astype(int).clip(0, w - 1)
    cy = centres[:, 1].astype(int).clip(0, h - 1)
    return RenderedComb(img, centres, capped, near_bee[cy, cx] == 0, centres[:, 1] >= band)
