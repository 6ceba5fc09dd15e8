"""The CHT and lattice detectors and the pitch estimate on rendered combs, the lattice's
growth on point sets, the scorer, and the real images."""
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from beefilter.cli import main
from detection.evaluate import match_centres, matched_pairs
from detection.hough import FULLY_VISIBLE, PARTIALLY_OCCLUDED, HoughConfig, detect_cells_hough
from detection.lattice import (FAINT, INFERRED, LatticeConfig, detect_cells_lattice, grow, orientation,
                               refine_centres, seen_only)
from detection.pitch import estimate_pitch
from detection.render import Condition, lattice_centres, render_comb

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real-comb"


@pytest.mark.parametrize("pitch", [30.0, 45.0, 60.0])
def test_pitch_and_detection_on_rendered_combs(pitch):
    comb = render_comb(Condition(pitch=pitch))
    img, visible_open, all_cells = comb.image, comb.centres[comb.visible & ~comb.capped], comb.centres
    assert abs(estimate_pitch(img) - pitch) < 0.06 * pitch
    det = np.stack([(d := detect_cells_hough(img)).center_x, d.center_y], 1)
    # recall on clearly visible open cells; precision against every cell (as the real images mark them)
    assert match_centres(det, visible_open, tolerance=0.25 * pitch)["recall"] > 0.9
    assert match_centres(det, all_cells, tolerance=0.25 * pitch)["precision"] > 0.9


@pytest.mark.parametrize("condition", [Condition(pitch=22.5), Condition(capped_share=0.5),
                                       Condition(pitch=90.0, size=(1200, 1600))])
def test_pitch_is_the_first_strong_peak_not_a_harmonic(condition):
    # the lattice's autocorrelation peaks at sqrt(3) and 2 pitches too, as high on small or
    # half-capped cells; the large image is searched at half resolution first
    for seed in range(3):
        assert abs(estimate_pitch(render_comb(condition, seed).image) - condition.pitch) < 0.03 * condition.pitch


@pytest.mark.parametrize("condition", [Condition(pitch=30.0), Condition(), Condition(pitch=60.0, angle=17.0, bees=10),
                                       Condition(gain=1.3, offset=20.0)])
def test_lattice_detector_on_rendered_combs(condition):
    comb = render_comb(condition, seed=1)
    det = detect_cells_lattice(comb.image)
    found = np.stack([det.center_x, det.center_y], 1)
    tolerance = 0.25 * condition.pitch
    assert match_centres(found, comb.centres[comb.visible], tolerance)["recall"] > 0.97
    assert match_centres(found, comb.centres, tolerance)["precision"] > 0.97


def _grow(points, pitch, weak=np.zeros((0, 2)), size=(600, 800)):
    return grow(points, np.linspace(1, 0.5, len(points)), weak, pitch, size[1], size[0])


def test_growth_infers_a_missed_cell_and_rejects_circles_off_the_lattice():
    pitch = 40.0
    cells = lattice_centres(pitch, 12.0, (600, 800), np.random.default_rng(0))
    interior = np.flatnonzero(cKDTree(cells).query(cells, 7)[0][:, 6] < 1.05 * pitch)
    missed = interior[len(interior) // 2]
    # a circle halfway between two cells, one in a triangle's middle, one beside the comb
    mid = 0.5 * (cells[missed] + cells[cKDTree(cells).query(cells[missed], 2)[1][1]])
    centroid = cells[cKDTree(cells).query(cells[interior[10]], 3)[1]].mean(axis=0)
    false = np.array([mid + [0.0, 0.5], centroid, [-500.0, -500.0]])
    points = np.concatenate([np.delete(cells, missed, axis=0), false])
    found, source = _grow(points, pitch)
    assert len(found) == len(cells) and (source == -1).sum() == 1
    d, k = cKDTree(cells).query(found)
    assert d.max() < 0.05 * pitch and np.unique(k).size == len(cells)
    assert np.hypot(*(found[source == -1][0] - cells[missed])) < 0.05 * pitch
    assert not np.isin(np.arange(len(points) - 3, len(points)), source).any()


def test_growth_takes_a_weak_circle_only_at_a_lattice_site():
    pitch = 40.0
    cells = lattice_centres(pitch, 0.0, (600, 800), np.random.default_rng(1))
    interior = np.flatnonzero(cKDTree(cells).query(cells, 7)[0][:, 6] < 1.05 * pitch)
    gone = interior[:3]
    weak = np.array([cells[gone[0]] + [2.0, -1.0], cells[gone[1]] + [0.45 * pitch, 0.0]])  # on, off the site
    found, source = _grow(np.delete(cells, gone, axis=0), pitch, weak)
    k = len(cells) - len(gone)
    assert k in source and k + 1 not in source  # the weak circle at its site, not the one off it
    assert np.allclose(found[source == k][0], weak[0])


def test_centres_solved_against_the_lattice_move_an_off_centre_circle_back():
    # a perfect lattice is a fixed point; one circle a third of a pitch off its cell is pulled
    # most of the way back by its six neighbours, which barely move
    pitch = 40.0
    cells = lattice_centres(pitch, 7.0, (600, 800), np.random.default_rng(3))
    theta = orientation(cells, pitch)
    ones = np.ones(len(cells))
    assert np.abs(refine_centres(cells, ones, pitch, theta) - cells).max() < 1e-6
    interior = np.flatnonzero(cKDTree(cells).query(cells, 7)[0][:, 6] < 1.05 * pitch)
    off = interior[len(interior) // 3]
    shift = np.array([0.33 * pitch, 0.0])
    noisy = cells.copy()
    noisy[off] += shift
    solved = refine_centres(noisy, ones, pitch, theta)
    assert np.hypot(*(solved[off] - cells[off])) < 0.3 * np.hypot(*shift)
    others = np.delete(np.arange(len(cells)), off)
    assert np.hypot(*(solved[others] - cells[others]).T).max() < 0.1 * np.hypot(*shift)
    # pull 0 keeps the circles' own centres
    kept = refine_centres(noisy, ones, pitch, theta, LatticeConfig(centre_pull=0.0))
    assert np.array_equal(kept, noisy)


def test_inferred_cells_stay_next_to_seen_ones():
    # a hole of radius 3 pitches (a wax patch, a bee, the frame): only cells next to seen ones
    pitch = 40.0
    cells = lattice_centres(pitch, 5.0, (600, 800), np.random.default_rng(2))
    hole = np.hypot(*(cells - [400.0, 300.0]).T) < 3.0 * pitch
    found, source = _grow(cells[~hole], pitch)
    inferred = found[source == -1]
    seen = found[source >= 0]
    assert len(inferred) > 0 and (cKDTree(seen).query(inferred)[0] < 1.1 * pitch).all()
    assert len(inferred) < hole.sum() and cKDTree(cells).query(inferred)[0].max() < 0.05 * pitch


def test_lattice_labels_and_what_the_map_reads():
    comb = render_comb(Condition(bees=8, capped_share=0.3), seed=3)
    det = detect_cells_lattice(comb.image)
    labels = set(np.unique(det.label))
    assert labels <= {FULLY_VISIBLE, PARTIALLY_OCCLUDED, FAINT, INFERRED} and FULLY_VISIBLE in labels
    seen = seen_only(det)
    assert set(np.unique(seen.label)) <= {FULLY_VISIBLE, PARTIALLY_OCCLUDED}
    assert len(seen) == int(np.isin(det.label, [FULLY_VISIBLE, PARTIALLY_OCCLUDED]).sum())
    assert (det.score[det.label == INFERRED] == 0).all() and np.all(np.diff(det.score) <= 0)


@pytest.mark.parametrize("detect,config", [(detect_cells_hough, HoughConfig), (detect_cells_lattice, LatticeConfig)])
def test_cells_cut_by_the_image_border_are_labelled_or_dropped(detect, config):
    img = np.ascontiguousarray(render_comb(Condition()).image[20:-20, 20:-20])  # the crop cuts the outer cells
    h, w = img.shape[:2]
    make = (lambda **kw: HoughConfig(pitch_px=45.0, **kw)) if config is HoughConfig else \
        (lambda **kw: LatticeConfig(hough=HoughConfig(pitch_px=45.0, **kw)))
    keep = detect(img, make())
    cut = (keep.center_x - keep.radius < 0) | (keep.center_y - keep.radius < 0) | \
        (keep.center_x + keep.radius > w) | (keep.center_y + keep.radius > h)
    circles = np.isin(keep.label, [FULLY_VISIBLE, PARTIALLY_OCCLUDED])
    assert (cut & circles).any() and (~cut & circles).any()
    assert list(np.unique(keep.label[cut & circles])) == [PARTIALLY_OCCLUDED]
    assert list(np.unique(keep.label[~cut & circles])) == [FULLY_VISIBLE]
    drop = detect(img, make(border="drop"))
    np.testing.assert_array_equal(np.sort(drop.center_x), np.sort(keep.center_x[~cut]))
    assert PARTIALLY_OCCLUDED not in set(drop.label)
    with pytest.raises(ValueError, match="border"):
        detect(img, make(border="crop"))


def test_match_centres_is_one_to_one():
    marked = np.array([[0, 0], [100, 0]])
    m = match_centres(np.array([[1, 0], [2, 0], [100, 5]]), marked, tolerance=15)
    assert m["true_positives"] == 2 and m["precision"] == 2 / 3 and m["recall"] == 1.0
    det_i, mark_i = matched_pairs(np.array([[1, 0], [2, 0], [100, 5]]), marked, tolerance=15)
    assert sorted(zip(det_i.tolist(), mark_i.tolist())) in ([(0, 0), (2, 1)], [(1, 0), (2, 1)])
    assert len(matched_pairs(np.zeros((0, 2)), marked)[0]) == 0


def test_error_overlay_marks_each_kind_of_error(tmp_path):
    from experiments.detection import FALSE, MATCHED, MISSED, error_overlay
    comb = render_comb(Condition(bees=0), 0)
    marked = comb.centres[:3]
    # one detection on a marked cell, one far from every cell; the other two marked cells missed
    detected = np.array([marked[0] + 2.0, [5.0, 5.0]])
    out = error_overlay(comb.image, detected, marked, scale=1.0)
    assert out.shape == (*comb.image.shape[:2], 3)
    colours = {tuple(int(v) for v in c) for c in out.reshape(-1, 3)}
    assert {MATCHED, FALSE, MISSED} <= colours
    # the missed cells' dots sit at their centres
    for centre in marked[1:]:
        x, y = (int(round(v)) for v in centre)
        assert tuple(int(v) for v in out[y, x]) == MISSED


@pytest.mark.skipif(not REAL.exists(), reason="shared/data/real-comb not present")
def test_real_comb_images_beat_the_untuned_recipe(tmp_path):
    # the default (lattice) detector, and the CHT alone: both above the published untuned
    # recipe's 0.80 / 0.85; the lattice's recall above 0.93 (experiments/README.md, detection)
    images = sorted(REAL.glob("*.png"))
    for detector, recall, precision in (("lattice", 0.93, 0.87), ("hough", 0.83, 0.86)):
        out = tmp_path / f"{detector}.json"
        assert main(["detect", *map(str, images), "-o", str(out), "--detector", detector]) == 0
        found = json.loads(out.read_text())
        for image in images:
            marked = np.array([[c["center_x"], c["center_y"]] for c in json.loads(image.with_suffix(".json").read_text())])
            det = np.array([[c["center_x"], c["center_y"]] for c in found[str(image)]])
            m = match_centres(det, marked, tolerance=15)
            assert m["recall"] > recall and m["precision"] > precision, (detector, image.name, m)


def test_relative_sharpness_finds_the_blurred_band():
    from detection.focus import relative_sharpness
    sharp = render_comb(Condition(bees=0), 0)
    rel = relative_sharpness(sharp.image, sharp.centres, 45.0)
    assert abs(np.median(rel) - 1.0) < 1e-9 and np.percentile(rel, 5) > 0.5
    blurred = render_comb(Condition(bees=0, out_of_focus=0.4), 0)
    rel = relative_sharpness(blurred.image, blurred.centres, 45.0)
    deep = blurred.centres[:, 1] < 0.4 * 600 - 1.5 * 45.0  # the window (3 pitches) lies inside the band
    assert np.all(rel[deep] < 0.5) and np.percentile(rel[blurred.centres[:, 1] > 0.4 * 600 + 1.5 * 45.0], 5) > 0.5


def test_lattice_detector_drops_the_out_of_focus_band():
    comb = render_comb(Condition(out_of_focus=0.3), 1)
    deep = lambda xy: xy[:, 1] < 0.3 * 600 - 1.5 * 45.0
    band_cells = int(deep(comb.centres).sum())
    kept = detect_cells_lattice(comb.image)
    found = np.stack([kept.center_x, kept.center_y], 1)
    every = detect_cells_lattice(comb.image, LatticeConfig(min_sharpness=0.0))
    assert deep(np.stack([every.center_x, every.center_y], 1)).sum() > 0.7 * band_cells  # the CHT finds the blobs
    assert deep(found).sum() <= 0.1 * band_cells
    tolerance = 0.25 * 45.0
    assert match_centres(found, comb.centres[comb.visible & comb.in_focus], tolerance)["recall"] > 0.97
    assert match_centres(found, comb.centres[comb.in_focus], tolerance)["precision"] > 0.9


def test_detect_reads_the_out_of_focus_gate(tmp_path):
    comb = render_comb(Condition(out_of_focus=0.3), 1)
    image = tmp_path / "comb.png"
    import cv2
    cv2.imwrite(str(image), comb.image)
    counts = {}
    for share in ("0", "0.5"):
        out = tmp_path / f"{share}.json"
        assert main(["detect", str(image), "-o", str(out), "--min-sharpness", share]) == 0
        counts[share] = len(json.loads(out.read_text())[str(image)])
    assert counts["0"] > counts["0.5"] + 20
    with pytest.raises(SystemExit):
        main(["detect", str(image), "-o", str(tmp_path / "x.json"), "--min-sharpness", "-1"])
    assert LatticeConfig().min_sharpness == 0.5  # the value detect's help names


def test_regional_sharpness_judges_a_cell_by_its_neighbourhood(monkeypatch):
    import detection.focus as focus
    cells = lattice_centres(45.0, 0.0, (600, 800), np.random.default_rng(0))
    centre = int(np.argmin(np.linalg.norm(cells - [400, 300], axis=1)))
    rel = np.ones(len(cells))
    rel[centre] = 0.1  # one cell poor in fine detail among sharp neighbours
    band = cells[:, 1] < 150
    rel[band] = 0.2  # a blurred band
    monkeypatch.setattr(focus, "relative_sharpness", lambda gray, points, pitch, window: rel[:len(points)])
    regional = focus.regional_sharpness(np.zeros((600, 800), np.uint8), cells, 45.0, radius=1.3)
    assert regional[centre] == 1.0  # its six neighbours outvote it
    inside = band & (cells[:, 1] < 150 - 1.3 * 45.0)
    assert np.all(regional[inside] == 0.2)  # a region keeps its own level
    assert len(focus.regional_sharpness(np.zeros((600, 800), np.uint8), np.zeros((0, 2)), 45.0)) == 0
