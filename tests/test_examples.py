"""Every script in examples/ runs, at a small size, and says what it should."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_replay_and_counts(capsys):
    out = load("replay_and_counts").main(["--days", "8"])
    assert out["counts"].shape[1] == 4 and np.all(out["sd"] >= 0)
    np.testing.assert_allclose(out["counts"].sum(axis=1), out["counts"].sum(axis=1)[0], rtol=1e-4)  # every cell
    assert out["recall"]["capped_brood"] > 0.8
    assert "capped_brood" in capsys.readouterr().out


def test_sweep_moves_the_egg_total_with_the_laying_rate():
    eggs = load("sweep").main(["--days", "8", "--rates", "0.05", "0.3"])
    assert eggs[1] > eggs[0]


def test_many_seasons_match_one_at_a_time():
    from beefilter import daily_counts, replay
    from beefilter.simulate import simulate_season
    from beefilter.worlds import world_config

    out = load("many_seasons").main(["--days", "6", "--worlds", "paper", "downtime"])
    season, _ = simulate_season(world_config("downtime", days=6.0), seed=1)
    one = daily_counts(replay(season.observations, season.num_cells, filter="generative", backend="xla"))[0]
    np.testing.assert_allclose(out["downtime"], one[-1], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("steps", [3])
def test_fitting_improves_the_held_out_likelihood(steps):
    out = load("fitting").main(["--days", "6", "--steps", str(steps)])
    assert out["after"]["loglik_per_obs"] >= out["before"]["loglik_per_obs"] - 1e-6
    assert np.isfinite(out["replay"].posterior_class_prob).all()
