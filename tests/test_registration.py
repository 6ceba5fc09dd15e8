"""Registration (Algorithm 1), circle NMS, and carrying beliefs across a map update."""
import numpy as np

from beefilter.comb import hex_lattice
from beefilter.mapping import carry_beliefs
from detection.registration import circle_iou, correspondence_matrix, nms_cells, register


def test_register_recovers_translation_with_misses_and_false_detections():
    rng = np.random.default_rng(0)
    fixed = hex_lattice(120, 80, 5.3)
    keep = rng.random(len(fixed)) > 0.3  # 30% of cells missed
    true_shift = np.array([1.3, -0.9])  # below half a cell: odometry-sized
    moving = fixed[keep] + true_shift + rng.normal(0, 0.2, (keep.sum(), 2))
    moving = np.vstack([moving, rng.uniform(0, 100, (5, 2))])  # false detections
    reg = register(moving, fixed, cell_size=4.4, seed=1)
    assert np.linalg.norm(reg.translation - true_shift) < 0.1
    right = np.flatnonzero(keep)[reg.pairs[:, 0][reg.pairs[:, 0] < keep.sum()]] == reg.pairs[:, 1][reg.pairs[:, 0] < keep.sum()]
    assert right.mean() > 0.99 and len(reg.pairs) >= 0.95 * keep.sum()


def test_circle_iou_and_nms():
    assert circle_iou((0, 0), 1, (0, 0), 1) == 1.0 and circle_iou((0, 0), 1, (3, 0), 1) == 0.0
    assert abs(circle_iou((0, 0), 2, (0.5, 0), 1) - 0.25) < 1e-12  # contained: (r_small / r_big)^2
    # a partial overlap against the area counted on a fine grid
    g = np.stack(np.meshgrid(np.linspace(-2, 4, 1201), np.linspace(-2, 2, 801)), -1)
    a, b = np.linalg.norm(g, axis=-1) < 1.5, np.linalg.norm(g - [1.8, 0.0], axis=-1) < 1.0
    assert abs(circle_iou((0, 0), 1.5, (1.8, 0), 1.0) - (a & b).sum() / (a | b).sum()) < 2e-3
    centres = np.array([[0, 0], [0.3, 0], [5, 0]])
    kept = nms_cells(centres, np.array([2.0, 2.0, 2.0]), counts=np.array([1, 4, 2]))
    assert list(kept) == [1, 2]  # the overlapping pair keeps the cell with more detections


def test_carry_beliefs_follows_cells():
    beliefs = np.eye(43, dtype=np.float32)[[0, 5, 9]]
    clock = np.array([1.0, 2.0, np.nan])
    # new map: new 0 <- old 1; new 1 <- old 0 and old 2 merged; new 2 is new; old cells all used
    a = correspondence_matrix(np.array([1, 0, -1]), 3)
    a = a + correspondence_matrix(np.array([-1, 2, -1]), 3)
    b, c = carry_beliefs(beliefs, clock, a)
    np.testing.assert_allclose(b[0], beliefs[1])
    np.testing.assert_allclose(b[1], (beliefs[0] + beliefs[2]) / 2)
    np.testing.assert_allclose(b[2], np.full(43, 1 / 43), rtol=1e-6)
    assert c[0] == 2.0 and c[1] == 1.0 and np.isnan(c[2])
    np.testing.assert_allclose(b.sum(1), 1.0, atol=1e-6)
