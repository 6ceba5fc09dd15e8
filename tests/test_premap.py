"""The belief of a cell not yet in the map (beefilter.premap), against a simulation that
draws each cell's days and each image one at a time."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beefilter import ModelParams, Observations, replay
from beefilter import states as S
from beefilter.premap import _chain, interval_images, model_fill, unmapped_fill, unmapped_tables
from beefilter.replay import daily_counts

# detection rates far from 1 so that a few days of images leave every class possible
PARAMS = ModelParams(open_detection=0.45, storage_detection=0.6, b_given_capped=0.01, egg_emergence=0.2,
                     honey_capping=0.1)


def _simulate(model: str, days: int, images: np.ndarray, n: int, seed: int):
    """Event by event: each cell's state each day from the chain, then each image detected or
    not.  Returns the ``(days, n)`` classes and the ``(n,)`` first interval with a detection."""
    rng = np.random.default_rng(seed)
    a, prior, detect = _chain(__import__("beefilter.model", fromlist=["get_model"]).get_model(model), PARAMS)
    cdf = np.cumsum(a, axis=1)
    lane = np.minimum((rng.random(n)[:, None] > np.cumsum(prior)[None, :]).sum(1), len(prior) - 1)
    classes = np.zeros((days, n), int)
    first = np.full(n, days)
    lane_class = np.r_[S.STATE_CLASS, [S.OTHER] * (len(prior) - S.NUM_STATES)]
    for j in range(days):
        u = rng.random(n)
        lane = np.minimum((u[:, None] > cdf[lane]).sum(1), len(prior) - 1)
        classes[j] = lane_class[lane]
        for _ in range(int(images[j])):
            hit = rng.random(n) < detect[lane]
            first = np.where((first == days) & hit, j, first)
    return classes, first


@pytest.mark.parametrize("model", ["long_run", "generative"])
def test_tables_match_an_event_by_event_simulation(model):
    days, n = 6, 200_000
    images = np.array([1, 2, 1, 1, 2, 1], float)
    filtered, smoothed = unmapped_tables(np.arange(1.0, days + 1), images, PARAMS, model, start=0.0)
    classes, first = _simulate(model, days, images, n, seed=1)
    for j in range(days):
        undetected = first > j
        freq = np.bincount(classes[j, undetected], minlength=4) / undetected.sum()
        sd = np.sqrt(freq * (1 - freq) / undetected.sum())
        assert np.all(np.abs(freq - filtered[days, j]) <= 5 * sd + 1e-3), (j, freq, filtered[days, j])
    for m in (3, 5):
        for j in range(m):
            sel = first == m
            freq = np.bincount(classes[j, sel], minlength=4) / sel.sum()
            sd = np.sqrt(freq * (1 - freq) / sel.sum())
            assert np.all(np.abs(freq - smoothed[m, j]) <= 5 * sd + 1e-3), (m, j, freq, smoothed[m, j])


@settings(max_examples=30, deadline=None)
@given(images=st.lists(st.floats(0.0, 6.0), min_size=1, max_size=12),
       detection=st.floats(0.0, 1.0), emergence=st.floats(0.0, 1.0),
       model=st.sampled_from(["paper", "long_run", "generative"]))
def test_tables_are_distributions(images, detection, emergence, model):
    params = ModelParams(open_detection=detection, egg_emergence=emergence, storage_detection=detection)
    days = np.arange(1.0, len(images) + 1)
    for table in unmapped_tables(days, np.asarray(images), params, model):
        assert table.shape == (len(images) + 1, len(images), 4)
        assert np.isfinite(table).all() and (table >= 0).all()
        np.testing.assert_allclose(table.sum(-1), 1.0, atol=1e-9)


def test_a_cell_unseen_for_days_is_capped():
    filtered, smoothed = unmapped_tables(np.arange(1.0, 11), np.full(10, 3.0), ModelParams(), "generative", 0.0)
    assert filtered[10, 3:, S.CAPPED].min() > 0.98  # open cells missed in 40 % of images
    # first detected in interval 6: capped until just before, its last day possibly emerged
    assert smoothed[6, :5, S.CAPPED].min() > 0.99 and smoothed[6, 5, S.OTHER] > 0.0


def test_interval_images_by_hand():
    # days 1, 2, 3; cell 0 twice in (0, 1], cell 1 once; an E row not counted; nothing in (1, 2]
    obs = Observations.from_arrays([0.2, 0.4, 0.5, 0.6, 2.5, 2.7], [0, 0, 1, 1, 0, 1], [0, 1, 0, 2, 1, 1],
                                   np.full(6, 0.9, np.float32))
    np.testing.assert_allclose(interval_images(obs, np.array([1.0, 2.0, 3.0])), [1.5, 0.0, 1.0])


def test_fill_picks_the_table_of_each_cells_first_snapshot():
    table = np.random.default_rng(0).dirichlet(np.ones(4), size=(4, 3))  # (D + 1, D, 4), D = 3
    observed = np.array([[True, False, False], [True, True, False], [True, True, False]])
    got = unmapped_fill(table, observed)
    assert got.shape == (3, 3, 4)
    np.testing.assert_allclose(got[0, 1], table[1, 0])  # cell 1 first observed on snapshot 1
    np.testing.assert_allclose(got[:, 2], table[3])  # cell 2 never observed


def test_model_fill_counts_in_daily_totals():
    # cell 1 first seen on day 3.2: on days 1 and 2 it counts as the model's belief, not uniform
    obs = Observations.from_arrays(np.array([0.1, 0.5, 1.5, 3.2]), np.array([0, 0, 0, 1]), np.array([0, 1, 0, 0]),
                                   np.full(4, 0.9, np.float32))
    r = replay(obs, 2, days=[1.0, 2.0, 4.0])
    fill = model_fill(obs, r.daily_t, r.daily_observed, ModelParams(), "paper", smoothed=False)
    counts, sd = daily_counts(r, fill=fill)
    seen = r.daily_class_prob[:, 0].astype(np.float64)
    np.testing.assert_allclose(counts[:2], seen[:2] + fill[:2, 1], atol=1e-6)
    assert fill[1, 1, S.CAPPED] > 0.8  # about two images a day before, none detected
    with pytest.raises(ValueError, match="shape"):
        daily_counts(r, fill=fill[:, :1])


@pytest.mark.parametrize("model", ["long_run", "generative"])
def test_first_table_matches_an_event_by_event_simulation(model):
    """Row m: the class of a cell on day m (before that day's images) given no detection in the
    intervals before."""
    from beefilter.premap import first_table

    days, n = 6, 200_000
    images = np.array([1, 2, 1, 1, 2, 1], float)
    table = first_table(np.arange(1.0, days + 1), images, PARAMS, model, start=0.0)
    assert table.shape == (days + 1, 46)
    np.testing.assert_allclose(table.sum(1), 1.0, atol=1e-6)
    lanes = table.astype(np.float64)
    cls = lanes[:, :S.NUM_STATES] @ S.CLASS_MATRIX
    cls[:, S.OTHER] += lanes[:, S.NUM_STATES:].sum(axis=1)
    classes, first = _simulate(model, days, images, n, seed=2)
    for m in range(days):
        sel = first >= m
        freq = np.bincount(classes[m, sel], minlength=4) / sel.sum()
        sd = np.sqrt(freq * (1 - freq) / sel.sum())
        assert np.all(np.abs(freq - cls[m]) <= 5 * sd + 1e-3), (m, freq, cls[m])


def test_first_beliefs_group_each_cell_by_the_interval_of_its_first_row():
    from beefilter.premap import first_beliefs, first_table

    # day boundaries 1, 2, 3 (schedule.default_days); cell 3 never observed
    obs = Observations.from_arrays([0.2, 0.5, 1.5, 2.0, 2.5, 2.7], [0, 1, 1, 2, 0, 4], [0, 1, 0, 0, 2, 0],
                                   np.full(6, 0.9, np.float32))
    fb = first_beliefs(obs, 5, PARAMS, "generative")
    # cell 2 at t = 2.0 in (1, 2]: row 1, the belief on day 1 carried to day 2; cell 4 in (2, 3]
    np.testing.assert_array_equal(fb.group, [0, 0, 1, 0, 2])
    expected = first_table(np.array([1.0, 2.0, 3.0]), interval_images(obs, np.array([1.0, 2.0, 3.0])),
                           PARAMS, "generative", start=0.2)
    np.testing.assert_allclose(fb.table, expected)
    paper = first_beliefs(obs, 5, PARAMS, "paper").table
    np.testing.assert_array_equal(paper[:, S.NUM_STATES:], 0.0)  # no storage lanes
    np.testing.assert_allclose(paper.sum(1), 1.0, atol=1e-6)


def test_a_cell_first_seen_after_a_week_of_misses_starts_mostly_capped_or_just_emerged():
    from beefilter.premap import first_table

    days, images = np.arange(1.0, 11), np.full(10, 3.0)
    table = first_table(days, images, ModelParams(), "generative", 0.0).astype(np.float64)
    before = unmapped_tables(days, images, ModelParams(), "generative", 0.0)[0][10]
    brood = table[8, :S.NUM_STATES]
    assert brood @ S.CLASS_MATRIX[:, S.CAPPED] > 0.75  # seen on day 8 after a week of misses: capped ...
    # ... or emerged with day 8's step: many more empty cells than on snapshot 7, where open cells were missed
    assert brood[S.OTHER] > 5 * before[7, S.OTHER]
    np.testing.assert_allclose(table[0, :S.NUM_STATES].sum(), ModelParams().nest_share, atol=1e-6)


def test_backfilling_moves_a_share_of_the_emptied_cells_into_the_storage_lane():
    from beefilter.model import get_model

    base, _, _ = _chain(get_model("generative"), PARAMS)
    a, prior, _ = _chain(get_model("generative"), PARAMS.replace(backfill_share=0.25))
    np.testing.assert_allclose(a.sum(axis=1), 1.0, atol=1e-6)
    brood = np.arange(S.NUM_STATES) != S.OTHER
    store, honey, filled = S.NUM_STATES, S.NUM_STATES + 1, S.NUM_STATES + 2
    nest = slice(0, S.NUM_STATES)
    np.testing.assert_allclose(a[nest, filled][brood], 0.25 * base[nest, S.OTHER][brood], atol=1e-7)
    np.testing.assert_allclose(a[nest, S.OTHER][brood], 0.75 * base[nest, S.OTHER][brood], atol=1e-7)
    assert a[S.OTHER, filled] == 0 and a[S.OTHER, S.OTHER] == base[S.OTHER, S.OTHER]  # an empty cell is not emptied
    np.testing.assert_allclose(a[:, 1:store], base[:, 1:store], atol=1e-7)
    # the storage lanes: open storage capped as honey at honey_capping, back-filled nectar at
    # backfill_capping, honey kept; none laid in, and open storage entered by no nest cell
    np.testing.assert_allclose(a[store:, store:], [[0.9, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-7)
    a2, _, _ = _chain(get_model("generative"), PARAMS.replace(backfill_share=0.25, backfill_capping=0.2))
    np.testing.assert_allclose(a2[filled, store:], [0.0, 0.2, 0.8], atol=1e-7)
    np.testing.assert_array_equal(a[store:, nest], 0.0)
    np.testing.assert_array_equal(a[nest, honey], 0.0)
    np.testing.assert_array_equal(a[nest, store], 0.0)
