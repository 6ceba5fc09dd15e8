"""Days the robot was down (beefilter.untracked): read from the season, read by every kernel."""
import numpy as np
import pytest

from beefilter import ModelParams, Observations
from beefilter.objectives import unsupervised_terms
from beefilter.predictive import cell_clock, untracked_cell_days
from beefilter.replay import replay
from beefilter.sequences import build_sequences, group_days
from beefilter.simulate import simulate_season
from beefilter.smoother import smooth
from beefilter.untracked import UNTRACKED_STEP, in_windows, untracked_days, untracked_windows
from beefilter.worlds import world_config

B, C, E = 0, 1, 2


def test_windows_and_the_days_they_free():
    t = np.array([0.1, 0.2, 0.3, 2.0, 2.1, 5.0])
    windows = untracked_windows(t)
    np.testing.assert_array_equal(windows, [[0.3, 2.0], [2.1, 5.0]])
    np.testing.assert_array_equal(in_windows([0.3, 1.0, 2.0, 2.05, 4.99, 5.0], windows),
                                  [True, True, False, False, True, False])
    # a prediction of 4 days from 0.1: the steps from 1.1, 2.1, 3.1 and 4.1 have midpoints 1.6
    # (down), 2.6, 3.6 (down), 4.6 (down); one of 0 days frees none
    got = untracked_days(np.array([0.1, 0.2]), np.array([4, 0]), windows)
    np.testing.assert_array_equal(got, [[True, True, True, True], [False] * 4])
    assert untracked_days(np.array([0.1]), np.array([3]), np.zeros((0, 2))).shape == (1, 0)


@pytest.mark.parametrize("backend", ["xla", "native"])
def test_an_untracked_day_weighs_nothing(backend):
    # one cell imaged at 0.1 and 2.9, nothing in between: the two days predicted start steps
    # in the down-time (midpoints 1.6, 2.6), so the second row's likelihood given the first reads
    # neither laying_seen nor false_candidate_rate.  The first belief is all *other*
    # (new_cell_empty 1), whose first-step weight is one factor on every lane.
    base = ModelParams(egg_emergence=0.3, new_cell_empty=1.0)

    def second_given_first(t, p):
        n = len(t)
        obs = Observations.from_arrays(np.asarray(t), np.zeros(n, int), np.full(n, B), np.full(n, 0.9, np.float32))
        r = replay(obs, 1, p, days=None, filter="generative", backend=backend)
        return float(r.log_normalizer.astype(np.float64)[1:].sum())

    sparse = [second_given_first([0.1, 2.9], base.replace(laying_seen=q, false_candidate_rate=r))
              for q, r in ((0.2, 0.01), (0.6, 0.05), (0.9, 0.3))]
    np.testing.assert_allclose(sparse, sparse[0], atol=1e-6)
    # imaged every 0.2 d instead, the same days weigh on laying_seen
    dense = [second_given_first(np.arange(0.1, 3.0, 0.2), base.replace(laying_seen=q)) for q in (0.2, 0.9)]
    assert dense[0] - dense[1] > 0.1


def _down_season():
    cfg = world_config("downtime", days=8.0, burn_in_days=20.0, full_scans=24, downtimes=2)
    season, _ = simulate_season(cfg, seed=1)
    return season.observations, season.num_cells


def test_the_objectives_replays_and_smoother_read_the_down_times_alike():
    obs, n = _down_season()
    windows = untracked_windows(obs.t)
    assert len(windows) == 2 and ((windows[:, 1] - windows[:, 0]) > 1.0).all()
    seq = build_sequences(obs, n, np.arange(n), np.full(len(obs), -1, np.int8))
    assert seq.untracked.any()
    e_rows = (seq.sensor == E) & seq.valid
    assert ((seq.repeat[e_rows] & UNTRACKED_STEP) > 0).any()  # E rows at a down-time's edge
    p = ModelParams(egg_emergence=0.3, laying_seen=0.6, backfill_share=0.1, honey_capping=0.05)
    bits = int(seq.days.max()).bit_length()
    by_event = np.asarray(unsupervised_terms(p, seq, bits), np.float64)
    np.testing.assert_allclose(np.asarray(unsupervised_terms(p, group_days(seq), bits)), by_event, rtol=2e-5)
    for backend in ("xla", "native"):
        r = replay(obs, n, p, days=None, filter="generative", backend=backend)
        np.testing.assert_allclose(r.log_normalizer.astype(np.float64).sum(), -by_event.sum(), rtol=2e-5)
    sm = smooth(obs, n, p, filter="generative")
    np.testing.assert_allclose(sm.log_likelihood, -by_event.sum(), rtol=2e-5)
    assert np.isfinite(sm.smoothed_daily_class_prob).all()


def test_the_model_checks_clock_frees_the_same_days():
    # one cell imaged at 0.1, 3.1 and 3.4: days 1 and 2 of its clock start steps in the
    # down-time (midpoints 1.6, 2.6), day 3 (3.6) does not
    obs = Observations.from_arrays(np.array([0.1, 3.1, 3.4]), np.zeros(3, int), np.array([B, E, B]),
                                   np.array([0.9, 0.9, 0.9], np.float32))
    clock = cell_clock(obs, 1)
    np.testing.assert_array_equal(clock.day, [0, 3, 3])
    got = untracked_cell_days(clock, obs.cell[clock.order], clock.windows, 4)
    np.testing.assert_array_equal(got, [[False, True, True, False]])
    assert not clock.untracked_step.any()  # the E row's step (from 3.1) is tracked


def test_the_gap_option_reads_fewer_or_no_down_times():
    t = np.array([0.1, 0.2, 0.3, 2.0, 2.1, 5.0])
    np.testing.assert_array_equal(untracked_windows(t, 2.5), [[2.1, 5.0]])
    assert untracked_windows(t, np.inf).shape == (0, 2)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="down-time gap"):
            untracked_windows(t, bad)


def test_every_kernel_takes_the_same_gap():
    # with the gap above the season's down-times (1.25 d) none is read: the objective, both
    # replays and the smoother give one log-likelihood, unlike the default gap's
    obs, n = _down_season()
    p = ModelParams(egg_emergence=0.3, laying_seen=0.6, backfill_share=0.1, honey_capping=0.05)
    cells, none = np.arange(n), np.full(len(obs), -1, np.int8)
    seq = build_sequences(obs, n, cells, none, down_time_gap=np.inf)
    assert seq.untracked.shape[2] == 0 and not ((seq.repeat & UNTRACKED_STEP) > 0).any()
    bits = int(seq.days.max()).bit_length()
    by_event = float(np.asarray(unsupervised_terms(p, seq, bits), np.float64).sum())
    default = float(np.asarray(unsupervised_terms(p, build_sequences(obs, n, cells, none), bits), np.float64).sum())
    assert abs(by_event - default) > 1.0
    np.testing.assert_allclose(float(np.asarray(unsupervised_terms(p, group_days(seq), bits)).sum()), by_event,
                               rtol=2e-5)
    for backend in ("xla", "native"):
        r = replay(obs, n, p, days=None, filter="generative", backend=backend, down_time_gap=2.0)
        np.testing.assert_allclose(r.log_normalizer.astype(np.float64).sum(), -by_event, rtol=2e-5)
    sm = smooth(obs, n, p, filter="generative", down_time_gap=2.0)
    np.testing.assert_allclose(sm.log_likelihood, -by_event, rtol=2e-5)
    clock = cell_clock(obs, n, down_time_gap=2.0)
    assert clock.windows.shape == (0, 2) and not clock.untracked_step.any()
    assert len(cell_clock(obs, n).windows) == 2
