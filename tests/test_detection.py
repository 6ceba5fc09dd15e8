"""The CHT detector and its pitch estimate on rendered combs, the scorer, and the real images."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from beefilter.cli import main
from beefilter.comb import hex_lattice
from detection.evaluate import match_centres
from detection.hough import detect_cells_hough
from detection.pitch import estimate_pitch

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-comb"


def render_comb(pitch: float, size=(600, 800), bees: int = 6, seed: int = 0):
    """A synthetic comb image: light walls, dark open cells, some light capped cells, bees as blobs."""
    rng = np.random.default_rng(seed)
    img = np.full(size, 200, np.uint8)
    centres = hex_lattice(size[1], size[0], pitch)
    capped = rng.random(len(centres)) < 0.15
    for (x, y), cap in zip(centres, capped):
        cv2.circle(img, (int(x), int(y)), int(0.42 * pitch), 170 if cap else 60, -1)
    bee_mask = np.zeros(size, np.uint8)
    for _ in range(bees):  # occluders
        cx, cy = rng.uniform(0, size[1]), rng.uniform(0, size[0])
        cv2.ellipse(bee_mask, (int(cx), int(cy)), (int(2 * pitch), int(pitch)), rng.uniform(0, 180), 0, 360, 1, -1)
    img[bee_mask > 0] = 120
    img = cv2.add(img, rng.normal(0, 8, size).astype(np.int16).clip(0, 255).astype(np.uint8))
    # cells a bee covers are not expected (dilate the bees by a cell radius: partly covered ones too)
    near_bee = cv2.dilate(bee_mask, np.ones((int(pitch * 0.9),) * 2, np.uint8))
    visible = near_bee[centres[:, 1].astype(int).clip(0, size[0] - 1), centres[:, 0].astype(int).clip(0, size[1] - 1)] == 0
    return img, centres[~capped & visible], centres


@pytest.mark.parametrize("pitch", [30.0, 45.0, 60.0])
def test_pitch_and_detection_on_rendered_combs(pitch):
    img, visible_open, all_cells = render_comb(pitch)
    assert abs(estimate_pitch(img) - pitch) < 0.06 * pitch
    det = np.stack([(d := detect_cells_hough(img)).center_x, d.center_y], 1)
    # recall on clearly visible open cells; precision against every cell (as the real images mark them)
    assert match_centres(det, visible_open, tolerance=0.25 * pitch)["recall"] > 0.9
    assert match_centres(det, all_cells, tolerance=0.25 * pitch)["precision"] > 0.9


def test_cells_cut_by_the_image_border_are_labelled_or_dropped():
    from detection.hough import FULLY_VISIBLE, PARTIALLY_OCCLUDED, HoughConfig

    img, _, _ = render_comb(45.0)
    img = np.ascontiguousarray(img[20:-20, 20:-20])  # the crop cuts the outer cells
    h, w = img.shape[:2]
    keep = detect_cells_hough(img, HoughConfig(pitch_px=45.0))
    cut = (keep.center_x - keep.radius < 0) | (keep.center_y - keep.radius < 0) | \
        (keep.center_x + keep.radius > w) | (keep.center_y + keep.radius > h)
    assert cut.any() and (~cut).any()
    assert list(np.unique(keep.label[cut])) == [PARTIALLY_OCCLUDED]
    assert list(np.unique(keep.label[~cut])) == [FULLY_VISIBLE]
    drop = detect_cells_hough(img, HoughConfig(pitch_px=45.0, border="drop"))
    np.testing.assert_array_equal(drop.center_x, keep.center_x[~cut])
    assert (drop.label == FULLY_VISIBLE).all()
    with pytest.raises(ValueError, match="border"):
        detect_cells_hough(img, HoughConfig(border="crop"))


def test_match_centres_is_one_to_one():
    marked = np.array([[0, 0], [100, 0]])
    m = match_centres(np.array([[1, 0], [2, 0], [100, 5]]), marked, tolerance=15)
    assert m["true_positives"] == 2 and m["precision"] == 2 / 3 and m["recall"] == 1.0


@pytest.mark.skipif(not REAL.exists(), reason="shared/data/real-comb not present")
def test_real_comb_images_beat_the_untuned_recipe(tmp_path):
    images = sorted(REAL.glob("*.png"))
    out = tmp_path / "cells.json"
    assert main(["detect", *map(str, images), "-o", str(out)]) == 0
    found = json.loads(out.read_text())
    for image in images:
        marked = np.array([[c["center_x"], c["center_y"]] for c in json.loads(image.with_suffix(".json").read_text())])
        cells = found[str(image)]
        det = np.array([[c["center_x"], c["center_y"]] for c in cells])
        m = match_centres(det, marked, tolerance=15)
        assert m["recall"] > 0.80 and m["precision"] > 0.85, (image.name, m)
