"""The season viewer's Python side: what it embeds and how (beefilter.view).  The page itself
is tested in a real browser in tests/test_view_browser.py."""
from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from view_pages import make_view_files

from beefilter.cli import main
from beefilter.season import read_beliefs
from beefilter.view import (decode_array, encode_array, group_by_cell, quantise_probs, quantise_times, read_truth,
                            region_cells, render_page, view_arrays, write_view)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return make_view_files(tmp_path_factory.mktemp("view"))


@pytest.fixture(scope="module")
def embedded(files):
    beliefs = read_beliefs(files.beliefs_path)
    return beliefs, *view_arrays(files.season, beliefs, read_truth(files.truth_path))


@given(arrays(np.float32, st.integers(1, 50), elements=st.floats(0, 1, width=32)))
def test_probabilities_are_quantised_within_half_a_step(p):
    q = quantise_probs(p)
    assert q.dtype == np.uint8
    assert np.all(np.abs(q / 255.0 - p) <= 0.5 / 255 + 1e-7)


@given(arrays(np.float64, st.integers(1, 50), elements=st.floats(0, 60)))
def test_times_are_quantised_within_half_a_step(t):
    q, dt = quantise_times(t, 0.0, 60.0)
    assert q.dtype == np.uint16
    assert np.all(np.abs(q * dt - t) <= 0.5 * dt + 1e-12)


@settings(max_examples=50)
@given(st.lists(st.integers(0, 9), max_size=60))
def test_grouping_by_cell_keeps_each_cells_rows_in_order(cells):
    cell = np.asarray(cells, np.int64)
    order, offsets = group_by_cell(cell, 10)
    assert offsets[0] == 0 and offsets[-1] == len(cells)
    for i in range(10):
        assert list(order[offsets[i]:offsets[i + 1]]) == [j for j, c in enumerate(cells) if c == i]


@pytest.mark.parametrize("dtype", ["uint8", "int8", "uint16", "int32", "float32"])
def test_arrays_decode_to_what_was_encoded(dtype):
    a = (np.arange(-20, 40) * 3).astype(dtype).reshape(6, 10)
    np.testing.assert_array_equal(decode_array(encode_array(a), dtype, a.shape), a)


def test_a_dtype_the_page_cannot_decode_is_refused():
    with pytest.raises(TypeError, match="float64"):
        encode_array(np.zeros(3))


def test_the_map_the_days_and_the_totals_are_embedded(files, embedded):
    beliefs, meta, a = embedded
    n, d = files.season.num_cells, beliefs.daily_t.shape[0]
    assert meta["cells"] == n and meta["days"] == d and meta["sides"] == [0, 1]
    np.testing.assert_allclose(a["xy"], files.season.xy, rtol=1e-6)
    np.testing.assert_array_equal(a["side"], files.season.side)
    assert a["filtered"].shape == a["smoothed"].shape == (d, n, 4)
    assert np.abs(a["filtered"] / 255.0 - beliefs.daily_class_prob).max() <= 0.5 / 255 + 1e-6
    assert np.abs(a["smoothed"] / 255.0 - beliefs.smoothed["daily_class_prob"]).max() <= 0.5 / 255 + 1e-6
    bits = np.unpackbits(a["observed"])[:d * n].reshape(d, n).astype(bool)
    np.testing.assert_array_equal(bits, beliefs.daily_observed)
    np.testing.assert_allclose(a["counts"], beliefs.counts, rtol=1e-6)
    np.testing.assert_allclose(a["smoothed_counts_std"], beliefs.smoothed["daily_counts_std"], rtol=1e-6)
    assert "cell_id" not in a  # every cell, in the season's order


def test_each_cells_observations_are_embedded_with_their_gate(files, embedded):
    beliefs, meta, a = embedded
    obs = files.season.observations
    off = a["obs_offsets"]
    np.testing.assert_array_equal(np.diff(off), np.bincount(obs.cell, minlength=files.season.num_cells))
    for i in (0, int(np.argmax(np.diff(off))), files.season.num_cells - 1):
        rows = np.flatnonzero(obs.cell == i)
        got = slice(off[i], off[i + 1])
        np.testing.assert_array_equal(a["obs_code"][got] & 3, obs.sensor[rows])
        np.testing.assert_array_equal((a["obs_code"][got] >> 2).astype(bool), beliefs.integrated[rows])
        t = meta["obs_t0"] + a["obs_t"][got] * meta["obs_dt"]
        assert np.all(np.abs(t - obs.t[rows]) <= 0.5 * meta["obs_dt"] + 1e-9)
        assert np.all(np.abs(a["obs_score"][got] / 255.0 - obs.score[rows]) <= 0.5 / 255 + 1e-6)


def test_the_viterbi_episodes_and_the_truth_are_grouped_by_cell(files, embedded):
    beliefs, meta, a = embedded
    tl, truth = beliefs.timeline, read_truth(files.truth_path)
    cell = int(np.bincount(truth.cell).argmax())
    np.testing.assert_allclose(a["layings"][a["laying_offsets"][cell]:a["laying_offsets"][cell + 1]],
                               truth.stages[truth.cell == cell], rtol=1e-6)
    assert a["episode_offsets"][-1] == len(tl["cell"])
    cell = int(np.asarray(tl["cell"])[0])
    got = a["episodes"][a["episode_offsets"][cell]:a["episode_offsets"][cell + 1], 0]
    np.testing.assert_allclose(got, np.asarray(tl["laying_t"])[np.asarray(tl["cell"]) == cell], rtol=1e-6)
    np.testing.assert_allclose(a["truth_counts"], truth.daily_counts, rtol=1e-6)


def test_a_region_keeps_its_cells_with_their_season_indices(files):
    beliefs = read_beliefs(files.beliefs_path)
    xy = files.season.xy
    region = (xy[:, 0].min(), xy[:, 1].min(), np.median(xy[:, 0]), np.median(xy[:, 1]))
    keep = region_cells(xy, region)
    assert 0 < keep.size < files.season.num_cells
    meta, a = view_arrays(files.season, beliefs, None, region)
    np.testing.assert_array_equal(a["cell_id"], keep)
    assert a["filtered"].shape[1] == keep.size and meta["cells_in_season"] == files.season.num_cells
    np.testing.assert_array_equal(np.diff(a["obs_offsets"]),
                                  np.bincount(files.season.observations.cell, minlength=xy.shape[0])[keep])
    with pytest.raises(ValueError, match="no cell"):
        view_arrays(files.season, beliefs, None, (1e6, 1e6, 2e6, 2e6))


def test_the_page_is_one_file_that_holds_every_array(embedded):
    _, meta, a = embedded
    page = render_page(meta, a, "a <title>")
    assert not re.search(r"(src|href)\s*=\s*[\"']?(https?:)?//", page)  # no network
    assert "{{" not in page.split('<script type="application/json"')[0]
    head = json.loads(re.search(r'<script type="application/json" id="meta">(.*?)</script>', page, re.S).group(1))
    assert set(head["arrays"]) == set(a)
    for name, spec in head["arrays"].items():
        text = re.search(rf'<script type="application/octet-stream" id="array-{name}">([^<]*)</script>', page).group(1)
        np.testing.assert_array_equal(decode_array(text, spec["dtype"], tuple(spec["shape"])), a[name])
    assert "<title>a &lt;title&gt;</title>" in page


def test_view_command_writes_the_page(files, tmp_path, capsys):
    out = tmp_path / "v.html"
    assert main(["view", str(files.beliefs_path), "--truth", str(files.truth_path), "-o", str(out)]) == 0
    assert "cells" in capsys.readouterr().out and out.stat().st_size > 0
    assert '"truth": "season.truth.h5"' in out.read_text()


def test_a_season_that_does_not_match_the_beliefs_is_named_and_nothing_is_written(files, tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(files.season_path, "r") as f, h5py.File(other, "w") as g:
        for k, v in f.attrs.items():
            g.attrs[k] = v
        g["cells/xy"] = f["cells/xy"][:10]
        g["cells/radius"] = f["cells/radius"][:10]
        for k in f["observations"]:
            g[f"observations/{k}"] = f[f"observations/{k}"][:0]
    out = tmp_path / "v.html"
    with pytest.raises(ValueError, match=f"{other}.* 10"):
        write_view(out, files.beliefs_path, other)
    assert not out.exists() and not list(tmp_path.glob(".v.html*"))


def test_a_truth_file_without_layings_is_named(files, tmp_path):
    bad = tmp_path / "t.h5"
    with h5py.File(bad, "w") as f:
        f.attrs["format"], f.attrs["version"] = "beefilter.truth", 1
        f["daily/t"] = np.arange(3.0)
        f["daily/counts"] = np.zeros((3, 4))
    with pytest.raises(ValueError, match=f"{bad}: /layings/cell"):
        read_truth(bad)
