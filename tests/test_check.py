"""Model checking: the statistics in closed form, the filters' clock against a row-by-row
reference, the posterior path sampler against enumeration, and the check's verdicts on a
world that matches the model and on worlds with a known departure."""
import dataclasses
import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from beefilter import states as S
from beefilter.check import STATISTICS, check_season, compare, season_statistics
from beefilter.cli import main
from beefilter.observations import Observations
from beefilter.params import ModelParams
from beefilter.predictive import (NUM_LANES, UNMAPPED, cell_clock, draw_paths, draw_rows, lane_prior,
                                  lane_transition, log_evidence)
from beefilter.sensors import SENSOR_B, SENSOR_C, SENSOR_E
from beefilter.simulate import simulate_season
from beefilter.worlds import world_config

B, C, E = SENSOR_B, SENSOR_C, SENSOR_E


def test_statistics_in_closed_form():
    # cell 0: B, E+ at 0.5, C+ at 1, C- at 2, C+ at 5, B at 6 (one run: 2 rows over 4 days), C+ at 7
    # cell 1: E- at 3.2, B at 3.5
    obs = Observations.from_arrays(
        t=[0.0, 0.5, 1.0, 2.0, 3.2, 3.5, 5.0, 6.0, 7.0],
        cell=[0, 0, 0, 0, 1, 1, 0, 0, 0],
        sensor=[B, E, C, C, E, B, C, B, C],
        score=[0.9, 0.9, 0.9, 0.1, 0.2, 0.3, 0.7, 0.6, 0.8])
    s = season_statistics(obs, num_days=8)
    assert s["B_open_per_day"] == 2 / 8 and s["B_other_per_day"] == 1 / 8
    assert s["C_capped_per_day"] == 3 / 8 and s["C_otherwise_per_day"] == 1 / 8
    assert s["E_positive_per_day"] == 1 / 8 and s["E_negative_per_day"] == 1 / 8
    assert s["capped_run_rows"] == 1.5  # runs: {1.0, 5.0} and {7.0}
    assert s["capped_run_mean"] == 2.0  # durations 4 and 0
    assert s["laying_to_b_p50"] == 5.5 and s["laying_to_capped_p50"] == 0.5
    assert set(s) == {stat.name for stat in STATISTICS}


def _reference_days(obs: Observations, resets) -> np.ndarray:
    """Each row's day in its cell's clock, one row at a time: the clock starts at the cell's
    first row, whole days since the anchor are counted, an E that resets sets the anchor."""
    days = np.zeros(len(obs), np.int64)
    anchor, day, last = {}, {}, {}
    for i in np.lexsort((obs.t, obs.cell)):
        c, t = int(obs.cell[i]), float(obs.t[i])
        if c not in anchor:
            anchor[c], day[c] = t, 0
        else:
            day[c] += int(np.floor(t - anchor[c]) - np.floor(last[c] - anchor[c]))
        days[i], last[c] = day[c], t
        if resets[i]:
            anchor[c] = t
    return days


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 12, allow_nan=False), st.integers(0, 3), st.sampled_from([B, C, E]),
                          st.floats(0, 1)), min_size=1, max_size=40))
def test_cell_clock_matches_a_row_by_row_clock(rows):
    rows.sort(key=lambda r: r[0])
    t, cell, sensor, score = (np.array(x) for x in zip(*rows))
    obs = Observations.from_arrays(t, cell, sensor, score)
    clock = cell_clock(obs, 4)
    resets = (obs.sensor == E) & (obs.score > 0.5)
    np.testing.assert_array_equal(clock.day, _reference_days(obs, resets))
    for c in range(4):
        mine = obs.cell == c
        assert clock.num_days[c] == (clock.day[mine].max() + 1 if mine.any() else 0)


def test_paths_match_enumerated_posterior():
    """One cell over three days: the sampled states' frequencies against the exact marginals
    from all 46**3 paths (float64), the storage lanes' honey capping and back-filling included."""
    params = ModelParams(honey_capping=0.3, backfill_share=0.3, backfill_capping=0.4)
    obs = Observations.from_arrays(t=[0.2, 0.4, 1.3, 2.1, 2.6], cell=[0] * 5, sensor=[B, E, B, C, B],
                                   score=[0.9, 0.9, 0.7, 0.4, 0.8], position_confidence=[1, 0.9, 1, 1, 1])
    clock = cell_clock(obs, 1)
    log_e = log_evidence(obs, obs.cell, clock.day, 1, 3, params)[0]
    prior, trans = lane_prior(params), lane_transition(params)
    e = np.exp(log_e)
    joint = (prior * e[0])[:, None, None] * trans[:, :, None] * e[1][None, :, None] * trans[None] * e[2][None, None]
    joint /= joint.sum()
    exact = [joint.sum(axis=(1, 2)), joint.sum(axis=(0, 2)), joint.sum(axis=(0, 1))]
    draws = 20000
    paths = draw_paths(obs, 1, params, draws=draws, seed=3)
    for d in range(3):
        freq = np.bincount(paths.state[:, 0, d].astype(np.int64), minlength=NUM_LANES) / draws
        sd = np.sqrt(exact[d] * (1 - exact[d]) / draws)
        assert np.all(np.abs(freq - exact[d]) <= 5 * sd + 2e-3), d


def test_replicates_keep_the_images_and_draw_the_rest():
    season, _ = simulate_season(world_config("paper", days=8.0, burn_in_days=24.0, full_scans=24), seed=2)
    obs = season.observations
    paths = draw_paths(obs, season.num_cells, draws=2, seed=0)
    assert paths.state.dtype == np.int8 and (paths.state >= UNMAPPED).all()
    rep = draw_rows(obs, paths, 1, seed=0)
    rep.validate(season.num_cells)
    images = obs.sensor != E
    np.testing.assert_array_equal(np.sort(rep.t[rep.sensor != E]), np.sort(obs.t[images]))
    assert (rep.sensor == E).sum() > 0
    # as many B rows as the sampled states' detection probabilities give (within 5 sd)
    params = ModelParams()
    lane = paths.state[1][obs.cell[images], paths.clock.day[images]].astype(np.int64)
    detect = np.where(np.append(S.STATE_CLASS, [S.OTHER] * 3) == S.CAPPED, 2 * params.b_given_capped,
                      params.open_detection)
    detect[S.NUM_STATES], detect[S.NUM_STATES + 1] = params.storage_detection, 2 * params.b_given_capped
    p = detect[lane]
    assert abs((rep.sensor == B).sum() - p.sum()) <= 5 * np.sqrt((p * (1 - p)).sum())


def test_compare_flags_outside_and_large_only():
    stat = STATISTICS[0]
    reps = [{s.name: 100.0 + k for s in STATISTICS} for k in range(5)]
    near = {s.name: 106.0 for s in STATISTICS}  # outside the range, 4% off: not a misfit
    far = {s.name: 130.0 for s in STATISTICS}
    assert not compare(near, reps)[0].flagged
    row = compare(far, reps)[0]
    assert row.flagged and row.reading == stat.high


# A world whose sensors the generative model can state exactly (no bees, one B rate for egg
# and larva, no uniform noise), and the parameters that state it.
MATCHED = dict(occlusion_nest=0.0, occlusion_elsewhere=0.0, b_recall_egg=0.8, b_recall_larva=0.8)
MATCHED_PARAMS = ModelParams(
    b_noise=0.0, b_open_given_brood=0.8, b_open_given_other=0.2, c_noise=0.0, c_capped_given_capped=0.918,
    c_capped_given_other=0.0147, e_correct=0.96, e_incorrect=0.02, e_given_other=0.01, egg_cannibalism=0.29,
    larva_cannibalism=0.03, capped_cannibalism=0.005, egg_emergence=0.2, nest_share=0.55,
    false_candidate_rate=0.0062, laying_seen=0.63, open_detection=0.905, storage_detection=0.905)


def _flags(world: str, seed: int = 0, **changes) -> dict:
    season, _ = simulate_season(world_config(world, **MATCHED, **changes), seed=seed)
    rows = check_season(season.observations, season.num_cells, MATCHED_PARAMS, seed=seed)
    return {r.statistic.name: r for r in rows if r.flagged}


def test_quiet_on_a_world_the_model_describes():
    assert _flags("paper") == {}


def test_flags_longer_development():
    # The posterior explains capping two days late by an unseen re-laying after cannibalism,
    # so the replicates see more layings than the season's E rows show.
    flags = _flags("paper", larva_days=(7.0, 9.0))
    assert "E_positive_per_day" in flags
    assert "development longer" in flags["E_positive_per_day"].reading


def test_flags_a_classifier_that_repeats_its_error_within_a_scan():
    short = dict(days=10.0, burn_in_days=24.0, full_scans=30)
    flags = _flags("correlated", **short)
    assert "B_pair_disagreement" in flags and "agree more often" in flags["B_pair_disagreement"].reading
    assert flags["B_pair_disagreement"].season < flags["B_pair_disagreement"].model_low
    assert "B_pair_disagreement" not in _flags("overlap", **short)  # independent errors, same images


def test_b_pair_disagreement_in_closed_form():
    # cell 0: B rows at 0.00 (open), 0.01 (other), 0.03 (other), 1.0 (open); cell 1: 0.02 (open), 0.04 (open)
    obs = Observations.from_arrays(t=[0.0, 0.01, 0.02, 0.03, 0.04, 1.0], cell=[0, 0, 1, 0, 1, 0], sensor=[B] * 6,
                                   score=[0.9, 0.1, 0.8, 0.2, 0.7, 0.9])
    # pairs under 0.05 d: (0.00, 0.01) differ, (0.01, 0.03) agree, (0.02, 0.04) agree; 0.03 -> 1.0 is no pair
    assert season_statistics(obs, num_days=2)["B_pair_disagreement"] == pytest.approx(1 / 3)


def test_flags_capped_honey():
    flags = _flags("capped_honey")
    assert {"C_otherwise_per_day", "capped_run_rows"} <= set(flags)


def test_a_season_drawn_from_the_model_passes():
    season, _ = simulate_season(world_config("paper"), seed=4)
    paths = draw_paths(season.observations, season.num_cells, MATCHED_PARAMS, draws=1, seed=9)
    drawn = draw_rows(season.observations, paths, 0, MATCHED_PARAMS, seed=9)
    rows = check_season(drawn, season.num_cells, MATCHED_PARAMS, seed=1)
    assert [r.statistic.name for r in rows if r.flagged] == []


def test_check_command(tmp_path, capsys):
    s, b = tmp_path / "s.h5", tmp_path / "b.h5"
    assert main(["simulate", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    assert main(["replay", str(s), "-o", str(b), "-q", "--no-fit"]) == 0
    out = tmp_path / "check.json"
    code = main(["check", str(s), str(b), "--draws", "5", "-o", str(out), "-q", "--strict"])
    doc = json.loads(out.read_text())
    names = [x["name"] for x in doc["statistics"]]
    assert names == [stat.name for stat in STATISTICS]
    assert code == (1 if any(x["misfit"] for x in doc["statistics"]) else 0)
    assert "statistic" in capsys.readouterr().out
    assert main(["check", str(s), str(tmp_path / "missing.h5")]) == 2
    assert "missing.h5" in capsys.readouterr().err



def test_check_reads_the_down_time_gap_the_beliefs_were_replayed_with(tmp_path, monkeypatch):
    import beefilter.check
    from beefilter.cli_check import check_files

    s, b = tmp_path / "s.h5", tmp_path / "b.h5"
    assert main(["simulate", "-o", str(s), "--days", "4", "--scans", "8", "--seed", "1"]) == 0
    assert main(["replay", str(s), "-o", str(b), "-q", "--down-time-gap", "3", "--no-fit"]) == 0
    gaps = []
    monkeypatch.setattr(beefilter.check, "check_season", lambda *a, **k: gaps.append(k["down_time_gap"]) or [])
    check_files(s, b, quiet=True)
    check_files(s, b, quiet=True, down_time_gap=0.5)
    assert gaps == [3.0, 0.5]


def test_detection_pair_switch_in_closed_form():
    # cell 0: B 0.00, C 0.01, C 0.02, B 1.0; cell 1: C 0.00, E 0.01 (not an image), B 0.03
    obs = Observations.from_arrays(t=[0.0, 0.01, 0.02, 1.0, 0.0, 0.01, 0.03], cell=[0, 0, 0, 0, 1, 1, 1],
                                   sensor=[B, C, C, B, C, E, B], score=[0.9, 0.1, 0.8, 0.9, 0.2, 0.9, 0.7])
    # pairs under 0.05 d: (B, C) switch, (C, C) not, (C, B) on cell 1 switch; 0.02 -> 1.0 is no pair
    assert season_statistics(obs, num_days=2)["detection_pair_switch"] == pytest.approx(2 / 3)


def test_flags_bees_kept_between_a_scans_images():
    # bees on 60 % of cells at a look: the model's detection rate is the detector's on a free cell
    busy = dict(MATCHED, occlusion_nest=0.6, occlusion_elsewhere=0.6, days=10.0, burn_in_days=24.0, full_scans=30)
    params = dataclasses.replace(MATCHED_PARAMS, open_detection=0.905 * 0.4, storage_detection=0.905 * 0.4)

    def flags(persistence):
        season, _ = simulate_season(world_config("overlap", **{**busy, "occlusion_persistence": persistence}), seed=0)
        rows = check_season(season.observations, season.num_cells, params, seed=0)
        return {r.statistic.name: r for r in rows if r.flagged}

    kept = flags(0.6)
    assert "detection_pair_switch" in kept and "bees that stay" in kept["detection_pair_switch"].reading
    assert kept["detection_pair_switch"].season < kept["detection_pair_switch"].model_low
    assert "detection_pair_switch" not in flags(0.0)
