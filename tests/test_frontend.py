"""Sensors from images (crops, ONNX classifiers, egg laying) and ``beefilter map`` end to end."""
import csv
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from beefilter.cli import main
from beefilter.season import read_season
from detection.classify import OnnxClassifier, crop, upright
from detection.egg_laying import candidate_stops, laying_points, vote
from onnx_graphs import mean_classifier
from render_scans import write_hive


def test_crop_is_centred_and_pads_at_the_edge():
    img = np.zeros((100, 200), np.uint8)
    img[40:60, 140:160] = 255
    c = crop(img, np.array([150.0, 50.0]), 40, 128)
    assert c.shape == (128, 128) and c[64, 64] == 255 and c[2, 2] == 0
    assert crop(img, np.array([0.0, 0.0]), 40, 16).shape == (16, 16)  # replicated border, no error


def test_upright_turns_the_queen_to_face_up():
    img = np.zeros((101, 101), np.uint8)
    img[50, 50:95] = 255  # she faces image-right: heading -90 (counter-clockwise from up)
    up = upright(img, -90.0)
    ys, xs = np.nonzero(up > 128)
    assert ys.min() < 15 and np.all(np.abs(xs - 50) <= 2)


@pytest.mark.parametrize("two", [False, True])
def test_classifier_reads_probabilities(tmp_path, two):
    clf = OnnxClassifier(mean_classifier(tmp_path / "c.onnx", size=32, two_outputs=two))
    dark, light = np.full((32, 32, 3), 20, np.uint8), np.full((32, 32, 3), 235, np.uint8)
    p = clf.scores(np.stack([dark, light]))
    assert p.shape == (2,) and p[0] > 0.9 and p[1] < 0.1
    raw = mean_classifier(tmp_path / "raw.onnx", size=32, logits=True)
    with pytest.raises(ValueError, match="outside"):
        OnnxClassifier(raw).scores(np.stack([dark]))
    one = OnnxClassifier(mean_classifier(tmp_path / "one.onnx", size=32)).scores(np.stack([dark, light]))
    np.testing.assert_allclose(OnnxClassifier(raw, "sigmoid").scores(np.stack([dark, light])), one, rtol=1e-5)
    with pytest.raises(ValueError, match="not a readable ONNX"):
        OnnxClassifier(tmp_path / "missing.onnx")


def test_candidate_stops_and_voting():
    t = np.arange(0, 10, 0.1)
    xy = np.stack([np.where(t < 4, t * 3.0, 12.0), np.zeros_like(t)], 1)  # walks 3 mm/s, stops at 4 s
    stops = candidate_stops(t, xy)
    assert len(stops) == 1 and abs(stops[0].time - 7.0) < 0.1
    assert np.all(np.abs(t[stops[0].frames] - stops[0].time) <= 1.5 + 1e-9)
    pts = laying_points(np.array([[10.0, 10.0]]), np.array([90.0]), 4.0)  # faces -x: abdomen at +x
    np.testing.assert_allclose(pts, [[14.0, 10.0]], atol=1e-9)
    cells = cKDTree(np.array([[14.0, 10.0], [20.0, 10.0]]))
    assert vote(np.array([[14.2, 10.0], [13.9, 10.1], [19.8, 10.0]]), cells, 4.4) == (0, 2 / 3)


def test_map_command_without_models_then_with_them(tmp_path):
    # bees hide cells from the detector, and a cell the map expects but did not detect makes a C row
    manifest, cells, laying = write_hive(tmp_path / "hive", bees=2)
    out = tmp_path / "season.h5"
    assert main(["map", str(manifest), "-o", str(out), "--n-init", "2", "-q"]) == 0
    season = read_season(out)
    d, k = cKDTree(cells).query(season.xy)
    assert (d < 2.2).all() and np.unique(k).size == season.num_cells > 0.65 * len(cells)
    assert len(season.observations) == 0
    model = mean_classifier(tmp_path / "m.onnx")
    report = tmp_path / "report.json"
    assert main(["map", str(manifest), "-o", str(out), "--n-init", "2", "-q", "--open-brood-model", str(model),
                 "--capped-model", str(model), "--egg-model", str(model), "--report", str(report)]) == 0
    season = read_season(out)
    obs = season.observations
    counts = np.bincount(obs.sensor, minlength=3)
    assert counts[0] > 3 * season.num_cells and counts[1] > 0 and counts[2] == 1
    assert np.all(np.diff(obs.t) >= 0)
    _, k = cKDTree(cells).query(season.xy)
    e = obs.sensor == 2
    assert k[obs.cell[e]][0] == laying and obs.position_confidence[e][0] > 0.5
    assert json.loads(report.read_text())["unavailable"] == []
    assert main(["replay", str(out), "-o", str(tmp_path / "beliefs.h5"), "-q"]) == 0  # the engine reads it


def _edit_row(path, line, **changes):
    rows = list(csv.DictReader(open(path)))
    rows[line - 2].update(changes)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


@pytest.mark.parametrize("change,message", [
    ({"image": "nope.png"}, "tiles.csv:5: field 'image'"),
    ({"x_mm": ""}, "tiles.csv:5: field 'x_mm' is missing"),
    ({"y_mm": "500"}, "tiles.csv:5: position"),
    ({"time": "soon"}, "tiles.csv:5: field 'time'"),
])
def test_bad_manifest_rows_are_named_or_skipped_and_counted(tmp_path, capsys, change, message):
    manifest, _, _ = write_hive(tmp_path / "hive", scans=3, queen=False)
    _edit_row(manifest.parent / "tiles.csv", 5, **change)
    out = tmp_path / "s.h5"
    assert main(["map", str(manifest), "-o", str(out), "--n-init", "2", "-q"]) == 2
    assert message in capsys.readouterr().err and not out.exists()
    assert main(["map", str(manifest), "-o", str(out), "--n-init", "2", "-q", "--skip-bad"]) == 0
    printed = capsys.readouterr().out
    assert message in printed and "skipped 1 bad row" in printed and out.exists()


def test_unreadable_image_is_named(tmp_path, capsys):
    manifest, _, _ = write_hive(tmp_path / "hive", scans=3, queen=False)
    (manifest.parent / "scan01_tile04.png").write_bytes(b"not a png")
    assert main(["map", str(manifest), "-o", str(tmp_path / "s.h5"), "--n-init", "2", "-q"]) == 2
    err = capsys.readouterr().err
    assert "scan01_tile04.png is not readable" in err and "tiles.csv:" in err
