"""The analysis functions of experiments/ on small constructed cases."""
import numpy as np

from beefilter import Observations, states as S
from beefilter import annotate as A
from experiments import cannibalism as K
from experiments.comb_state import brood_compactness
from experiments.evaluation import capping_delay, permutation_test
from experiments.metrics import per_class_metrics


def test_metrics_and_permutation_test():
    true = np.array([0, 0, 1, 1, 2, 2, 3, 3] * 20)
    prob = np.eye(4)[true]
    m = per_class_metrics(true, prob)
    np.testing.assert_allclose(m["f1"], 1.0)
    same = permutation_test(true, true, true, num_perm=200)
    np.testing.assert_allclose(same["delta_f1"], 0.0)
    assert (same["p_value"] == 1.0).all()
    worse = true.copy()
    worse[true == 2] = 0  # system b never finds larvae
    diff = permutation_test(true, true, worse, num_perm=500)
    assert diff["delta_f1"][2] == 1.0 and diff["p_value"][2] < 0.01 and diff["p_value"][3] == 1.0


def _obs(rows):
    t, cell, sensor, score = map(np.array, zip(*rows))
    return Observations.from_arrays(t, cell, sensor, score.astype(np.float32))


def test_annotation_scheme_cases():
    rows = [(0.5, 0, 2, 0.99)]  # (b) laying at 0.5, capping sighted at 8.7
    rows += [(d + 0.6, 0, 0, 0.5) for d in range(8)] + [(8.7, 0, 1, 0.9), (9.7, 0, 1, 0.9)]
    rows += [(d + 0.2, 1, 0, 0.5) for d in range(12)] + [(12.5, 1, 1, 0.9)]  # (a) no laying
    rows += [(3.0, 2, 2, 0.99), (3.5, 2, 0, 0.5), (5.5, 2, 0, 0.5), (6.5, 2, 0, 0.5)]  # (c) no capping
    order = np.argsort([r[0] for r in rows], kind="stable")
    obs = _obs([rows[i] for i in order])
    sighting = obs.sensor == 1
    ann, idx = A.annotate(obs, sighting)
    lab = {(int(c), round(float(t), 2)): int(l) for c, t, l in zip(ann.cell, ann.t, ann.label)}
    assert lab[(0, 0.6)] == A.EGG and lab[(0, 3.6)] == A.ANY_OPEN and lab[(0, 5.6)] == A.LARVA
    assert lab[(0, 8.7)] == A.CAPPED
    assert (1, 3.2) not in lab  # 9.3 days before capping: excluded (drone ambiguity)
    assert lab[(1, 2.2)] == A.OTHER and lab[(1, 5.2)] == A.EGG and lab[(1, 10.2)] == A.LARVA
    assert lab[(2, 3.5)] == A.EGG and (2, 5.5) not in lab and lab[(2, 6.5)] == A.OTHER


def test_cannibalism_classification():
    days = np.arange(1.0, 31.0)
    d, n = len(days), 3
    prob = np.tile(np.eye(4)[S.OTHER], (d, n, 1)).astype(np.float32)
    prob[(days >= 9) & (days < 22), 0] = np.eye(4)[S.CAPPED]  # cell 0: capped from day 9
    prob[(days >= 11) & (days < 25), 2] = np.eye(4)[S.CAPPED]  # cell 2: 14 capped days, a drone
    obs = _obs([(0.8, 0, 2, 0.9), (1.0, 1, 2, 0.9), (1.5, 2, 2, 0.9), (2.6, 2, 2, 0.9), (2.9, 2, 2, 0.9),
                (20.0, 1, 2, 0.9)])
    out = K.classify_layings(obs, days, prob, end_t=30.0)
    # cell 2: of three layings before one drone capping, the one closest to 10 days developed,
    # the later two are false positives; the laying 10 days before the end is excluded.
    assert list(out["outcome"]) == [K.DEVELOPED, K.CANNIBALISED, K.DEVELOPED, K.FALSE_POSITIVE,
                                    K.FALSE_POSITIVE, K.EXCLUDED]
    assert np.isclose(K.cannibalism_rate(out["outcome"]), 1 / 3)


def test_capping_delay_and_compactness():
    days = np.arange(1.0, 21.0)
    prob = np.tile(np.eye(4)[S.LARVA], (20, 2, 1))
    prob[days >= 10, 0] = np.eye(4)[S.CAPPED]
    prob[days >= 15, 1] = np.eye(4)[S.CAPPED]
    res = capping_delay(days, prob, {0: np.array([9.4]), 1: np.array([10.0])})
    assert res["sequences"] == 2 and res["detected_share"] == 0.5 and np.isclose(res["mean_diff"], 0.6)
    xy = np.stack(np.meshgrid(np.arange(10) * 5.3, np.arange(10) * 5.3), -1).reshape(-1, 2)
    solid = np.where(xy[:, 0] < 26, S.CAPPED, S.OTHER)
    scattered = np.where(np.arange(100) % 2 == 0, S.CAPPED, S.OTHER)
    assert brood_compactness(xy, solid) > 0.7 > brood_compactness(xy, scattered)


def test_perfect_labels_relabel_the_annotated_rows_with_the_truth():
    from beefilter.simulate import SeasonConfig
    from experiments.fitting import annotated

    cfg = SeasonConfig(days=4)
    season, truth, labels, cells = annotated(3, 0.3, cfg)
    _, _, perfect, cells_p = annotated(3, 0.3, cfg, perfect=True)
    np.testing.assert_array_equal(cells, cells_p)
    rows = labels >= 0
    assert rows.any() and np.array_equal(perfect >= 0, rows)  # the same rows
    np.testing.assert_array_equal(perfect[rows], truth.obs_class[rows])
    assert perfect[rows].max() <= 3  # a class, never §5.4's "any open brood"


def test_fit_evaluation_scores_f1_as_table_9_does():
    from beefilter import ModelParams
    from beefilter.fit import _filter_jit, evaluate
    from beefilter.params import Gates
    from beefilter.sequences import build_sequences
    from beefilter.simulate import SeasonConfig
    from experiments.fitting import annotated

    season, _, labels, cells = annotated(0, 0.5, SeasonConfig(days=10))
    seq = build_sequences(season.observations, season.num_cells, cells, labels)
    assert (seq.label == 4).any()  # "any open brood" events, which name no class
    bits = max(1, int(seq.days.max()).bit_length())
    for model in ("paper", "generative"):
        got = evaluate(ModelParams(), seq, bits, model=model)["f1"]
        cls = np.asarray(_filter_jit(ModelParams(), seq, bits, Gates(), model)[0])
        keep = (seq.label >= 0) & (seq.label < 4)
        np.testing.assert_allclose(got, per_class_metrics(seq.label[keep], cls[keep])["f1"], rtol=1e-12)


def test_robustness_totals_scores_by_hand():
    from experiments.robustness import totals_scores

    # two cells, days 2-4: day 2 is before FIRST_DAY; cell 1 is unobserved on day 3
    days = np.array([2.0, 3.0, 4.0])
    p = np.zeros((3, 2, 4), np.float32)
    p[:, 0] = [0.0, 0.0, 0.0, 1.0]  # cell 0: capped
    p[:, 1] = [0.5, 0.5, 0.0, 0.0]
    observed = np.array([[True, True], [True, False], [True, True]])
    true = np.array([[9.0, 9, 9, 9], [0.0, 1, 0, 1], [1.0, 1, 0, 1]])
    got = totals_scores(days, p, observed, days, true, fill="classes")
    # day 3: cell 1 counts 0.25 per class; estimates (0.25, 0.25, 0.25, 1.25) and (0.5, 0.5, 0, 1)
    est = np.array([[0.25, 0.25, 0.25, 1.25], [0.5, 0.5, 0.0, 1.0]])
    err = np.abs(est - true[1:]).mean(0) / np.maximum(true[1:].mean(0), 1.0) * 100
    np.testing.assert_allclose(got["totals_error_pct"], err, atol=1e-4)
    sd = np.sqrt(np.array([[0.25 * 0.75] * 3 + [0.25 * 0.75], [0.25, 0.25, 0.0, 0.0]]))
    inside = (np.abs(est - true[1:]) <= 2 * sd).mean(0) * 100
    np.testing.assert_allclose(got["band_coverage_pct"], inside)


def test_model_check_table_marks_misfits():
    from beefilter.check import STATISTICS
    from experiments.model_check import table

    stats = {s.name: {"season": 2.0, "model_mean": 1.0, "misfit": s.name == "C_capped_per_day"} for s in STATISTICS}
    lines = table([{"world": "paper", "seed": 0, "statistics": stats}], ["paper"])
    assert len(lines) == 2 + len(STATISTICS)
    assert [line for line in lines if "**" in line] == ["| C_capped_per_day (rows/day) | **2 / 1** |"]


def test_robustness_refuses_an_unknown_parameter_to_freeze(capsys):
    import pytest

    from experiments.robustness import main

    for flag in ("--freeze", "--train"):
        with pytest.raises(SystemExit) as e:
            main([flag, "no_such_rate", "--worlds", "paper", "--seeds", "1"])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "no_such_rate" in err and flag in err


def test_recovery_counts_intervals_that_hold_the_truth():
    from experiments.recovery import RATES, tables

    def run(world, est, se, unsettled=False):
        return {"world": world, "rates": {k: {"estimate": est, "se": se, "se_blocks": 2 * se, "truth": 1.0,
                                              "unsettled": unsettled} for k in RATES}}

    # |1.1 - 1| = 0.1: outside 1.96 x 0.04, inside 1.96 x 0.08; an undetermined error counts for neither
    lines = tables([run("a", 1.1, 0.04), run("b", 1.1, float("nan"))], ["a", "b"], 50.0)
    row = next(line for line in lines if line.startswith(f"| `{RATES[0]}` |") and "/" in line)
    assert row == f"| `{RATES[0]}` | 0 / 1 | 1 / 1 | 0 / 2 | 0 / 0 |"
    per_world = next(line for line in lines if line.startswith(f"| `{RATES[0]}` |"))
    assert per_world.endswith("(1)? |") and "(1) |" in per_world  # world b undetermined, world a held
    # a fit stopped short along a rate is marked, and its misses counted apart
    lines = tables([run("a", 1.1, 0.02, unsettled=True), run("b", 1.1, 0.04)], ["a", "b"], 50.0)
    row = next(line for line in lines if line.startswith(f"| `{RATES[0]}` |") and "/" in line)
    assert row == f"| `{RATES[0]}` | 0 / 2 | 1 / 2 | 1 / 2 | 1 / 1 |"
    per_world = next(line for line in lines if line.startswith(f"| `{RATES[0]}` |"))
    assert "(1)*~ |" in per_world


def test_backfill_diagnosis_table_means_over_seeds():
    from experiments.backfill_diagnosis import SHOWN, report
    fitted = {k: 0.1 for k in SHOWN}
    rows = [{"seed": s, "variant": "the backfill world", "frozen": f_, "fitted": {**fitted, "egg_emergence": e},
             "filtered": [f, 2.0, 3.0], "smoothed": [1.0, 1.0, 1.0], "f1": [90.0, 60.0 + s, 80.0, 95.0]}
            for s, (f, e) in enumerate(((10.0, 0.4), (12.0, 0.2))) for f_ in ("", "backfill_capping")]
    lines = report(rows, 2, 1.0)
    own = next(line for line in lines if "its own fit |" in line)
    frozen = next(line for line in lines if "its own fit, backfill_capping frozen at 0" in line)
    assert "| 0.300 |" in own and "11.0 / 2.0 / 3.0" in own and "90.0 / 60.5 / 80.0 / 95.0" in own
    assert frozen.count("|") == own.count("|")


def test_egg_rows_know_whether_their_laying_was_seen():
    from experiments.egg_recall import egg_scores, laying_seen_rows
    layings = {"cell": np.array([1, 0, 1]), "t_lay": np.array([5.0, 2.0, 1.0]), "detected": np.array([False, True, True])}
    cell = np.array([0, 0, 1, 1, 1, 2])
    t = np.array([1.0, 3.0, 2.0, 5.0, 7.5, 4.0])
    # cell 0 before its laying; after it (seen); cell 1 after its first (seen), at and after its second (unseen); cell 2 none
    np.testing.assert_array_equal(laying_seen_rows(layings, cell, t), [False, True, True, False, False, False])
    true = np.array([S.EGG, S.EGG, S.EGG, S.OTHER])
    prob = np.eye(4)[[S.EGG, S.OTHER, S.EGG, S.EGG]]
    m = egg_scores(true, prob, np.array([True, True, False, False]))
    assert m["recall_seen"] == 50.0 and m["recall_unseen"] == 100.0 and abs(m["precision"] - 200 / 3) < 1e-9
    assert abs(m["seen_share"] - 200 / 3) < 1e-9


def test_stress_variants_lie_beyond_field_and_scores_read_the_beliefs_file():
    from types import SimpleNamespace

    from beefilter.worlds import world_config
    from experiments.stress import VARIANTS, acceptance, beliefs_scores, covered_seasons, variant_config

    field = world_config("field")
    for name, variant in VARIANTS.items():
        cfg = variant_config(name)
        assert any(getattr(cfg, k) != getattr(field, k) for k in variant.changes), name
        assert cfg.backfill_share == field.backfill_share  # field's departures kept
    # days 2-4, day 2 before FIRST_DAY; one observation of each class
    days = np.array([2.0, 3.0, 4.0])
    true = np.array([[0.0, 0, 0, 0], [10.0, 10, 20, 40], [10.0, 10, 20, 40]])
    counts = np.array([[5.0, 5, 5, 5], [10.0, 11, 20, 40], [10.0, 9, 26, 40]])
    std = np.array([[1.0] * 4, [0.1, 0.5, 1.0, 0.1], [0.1, 0.5, 1.0, 0.1]])
    post = np.eye(4)[[0, 1, 1, 3]]
    beliefs = SimpleNamespace(daily_t=days, posterior_class_prob=post, counts=counts, counts_std=std,
                              smoothed={"class_prob": np.eye(4), "daily_counts": true, "daily_counts_std": std})
    truth = SimpleNamespace(daily_t=days, daily_counts=true, obs_class=np.arange(4))
    got = beliefs_scores(beliefs, truth, start=-5.0)  # day 3 in the first 8.3 d, day 4 after
    np.testing.assert_allclose(got["filtered"]["totals_error_pct"], [0.0, 10.0, 15.0, 0.0])
    np.testing.assert_allclose(got["filtered"]["signed_error_early_pct"], [0.0, 10.0, 0.0, 0.0])
    np.testing.assert_allclose(got["filtered"]["signed_error_late_pct"], [0.0, -10.0, 30.0, 0.0])
    np.testing.assert_allclose(got["filtered"]["band_coverage_pct"], [100.0, 100.0, 50.0, 100.0])  # day 4: 6 > 2 sd
    np.testing.assert_allclose(got["filtered"]["f1"], [1.0, 2 / 3, np.nan, 1.0])  # larva never called: no precision
    np.testing.assert_allclose(got["smoothed"]["totals_error_pct"], 0.0)
    way = {"seconds": 1.0, **got}
    rows = [{"variant": "v", "seed": 0, "ways": {"default route": way, "paper filter": way}}]
    assert acceptance(rows) == {"filtered totals <= 8 %": ["v"], "smoothed totals <= 6 %": [],
                                "smoothed F1 >= filtered - 0.5": [], "bands cover >= 90 % of days": ["v"],
                                "filtered F1 >= paper filter's - 1": []}
    assert covered_seasons(rows) == (1, 2)  # the smoothed pass covers every day


def test_totals_error_splits_exactly_into_mapped_cells_and_fill():
    from beefilter.replay import expected_totals
    from experiments.totals_sources import capped_age, held_elsewhere, mass_by_truth, split_error, summarise

    rng = np.random.default_rng(3)
    n = 50
    prob = rng.dirichlet(np.ones(4), n)
    fill = rng.dirichlet(np.ones(4), n)
    observed = rng.random(n) < 0.7
    true_class = rng.integers(0, 4, n)
    true_counts = np.bincount(true_class, minlength=4).astype(float)
    mapped, unmapped = split_error(prob, observed, fill, true_class, true_counts)
    est, _ = expected_totals(prob[None], observed[None], fill=fill[None])
    np.testing.assert_allclose(mapped + unmapped, est[0] - true_counts, atol=1e-9)
    m = mass_by_truth(prob, observed, true_class)
    np.testing.assert_allclose(m.sum(0) - m.sum(1), mapped, atol=1e-9)
    # a perfectly known map leaves only the fill's error, and the fill's is its own sum minus the rest
    exact = np.eye(4)[true_class]
    mapped, unmapped = split_error(exact, observed, fill, true_class, true_counts)
    np.testing.assert_allclose(mapped, 0.0, atol=1e-12)
    np.testing.assert_allclose(unmapped, fill[~observed].sum(0) - np.bincount(true_class[~observed], minlength=4))

    layings = {"cell": np.array([0, 1, 2]), "t_capped": np.array([4.0, 5.5, 9.0]), "t_end": np.array([20.0, 6.0, 21.0])}
    np.testing.assert_allclose(capped_age(layings, 4, 5.75), [1.75, 0.25, np.nan, np.nan])
    cls = np.array([S.CAPPED, S.CAPPED, S.LARVA, S.OTHER])
    p = np.array([[0, 0, 0.4, 0.6], [0, 0, 0.9, 0.1], [0, 0, 1, 0], [1, 0, 0, 0]], float)
    assert held_elsewhere(p, np.array([True, True, True, True]), cls, capped_age(layings, 4, 5.75)) == (1, 0.25)
    assert held_elsewhere(p, np.array([True, False, True, True]), cls, capped_age(layings, 4, 5.75))[0] == 0

    confusion = np.zeros((4, 4, 4))
    confusion[:, S.EGG, S.EGG] = 90.0  # 100 true eggs: 90 of them held as eggs, 10 as larvae
    confusion[:, S.EGG, S.LARVA] = 10.0
    confusion[:, S.LARVA, S.EGG] = 12.0  # and 12 eggs' worth on young larvae
    block = {"since": np.array([1.0, 2.0, 10.0, 12.0]), "true": np.full((4, 4), 100.0), "confusion": confusion,
             "mapped": np.array([[0, 2, 0, -4]] * 2 + [[0, 0, 1, 1]] * 2, float), "fill": np.zeros((4, 4)),
             "held": np.array([2, 0, 1, 1.0]), "held_age": np.array([0.5, np.nan, 0.2, 0.3])}
    s = summarise(block)
    assert s["mapped_early"] == [2.0, 0.0, -4.0] and s["mapped_late"] == [0.0, 1.0, 1.0]
    assert s["held"] == 1.0 and abs(s["held_age"] - (0.5 + 0.2 + 0.3) / 3) < 1e-12
    np.testing.assert_allclose(s["egg_early"], [0.0, 12.0, 0.0, -10.0])  # +2 % egg mapped: 12 over, 10 missed


def test_totals_sources_names_each_season_and_its_changes():
    from experiments.totals_sources import parse_set, sources

    assert parse_set(["occlusion_persistence=0", "full_scans=37"]) == {"occlusion_persistence": 0, "full_scans": 37}
    got = dict(sources(["paper"], ["busy_comb"], {"occlusion_persistence": 0.0}))
    assert set(got) == {"paper, occlusion_persistence=0.0", "stress busy_comb, occlusion_persistence=0.0"}
    busy = got["stress busy_comb, occlusion_persistence=0.0"]
    assert busy.occlusion_nest == 0.75 and busy.occlusion_persistence == 0.0
    import pytest
    with pytest.raises(SystemExit, match="NAME=VALUE"):
        parse_set(["occlusion"])
