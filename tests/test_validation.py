"""Bad input is refused with a message that names the dataset and the first bad row."""
import h5py
import numpy as np
import pytest

from beefilter import Observations, replay
from beefilter.params import ModelParams, load_params, save_params
from beefilter.season import Season, read_season, write_season


def _stream(m=6):
    return Observations.from_arrays(np.arange(m, dtype=float), np.arange(m) % 3, np.zeros(m), np.full(m, 0.7))


@pytest.mark.parametrize("field,row,value,message", [
    ("t", 3, 0.5, "row 3: times are not sorted"),
    ("cell", 2, 9, "row 2: cell index out of range"),
    ("cell", 4, -1, "row 4: cell index out of range"),
    ("score", 1, np.nan, "row 1: value is NaN"),
    ("score", 5, 1.5, "row 5: value is outside [0, 1]"),
    ("sensor", 0, 7, "row 0: unknown sensor code"),
    ("position_confidence", 2, -0.1, "row 2: value is outside"),
])
def test_api_errors_name_the_row(field, row, value, message):
    obs = _stream()
    getattr(obs, field)[row] = value
    with pytest.raises(ValueError, match=rf"{field}: {message}".replace("[", r"\[").replace("]", r"\]")):
        replay(obs, 3)


def _season(tmp_path):
    path = tmp_path / "s.h5"
    write_season(path, Season(np.zeros((3, 2)), np.ones(3), _stream(), t0="2024-08-15T00:00:00"))
    return path


def _corrupt(path, name, data):
    with h5py.File(path, "a") as f:
        del f[name]
        f[name] = data


@pytest.mark.parametrize("name,data,message", [
    ("observations/t", np.array([0, 1, 2, 1.5, 4, 5.0]), "observations/t: row 3: times are not sorted"),
    ("observations/cell", np.array([0, 1, 2, 3, 0, 1]), "observations/cell: row 3: cell index out of range"),
    ("observations/score", np.array([0, 1, np.nan, 0, 0, 0], np.float32), "observations/score: row 2"),
    ("observations/sensor", np.array([0, 0, 0, 0, 3, 0], np.uint8), "observations/sensor: row 4: unknown"),
    ("observations/score", np.zeros(6, np.int64), "observations/score: dtype int64, expected float32"),
    ("observations/sensor", np.array([0, 1, 2, 300, 0, 1]), "observations/sensor: row 3: value 300 does not fit uint8"),
    ("observations/cell", np.zeros(6, np.float64), "observations/cell: dtype float64, expected int64"),
    ("observations/cell", np.zeros(5, np.int64), "observations/cell: 5 rows, expected 6"),
    ("cells/xy", np.zeros((3, 3)), "cells/xy: shape"),
])
def test_file_errors_name_file_dataset_row(tmp_path, name, data, message):
    path = _season(tmp_path)
    _corrupt(path, name, data)
    with pytest.raises(ValueError) as e:
        read_season(path)
    assert str(path) in str(e.value) and message in str(e.value)


def test_other_widths_of_a_datasets_kind_are_read_as_the_format_says(tmp_path):
    # what numpy and other tools write by default: float64 scores, int64 sensor codes, int32 cells
    path = _season(tmp_path)
    want = read_season(path)
    for name, dtype in (("observations/score", np.float64), ("observations/sensor", np.int64),
                        ("observations/cell", np.int32), ("observations/t", np.float32),
                        ("observations/position_confidence", np.float64), ("cells/xy", np.float32),
                        ("cells/radius", np.float32)):
        with h5py.File(path, "a") as f:
            data = f[name][()]
            del f[name]
            f[name] = data.astype(dtype)
    got = read_season(path)
    for name in ("t", "cell", "sensor", "score", "position_confidence"):
        a, b = getattr(got.observations, name), getattr(want.observations, name)
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert got.xy.dtype == np.float64 and np.array_equal(got.xy, want.xy)


def test_missing_dataset(tmp_path):
    path = _season(tmp_path)
    with h5py.File(path, "a") as f:
        del f["observations/position_confidence"]
    with pytest.raises(ValueError, match="position_confidence: dataset is missing"):
        read_season(path)


def test_params_file_rejects_unknown_and_out_of_range(tmp_path):
    path = tmp_path / "p.json"
    path.write_text('{"egg_cannibalism": 0.05, "egg_canibalism": 0.1}')
    with pytest.raises(ValueError, match="unknown parameter.*egg_canibalism"):
        load_params(path)
    path.write_text('{"b_noise": 1.5}')
    with pytest.raises(ValueError, match="'b_noise' = 1.5 is outside"):
        load_params(path)
    save_params(ModelParams(egg_cannibalism=0.2), path)
    assert load_params(path) == ModelParams(egg_cannibalism=0.2)
