"""Fitting: the parameter transform, gradients of both objectives against finite differences,
and recovery of transition parameters from sequences sampled from the model itself."""
import dataclasses
import textwrap

from jax import monitoring
import numpy as np
from float64 import run_in_float64
from reference import CLASS_OF, N_STATES, START, first_belief, likelihood, transition_matrix

from beefilter import ModelParams, Observations
from beefilter.constrain import BOUNDARY_START, DEFAULT_TRAINABLE, from_unconstrained, start_inside, to_unconstrained
from beefilter.fit import FitConfig, fit, season_labels
from beefilter.season import Annotations


def test_unconstrained_round_trip_and_frozen_fields():
    p = ModelParams(egg_cannibalism=0.3, worker_drone_ratio=7.0, early_emergence=0.1, e_correct=0.7, e_incorrect=0.2,
                    honey_capping=0.05, scan_echo=0.3, backfill_share=0.1, backfill_capping=0.2)
    back = from_unconstrained(to_unconstrained(p), p.replace(b_noise=0.2))
    for name in DEFAULT_TRAINABLE:
        assert np.isclose(float(getattr(back, name)), float(getattr(p, name)), rtol=1e-5), name
    free = to_unconstrained(p, ("egg_cannibalism",))
    assert set(free) == {"egg_cannibalism"}
    moved = from_unconstrained({"egg_cannibalism": free["egg_cannibalism"] + 1.0}, p)
    assert float(moved.egg_cannibalism) > 0.3 and moved.larva_cannibalism == p.larva_cannibalism


def test_a_fit_starts_probabilities_at_the_edge_of_their_range_inside_it():
    p = ModelParams(larva_cannibalism=0.0, e_correct=0.8, e_incorrect=0.0, nest_share=1.0)
    names = ("early_emergence", "larva_cannibalism", "e_incorrect", "nest_share", "egg_cannibalism")
    start = start_inside(p, names)
    assert start.early_emergence == BOUNDARY_START and start.larva_cannibalism == BOUNDARY_START
    assert np.isclose(start.e_incorrect, BOUNDARY_START * 0.2) and start.nest_share == 1 - BOUNDARY_START
    assert start.egg_cannibalism == p.egg_cannibalism  # inside already
    assert start_inside(p, ("egg_cannibalism",)) == p  # frozen ones are left as given
    free = to_unconstrained(start, names)
    assert all(np.isfinite(float(v)) and abs(float(v)) < 5 for v in free.values())


def test_season_labels_match_annotations_to_rows():
    obs = Observations.from_arrays([0.0, 1.0, 1.0, 2.0], [0, 0, 1, 1], [0, 0, 0, 1], [0.5] * 4)
    ann = Annotations(np.array([1.0, 2.0]), np.array([1, 1]), np.array([4, 3], np.uint8))
    assert list(season_labels(obs, ann)) == [-1, -1, 4, 3]


FD_SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    from beefilter import ModelParams, Observations
    from beefilter.constrain import DEFAULT_TRAINABLE, from_unconstrained, to_unconstrained
    from beefilter.objectives import supervised_loss, unsupervised_loss
    from beefilter.sequences import build_sequences
    rng = np.random.default_rng(3)
    m, n = 150, 8
    obs = Observations.from_arrays(np.sort(rng.uniform(0, 12, m)), rng.integers(0, n, m),
                                   rng.choice(3, m, p=[.5, .35, .15]), rng.random(m), rng.random(m))
    labels = rng.integers(-1, 5, m).astype(np.int8)
    seq = build_sequences(obs, n, np.arange(n), labels)
    bits = int(seq.days.max()).bit_length()
    base = ModelParams(egg_cannibalism=0.2, egg_emergence=0.1, early_emergence=0.1, backfill_share=0.1,
                       backfill_capping=0.1)
    free = to_unconstrained(base, DEFAULT_TRAINABLE)
    names = sorted(free)
    x0 = jnp.asarray([free[k] for k in names], jnp.float64)
    for loss in (supervised_loss, unsupervised_loss):
        # jitted: op by op, the 2 x 20 evaluations of the differences took most of a minute
        f = jax.jit(lambda x: loss(from_unconstrained(dict(zip(names, x)), base), seq, bits))
        g = np.asarray(jax.grad(f)(x0))
        h = 1e-6
        fd = np.array([(f(x0.at[i].add(h)) - f(x0.at[i].add(-h))) / (2 * h) for i in range(len(names))])
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-8)
        assert np.abs(g).max() > 1e-4
    print("ok")
""")


def test_objective_gradients_match_finite_differences():
    run_in_float64(FD_SCRIPT)


def sample_from_model(p: dict, num_cells: int, days: float, rng):
    """Observation rows drawn from the unsupervised objective's generative model, written
    from its docstring: a nest cell with ``nest_share``, whose chain starts from its first
    belief (long-run distribution mixed with *other* by ``new_cell_empty``), else a storage
    cell, *other* all season and detected with ``storage_detection``; stepping at the cell's
    whole days; one image every half day (an open cell detected, a B row, with
    ``open_detection``; a capped one with ``2 b_given_capped``; otherwise a C row); in each
    new day an E candidate with ``laying_seen`` where an egg was just laid and
    ``false_candidate_rate`` elsewhere; a positive E resets the cell's clock to its time."""
    T = transition_matrix(p)
    start = first_belief(p, T)
    # A candidate on a laid-in cell: positive, negative, or positioned on another cell (no row here).
    e_out = {True: (p["e_correct"], 1 - p["e_incorrect"]), False: (p["e_given_other"], 1.0)}
    rows = []
    for c in range(num_cells):
        nest = rng.random() < p["nest_share"]
        Tc = T if nest else np.eye(N_STATES)
        detection = p["open_detection"] if nest else p["storage_detection"]
        s = rng.choice(N_STATES, p=start / start.sum()) if nest else START["other"]
        images = list(np.arange(0.3, days, 0.5))
        anchor, done, pending = images[0], 0, None
        while images:
            boundary = anchor + done + 1
            if pending is not None and pending[0] <= min(images[0], boundary):
                te, u, laid = pending
                pending = None
                pos, here = u < e_out[laid][0], u < e_out[laid][1]
                if here:
                    rows.append((te, c, 2, 0.9 if pos else 0.1))
                if pos:
                    anchor, done = te, 0
            elif boundary <= images[0]:
                done += 1
                s = rng.choice(N_STATES, p=Tc[s])
                laid = s == START["egg"]
                if rng.random() < (p["laying_seen"] if laid else p["false_candidate_rate"]):
                    pending = (boundary + rng.uniform(0, 1), rng.random(), laid)
            else:
                t = images.pop(0)
                capped = CLASS_OF[s] == 3
                sensor = 0 if rng.random() < (2 * p["b_given_capped"] if capped else detection) else 1
                pos = 0.5 if sensor == 0 and capped else likelihood(p, sensor, np.float32(0.9), 1.0)[s]
                rows.append((t, c, sensor, 0.9 if rng.random() < pos else 0.1))
    rows.sort(key=lambda r: r[0])
    t, cell, sensor, score = map(np.array, zip(*rows))
    return Observations.from_arrays(t, cell, sensor, score)


def test_unsupervised_fit_recovers_transition_parameters():
    truth = ModelParams(egg_cannibalism=0.35, worker_drone_ratio=8.0, egg_emergence=0.15, early_emergence=0.3,
                        laying_seen=0.8, open_detection=0.6, nest_share=0.8, storage_detection=0.8)
    obs = sample_from_model(truth.to_dict(), 250, 40.0, np.random.default_rng(0))
    names = ("egg_cannibalism", "worker_drone_ratio", "egg_emergence", "early_emergence", "laying_seen",
             "open_detection", "nest_share", "storage_detection")
    cfg = FitConfig(objective="unsupervised", trainable=names, steps=100, patience=15, optimizer="lbfgs")
    init = ModelParams(open_detection=0.9, storage_detection=0.9)  # the defaults (0.6) would be the truth
    compiles, after_step = [], []

    def on_event(name, seconds, **kw):
        if name == "/jax/core/compile/backend_compile_duration":
            compiles.append(seconds)

    monitoring.register_event_duration_secs_listener(on_event)
    try:
        res = fit([(obs, 250, np.full(len(obs), -1, np.int8))], cfg, init, progress=False,
                  callback=lambda i, h: after_step.append(len(compiles)))
    finally:
        monitoring.unregister_event_duration_listener(on_event)
    # the optimiser's step compiles once: its state keeps its types from one step to the next
    assert len(after_step) > 2 and after_step[-1] == after_step[0]
    for name in names:
        got, want, start = (float(getattr(x, name)) for x in (res.params, truth, init))
        assert abs(got - want) < abs(start - want), (name, got)  # every estimate moves toward the truth
        if name != "worker_drone_ratio":  # the sex ratio is weakly identified by durations alone
            assert abs(got - want) < 0.25 * want, (name, got)
    assert res.after["loglik_per_obs"] > res.before["loglik_per_obs"]


def test_pooled_emergence_spreads_the_nest_rate_over_storage_cells():
    """The paper filter's single rate from a two-kind fit: layings per empty cell-day, counted
    with the float64 reference chain's long-run distribution."""
    from beefilter.generative import pooled_emergence

    p = ModelParams(egg_emergence=0.15, nest_share=0.6, egg_cannibalism=0.3)
    T = transition_matrix(p.to_dict())
    long_run = np.full(N_STATES, 1.0 / N_STATES) @ np.linalg.matrix_power(T, 512)
    nest_empty = 0.6 * long_run[START["other"]] / long_run.sum()
    layings = nest_empty * 0.15  # per cell and day; storage cells never get an egg
    np.testing.assert_allclose(pooled_emergence(p), layings / (nest_empty + 0.4), rtol=1e-5)
    assert np.isclose(pooled_emergence(p.replace(nest_share=1.0)), 0.15, rtol=1e-6)  # the paper's chain


DAY_STEPS_SCRIPT = textwrap.dedent("""
    import dataclasses
    import jax, numpy as np, pytest
    from beefilter.model import get_model
    from beefilter.objectives import filter_day_steps, loss_scale, unsupervised_terms
    from beefilter.sequences import build_sequences, group_days
    from beefilter.simulate import simulate_season
    from beefilter.worlds import world_config
    season, _ = simulate_season(dataclasses.replace(world_config("field"), days=4), seed=1)
    obs, n = season.observations, season.num_cells
    cells = np.arange(0, n, 9)
    seq = build_sequences(obs, n, cells, np.full(len(obs), -1, np.int8))
    bits = int(seq.days.max()).bit_length()
    steps = group_days(seq)
    # a step per prediction, every row counted once, the E rows' confidences kept
    assert steps.days.shape[1] < seq.days.shape[1] / 5 and steps.counts.sum() == seq.valid.sum()
    assert int(steps.days.sum()) == int(seq.days.sum()) and steps.first.sum() == seq.first.sum()
    assert steps.counts[..., 4].sum() == steps.e_valid.sum() > 0
    assert float(loss_scale(steps, "unsupervised")) == float(loss_scale(seq, "unsupervised"))
    # honey_capping inside its range: at 0 the capped-honey lane holds no mass, which the day
    # steps leave out, while its gradient there is ruled by days whose hundred misses favour
    # capped honey by e**200
    p = dataclasses.replace(get_model("generative").default_params(), backfill_share=0.2, early_emergence=0.1,
                            e_incorrect=0.1, honey_capping=0.05)
    terms = jax.jit(lambda q, s: unsupervised_terms(q, s, bits))  # op by op, float64 took half a minute
    np.testing.assert_allclose(terms(p, steps), terms(p, seq), rtol=1e-10)
    grad = jax.jit(jax.grad(lambda q, s: terms(q, s).sum()))
    grads = [grad(p, s).to_dict() for s in (seq, steps)]
    for k, v in grads[0].items():
        np.testing.assert_allclose(grads[1][k], v, rtol=1e-9, atol=1e-9, err_msg=k)
    with pytest.raises(ValueError, match="gates"):
        filter_day_steps(p, steps, bits, model="paper")
    # padding (the fit's shape buckets) adds sequences with no terms and leaves the others' as they are
    from beefilter.sequences import bucketed, bucketed_steps, padded, padded_steps
    want = np.asarray(terms(p, steps))
    big = padded(seq, len(cells) + 3, seq.days.shape[1] + 5)
    wide = padded_steps(steps, len(cells) + 3, steps.days.shape[1] + 2, steps.e_valid.shape[2] + 1)
    for s in (big, wide, group_days(big)):
        got = np.asarray(terms(p, s))
        np.testing.assert_allclose(got[:len(cells)], want, rtol=1e-10)
        assert got.shape == (len(cells) + 3,) and not got[len(cells):].any()
    assert (big.cell[len(cells):] == -1).all() and not big.valid[:, seq.days.shape[1]:].any()
    for grown, small in ((bucketed(seq).days, seq.days), (bucketed_steps(steps).e_valid[..., 0], steps.days)):
        assert all(s <= g <= s * 1.125 + 1 for g, s in zip(grown.shape, small.shape))
    e = steps.e_valid.shape[2]
    assert e <= bucketed_steps(steps).e_valid.shape[2] < 2 * e
    print("ok")
""")


def test_day_steps_give_the_events_likelihood_and_gradient():
    # the unsupervised objective runs by day step (sequences.group_days): exactly the events' terms
    run_in_float64(DAY_STEPS_SCRIPT)


def test_min_gain_sets_what_counts_as_progress_for_early_stopping():
    """A step is progress only when it lowers the validation loss per row by more than
    ``min_gain``: with a gain no step can reach the fit stops after ``patience`` steps and keeps
    its start; with none it keeps the best step it took."""
    obs = sample_from_model(ModelParams(egg_cannibalism=0.35).to_dict(), 80, 30.0, np.random.default_rng(1))
    labels = np.full(len(obs), -1, np.int8)
    base = FitConfig(objective="unsupervised", trainable=("egg_cannibalism",), steps=12, patience=4,
                     optimizer="lbfgs")
    stuck = fit([(obs, 80, labels)], dataclasses.replace(base, min_gain=1.0), ModelParams(), progress=False)
    assert len(stuck.history) == 4 and stuck.best_step == 0
    assert abs(stuck.params.egg_cannibalism - ModelParams().egg_cannibalism) < 1e-6
    free = fit([(obs, 80, labels)], dataclasses.replace(base, min_gain=0.0), ModelParams(), progress=False)
    assert free.best_step > 0 and free.after["loglik_per_obs"] > stuck.after["loglik_per_obs"]


def test_a_boundary_start_no_step_moved_gets_its_given_value_back():
    from beefilter.fit import unmoved_starts

    init = ModelParams(honey_capping=0.0, early_emergence=0.0)
    names = ("honey_capping", "early_emergence", "egg_cannibalism")
    start = start_inside(init, names)
    assert start.honey_capping == BOUNDARY_START
    # honey_capping never moved (the objective does not read it); early_emergence did; egg
    # cannibalism never left its given value, so there is nothing to give back
    fitted = start.replace(early_emergence=0.08, egg_cannibalism=float(init.egg_cannibalism))
    assert unmoved_starts(init, start, fitted, names) == {"honey_capping": 0.0}


def test_a_frozen_noise_weight_is_folded_into_its_rates_and_the_tables_stay():
    from beefilter.constrain import fold_noise
    from beefilter.sensors import b_table, c_table

    p = ModelParams()
    folded = fold_noise(p, DEFAULT_TRAINABLE)
    assert folded.b_noise == 0.0 and folded.c_noise == 0.0
    np.testing.assert_allclose(np.asarray(b_table(folded)), np.asarray(b_table(p)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(c_table(folded)), np.asarray(c_table(p)), rtol=1e-6)
    # the noisy rates of Tables 6 and 7 are the folded ones: a fit can take them below n / 2 = 0.1
    np.testing.assert_allclose([folded.b_open_given_other, folded.c_capped_given_other], [0.257, 0.166], rtol=1e-6)
    # a trained weight stays (the user asked for it), and so do the rates of a sensor not fitted
    both = fold_noise(p, DEFAULT_TRAINABLE + ("c_noise",))
    assert both.c_noise == p.c_noise and both.b_noise == 0.0
    assert fold_noise(p, ("egg_cannibalism",)) == p
