"""The transition model: rows sum to one, Eq. 5 holds, the chain's stage totals and durations."""
import numpy as np
import pytest

from beefilter import ModelParams, states as S
from beefilter.transition import build_chain, per_day_cannibalism, transition_matrix
from reference import transition_matrix as reference_matrix


@pytest.mark.parametrize("p", [ModelParams(), ModelParams(early_emergence=0.3, capped_cannibalism=0.2)])
def test_rows_sum_to_one_and_match_reference(p):
    T = np.asarray(transition_matrix(build_chain(p)))
    np.testing.assert_allclose(T.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(T, reference_matrix(p.to_dict()), atol=1e-7)
    assert (T >= 0).all()


def test_early_emergence_shortens_the_capped_stage_by_one_day():
    q, p_total = 0.3, 0.1
    p = ModelParams(egg_emergence=0.0, capped_cannibalism=p_total, early_emergence=q)
    T = np.asarray(transition_matrix(build_chain(p)), dtype=np.float64)
    for sex in (S.WORKER, S.DRONE):
        n = S.CAPPED_DAYS[sex]
        # Closed form from the first capped day: emerge after n - 1 days with (1-c)^(n-1) q,
        # after n days with (1-c)^(n-1)(1-q); cannibalised otherwise.
        c = per_day_cannibalism(p_total, n)
        v = np.zeros(S.NUM_STATES)
        v[S.CAPPED_FIRST[sex]] = 1.0
        capped = []
        for _ in range(n + 1):
            capped.append(v[S.STATE_CLASS == S.CAPPED].sum())
            v = v @ T
        assert np.isclose(capped[n - 1], (1 - c) ** (n - 1) * (1 - q), rtol=1e-5)
        assert np.isclose(capped[n - 2], (1 - c) ** (n - 2), rtol=1e-5)
        assert capped[n] == 0.0


@pytest.mark.parametrize("total,n", [(0.05, 3), (0.01, 5), (0.01, 7), (0.001, 13), (0.35, 3)])
def test_eq5_closed_form(total, n):
    c = per_day_cannibalism(total, n)
    assert np.isclose(sum(c * (1 - c) ** (i - 1) for i in range(1, n + 1)), total, rtol=1e-12)


def _simulate_chain(T, start, steps, n, rng):
    """Monte-Carlo paths of the chain from ``start``; returns (steps+1, n) state indices."""
    cum = np.cumsum(T, axis=1)
    path = np.empty((steps + 1, n), dtype=int)
    path[0] = start
    for k in range(steps):
        u = rng.random(n)
        path[k + 1] = (u[:, None] > cum[path[k]]).sum(1).clip(max=S.NUM_STATES - 1)
    return path


def test_chain_reproduces_stage_cannibalism_and_durations():
    # Emergence 0 makes *other* absorbing, so each path is followed once from a fresh egg.
    p = ModelParams(egg_cannibalism=0.3, larva_cannibalism=0.2, capped_cannibalism=0.1,
                    worker_drone_ratio=3.0, egg_emergence=0.0)
    T = np.asarray(transition_matrix(build_chain(p)), dtype=np.float64)
    T /= T.sum(1, keepdims=True)
    rng = np.random.default_rng(0)
    n = 200_000
    path = _simulate_chain(T, S.EGG_FIRST, 26, n, rng)
    cls = S.STATE_CLASS[path]
    # An egg path is cannibalised when it returns to "other" before reaching larva.
    reached_larva = (cls == S.LARVA).any(0)
    assert abs((1 - reached_larva.mean()) - 0.3) < 0.005
    drone = (S.STATE_SEX[path] == S.DRONE).any(0)
    assert abs(drone[reached_larva].mean() - 1 / (1 + 3.0)) < 0.005
    reached_capped = (cls == S.CAPPED).any(0)
    for sex, days_larva, days_capped in ((S.WORKER, 5, 13), (S.DRONE, 7, 14)):
        on_path = reached_larva & ((S.STATE_SEX[path] == sex).any(0))
        assert abs(1 - reached_capped[on_path].mean() - 0.2) < 0.01
        # each path's durations: eggs 3 days, larvae 5/7, capped 13/14 (no jitter in the model)
        done = on_path & reached_capped & (path[-1] == S.OTHER)
        larva_days = ((cls == S.LARVA) & on_path).sum(0)[done]
        capped_days = (cls == S.CAPPED).sum(0)[done]
        emerged = capped_days == days_capped
        assert (larva_days == days_larva).all()
        assert abs(1 - emerged.mean() - 0.1) < 0.02
        assert capped_days.max() == days_capped
    egg_days = (cls == S.EGG).sum(0)[reached_larva]
    assert (egg_days == 3).all()


def test_other_emerges_into_egg():
    T = np.asarray(transition_matrix(build_chain(ModelParams(egg_emergence=0.07))))
    assert np.isclose(T[S.OTHER, S.EGG_FIRST], 0.07) and np.isclose(T[S.OTHER, S.OTHER], 0.93)
    assert np.isclose(T[S.CAPPED_LAST[S.WORKER], S.OTHER], 1.0)
