"""The smoother against brute-force enumeration, its last step against the filter, and the
season log-likelihood's gradient against finite differences."""
import itertools
import math
import textwrap

import numpy as np
from float64 import run_in_float64
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import (UNTRACKED_GAP_DAYS, HALF, HIGH, N_STATES, START, class_probs, first_belief, generative_likelihood, likelihood,
                       storage_likelihood, transition_matrix)

from beefilter import ModelParams, Observations
from beefilter.smoother import smooth


def not_yet_laid(p: dict, ks: list[int], laid: list[float | None]) -> list[float]:
    """Per event, the share of ``egg_d1`` to report as *other*: the ``laid`` weight (conf e_correct
    over E's egg likelihood; None for an event that does not reset the clock or repeats a laying
    of its step) of the first E row that resets the clock later in the same clock step, i.e.
    with no whole day predicted in between (``ks`` 0)."""
    ahead, out = 0.0, [0.0] * len(ks)
    for e in range(len(ks) - 1, -1, -1):
        out[e] = ahead
        ahead = 0.0 if ks[e] else (ahead if laid[e] is None else laid[e])
    return out


def laid_weight(p: dict, c: float) -> float:
    """The share of an E row's egg_d1 likelihood that is this cell's laying (E on the right cell)."""
    own = c * p["e_correct"]
    return own / (own + (1 - c) * p["e_incorrect"])


def brute_force(p: dict, t, sensor, score, conf, days):
    """Smoothed class probs of one cell's observations and snapshots by enumerating every
    assignment of states to its events (the days in between summed out by powers of T)."""
    T = transition_matrix(p)
    u = p["uncertainty"]
    M = (1 - u) * np.eye(N_STATES) + u / N_STATES
    # Events in the replay's order: snapshot d before observations at t >= d.
    events = [(float(t[i]), 1, i) for i in range(len(t))]
    events += [(float(d), 0, j) for j, d in enumerate(days) if len(t) and d > t[0]]
    events.sort(key=lambda e: (e[0], e[1]))
    mats, liks, kinds, ks, laid = [], [], [], [], []
    anchor, done, b, seen = None, 0, None, False  # seen: a positive E row came in this clock step
    for time, is_obs, i in events:
        if anchor is None:
            anchor, done, b = time, 0, np.full(N_STATES, 1 / N_STATES)
        k = math.floor(time - anchor) - done
        done += k
        seen = seen and k == 0
        A = np.linalg.matrix_power(T, k)
        b = b @ A
        lik = np.ones(N_STATES)
        ks.append(k)
        laid.append(None)
        if is_obs:
            cls = int(np.argmax(class_probs(b)))
            s = np.float32(score[i])
            # C: Gates() also integrates a confident C on a cell estimated capped (c_if_capped = 0.8)
            c_ok = (cls == 2 and s > HALF) or (cls != 3 and s > HIGH) or (cls == 3 and s > HIGH)
            use = sensor[i] == 0 or (sensor[i] == 1 and c_ok) or (sensor[i] == 2 and s > HALF)
            if use:
                A = A @ M
                lik = likelihood(p, int(sensor[i]), s, float(conf[i]))
                b = ((1 - u) * b + u / N_STATES) * lik
                b /= b.sum()
                if sensor[i] == 2:
                    if not seen:  # a repeat is not the step's laying
                        laid[-1] = laid_weight(p, float(np.float32(conf[i])))
                    anchor, done, seen = time, 0, True
        mats.append(A)
        liks.append(lik)
        kinds.append((is_obs, i))
    n = len(events)
    prior = np.full(N_STATES, 1 / N_STATES)
    marg = np.zeros((n, N_STATES))
    for path in itertools.product(range(N_STATES), repeat=n):
        w = (prior @ mats[0])[path[0]] * liks[0][path[0]]
        for e in range(1, n):
            w *= mats[e][path[e - 1], path[e]] * liks[e][path[e]]
        for e in range(n):
            marg[e, path[e]] += w
    marg /= marg.sum(1, keepdims=True)
    for e, share in enumerate(not_yet_laid(p, ks, laid)):  # a seen laying: no egg before its E row
        moved = share * marg[e, START["egg"]]
        marg[e, START["egg"]] -= moved
        marg[e, START["other"]] += moved
    return [(kind, class_probs(marg[e])) for e, kind in enumerate(kinds)]


def one_cell(data):
    """One cell's stream of 1-2 rows and one snapshot: ``(m, t, sensor, score, conf, days)``."""
    m = data.draw(st.integers(1, 2))
    t = np.cumsum(data.draw(st.lists(st.sampled_from([0.0, 0.4, 1.3, 2.0, 4.5]), min_size=m, max_size=m)))
    t = t + data.draw(st.floats(0.0, 0.9))
    sensor = np.array(data.draw(st.lists(st.integers(0, 2), min_size=m, max_size=m)))
    score = np.array(data.draw(st.lists(st.sampled_from([0.1, 0.6, 0.9]), min_size=m, max_size=m)), np.float32)
    conf = np.array(data.draw(st.lists(st.floats(0, 1), min_size=m, max_size=m)), np.float32)
    return m, t, sensor, score, conf, np.array([math.floor(t[0]) + 1.0])


@settings(max_examples=12, deadline=None)
@given(st.data())
def test_smoothed_marginals_equal_enumeration(data):
    m, t, sensor, score, conf, days = one_cell(data)  # one snapshot: at most 3 events, 43^3 paths
    p = ModelParams(egg_emergence=0.2, egg_cannibalism=0.3)
    obs = Observations.from_arrays(t, np.zeros(m, int), sensor, score, conf)
    r = smooth(obs, 1, p, days=days)
    for (is_obs, i), expected in brute_force(p.to_dict(), t, sensor, score, conf, days):
        got = r.smoothed_class_prob[i] if is_obs else r.smoothed_daily_class_prob[i, 0]
        np.testing.assert_allclose(got, expected, atol=2e-5)


def generative_brute_force(p: dict, t, sensor, score, conf, days, start=None):
    """The same for the generative model (beefilter.generative): 46 states, the nest's 43, open
    storage, capped honey and back-filled nectar, which back-filling feeds from *other*; honey
    is entered from open storage with honey_capping and from back-filled nectar with
    backfill_capping; each whole day weighs by "no E row" (nest) or keep (storage); every row
    integrated with its generative likelihood; the joint of every path built outright."""
    T = transition_matrix(p)
    w = np.full(N_STATES, 1 - p["false_candidate_rate"])
    w[START["egg"]] = 1 - p["laying_seen"]
    keep = 1 - p["false_candidate_rate"]
    events = [(float(t[i]), 1, i) for i in range(len(t))]
    events += [(float(d), 0, j) for j, d in enumerate(days) if len(t) and d > t[0]]
    events.sort(key=lambda e: (e[0], e[1]))
    mats, liks, kinds, ks, laid = [], [], [], [], []
    anchor, done, seen = None, 0, False  # seen: a positive E row came in this clock step
    # the robot's down-times (gaps of over UNTRACKED_GAP_DAYS between rows): their days carry no weight
    windows = [(t[m - 1], t[m]) for m in range(1, len(t)) if t[m] - t[m - 1] > UNTRACKED_GAP_DAYS]

    def one_day(w, keep):
        store, honey, filled = N_STATES, N_STATES + 1, N_STATES + 2
        day = np.zeros((N_STATES + 3, N_STATES + 3))
        day[:N_STATES, :N_STATES] = T * w
        fill = p.get("backfill_share", 0.0)  # back-filled: that share of the cells emptied goes to nectar
        emptied = np.arange(N_STATES) != START["other"]
        day[:N_STATES, filled] = np.where(emptied, fill * day[:N_STATES, START["other"]], 0.0)
        day[:N_STATES, START["other"]] -= day[:N_STATES, filled]
        h, f = p.get("honey_capping", 0.0), p.get("backfill_capping", 0.0)
        day[store, store], day[store, honey] = keep * (1 - h), keep * h
        day[filled, filled], day[filled, honey] = keep * (1 - f), keep * f
        day[honey, honey] = keep
        return day

    tracked_day, untracked_day = one_day(w, keep), one_day(np.ones(N_STATES), 1.0)
    first_step = True  # the cell's first clock step: its weight is in the first belief
    for time, is_obs, i in events:
        if anchor is None:
            anchor, done = time, 0
        k = math.floor(time - anchor) - done
        A = np.eye(N_STATES + 3)
        for j in range(done, done + k):  # the prediction into the step from anchor + j + 1
            mid = anchor + j + 1.5
            A = A @ (untracked_day if any(a <= mid < b for a, b in windows) else tracked_day)
        done += k
        seen = seen and k == 0
        first_step = first_step and k == 0
        step_mid = anchor + done + 0.5  # an E row in an untracked step: a sighting, nothing to swap
        untracked = sensor[i] == 2 and is_obs and not first_step and any(a <= step_mid < b for a, b in windows)
        lik = np.ones(N_STATES + 3)
        ks.append(k)
        laid.append(None)
        if is_obs:
            s = np.float32(score[i])
            positive_e = sensor[i] == 2 and s > HALF
            lik[:N_STATES] = generative_likelihood(p, int(sensor[i]), s, float(conf[i]), repeat=positive_e and seen,
                                                   untracked=untracked)
            lik[N_STATES:] = storage_likelihood(p, int(sensor[i]), s, float(conf[i]), untracked=untracked)
            if positive_e:
                if not seen:  # a repeat is not the step's laying
                    laid[-1] = laid_weight(p, float(np.float32(conf[i])))
                first_step = first_step and time == anchor
                anchor, done, seen = time, 0, True
        mats.append(A)
        liks.append(lik)
        kinds.append((is_obs, i))
    prior = np.append(p["nest_share"] * first_belief(p, T), [1 - p["nest_share"], 0.0, 0.0]) if start is None else start
    prior = prior * np.append(w, [keep] * 3)  # the first clock step's day weight
    joint = (prior @ mats[0]) * liks[0]  # axis e: the state at event e
    for A, lik in zip(mats[1:], liks[1:]):
        joint = joint[..., None] * A[(None,) * (joint.ndim - 1)] * lik
    out = []
    for (e, kind), share in zip(enumerate(kinds), not_yet_laid(p, ks, laid)):
        marg = joint.sum(axis=tuple(a for a in range(joint.ndim) if a != e))
        marg[START["other"]] += share * marg[START["egg"]]  # a seen laying: no egg before its E row
        marg[START["egg"]] *= 1 - share
        nest = marg[:N_STATES].copy()
        nest[START["other"]] += marg[N_STATES:].sum()
        out.append((kind, class_probs(nest / nest.sum())))
    return out


@settings(max_examples=10, deadline=None)
@given(st.data())
def test_generative_smoothed_marginals_equal_enumeration(data):
    m, t, sensor, score, conf, days = one_cell(data)
    p = ModelParams(egg_emergence=0.2, egg_cannibalism=0.3, laying_seen=0.5, false_candidate_rate=0.05,
                    nest_share=0.6, storage_detection=0.7, open_detection=0.8,
                    backfill_share=data.draw(st.sampled_from([0.0, 0.5])),
                    honey_capping=data.draw(st.sampled_from([0.0, 0.3])),
                    backfill_capping=data.draw(st.sampled_from([0.0, 0.2])))
    obs = Observations.from_arrays(t, np.zeros(m, int), sensor, score, conf)
    first = None
    if data.draw(st.booleans()):  # the cell's own first belief (premap.FirstBeliefs)
        from beefilter.premap import FirstBeliefs

        start = np.random.default_rng(m).dirichlet(np.full(N_STATES + 3, 0.5)).astype(np.float32)
        first = FirstBeliefs(start[None], np.zeros(1, np.int32))
    r = smooth(obs, 1, p, days=days, filter="generative", first=first)
    own = None if first is None else first.table[0].astype(np.float64)
    for (is_obs, i), expected in generative_brute_force(p.to_dict(), t, sensor, score, conf, days, own):
        got = r.smoothed_class_prob[i] if is_obs else r.smoothed_daily_class_prob[i, 0]
        np.testing.assert_allclose(got, expected, atol=2e-5)


def test_last_event_smoothed_equals_filtered():
    rng = np.random.default_rng(0)
    m, n = 400, 20
    obs = Observations.from_arrays(np.sort(rng.uniform(0, 20, m)), rng.integers(0, n, m), rng.integers(0, 3, m),
                                   rng.random(m), rng.random(m))
    r = smooth(obs, n, days=None)
    last = np.array([np.flatnonzero(obs.cell == c)[-1] for c in range(n) if (obs.cell == c).any()])
    np.testing.assert_allclose(r.smoothed_class_prob[last], r.filtered.posterior_class_prob[last], atol=1e-5)
    r = smooth(obs, n)  # with snapshots the last event is the last day boundary
    np.testing.assert_allclose(r.smoothed_daily_class_prob[-1], r.filtered.daily_class_prob[-1], atol=1e-5)
    assert np.isfinite(r.smoothed_class_prob).all()
    np.testing.assert_allclose(r.smoothed_class_prob.sum(1), 1, atol=1e-5)


FD_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    from beefilter import ModelParams, Observations
    from beefilter.replay import season_log_likelihood
    from beefilter.schedule import Chunks, plan_replay
    rng = np.random.default_rng(1)
    m, n = 120, 6
    obs = Observations.from_arrays(np.sort(rng.uniform(0, 15, m)), rng.integers(0, n, m),
                                   rng.choice(3, m, p=[.5, .3, .2]), rng.random(m), rng.random(m))
    plan = plan_replay(obs, n, np.arange(1.0, 16.0))
    chunks = Chunks(*(jnp.asarray(a) for a in plan.chunks))
    kmax = int(plan.chunks.days.max())
    names = ["egg_cannibalism", "larva_cannibalism", "egg_emergence", "worker_drone_ratio",
             "uncertainty", "b_open_given_brood", "c_capped_given_other", "e_correct"]
    base = ModelParams(egg_emergence=0.1, egg_cannibalism=0.2, larva_cannibalism=0.1)
    x0 = jnp.asarray([getattr(base, k) for k in names], jnp.float64)
    def f(x):
        return season_log_likelihood(base.replace(**dict(zip(names, x))), chunks, n + 1, kmax,
                                     dtype=jnp.float64)
    g = np.asarray(jax.grad(f)(x0))
    h = 1e-6
    fd = np.array([(f(x0.at[i].add(h)) - f(x0.at[i].add(-h))) / (2 * h) for i in range(len(names))])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)
    assert np.abs(g).max() > 1e-3
    print("ok", g)
""")


def test_log_likelihood_gradient_matches_finite_differences():
    assert run_in_float64(FD_SCRIPT).startswith("ok")


def test_no_egg_before_the_e_row_that_saw_its_laying():
    # B at 0.5 starts the clock; the snapshot at day 1 and the E row at 1.3 share its first step,
    # so the chain's egg_d1 at the E row holds at the snapshot too; the laying was at 1.3
    t = np.array([0.5, 1.3])
    sensor, score, conf = np.array([0, 2]), np.array([0.9, 0.9], np.float32), np.array([1.0, 1.0], np.float32)
    days = np.array([1.0])
    p = ModelParams(egg_emergence=0.2, egg_cannibalism=0.3)
    obs = Observations.from_arrays(t, np.zeros(2, int), sensor, score, conf)
    for filter, reference in (("paper", brute_force), ("generative", generative_brute_force)):
        r = smooth(obs, 1, p, days=days, filter=filter)
        expected = dict(reference(p.to_dict(), t, sensor, score, conf, days))
        np.testing.assert_allclose(r.smoothed_daily_class_prob[0, 0], expected[(0, 0)], atol=2e-5)
        np.testing.assert_allclose(r.smoothed_class_prob[0], expected[(1, 0)], atol=2e-5)
        assert r.smoothed_daily_class_prob[0, 0, 1] < 0.05  # no egg yet ...
        assert r.smoothed_class_prob[1, 1] > 0.95  # ... until the E row
    assert not_yet_laid({}, [0, 0, 1, 0], [None, None, 0.9, None]) == [0.0, 0.0, 0.0, 0.0]  # a day between
    assert not_yet_laid({}, [0, 0, 0, 0], [None, None, 0.9, None]) == [0.9, 0.9, 0.0, 0.0]
    # a second E row in the step repeats the first (schedule.repeated_layings), which is the laying
    assert not_yet_laid({}, [0, 0, 0], [None, 0.7, None]) == [0.7, 0.0, 0.0]


@settings(max_examples=10, deadline=None)
@given(st.data())
def test_snapshots_before_a_seen_laying_match_enumeration(data):
    # a row starts the clock, a snapshot and then an E row follow within its first step
    t0 = data.draw(st.floats(0.05, 0.9))
    t1 = data.draw(st.floats(1.01, t0 + 0.99))
    t = np.array([t0, t1])
    sensor = np.array([data.draw(st.integers(0, 2)), 2])
    score = np.array([data.draw(st.sampled_from([0.1, 0.6, 0.9])), data.draw(st.sampled_from([0.6, 0.9]))], np.float32)
    conf = np.array(data.draw(st.lists(st.floats(0, 1), min_size=2, max_size=2)), np.float32)
    days = np.array([1.0])
    p = ModelParams(egg_emergence=data.draw(st.sampled_from([0.05, 0.3])), egg_cannibalism=0.3,
                    e_incorrect=data.draw(st.sampled_from([0.0005, 0.02])))
    obs = Observations.from_arrays(t, np.zeros(2, int), sensor, score, conf)
    for filter, reference in (("paper", brute_force), ("generative", generative_brute_force)):
        r = smooth(obs, 1, p, days=days, filter=filter)
        for (is_obs, i), expected in reference(p.to_dict(), t, sensor, score, conf, days):
            got = r.smoothed_class_prob[i] if is_obs else r.smoothed_daily_class_prob[i, 0]
            np.testing.assert_allclose(got, expected, atol=2e-5)
