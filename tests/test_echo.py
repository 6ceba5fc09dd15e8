"""Echoes within a scan (``beefilter.echo``, ``ModelParams.scan_echo``): which rows are echoes,
that an echo's likelihood stays a likelihood, that every path scores echoes alike, and that
seasons drawn from the model echo."""
import numpy as np
from hypothesis import given, settings, strategies as st

from beefilter import ModelParams, Observations, replay
from beefilter.echo import AGREES, DIFFERS, FRESH, SCAN_DAYS, echo_codes
from beefilter.generative import nest_and_storage_rows
from beefilter.objectives import unsupervised_terms
from beefilter.predictive import draw_paths, draw_rows
from beefilter.sequences import build_sequences, group_days
from beefilter.simulate import SeasonConfig, simulate_season


def test_a_row_is_an_echo_of_the_last_row_of_its_sensor_on_its_cell_in_the_scan():
    # cell 0: B+ 0.00, C- 0.01, B+ 0.02 (agrees with the B at 0.00 past the C), B- 0.03 (differs),
    # C- 0.04 (agrees with the C at 0.01), E 0.045 (never an echo), B- 0.5 (a new scan);
    # cell 1: B- 0.05 (its first), B- 0.05 + SCAN_DAYS (not under SCAN_DAYS after it)
    t = np.array([0.0, 0.01, 0.02, 0.03, 0.04, 0.045, 0.5, 0.05, 0.05 + SCAN_DAYS])
    cell = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1])
    sensor = np.array([0, 1, 0, 0, 1, 2, 0, 0, 0])
    positive = np.array([1, 0, 1, 0, 0, 1, 0, 0, 0], bool)
    starts = np.r_[True, cell[1:] != cell[:-1]]
    np.testing.assert_array_equal(echo_codes(starts, t, sensor, positive),
                                  [FRESH, FRESH, AGREES, DIFFERS, AGREES, FRESH, FRESH, FRESH, FRESH])
    # an event that is not a row (the replay's snapshots) neither echoes nor is echoed: with
    # the B at 0.02 negative, the B- at 0.03 agrees with it, or without it differs from 0.00's
    positive[2] = False
    assert echo_codes(starts, t, sensor, positive)[3] == AGREES
    is_row = np.ones(9, bool)
    is_row[2] = False
    np.testing.assert_array_equal(echo_codes(starts, t, sensor, positive, is_row)[[2, 3]], [FRESH, DIFFERS])


@settings(max_examples=15, deadline=None)
@given(st.floats(0.0, 0.99), st.floats(0.05, 0.95), st.floats(0.05, 0.95), st.floats(0.0, 0.3))
def test_an_echo_and_its_other_outcome_sum_to_an_independent_rows(echo, detection, storage, b_given_capped):
    # p(z | z_prev, s) over z, given z_prev: the agreeing echo of z_prev plus the differing
    # echo of the other outcome sum to what the two independent rows sum to, in every lane
    p = ModelParams(scan_echo=echo, open_detection=detection, storage_detection=storage,
                    b_given_capped=b_given_capped)
    sensor = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    score = np.array([0.9, 0.1, 0.1, 0.9, 0.9, 0.1, 0.1, 0.9], np.float32)
    code = np.array([AGREES, DIFFERS, AGREES, DIFFERS] * 2)
    nest, store = (np.asarray(a, np.float64) for a in nest_and_storage_rows(p, sensor, score, np.ones(8, np.float32),
                                                                            repeat=code))
    free_nest, free_store = (np.asarray(a, np.float64) for a in nest_and_storage_rows(
        p, sensor, score, np.ones(8, np.float32), repeat=np.zeros(8, int)))
    for lanes, free in ((nest, free_nest), (store, free_store)):
        for pair in ((0, 1), (2, 3), (4, 5), (6, 7)):
            np.testing.assert_allclose(lanes[list(pair)].sum(0), free[list(pair)].sum(0), rtol=1e-5, atol=1e-7)
    # at 0 an echo is an independent row, bit for bit
    zero = nest_and_storage_rows(p.replace(scan_echo=0.0), sensor, score, np.ones(8, np.float32), repeat=code)
    np.testing.assert_array_equal(np.asarray(zero[0]), np.asarray(nest_and_storage_rows(
        p.replace(scan_echo=0.0), sensor, score, np.ones(8, np.float32), repeat=np.zeros(8, int))[0]))


def _correlated_season(days=6.0):
    cfg = SeasonConfig(days=days, full_scans=18, tile_overlap=0.9, occlusion_persistence=0.6, score_persistence=0.8)
    season, _ = simulate_season(cfg, seed=5)
    return season.observations, season.num_cells


def test_the_objective_by_day_step_and_by_event_and_the_replays_score_echoes_alike():
    obs, n = _correlated_season(days=4.0)
    seq = build_sequences(obs, n, np.arange(n), np.full(len(obs), -1, np.int8))
    assert (seq.repeat == AGREES).sum() > 1000 and (seq.repeat == DIFFERS).sum() > 100
    p = ModelParams(scan_echo=0.6, egg_emergence=0.15, open_detection=0.6)
    bits = int(seq.days.max()).bit_length()
    by_event = np.asarray(unsupervised_terms(p, seq, bits), np.float64)
    np.testing.assert_allclose(np.asarray(unsupervised_terms(p, group_days(seq), bits)), by_event, rtol=2e-5)
    for backend in ("xla", "native"):
        total = replay(obs, n, p, days=None, filter="generative", backend=backend).log_normalizer.astype(np.float64).sum()
        np.testing.assert_allclose(-by_event.sum(), total, rtol=2e-5)
    # the echo explains the scan's repeated errors: a better likelihood than independent rows
    free = replay(obs, n, p.replace(scan_echo=0.0), days=None, filter="generative").log_normalizer.astype(np.float64)
    assert -by_event.sum() > free.sum() + 1000


def _pair_disagreement(obs):
    b = obs.sensor == 0
    order = np.lexsort((obs.t[b], obs.cell[b]))
    cell, t, pos = obs.cell[b][order], obs.t[b][order], obs.score[b][order] > 0.5
    pair = (cell[1:] == cell[:-1]) & (np.diff(t) < SCAN_DAYS)
    return float(np.mean(pos[1:][pair] != pos[:-1][pair]))


def test_seasons_drawn_from_a_model_that_echoes_agree_within_a_scan():
    obs, n = _correlated_season(days=4.0)
    p = ModelParams(egg_emergence=0.15)
    paths = draw_paths(obs, n, p, draws=1, seed=1)
    free = _pair_disagreement(draw_rows(obs, paths, 0, p, seed=1))
    echoed = _pair_disagreement(draw_rows(obs, paths, 0, p.replace(scan_echo=0.8), seed=1))
    # each pair agrees by the echo with probability 0.8, else as independent rows
    np.testing.assert_allclose(echoed, 0.2 * free, rtol=0.25)
    same = draw_rows(obs, paths, 0, p, seed=1)  # at 0 nothing extra is drawn
    np.testing.assert_array_equal(same.score, draw_rows(obs, paths, 0, p.replace(scan_echo=0.0), seed=1).score)
