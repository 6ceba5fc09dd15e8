"""The §5.4 annotations as a sensor (``beefilter.labels``) and the joint objective: the label
table against the protocol itself run on brood drawn from the chain (``annotate``), the joint
likelihood against the float64 per-cell reference with each row's label factor, its gradient
against finite differences, and the fit and the command line that run it."""
import json
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest
from float64 import run_in_float64

from beefilter import ModelParams, Observations, states as S
from beefilter.annotate import annotate
from beefilter.fit import FitConfig, fit
from beefilter.labels import (C_CAPPED, C_UNLABELLED, NUM_CODES, NUM_LABELS, SEEN_FIRST, annotator_rates, label_codes,
                              label_table)
from beefilter.params import season_fitted


def _protocol_season(rng, cells=6000, end=20.0, rate=3.0, visible=0.6, cannibalism=0.3, drones=0.2):
    """One brood per cell, drawn as the chain has it: laid at a uniform time, its laying seen by
    an E row half the time, eaten during the egg stage with ``cannibalism`` (at the end of a
    day, the same chance each day), else capped 8 days after laying (a drone 10) and emerging 13 (14) days later.
    Images at ``rate`` a day: a B row while the cell is open, a C row while capped, which
    the annotator sees as capped with ``visible``.  Returns the rows, each row's state, and
    which C rows the annotator saw capped."""
    t, cell, sensor, state, sighting = [], [], [], [], []
    for c in range(cells):
        lay = rng.uniform(-6.0, end)
        drone = rng.random() < drones
        sex = S.DRONE if drone else S.WORKER
        cap = lay + S.EGG_DAYS + S.LARVA_DAYS[sex]
        per_day = 1 - (1 - cannibalism) ** (1 / S.EGG_DAYS)  # the chain's: removed at the end of a day
        eaten = next((lay + k + 1.0 for k in range(S.EGG_DAYS) if rng.random() < per_day), np.inf)
        emerge = cap + S.CAPPED_DAYS[sex]
        if rng.random() < 0.5 and lay >= 0:
            t.append(lay), cell.append(c), sensor.append(2), state.append(-1), sighting.append(False)
        times = np.sort(rng.uniform(0, end, rng.poisson(rate * end)))
        for x in times:
            age = x - lay
            if age < 0 or x >= eaten or x >= emerge:
                s = S.OTHER
            elif age < S.EGG_DAYS:
                s = S.EGG_FIRST + int(age)
            elif x < cap:
                s = S.LARVA_FIRST[sex] + int(age - S.EGG_DAYS)
            else:
                s = S.CAPPED_FIRST[sex] + int(x - cap)
            capped = S.STATE_CLASS[s] == S.CAPPED
            t.append(x), cell.append(c), sensor.append(1 if capped else 0), state.append(s)
            sighting.append(capped and rng.random() < visible)
    order = np.argsort(t, kind="stable")
    t, cell, sensor = np.asarray(t)[order], np.asarray(cell)[order], np.asarray(sensor)[order]
    score = np.where(sensor == 2, 0.9, 0.5)
    obs = Observations.from_arrays(t, cell, sensor, score)
    return obs, np.asarray(state)[order], np.asarray(sighting)[order]


def test_the_label_table_is_what_the_protocol_makes_of_brood_from_the_chain():
    rng = np.random.default_rng(0)
    obs, state, sighting = _protocol_season(rng)
    ann, rows = annotate(obs, sighting)
    labels = np.full(len(obs), -1, np.int8)
    labels[rows] = ann.label
    codes = label_codes(obs, labels)
    visible, lag_rate = annotator_rates(obs, codes)
    # 3 rows a day, 0.6 of them seen (a run from its first to its last label: a little above)
    assert 0.6 <= visible < 0.66 and 1.4 < lag_rate < 2.3
    p = ModelParams(egg_cannibalism=0.3, larva_cannibalism=0.0, capped_cannibalism=0.0, worker_drone_ratio=4.0)
    table = np.asarray(label_table(p, False, visible, lag_rate, jnp.float32))
    np.testing.assert_allclose(table[:SEEN_FIRST].reshape(-1, NUM_LABELS, S.NUM_STATES).sum(1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(table[SEEN_FIRST:C_CAPPED].reshape(-1, 2, S.NUM_STATES).sum(1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(table[C_CAPPED] + table[C_UNLABELLED], 1.0, rtol=1e-6)
    b = np.flatnonzero((codes >= 0) & (codes < C_CAPPED))
    seen = codes[b] >= SEEN_FIRST
    horizon = np.where(seen, (codes[b] - SEEN_FIRST) // 2, codes[b] // NUM_LABELS)
    width = np.where(seen, 2, NUM_LABELS)
    base = np.where(seen, SEEN_FIRST + 2 * horizon, NUM_LABELS * horizon)
    checked = 0
    for is_seen, k in ((False, NUM_LABELS), (True, 2)):
        for s in range(S.NUM_STATES):
            for late in (False, True):
                sel = (seen == is_seen) & (state[b] == s) & ((horizon >= 10) == late)
                if sel.sum() < 150:
                    continue
                got = np.bincount(codes[b][sel] - base[sel], minlength=k)[:k] / sel.sum()
                want = np.mean([table[base[i] + np.arange(k), s] for i in np.flatnonzero(sel)], axis=0)
                assert np.abs(got - want).max() < 0.06, (S.STATE_NAMES[s], is_seen, late, got, want)
                checked += 1
    assert checked >= 20
    assert (width > 0).all()


def test_label_codes_read_the_rule_the_horizon_and_the_c_rows():
    # one cell: a seen laying at 1, B rows at 2 (too soon after it to tell), 5 (brood by rule b),
    # a C row labelled capped at 10 and one not at 11; cell 1: B rows by rule (a), the second
    # followed by a positive E row within the window and left out; cell 2 annotated with none
    t = np.array([1.0, 2.0, 5.0, 10.0, 11.0, 3.0, 4.0, 6.0, 12.0, 20.0])
    cell = np.array([0, 0, 0, 0, 0, 1, 1, 1, 2, 2])
    sensor = np.array([2, 0, 0, 1, 1, 0, 0, 2, 1, 0])
    labels = np.array([-1, 1, 2, 3, -1, 1, 0, -1, -1, -1], np.int8)
    obs = Observations.from_arrays(t, cell, sensor, np.where(sensor == 2, 0.9, 0.5))
    codes = label_codes(obs, labels)
    h = lambda x: min(int(20.0 - x), 10)  # noqa: E731
    assert codes[obs.t == 1.0][0] == -1 and codes[obs.t == 2.0][0] == -1
    assert codes[obs.t == 5.0][0] == SEEN_FIRST + 2 * h(5.0) + 1
    assert codes[obs.t == 10.0][0] == C_CAPPED and codes[obs.t == 11.0][0] == C_UNLABELLED
    assert codes[obs.t == 3.0][0] == -1  # a positive E row 3 days later
    assert codes[obs.t == 4.0][0] == -1
    assert codes[obs.t == 12.0][0] == -1  # its cell has no label: not annotated
    assert (codes < NUM_CODES).all()
    only_b = labels.copy()
    only_b[obs.sensor == 1] = -1  # a season whose annotators labelled no C row: no C codes
    assert not np.isin(label_codes(obs, only_b), (C_CAPPED, C_UNLABELLED)).any()


JOINT_SCRIPT = textwrap.dedent("""
    import dataclasses, sys
    import jax, jax.numpy as jnp, numpy as np
    sys.path.insert(0, "tests")
    import reference
    from beefilter import ModelParams
    from beefilter.constrain import from_unconstrained, to_unconstrained
    from beefilter.labels import label_codes, label_table
    from beefilter.model import get_model
    from beefilter.objectives import unsupervised_terms
    from beefilter.sequences import build_sequences, group_days
    from beefilter.simulate import simulate_season
    from beefilter.worlds import world_config
    from beefilter.annotate import annotate
    season, truth = simulate_season(dataclasses.replace(world_config("paper"), days=6), seed=2)
    obs, n = season.observations, season.num_cells
    cells = np.arange(0, n, 47)
    sighting = (obs.sensor == 1) & (truth.obs_class == 3) & truth.obs_visible
    ann, rows = annotate(obs, sighting, cells)
    labels = np.full(len(obs), -1, np.int8)
    labels[rows] = ann.label
    row_codes = label_codes(obs, labels)
    assert (row_codes >= 0).sum() > 50
    seq = build_sequences(obs, n, cells, labels)
    codes = np.where(seq.row >= 0, row_codes[np.maximum(seq.row, 0)], -1)
    annotator = (0.55, 1.7)
    steps = group_days(seq, codes=codes, annotator=annotator)
    bits = int(seq.days.max()).bit_length()
    p = dataclasses.replace(get_model("generative").default_params(), egg_cannibalism=0.3, honey_capping=0.02,
                            backfill_share=0.1)
    got = -np.asarray(jax.jit(lambda q, s: unsupervised_terms(q, s, bits))(p, steps))
    # the float64 reference cell, every row's likelihood times its label's column of the table
    table = np.asarray(label_table(p, True, annotator[0], annotator[1], jnp.float64))
    d = p.to_dict()
    T = reference.transition_matrix(d)
    factor = {"nest": np.ones(43), "store": np.ones(2)}
    base_g, base_s = reference.generative_likelihood, reference.storage_likelihood

    def labelled_g(*a, **k):
        return base_g(*a, **k) * factor["nest"]

    def labelled_s(*a, **k):  # storage_likelihood reads generative_likelihood: unlabelled there
        reference.generative_likelihood = base_g
        try:
            return base_s(*a, **k) * factor["store"]
        finally:
            reference.generative_likelihood = labelled_g

    reference.generative_likelihood, reference.storage_likelihood = labelled_g, labelled_s
    ref = {c: reference.GenerativeCell(d) for c in cells}
    want = {c: 0.0 for c in cells}
    for m in np.flatnonzero(np.isin(obs.cell, cells)):
        c = int(obs.cell[m])
        col = table[row_codes[m]] if row_codes[m] >= 0 else np.ones(46)
        factor["nest"], factor["store"] = col[:43], col[43:]
        ref[c].observe(d, T, obs.t[m], int(obs.sensor[m]), np.float32(obs.score[m]), float(obs.position_confidence[m]))
        want[c] += ref[c].log_z
    np.testing.assert_allclose(got, [want[c] for c in cells], rtol=1e-8, atol=1e-8)
    plain = -np.asarray(unsupervised_terms(p, group_days(seq), bits))
    assert (got < plain - 1e-6).sum() > 5  # the labels are scored
    # gradient against central differences
    names = ("egg_cannibalism", "larva_cannibalism", "worker_drone_ratio", "open_detection", "laying_seen")
    free = to_unconstrained(p, names)
    x0 = jnp.asarray([free[k] for k in names], jnp.float64)
    f = jax.jit(lambda x: unsupervised_terms(from_unconstrained(dict(zip(names, x)), p), steps, bits).sum())
    g = np.asarray(jax.grad(f)(x0))
    h = 1e-6
    fd = np.array([(f(x0.at[i].add(h)) - f(x0.at[i].add(-h))) / (2 * h) for i in range(len(names))])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5)  # the differences of a sum of -2000 nats: 1e-6 off
    print("ok")
""")


def test_the_joint_likelihood_is_the_reference_cell_with_each_rows_label_factor():
    run_in_float64(JOINT_SCRIPT)


def test_beefilter_fit_objective_joint_writes_a_season_fit(tmp_path, capsys):
    from beefilter.cli import main
    from beefilter.season import read_season

    s, p = tmp_path / "s.h5", tmp_path / "p.json"
    assert main(["simulate", "-o", str(s), "--days", "8", "--scans", "16", "--annotate", "0.5"]) == 0
    season = read_season(s)
    with pytest.raises(ValueError, match="joint objective needs annotations"):
        fit([(season.observations, season.num_cells, None)], FitConfig(objective="joint", steps=2), progress=False)
    assert main(["fit", str(s), "-o", str(p), "--objective", "joint", "--steps", "4", "--no-standard-errors",
                 "--newton-steps", "0", "-q", "--freeze", "worker_drone_ratio"]) == 0
    out = capsys.readouterr().out
    before, after = (float(x) for x in out.split("log-likelihood per observation:")[1].split("\n")[0].split("->"))
    assert after > before
    doc = json.loads(p.read_text())
    assert doc["fit"]["objective"] == "joint" and doc["filter"] == "generative"
    assert season_fitted(p)  # replay --params starts newly mapped cells from premap, as for an unsupervised fit
