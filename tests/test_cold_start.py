"""What a fresh process pays before any kernel runs: the command line's names without JAX,
and JAX's persistent compilation cache (beefilter.cache)."""
import os
import subprocess
import sys

from beefilter import choices


def _run(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


def test_help_and_argument_errors_import_no_jax():
    out = _run("import sys\nfrom beefilter.cli import main\n"
               "for argv in (['--help'], ['replay', '--help'], ['replay']):\n"
               "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
               "print(sorted(m for m in ('jax', 'scipy', 'cv2', 'onnxruntime', 'matplotlib') if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_params_and_its_check_import_no_jax(tmp_path):
    out = _run("import sys\nfrom beefilter.cli import main\n"
               f"assert main(['params', '-o', {str(tmp_path / 'p.json')!r}]) == 0\n"
               f"assert main(['params', '--check', {str(tmp_path / 'p.json')!r}]) == 0\n"
               "print(sorted(m for m in ('jax', 'scipy', 'cv2', 'onnxruntime', 'matplotlib') if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    # ModelParams is a pytree as soon as JAX is there, imported before or after it
    for first, then in (("beefilter.params", "jax"), ("jax", "beefilter.params")):
        out = _run(f"import {first}, {then}\nimport jax\nfrom beefilter.params import ModelParams\n"
                   "print(len(jax.tree_util.tree_leaves(ModelParams())))")
        assert out.returncode == 0, out.stderr
        assert int(out.stdout.split()[-1]) > 1


def test_choices_name_what_they_stand_for():
    from beefilter.constrain import DEFAULT_TRAINABLE
    from beefilter.model import MODELS
    from beefilter.params import PARAM_NAMES, ModelParams
    from beefilter.worlds import WORLDS

    assert choices.MODEL_NAMES == tuple(MODELS) and choices.DEFAULT_MODEL in MODELS
    for name, model in MODELS.items():
        assert model.default_params() == ModelParams().replace(**choices.MODEL_DEFAULT_CHANGES[name])
    assert choices.WORLD_NAMES == tuple(WORLDS)
    assert set(choices.DEFAULT_FROZEN) < set(PARAM_NAMES)
    assert set(DEFAULT_TRAINABLE) == set(PARAM_NAMES) - set(choices.DEFAULT_FROZEN)


def test_compilation_cache_can_be_turned_off(monkeypatch):
    from beefilter.cache import enable_compilation_cache

    monkeypatch.setenv("BEEFILTER_COMPILATION_CACHE", "0")
    assert enable_compilation_cache() is None


def test_a_second_run_compiles_nothing_the_first_compiled(tmp_path):
    from beefilter.season import write_season
    from beefilter.simulate import SeasonConfig, simulate_season

    season, _ = simulate_season(SeasonConfig(days=4, full_scans=6), seed=3)
    write_season(tmp_path / "s.h5", season)
    # the jitted scan, the smoother and Viterbi (BEEFILTER_NATIVE=0: no compiled replay to build)
    env = {"BEEFILTER_CACHE": str(tmp_path / "cache"), "BEEFILTER_COMPILATION_CACHE": "1", "BEEFILTER_NATIVE": "0"}
    code = ("from beefilter.cli import main\n"
            f"raise SystemExit(main(['replay', {str(tmp_path / 's.h5')!r}, '-o', {str(tmp_path / 'b.h5')!r}, "
            "'--smooth', '-q']))")
    first = _run(code, env)
    assert first.returncode == 0, first.stderr
    entries = set(os.listdir(tmp_path / "cache" / "xla"))
    assert len(entries) >= 3
    second = _run(code, env)
    assert second.returncode == 0, second.stderr
    assert set(os.listdir(tmp_path / "cache" / "xla")) == entries
