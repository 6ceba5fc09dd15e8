"""Viterbi: the path's score equals the best score by enumeration; timelines on clear cases."""
import itertools
import math

import numpy as np
from hypothesis import given, settings, strategies as st

from beefilter import ModelParams, Observations
from beefilter.schedule import plan_replay
from beefilter.smoother import run_smoother
from beefilter.viterbi import timeline, viterbi
from reference import (UNTRACKED_GAP_DAYS, HALF, HIGH, N_STATES, START, class_probs, first_belief, generative_likelihood, likelihood,
                       storage_likelihood, transition_matrix)


def maxplus(a, b):
    return np.max(a[:, :, None] + b[None, :, :], axis=1)


def maxplus_power(log_t, k):
    """``log_t`` to the max-plus power ``k`` (the identity at 0)."""
    out = np.where(np.eye(len(log_t)) > 0, 0.0, -np.inf)
    for _ in range(k):
        out = maxplus(out, log_t)
    return out


def node_model(p, t, sensor, score, conf):
    """Per event: the max-plus transition matrix from the previous event and the log-likelihood."""
    logT = np.log(np.maximum(transition_matrix(p), 1e-300))
    u = p["uncertainty"]
    logM = np.log((1 - u) * np.eye(N_STATES) + u / N_STATES)
    T = transition_matrix(p)
    anchor, done, b = t[0], 0, np.full(N_STATES, 1 / N_STATES)
    mats, liks = [], []
    for i in range(len(t)):
        k = math.floor(t[i] - anchor) - done
        done += k
        A = maxplus_power(logT, k)
        b = b @ np.linalg.matrix_power(T, k)
        cls, s = int(np.argmax(class_probs(b))), np.float32(score[i])
        # C: Gates() also integrates a confident C on a cell estimated capped (c_if_capped = 0.8)
        c_ok = (cls == 2 and s > HALF) or (cls != 3 and s > HIGH) or (cls == 3 and s > HIGH)
        use = sensor[i] == 0 or (sensor[i] == 1 and c_ok) or (sensor[i] == 2 and s > HALF)
        lik = np.zeros(N_STATES)
        if use:
            A = maxplus(A, logM)
            L = likelihood(p, int(sensor[i]), s, float(conf[i]))
            lik = np.log(L)
            b = ((1 - u) * b + u / N_STATES) * L
            b /= b.sum()
            if sensor[i] == 2:
                anchor, done = t[i], 0
        mats.append(A)
        liks.append(lik)
    return mats, liks


def one_cell(data):
    """One cell's stream of 1-3 rows: ``(m, t, sensor, score, conf)``."""
    m = data.draw(st.integers(1, 3))
    t = np.cumsum(data.draw(st.lists(st.sampled_from([0.0, 0.6, 1.0, 2.5, 6.0]), min_size=m, max_size=m))) + 0.3
    sensor = np.array(data.draw(st.lists(st.integers(0, 2), min_size=m, max_size=m)))
    score = np.array(data.draw(st.lists(st.sampled_from([0.2, 0.7, 0.95]), min_size=m, max_size=m)), np.float32)
    return m, t, sensor, score, np.full(m, 0.9, np.float32)


def path_score(mats, liks, states):
    score = liks[0][states[0]]  # the first event starts uniform (a constant under any mixing)
    for e in range(1, len(states)):
        score += mats[e][states[e - 1], states[e]] + liks[e][states[e]]
    return score


@settings(max_examples=15, deadline=None)
@given(st.data())
def test_viterbi_path_is_optimal(data):
    m, t, sensor, score, conf = one_cell(data)
    p = ModelParams(egg_emergence=0.2)
    obs = Observations.from_arrays(t, np.zeros(m, int), sensor, score, conf)
    plan = plan_replay(obs, 1, None)
    path = viterbi(plan, p)
    reused = viterbi(plan, p, slot_gates=run_smoother(plan, p).slot_gates)  # the smoother's gates
    np.testing.assert_array_equal(reused.node_state, path.node_state)
    live = plan.chunks.cell.reshape(-1) < 1
    order = np.argsort(plan.out_index[live])
    got = path.node_state[live][order]
    mats, liks = node_model(p.to_dict(), t, sensor, score, conf)
    best = max(path_score(mats, liks, s) for s in itertools.product(range(N_STATES), repeat=m))
    assert np.isclose(path_score(mats, liks, got), best, atol=1e-3)


def generative_node_model(p, t, sensor, score, conf, start=None):
    """The same for the generative model: 46 states (lane 43 open storage, which nothing
    enters; lane 45 back-filled nectar, which only back-filling from *other* enters; lane 44
    capped honey, which open storage enters with honey_capping and back-filled nectar with
    backfill_capping, and nothing leaves), days weighted by "no E row", every row integrated, a
    log prior (``start`` ``(46,)``, else the model's first belief)."""
    w = np.full(N_STATES, 1 - p["false_candidate_rate"])
    w[START["egg"]] = 1 - p["laying_seen"]
    keep, h, f = 1 - p["false_candidate_rate"], p.get("honey_capping", 0.0), p.get("backfill_capping", 0.0)
    store, honey, filled = N_STATES, N_STATES + 1, N_STATES + 2

    def log_day(w, keep):
        day = np.zeros((N_STATES + 3, N_STATES + 3))
        day[:N_STATES, :N_STATES] = transition_matrix(p) * w
        fill = p.get("backfill_share", 0.0)  # back-filled: that share of the cells emptied goes to nectar
        emptied = np.arange(N_STATES) != START["other"]
        day[:N_STATES, filled] = np.where(emptied, fill * day[:N_STATES, START["other"]], 0.0)
        day[:N_STATES, START["other"]] -= day[:N_STATES, filled]
        day[store, store], day[store, honey], day[honey, honey] = keep * (1 - h), keep * h, keep
        day[filled, filled], day[filled, honey] = keep * (1 - f), keep * f
        return np.where(day > 0, np.log(np.maximum(day, 1e-300)), -np.inf)

    # a day whose midpoint lies in a gap of over UNTRACKED_GAP_DAYS between rows (the robot down) has no weight
    tracked, untracked = log_day(w, keep), log_day(np.ones(N_STATES), 1.0)
    windows = [(t[m - 1], t[m]) for m in range(1, len(t)) if t[m] - t[m - 1] > UNTRACKED_GAP_DAYS]
    anchor, done, seen = t[0], 0, False  # seen: a positive E row came in this clock step
    mats, liks = [], []
    first_step = True  # the cell's first clock step: its weight is in the first belief
    for i in range(len(t)):
        k = math.floor(t[i] - anchor) - done
        A = maxplus_power(tracked, 0)
        for j in range(done, done + k):  # the prediction into the step from anchor + j + 1
            A = maxplus(A, untracked if any(a <= anchor + j + 1.5 < b for a, b in windows) else tracked)
        done += k
        seen = seen and k == 0
        first_step = first_step and k == 0
        s = np.float32(score[i])
        positive_e = sensor[i] == 2 and s > HALF
        # an E row in an untracked step: a sighting, nothing to swap
        free = sensor[i] == 2 and not first_step and any(a <= anchor + done + 0.5 < b for a, b in windows)
        lik = np.log(np.append(generative_likelihood(p, int(sensor[i]), s, float(conf[i]), repeat=positive_e and seen,
                                                     untracked=free),
                               storage_likelihood(p, int(sensor[i]), s, float(conf[i]), untracked=free)))
        if positive_e:
            first_step = first_step and t[i] == anchor
            anchor, done, seen = t[i], 0, True
        mats.append(A)
        liks.append(lik)
    if start is None:
        start = np.append(p["nest_share"] * first_belief(p, transition_matrix(p)), [1 - p["nest_share"], 0.0, 0.0])
    start = start * np.append(w, [keep] * 3)  # the first clock step's day weight
    liks[0] = liks[0] + np.log(np.maximum(start, 1e-300))
    return mats, liks


@settings(max_examples=10, deadline=None)
@given(st.data())
def test_generative_viterbi_path_is_optimal(data):
    m, t, sensor, score, conf = one_cell(data)
    # the model's first belief, or a cell's own (premap.FirstBeliefs)
    start = data.draw(st.sampled_from([None, "own"]))
    first = None
    if start == "own":
        from beefilter.premap import FirstBeliefs

        start = np.random.default_rng(m).dirichlet(np.full(N_STATES + 3, 0.5))
        first = FirstBeliefs(start[None].astype(np.float32), np.zeros(1, np.int32))
    # sharp day weights (an unseen laying costs 0.1, a day without a false candidate 0.6),
    # so that they decide the path
    p = ModelParams(egg_emergence=0.4, laying_seen=0.9, false_candidate_rate=0.4, nest_share=0.6,
                    storage_detection=0.7, open_detection=0.8, backfill_share=data.draw(st.sampled_from([0.0, 0.5])),
                    honey_capping=data.draw(st.sampled_from([0.0, 0.4])),
                    backfill_capping=data.draw(st.sampled_from([0.0, 0.3])))
    obs = Observations.from_arrays(t, np.zeros(m, int), sensor, score, conf)
    plan = plan_replay(obs, 1, None)
    path = viterbi(plan, p, filter="generative", first=first)
    live = plan.chunks.cell.reshape(-1) < 1
    got = path.node_state[live][np.argsort(plan.out_index[live])]
    mats, liks = generative_node_model(p.to_dict(), t, sensor, score, conf,
                                       None if first is None else first.table[0].astype(np.float64))
    best = max(path_score(mats, liks, s) for s in itertools.product(range(N_STATES + 3), repeat=m))
    # storage is reported as *other*; once storage, always, and once honey, always: any all-*other*
    # suffix can be open storage or back-filled nectar, then capped honey
    candidates = [np.r_[got[:k], np.full(j - k, lane), np.full(m - j, N_STATES + 1)]
                  for lane in (N_STATES, N_STATES + 2)
                  for k in range(m + 1) for j in range(k, m + 1) if (got[k:] == START["other"]).all()]
    assert np.isclose(max(path_score(mats, liks, c) for c in candidates), best, atol=1e-3)


def test_timeline_of_a_clear_worker_cell():
    # An egg-laying event, open-brood sightings, then capped sightings from day 9 on.
    t = np.array([0.2, 1.5, 3.5, 5.5, 7.0, 9.5, 11.5, 14.5, 18.5, 21.5, 22.5])
    sensor = np.array([2, 0, 0, 0, 0, 1, 1, 1, 1, 0, 0])
    score = np.array([0.99, 0.9, 0.9, 0.9, 0.9, 0.95, 0.95, 0.95, 0.95, 0.1, 0.1], np.float32)
    obs = Observations.from_arrays(t, np.zeros(len(t), int), sensor, score, np.ones(len(t)))
    tl = timeline(viterbi(plan_replay(obs, 1, np.arange(1.0, 24.0))))
    assert len(tl["cell"]) == 1
    assert abs(tl["laying_t"][0] - 0.2) < 1e-6  # the clock was reset at the laying event
    assert abs(tl["capping_t"][0] - 8.2) < 1e-6  # 3 egg + 5 larval days on the worker path
    assert abs(tl["end_t"][0] - 21.2) < 1e-6 and tl["fate"][0] == 1 and not tl["drone"][0]
