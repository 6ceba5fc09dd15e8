"""The command line end to end on a small season."""
import json

import numpy as np

import pytest

from beefilter.cli import main
from beefilter.fit import SEASON_MIN_GAIN
from beefilter.season import read_beliefs


def test_simulate_replay_report(tmp_path, capsys):
    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    s2 = tmp_path / "s2.h5"
    assert main(["simulate", "-o", str(s2), "--days", "5", "--scans", "10", "--seed", "2"]) == 0
    p = tmp_path / "p.json"
    assert main(["params", "-o", str(p)]) == 0
    assert json.loads(p.read_text())["parameters"]["egg_cannibalism"] == 0.05
    # the default filter's own defaults: the paper's, the generative model's nest laying rate aside
    assert json.loads(p.read_text())["parameters"]["egg_emergence"] == 0.15
    paper = tmp_path / "paper.json"
    assert main(["params", "--filter", "paper", "-o", str(paper)]) == 0
    assert json.loads(paper.read_text())["parameters"]["egg_emergence"] == 0.05
    assert main(["replay", str(s), str(s2), "--out-dir", str(tmp_path / "b"), "--params", str(p), "-q"]) == 0
    b = read_beliefs(tmp_path / "b" / "s.beliefs.h5")
    assert b.final_state.shape[1] == 43 and b.counts.shape[1] == 4
    import h5py
    with h5py.File(tmp_path / "b" / "s.beliefs.h5") as f:
        assert f.attrs["filter"] == "generative"  # model.DEFAULT_MODEL, the best across the worlds
    assert main(["report", str(tmp_path / "b" / "s.beliefs.h5"), "-o", str(tmp_path / "r")]) == 0
    assert main(["replay", str(s), "-o", str(tmp_path / "sm.h5"), "--timeline", str(tmp_path / "tl.csv"), "-q", "--no-fit"]) == 0
    sm = read_beliefs(tmp_path / "sm.h5")
    assert sm.smoothed["class_prob"].shape == b.posterior_class_prob.shape
    header = (tmp_path / "tl.csv").read_text().splitlines()[0]
    assert header == "cell,laying_t,capping_t,end_t,drone,fate" and len(sm.timeline["cell"]) > 0
    for name in ("totals.png", "comb_map.png", "summary.txt"):
        assert (tmp_path / "r" / name).stat().st_size > 0
    # the generative model's filter: every observation integrated, recorded in the file
    import h5py
    assert main(["replay", str(s), "-o", str(tmp_path / "g.h5"), "--filter", "generative", "-q", "--no-fit"]) == 0
    with h5py.File(tmp_path / "g.h5") as f:
        assert f.attrs["filter"] == "generative" and f["posterior/integrated"][:].all()
    # every model is smoothed and gets its Viterbi timeline, the generative one too
    assert main(["replay", str(s), "-o", str(tmp_path / "g2.h5"), "--filter", "generative", "--smooth", "-q", "--no-fit"]) == 0
    g2 = read_beliefs(tmp_path / "g2.h5")
    assert g2.smoothed["class_prob"].shape == b.posterior_class_prob.shape and len(g2.timeline["cell"]) > 0


def test_replay_first_belief_premap(tmp_path):
    """``--first-belief premap``: each cell starts from the scans that missed it, in the compiled
    replay and in the smoother alike, and the file says so."""
    import h5py
    import numpy as np

    from beefilter import replay
    from beefilter.premap import first_beliefs
    from beefilter.season import read_season

    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "8", "--scans", "16", "--seed", "4"]) == 0
    for extra in ([], ["--smooth"]):
        out = tmp_path / f"b{len(extra)}.h5"
        assert main(["replay", str(s), "-o", str(out), "--first-belief", "premap", "-q", "--no-fit", *extra]) == 0
        with h5py.File(out) as f:
            assert f.attrs["first_belief"] == "premap"
            got = f["posterior/class_prob"][:]
        season = read_season(s)
        obs, n = season.observations, season.num_cells
        own = replay(obs, n, filter="generative", first=first_beliefs(obs, n, model="generative"))
        np.testing.assert_allclose(got, own.posterior_class_prob, atol=1e-5)
        assert not np.allclose(got, replay(obs, n, filter="generative").posterior_class_prob, atol=1e-3)
    assert main(["replay", str(s), "-o", str(tmp_path / "m.h5"), "-q", "--no-fit"]) == 0
    with h5py.File(tmp_path / "m.h5") as f:
        assert f.attrs["first_belief"] == "model"


def test_replay_runs_each_model_at_its_own_defaults():
    import numpy as np

    from beefilter import ModelParams, replay
    from beefilter.generative import NEST_EGG_EMERGENCE
    from beefilter.simulate import SeasonConfig, simulate_season

    season, _ = simulate_season(SeasonConfig(days=4, full_scans=6), seed=3)
    obs, n = season.observations, season.num_cells
    own = replay(obs, n, filter="generative")
    given = replay(obs, n, ModelParams(egg_emergence=NEST_EGG_EMERGENCE), filter="generative")
    np.testing.assert_array_equal(own.posterior_class_prob, given.posterior_class_prob)
    assert not np.array_equal(own.posterior_class_prob, replay(obs, n, ModelParams(), filter="generative").posterior_class_prob)
    np.testing.assert_array_equal(replay(obs, n).posterior_class_prob, replay(obs, n, ModelParams()).posterior_class_prob)


def test_bad_input_exit_code(tmp_path, capsys):
    p = tmp_path / "p.json"
    p.write_text('{"egg_cannibalism": 2}')
    assert main(["params", "--check", str(p)]) == 2
    assert "egg_cannibalism" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "missing.h5"), "-o", str(tmp_path / "b.h5")]) == 2
    assert not (tmp_path / "b.h5").exists()


@pytest.mark.parametrize("cmd", ["simulate", "replay", "report", "demo", "params"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0 and "usage" in capsys.readouterr().out


def _annotated_season(tmp_path):
    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "8", "--scans", "16", "--annotate", "0.5"]) == 0
    return s


def test_fit_writes_params_replay_reads(tmp_path, capsys):
    s = _annotated_season(tmp_path)
    p = tmp_path / "fitted.json"
    assert main(["fit", str(s), "-o", str(p), "--objective", "supervised", "--steps", "5", "-q", "--freeze",
                 "worker_drone_ratio", "--newton-steps", "0", "--train", "early_emergence", "--down-time-gap", "2"]) == 0
    out = capsys.readouterr().out
    assert "cross-entropy at annotations" in out and "F1 egg" in out
    doc = json.loads(p.read_text())
    assert doc["parameters"]["worker_drone_ratio"] == 20.0 and doc["fit"]["objective"] == "supervised"
    assert doc["fit"]["down_time_gap"] == 2.0
    assert 0.01 < doc["parameters"]["early_emergence"] < 1.0  # trained from inside its range, not from 0
    assert doc["parameters"]["honey_capping"] == 0.0  # the paper's filter has no honey lane: left as given
    assert doc["fit"]["standard_errors"]["honey_capping"] is None
    assert main(["fit", str(s), "-o", str(p), "--train", "uncertainty", "--freeze", "uncertainty"]) == 2
    assert doc["filter"] == "paper"  # the supervised loss scores the paper's gated filter
    assert main(["replay", str(s), "-o", str(tmp_path / "b.h5"), "--params", str(p), "-q"]) == 0
    import h5py

    with h5py.File(tmp_path / "b.h5") as f:  # replay --params runs the filter the file is for ...
        assert f.attrs["filter"] == "paper" and f.attrs["down_time_gap"] == 2.0  # ... and its fit's gap
        assert f.attrs["first_belief"] == "model"  # a supervised fit's: the paper's filter, its own first belief
    assert main(["replay", str(s), "-o", str(tmp_path / "b2.h5"), "--params", str(p), "--filter", "generative",
                 "-q"]) == 0
    with h5py.File(tmp_path / "b2.h5") as f:  # ... unless told otherwise
        assert f.attrs["filter"] == "generative"
    assert main(["replay", str(s), "-o", str(tmp_path / "b4.h5"), "--params", str(p), "--down-time-gap", "1", "-q"]) == 0
    with h5py.File(tmp_path / "b4.h5") as f:
        assert f.attrs["down_time_gap"] == 1.0
    doc["filter"] = "no_such_filter"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    assert main(["replay", str(s), "-o", str(tmp_path / "b3.h5"), "--params", str(bad), "-q"]) == 2
    assert "no_such_filter" in capsys.readouterr().err and not (tmp_path / "b3.h5").exists()
    assert main(["fit", str(s), "-o", str(p), "--freeze", "no_such_param"]) == 2


def test_fit_by_default_is_unsupervised_with_block_errors(tmp_path, capsys):
    # apart from the supervised fit above, so that the two fits run side by side on the test workers
    s = _annotated_season(tmp_path)
    q = tmp_path / "unsupervised.json"
    assert main(["fit", str(s), "-o", str(q), "--no-standard-errors", "--block-mm", "40"]) == 2  # blocks need them
    assert main(["fit", str(s), "-o", str(q), "--block-mm", "-1"]) == 2
    assert main(["fit", str(s), "-o", str(q), "--min-gain=-1e-5"]) == 2
    assert "--min-gain" in capsys.readouterr().err
    assert not q.exists()
    assert main(["fit", str(s), "-o", str(q), "--steps", "30", "-q", "--block-mm", "40"]) == 0
    out = capsys.readouterr().out  # standard errors by default
    assert "robust standard error" in out and "on 40 mm blocks" in out and "--filter generative" in out
    fitted = json.loads(q.read_text())
    assert fitted["filter"] == "generative" and fitted["fit"]["objective"] == "unsupervised"  # the default
    assert fitted["fit"]["down_time_gap"] == 0.75 and fitted["fit"]["min_gain"] == SEASON_MIN_GAIN
    nest_rate = fitted["parameters"]["egg_emergence"]
    assert 0 < fitted["fit"]["pooled_egg_emergence"] < nest_rate  # spread over storage cells too
    newton = fitted["fit"]["newton_train_losses"]  # one Newton step by default, never uphill
    assert len(newton) in (1, 2) and newton[-1] <= newton[0]
    errors = fitted["fit"]["standard_errors"]
    assert errors["uncertainty"] is None  # the likelihood does not read it
    assert errors["egg_cannibalism"] > 0
    blocks = fitted["fit"]["block_standard_errors"]
    assert fitted["fit"]["block_mm"] == 40 and blocks["uncertainty"] is None and blocks["egg_cannibalism"] > 0
    # what is left to the minimum, per parameter, and those it leaves more than a block error short
    left, unsettled = fitted["fit"]["remaining_step"], fitted["fit"]["unsettled"]
    assert set(left) == set(errors) and left["uncertainty"] is None
    assert unsettled == [k for k in errors if blocks[k] is not None and left[k] is not None and abs(left[k]) > blocks[k]]
    edge = fitted["fit"]["at_edge"]
    assert set(edge) <= set(unsettled)
    assert ("unsettled: the fit stopped" in out) == bool(set(unsettled) - set(edge))
    assert ("at its edge: the loss's minimum" in out) == bool(edge)
    # replayed at a season's unsupervised fit, as replay --fit replays: cells mapped late start from premap
    assert main(["replay", str(s), "-o", str(tmp_path / "b.h5"), "--params", str(q), "-q"]) == 0
    assert read_beliefs(tmp_path / "b.h5").filter == "generative"
    import h5py

    with h5py.File(tmp_path / "b.h5") as f:
        assert f.attrs["first_belief"] == "premap" and f.attrs["down_time_gap"] == 0.75


def test_fit_defaults_are_one_config_and_replay_replays_at_the_seasons_own_fit_by_default(tmp_path, capsys, monkeypatch):
    import argparse

    import h5py

    import beefilter.cli_replay
    import beefilter.fit
    from beefilter.cli import build_parser
    from beefilter.cli_fit import fit_config
    from beefilter.constrain import DEFAULT_TRAINABLE
    from beefilter.fit import FitResult, season_fit_config
    from beefilter.params import ModelParams

    args = build_parser().parse_args(["fit", "s.h5", "-o", "p.json"])
    assert isinstance(args, argparse.Namespace) and fit_config(args, DEFAULT_TRAINABLE) == season_fit_config()
    # replay --fit hands each season to the fit 'beefilter fit' runs (no standard errors without
    # --rate-bands) and replays it at what that fit returns; the fit itself is tested in test_fit
    calls = []
    own = ModelParams().replace(egg_emergence=0.21, egg_cannibalism=0.27, open_detection=0.47)

    def fake_fit(seasons, config, init, progress=True):
        calls.append((seasons, config, init))
        score = {"loglik_per_obs": -1.0}
        return FitResult(own, [], score, score, 7, None, None)

    monkeypatch.setattr(beefilter.fit, "fit", fake_fit)
    s = tmp_path / "s.h5"
    assert main(["simulate", "-o", str(s), "--days", "4", "--scans", "6"]) == 0
    capsys.readouterr()
    assert main(["replay", str(s), "-o", str(tmp_path / "b.h5")]) == 0  # the default route: the season's fit
    assert "fitting the generative model to the season first" in capsys.readouterr().err
    [(seasons, config, init)] = calls
    assert config == season_fit_config(standard_errors=False) and init == ModelParams(egg_emergence=0.15)
    [(obs, n, labels)] = seasons
    with h5py.File(s) as f:
        assert n == f["cells/xy"].shape[0] and len(obs) == f["observations/t"].shape[0]
    with h5py.File(tmp_path / "b.h5") as f:
        assert json.loads(f.attrs["parameters"]) == pytest.approx(own.to_dict())
        assert f.attrs["filter"] == "generative"
        assert json.loads(f.attrs["fit"])["best_step"] == 7  # the fit is recorded beside its parameters
        assert f.attrs["first_belief"] == "premap"  # the first belief at a season's own fit, unless told
    assert main(["report", str(tmp_path / "b.h5"), "-o", str(tmp_path / "r")]) == 0
    assert "fitted to this season (unsupervised objective, best step 7" in (tmp_path / "r" / "summary.txt").read_text()
    assert main(["replay", str(s), "-o", str(tmp_path / "m.h5"), "--fit", "--first-belief", "model", "-q"]) == 0
    with h5py.File(tmp_path / "m.h5") as f:
        assert f.attrs["first_belief"] == "model"
    assert len(calls) == 2
    for extra in (["--no-fit"], ["--params", str(tmp_path / "p.json")], ["--filter", "paper"]):
        assert main(["params", "-o", str(tmp_path / "p.json")]) == 0
        assert main(["replay", str(s), "-o", str(tmp_path / "d.h5"), "-q", *extra]) == 0
        with h5py.File(tmp_path / "d.h5") as f:
            assert "fit" not in f.attrs  # no fit, no record of one
            assert f.attrs["first_belief"] == "model"
        assert read_beliefs(tmp_path / "d.h5").fit is None
    assert len(calls) == 2
    # a season with too few cells to stop a fit on is replayed at the defaults, and replay says so
    monkeypatch.setattr(beefilter.cli_replay, "MIN_FIT_CELLS", 10 ** 6)
    capsys.readouterr()
    assert main(["replay", str(s), "-o", str(tmp_path / "few.h5")]) == 0
    assert "fewer than 1000000 to fit" in capsys.readouterr().err and len(calls) == 2
    with h5py.File(tmp_path / "few.h5") as f:
        assert "fit" not in f.attrs
    assert main(["replay", str(s), "-o", str(tmp_path / "asked.h5"), "--fit", "-q"]) == 0  # unless asked to
    assert len(calls) == 3
    capsys.readouterr()
    assert main(["replay", str(s), "-o", str(tmp_path / "c.h5"), "--fit", "--filter", "paper", "-q"]) == 2
    assert "--fit fits the generative model" in capsys.readouterr().err and not (tmp_path / "c.h5").exists()


def test_simulate_a_named_world(tmp_path):
    import h5py

    s = tmp_path / "w.h5"
    assert main(["simulate", "--world", "downtime", "-o", str(s), "--days", "5", "--scans", "8"]) == 0
    with h5py.File(tmp_path / "w.truth.h5") as f:
        config = json.loads(f.attrs["config"])
    assert config["downtimes"] == 3 and config["days"] == 5.0 and config["full_scans"] == 8
    with pytest.raises(SystemExit):
        main(["simulate", "--world", "meadow", "-o", str(s)])


def test_replay_says_which_down_times_it_reads(tmp_path, capsys):
    # beefilter.untracked: gaps of over 0.75 d between rows carry no day weight, and replay says so
    s = tmp_path / "d.h5"
    assert main(["simulate", "--world", "downtime", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    capsys.readouterr()
    assert main(["replay", str(s), "-o", str(tmp_path / "b.h5"), "--no-fit"]) == 0
    assert "read as robot down-times" in capsys.readouterr().err
    # the paper's filter weighs no day, so there is nothing to say
    assert main(["replay", str(s), "-o", str(tmp_path / "p.h5"), "--filter", "paper"]) == 0
    assert "down-times" not in capsys.readouterr().err



def test_the_down_time_gap_is_an_option_and_recorded(tmp_path, capsys):
    import h5py

    s = tmp_path / "d.h5"
    assert main(["simulate", "--world", "downtime", "-o", str(s), "--days", "6", "--scans", "12", "--seed", "1"]) == 0
    capsys.readouterr()
    # above the season's one gap between rows (2.7 d): none is read, none is said, and the beliefs differ
    assert main(["replay", str(s), "-o", str(tmp_path / "g.h5"), "--down-time-gap", "3", "--no-fit"]) == 0
    assert "down-times" not in capsys.readouterr().err
    assert main(["replay", str(s), "-o", str(tmp_path / "b.h5"), "-q", "--no-fit"]) == 0
    wide, default = read_beliefs(tmp_path / "g.h5"), read_beliefs(tmp_path / "b.h5")
    assert (wide.down_time_gap, default.down_time_gap) == (3.0, 0.75)
    assert np.abs(wide.counts - default.counts).max() > 0.5
    assert main(["replay", str(s), "-o", str(tmp_path / "n.h5"), "-q", "--down-time-gap", "inf", "--no-fit"]) == 0
    assert read_beliefs(tmp_path / "n.h5").down_time_gap == np.inf
    np.testing.assert_array_equal(read_beliefs(tmp_path / "n.h5").counts, wide.counts)
    for bad in ("0", "-1", "soon"):
        with pytest.raises(SystemExit):
            main(["replay", str(s), "-o", str(tmp_path / "x.h5"), "--down-time-gap", bad])
    assert not (tmp_path / "x.h5").exists()
    # a beliefs file written before the attribute existed reads the default gap
    with h5py.File(tmp_path / "b.h5", "a") as f:
        del f.attrs["down_time_gap"]
    assert read_beliefs(tmp_path / "b.h5").down_time_gap == 0.75
