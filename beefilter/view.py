"""A season viewer: one self-contained HTML page of a replay, to scrub through the comb day by
day and open any cell's history (``beefilter view``).

The page needs no network and no server: its script and style (``beefilter/viewer/``) are
inlined, and its data are typed arrays, each gzip-compressed and base64-encoded into a
``<script type="application/octet-stream">`` element that the page decodes with the
browser's own ``DecompressionStream``.  What is embedded, and how (``view_arrays``):

- the map: cell centres and radii (float32, mm) and comb sides (int8);
- per day, filtered and (where the replay smoothed) smoothed class probabilities, quantised to
  uint8 (``round(255 p)``, error at most 1/510), and which cells were observed (packed bits);
- the daily totals (Eq. 7) and their sd (Eq. 8, and with the rates where the file has them);
- each cell's observations grouped by cell (``offsets (N + 1,)``): time quantised to uint16
  over the season's span (``obs_t0 + q * obs_dt``), score to uint8, and one code byte
  ``sensor | integrated << 2``;
- the Viterbi brood episodes, where present, grouped by cell;
- with a truth file, the true daily totals and every laying's stage times, grouped by cell.

A 35 000-cell, 25-day season makes a page of about 10 MB (``benchmarks/view.py``).  Size grows
with cells x days and with observations; ``region`` keeps the cells whose centres lie in a
rectangle (the totals stay the whole comb's, as the beliefs file has them).
"""
from __future__ import annotations

import base64
import dataclasses
import gzip
import json
import re
from pathlib import Path

import h5py
import numpy as np

from .season import Beliefs, Season, _open_checked, _read

VIEWER_DIR = Path(__file__).with_name("viewer")
CLASS_NAMES = ("other", "egg", "larva", "capped brood")
CLASS_COLORS = ("#d62728", "#1f77b4", "#9467bd", "#2ca02c")  # report.CLASS_COLORS (Fig. 14)
SENSOR_NAMES = ("B", "C", "E")
_DTYPES = {"uint8", "int8", "uint16", "int32", "float32"}


@dataclasses.dataclass(frozen=True)
class Truth:
    """What the viewer shows of a simulator truth file (docs/formats.md).

    Attributes:
        daily_t: ``(T,)`` days of the true totals; daily_counts: ``(T, 4)``.
        cell: ``(L,)`` each laying's cell; stages: ``(L, 4)`` its ``t_lay``, ``t_larva``,
            ``t_capped`` and ``t_end`` (a stage not reached starts at or after ``t_end``).
    """

    daily_t: np.ndarray
    daily_counts: np.ndarray
    cell: np.ndarray
    stages: np.ndarray


def read_truth(path: str | Path) -> Truth:
    """Read the parts of a truth file the viewer shows; errors name the file and dataset."""
    path = Path(path)
    with _open_checked(path, "beefilter.truth", "truth") as f:
        t = _read(f, "daily/t", np.float64)
        counts = _read(f, "daily/counts", np.float64, (4,), t.shape[0])
        ds = f.get("layings/cell")
        if ds is None or not isinstance(ds, h5py.Dataset) or ds.ndim != 1 or ds.dtype.kind not in "iu":
            raise ValueError(f"{path}: /layings/cell: expected a 1-d integer dataset")
        cell = ds[()]
        stages = np.stack([_read(f, f"layings/{k}", np.float64, (), cell.shape[0])
                           for k in ("t_lay", "t_larva", "t_capped", "t_end")], axis=1)
    return Truth(t, counts, np.asarray(cell, np.int64), stages)


def quantise_probs(p: np.ndarray) -> np.ndarray:
    """``uint8`` ``round(255 p)`` of probabilities ``p`` (any shape), clipped to [0, 1]."""
    return np.rint(np.clip(np.asarray(p, np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def quantise_times(t: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, float]:
    """``uint16`` times ``t`` in ``[t0, t1]`` and the step ``dt``: ``t ~ t0 + q * dt``."""
    dt = max(float(t1) - float(t0), 1e-9) / 65535.0
    q = np.rint((np.asarray(t, np.float64) - t0) / dt)
    return np.clip(q, 0, 65535).astype(np.uint16), dt


def group_by_cell(cell: np.ndarray, num_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows grouped by cell, in their order within a cell: ``order (M,)`` and
    ``offsets (num_cells + 1,)`` int32 (cell ``i``'s rows are ``order[offsets[i]:offsets[i + 1]]``)."""
    cell = np.asarray(cell, np.int64)
    order = np.argsort(cell, kind="stable")
    offsets = np.zeros(num_cells + 1, np.int64)
    np.cumsum(np.bincount(cell, minlength=num_cells)[:num_cells], out=offsets[1:])
    return order, offsets.astype(np.int32)


def region_cells(xy: np.ndarray, region: tuple[float, float, float, float] | None) -> np.ndarray:
    """Indices of the cells whose centres lie in ``(x0, y0, x1, y1)`` mm (all where None)."""
    if region is None:
        return np.arange(xy.shape[0])
    x0, y0, x1, y1 = region
    inside = (xy[:, 0] >= min(x0, x1)) & (xy[:, 0] <= max(x0, x1)) & (xy[:, 1] >= min(y0, y1)) & (xy[:, 1] <= max(y0, y1))
    return np.flatnonzero(inside)


def view_arrays(season: Season, beliefs: Beliefs, truth: Truth | None = None,
                region: tuple[float, float, float, float] | None = None) -> tuple[dict, dict[str, np.ndarray]]:
    """The page's metadata and its arrays (module docstring), for the cells of ``region``.

    Returns:
        ``(meta, arrays)``: JSON-able metadata and named arrays of the dtypes in ``_DTYPES``.
    """
    n_all = season.num_cells
    keep = region_cells(season.xy, region)
    if keep.size == 0:
        raise ValueError(f"region {region}: no cell centre lies in it")
    local = np.full(n_all, -1, np.int64)
    local[keep] = np.arange(keep.size)
    n, d = keep.size, beliefs.daily_t.shape[0]
    obs = season.observations
    arrays: dict[str, np.ndarray] = {
        "xy": season.xy[keep].astype(np.float32), "radius": season.radius[keep].astype(np.float32),
        "side": (np.zeros(n, np.int8) if season.side is None else season.side[keep].astype(np.int8)),
        "filtered": quantise_probs(beliefs.daily_class_prob[:, keep]),
        "observed": np.packbits(beliefs.daily_observed[:, keep].ravel()),
        "counts": beliefs.counts.astype(np.float32), "counts_std": beliefs.counts_std.astype(np.float32)}
    if keep.size < n_all:
        arrays["cell_id"] = keep.astype(np.int32)
    if beliefs.counts_std_rates is not None:
        arrays["counts_std_rates"] = beliefs.counts_std_rates.astype(np.float32)
    sm = beliefs.smoothed
    if sm is not None:
        arrays["smoothed"] = quantise_probs(sm["daily_class_prob"][:, keep])
        arrays["smoothed_counts"] = sm["daily_counts"].astype(np.float32)
        arrays["smoothed_counts_std"] = sm["daily_counts_std"].astype(np.float32)
        if "daily_counts_std_rates" in sm:
            arrays["smoothed_counts_std_rates"] = sm["daily_counts_std_rates"].astype(np.float32)

    rows = np.flatnonzero(local[obs.cell] >= 0)
    order, offsets = group_by_cell(local[obs.cell[rows]], n)
    rows = rows[order]
    t0 = float(obs.t[0]) if len(obs) else 0.0
    t1 = float(obs.t[-1]) if len(obs) else 1.0
    q, dt = quantise_times(obs.t[rows], t0, t1)
    integrated = np.ones(len(obs), bool) if beliefs.integrated is None else beliefs.integrated
    arrays.update(obs_offsets=offsets, obs_t=q, obs_score=quantise_probs(obs.score[rows]),
                  obs_code=(obs.sensor[rows] | (integrated[rows].astype(np.uint8) << 2)).astype(np.uint8))

    tl = beliefs.timeline
    if tl is not None and len(tl.get("cell", ())):
        sel = np.flatnonzero(local[np.asarray(tl["cell"], np.int64)] >= 0)
        order, offsets = group_by_cell(local[np.asarray(tl["cell"], np.int64)[sel]], n)
        sel = sel[order]
        arrays["episode_offsets"] = offsets
        arrays["episodes"] = np.stack([np.asarray(tl[k], np.float64)[sel] for k in ("laying_t", "capping_t", "end_t")],
                                      axis=1).astype(np.float32)
        arrays["episode_drone"] = np.asarray(tl["drone"], np.uint8)[sel]
    if truth is not None:
        if truth.cell.size and (truth.cell.min() < 0 or truth.cell.max() >= n_all):
            raise ValueError(f"truth: layings/cell outside [0, {n_all}) of the season's cells")
        sel = np.flatnonzero(local[truth.cell] >= 0)
        order, offsets = group_by_cell(local[truth.cell[sel]], n)
        sel = sel[order]
        arrays.update(truth_t=truth.daily_t.astype(np.float32), truth_counts=truth.daily_counts.astype(np.float32),
                      laying_offsets=offsets, layings=truth.stages[sel].astype(np.float32))
    meta = {"cells": int(n), "cells_in_season": int(n_all), "days": int(d),
            "daily_t": [float(x) for x in beliefs.daily_t], "obs_t0": t0, "obs_dt": dt,
            "season_start": t0, "season_end": max(t1, float(beliefs.daily_t[-1]) if d else t1),
            "filter": beliefs.filter, "classes": list(CLASS_NAMES), "colors": list(CLASS_COLORS),
            "sensors": list(SENSOR_NAMES), "sides": sorted(int(s) for s in np.unique(arrays["side"])),
            "region": None if region is None else [float(v) for v in region],
            "rate_bands": beliefs.counts_std_rates is not None, "misfit_band": beliefs.misfit is not None}
    return meta, arrays


def encode_array(a: np.ndarray) -> str:
    """base64 of the gzip of ``a``'s little-endian bytes (what the page decodes)."""
    a = np.ascontiguousarray(a)
    if a.dtype.name not in _DTYPES:
        raise TypeError(f"dtype {a.dtype} is not one the page decodes ({sorted(_DTYPES)})")
    return base64.b64encode(gzip.compress(a.astype(a.dtype.newbyteorder("<")).tobytes(), 6, mtime=0)).decode("ascii")


def decode_array(text: str, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    """The inverse of ``encode_array`` (the page's decoder, in numpy, for tests)."""
    return np.frombuffer(gzip.decompress(base64.b64decode(text)), np.dtype(dtype).newbyteorder("<")).reshape(shape)


def render_page(meta: dict, arrays: dict[str, np.ndarray], title: str = "beefilter season view") -> str:
    """The self-contained HTML page of ``view_arrays``'s output."""
    specs = {k: {"dtype": a.dtype.name, "shape": list(a.shape)} for k, a in arrays.items()}
    blobs = "\n".join(f'<script type="application/octet-stream" id="array-{k}">{encode_array(a)}</script>'
                      for k, a in arrays.items())
    head = json.dumps({**meta, "arrays": specs}).replace("</", "<\\/")
    page = (VIEWER_DIR / "page.html").read_text()
    values = {"title": _escape(title), "style": (VIEWER_DIR / "view.css").read_text(), "meta": head,
              "arrays": blobs, "script": (VIEWER_DIR / "view.js").read_text()}
    # one pass over the template: nothing inserted is searched for slots again
    return re.sub(r"\{\{(\w+)\}\}", lambda m: values[m.group(1)], page)


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def write_view(out: Path, beliefs_path: Path, season_path: Path | None = None, truth_path: Path | None = None,
               region: tuple[float, float, float, float] | None = None) -> dict:
    """Write the page of a beliefs file to ``out`` atomically; returns ``{"bytes", "cells", "days"}``.

    The season defaults to the one the beliefs file records.  Raises ``ValueError`` naming the
    file when the season and the beliefs disagree in cells or observations.
    """
    from .params import atomic_write_text
    from .season import read_beliefs_with_season

    beliefs, season, season_path = read_beliefs_with_season(beliefs_path, season_path)
    truth = read_truth(truth_path) if truth_path is not None else None
    meta, arrays = view_arrays(season, beliefs, truth, region)
    meta["source"] = {"beliefs": Path(beliefs_path).name, "season": Path(season_path).name,
                      "truth": None if truth_path is None else Path(truth_path).name}
    page = render_page(meta, arrays, f"beefilter · {Path(beliefs_path).name}")
    atomic_write_text(Path(out), page)
    return {"bytes": len(page.encode()), "cells": meta["cells"], "days": meta["days"]}


# Chromium's flags for a headless run on a closed network (no sandbox as root; without the
# background-networking flags it keeps trying to reach Google's hosts)
CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage")


def headless_chromium(window: str = "1300,1000", chromium: str = "/usr/bin/chromium",
                      driver: str = "/usr/bin/chromedriver", browser_log: bool = False):
    """A Selenium WebDriver on Debian's headless Chromium (the tests, ``benchmarks/view.py`` and
    ``docs/screenshot_view.py`` open pages with it).  Needs the test extra's ``selenium`` and
    Debian's ``chromium`` and ``chromium-driver``; ``browser_log`` keeps the console's messages
    for ``driver.get_log("browser")``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in CHROMIUM_FLAGS + (f"--window-size={window}",):
        opts.add_argument(flag)
    if browser_log:
        opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=opts, service=Service(driver))

