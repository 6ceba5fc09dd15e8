"""One laying per clock step: the generative model's likelihood of E rows stays bounded in
``laying_seen`` (``generative.nest_and_storage_rows``' ``repeat``, ``first_step_weights``)."""
import numpy as np
import pytest

from beefilter import ModelParams, Observations, replay
from beefilter.objectives import unsupervised_terms
from beefilter.schedule import day_steps, repeated_layings
from beefilter.sequences import build_sequences, group_days


def test_repeats_are_the_positive_e_rows_after_another_in_the_same_step():
    # one cell: B 0.2; E 0.5 (resets); E 1.3 (no whole day since 0.5: a repeat, and it resets);
    # E 2.6 (a day after 1.3: a new step); B 2.65; E 2.7 (a repeat); then a second cell's E 2.8
    t = np.array([0.2, 0.5, 1.3, 2.6, 2.65, 2.7, 2.8])
    starts = np.array([1, 0, 0, 0, 0, 0, 1], bool)
    resets = np.array([0, 1, 1, 1, 0, 1, 1], bool)
    k, _, _ = day_steps(t, starts, resets)
    np.testing.assert_array_equal(repeated_layings(k, starts, resets), [0, 0, 1, 0, 0, 1, 0])


def _log_likelihood(obs: Observations, q: float) -> float:
    p = ModelParams(laying_seen=q, egg_emergence=0.2, egg_cannibalism=0.3)
    return float(replay(obs, 1, p, days=None, filter="generative").log_normalizer.astype(np.float64).sum())


@pytest.mark.parametrize("times", [
    [0.2, 1.5, 1.6, 2.4],  # a laying on the second day, seen by two E rows 2.4 hours apart
    [0.2, 0.5, 2.4],  # a laying seen in the cell's first clock step
])
def test_the_e_rows_of_one_laying_reward_laying_seen_as_one_sighting(times):
    # B rows (open brood), E rows (laying, on the right cell), B: the likelihood of one seen
    # laying grows with laying_seen as q does, never as q / (1 - q)
    sensor = np.array([0 if i in (0, len(times) - 1) else 2 for i in range(len(times))])
    obs = Observations.from_arrays(np.array(times), np.zeros(len(times), int), sensor,
                                   np.full(len(times), 0.9, np.float32), np.full(len(times), 0.9, np.float32))
    gain = _log_likelihood(obs, 0.999) - _log_likelihood(obs, 0.5)
    assert gain < np.log(0.999 / 0.5) + 0.05


def test_day_steps_score_repeats_as_the_events_do():
    # the objective by day step (a step's second positive E row) and by event (Chunks.repeat)
    rng = np.random.default_rng(4)
    m, n = 300, 5
    t = np.sort(rng.uniform(0, 6, m))
    sensor = rng.choice(3, m, p=[0.3, 0.3, 0.4])
    obs = Observations.from_arrays(t, rng.integers(0, n, m), sensor, rng.random(m).astype(np.float32),
                                   rng.random(m).astype(np.float32))
    seq = build_sequences(obs, n, np.arange(n), np.full(m, -1, np.int8))
    assert seq.repeat.sum() > 10
    p = ModelParams(laying_seen=0.7, false_candidate_rate=0.05, open_detection=0.6)
    bits = int(seq.days.max()).bit_length()
    by_event = np.asarray(unsupervised_terms(p, seq, bits), np.float64)
    np.testing.assert_allclose(np.asarray(unsupervised_terms(p, group_days(seq), bits)), by_event, rtol=2e-5)
    total = replay(obs, n, p, days=None, filter="generative").log_normalizer.astype(np.float64).sum()
    np.testing.assert_allclose(-by_event.sum(), total, rtol=2e-5)


def test_the_model_checks_evidence_scores_repeats_as_the_filters_do():
    # predictive.log_evidence (the replicates' forward pass) against the reference's rows:
    # a B row, then two positive E rows on the same clock day, the second a repeat
    from reference import START, generative_likelihood

    from beefilter.predictive import log_evidence

    p = ModelParams(laying_seen=0.7, false_candidate_rate=0.05)
    t, sensor = np.array([0.2, 0.5, 0.6]), np.array([0, 2, 2])
    score, conf = np.full(3, 0.9, np.float32), np.full(3, 0.8, np.float32)
    obs = Observations.from_arrays(t, np.zeros(3, int), sensor, score, conf)
    got = log_evidence(obs, np.zeros(3, np.int64), np.zeros(3, np.int64), 1, 1, p)[0, 0, :43]
    d = p.to_dict()
    rows = [generative_likelihood(d, s, np.float32(0.9), float(np.float32(0.8)), repeat=i == 2)
            for i, s in enumerate(sensor)]
    weight = np.full(43, 1 - d["false_candidate_rate"])
    weight[START["egg"]] = 1 - d["laying_seen"]
    np.testing.assert_allclose(got, np.log(np.prod(rows, axis=0) * weight), rtol=1e-5)
