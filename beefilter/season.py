"""Season files and beliefs files (HDF5), as specified in docs/formats.md.

A *season file* holds the map's cells and the observation stream (and optionally
annotations); a *beliefs file* holds what a replay computed from it.  Reading validates
everything (dataset present, shape, dtype, sorted times, indices in range, scores in
[0, 1], known sensor codes) and names the file, the dataset and the first bad row; a dataset
at another width of its kind is converted (``_KINDS``).
Writing goes to a temporary file in the target folder and is renamed into place, so an
interrupted run never leaves a half-written file.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from .observations import Observations
from .params import atomic_path
from .untracked import UNTRACKED_GAP_DAYS

SEASON_FORMAT = "beefilter.season"
BELIEFS_FORMAT = "beefilter.beliefs"
VERSION = 1
ANNOTATION_LABELS = ("other", "egg", "larva", "capped_brood", "any_open_brood")


@dataclasses.dataclass(frozen=True)
class Annotations:
    """Expert labels of observations: ``t`` (A,) float64, ``cell`` (A,) int64, ``label`` (A,) uint8."""

    t: np.ndarray
    cell: np.ndarray
    label: np.ndarray


@dataclasses.dataclass(frozen=True)
class Season:
    """One comb side's map and observation stream.

    Attributes:
        xy: ``(N, 2)`` float64 cell centres in mm (hive frame).
        radius: ``(N,)`` float64 cell radii in mm.
        observations: the time-sorted stream.
        side: ``(N,)`` int8 comb side of each cell, or None.
        t0: ISO-8601 start of the season (time 0), or None.
        annotations: optional expert labels.
    """

    xy: np.ndarray
    radius: np.ndarray
    observations: Observations
    side: np.ndarray | None = None
    t0: str | None = None
    annotations: Annotations | None = None

    @property
    def num_cells(self) -> int:
        return int(self.xy.shape[0])


@contextlib.contextmanager
def atomic_h5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """An HDF5 file opened for writing at a temporary name, renamed to ``path`` on success."""
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        yield f


def write_season(path: str | os.PathLike, season: Season) -> None:
    """Write ``season`` to ``path`` (atomically)."""
    obs = season.observations
    with atomic_h5(path) as f:
        f.attrs.update(format=SEASON_FORMAT, version=VERSION, time_unit="day")
        if season.t0 is not None:
            f.attrs["t0"] = season.t0
        f["cells/xy"] = np.asarray(season.xy, np.float64)
        f["cells/radius"] = np.asarray(season.radius, np.float64)
        if season.side is not None:
            f["cells/side"] = np.asarray(season.side, np.int8)
        f["observations/t"] = np.asarray(obs.t, np.float64)
        f["observations/cell"] = np.asarray(obs.cell, np.int64)
        f["observations/sensor"] = np.asarray(obs.sensor, np.uint8)
        f["observations/score"] = np.asarray(obs.score, np.float32)
        f["observations/position_confidence"] = np.asarray(obs.position_confidence, np.float32)
        if season.annotations is not None:
            a = season.annotations
            f["annotations/t"] = np.asarray(a.t, np.float64)
            f["annotations/cell"] = np.asarray(a.cell, np.int64)
            f["annotations/label"] = np.asarray(a.label, np.uint8)


def _read(f: h5py.File, name: str, dtype, shape_tail: tuple = (), length: int | None = None) -> np.ndarray:
    where = f"{f.filename}: /{name}"
    if name not in f:
        raise ValueError(f"{where}: dataset is missing")
    ds = f[name]
    if not isinstance(ds, h5py.Dataset):
        raise ValueError(f"{where}: is a group, expected a dataset")
    want = np.dtype(dtype)
    kind = _KINDS.get(want.kind)
    if ds.dtype != want and (kind is None or _KINDS.get(ds.dtype.kind) != kind):
        raise ValueError(f"{where}: dtype {ds.dtype}, expected {want} (or any {kind} type)")
    if ds.ndim != 1 + len(shape_tail) or tuple(ds.shape[1:]) != shape_tail:
        shape = ("N",) + shape_tail if length is None else (length,) + shape_tail
        raise ValueError(f"{where}: shape {ds.shape}, expected {shape}")
    if length is not None and ds.shape[0] != length:
        raise ValueError(f"{where}: {ds.shape[0]} rows, expected {length}")
    data = ds[()]
    if data.dtype == want:
        return data
    if kind == "integer":  # another width or signedness: every value must fit, or it would wrap
        info = np.iinfo(want)
        bad = (data < info.min) | (data > info.max)
        if bad.any():
            row = int(np.argmax(bad.reshape(len(data), -1).any(axis=1)))
            raise ValueError(f"{where}: row {row}: value {data[row]} does not fit {want}")
    return data.astype(want)


# A dataset may be written at another width of its kind (a float64 score, an int32 cell index,
# an int64 sensor code): numpy's and other tools' defaults; converted on reading.
_KINDS = {"f": "floating-point", "i": "integer", "u": "integer", "b": "boolean"}


def _open_checked(path: Path, fmt: str, what: str) -> h5py.File:
    """Open ``path`` for reading and check its format attributes (clear errors otherwise)."""
    if not path.exists():
        raise ValueError(f"{path}: {what} file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path}: not a readable HDF5 file ({e})") from None
    try:
        _check_attrs(f, fmt)
    except ValueError:
        f.close()
        raise
    return f


def _check_attrs(f: h5py.File, fmt: str) -> None:
    got = f.attrs.get("format")
    got = got.decode() if isinstance(got, bytes) else got
    if got != fmt:
        raise ValueError(f"{f.filename}: attribute 'format' is {got!r}, expected {fmt!r}")
    if int(f.attrs.get("version", -1)) != VERSION:
        raise ValueError(f"{f.filename}: version {f.attrs.get('version')!r} not supported (expected {VERSION})")


def read_season(path: str | os.PathLike) -> Season:
    """Read and validate a season file.

    Raises:
        ValueError: naming the file, the dataset and the first bad row.
    """
    path = Path(path)
    with _open_checked(path, SEASON_FORMAT, "season") as f:
        unit = f.attrs.get("time_unit", "day")
        if (unit.decode() if isinstance(unit, bytes) else unit) != "day":
            raise ValueError(f"{path}: time_unit {unit!r} not supported (expected 'day')")
        xy = _read(f, "cells/xy", np.float64, (2,))
        n = xy.shape[0]
        radius = _read(f, "cells/radius", np.float64, (), n)
        side = _read(f, "cells/side", np.int8, (), n) if "cells/side" in f else None
        t = _read(f, "observations/t", np.float64)
        m = t.shape[0]
        obs = Observations(
            t=t,
            cell=_read(f, "observations/cell", np.int64, (), m),
            sensor=_read(f, "observations/sensor", np.uint8, (), m),
            score=_read(f, "observations/score", np.float32, (), m),
            position_confidence=_read(f, "observations/position_confidence", np.float32, (), m),
        )
        obs.validate(n, source=f"{path}: /observations")
        ann = None
        if "annotations" in f:
            at = _read(f, "annotations/t", np.float64)
            ann = Annotations(at, _read(f, "annotations/cell", np.int64, (), at.shape[0]),
                              _read(f, "annotations/label", np.uint8, (), at.shape[0]))
            src = f"{path}: /annotations"
            _bad_row(src, "cell", (ann.cell < 0) | (ann.cell >= n), f"cell index out of range [0, {n})")
            _bad_row(src, "label", ann.label >= len(ANNOTATION_LABELS), "unknown label (expected 0-4)")
            _bad_row(src, "t", ~np.isfinite(ann.t), "time is not finite")
        t0 = f.attrs.get("t0")
        t0 = t0.decode() if isinstance(t0, bytes) else t0
    return Season(xy, radius, obs, side, t0, ann)


def _bad_row(source: str, name: str, bad: np.ndarray, what: str) -> None:
    if bad.any():
        raise ValueError(f"{source}/{name}: row {int(np.argmax(bad))}: {what}")


# Compression of a beliefs file's class probabilities (``write_beliefs``).  Float32 beliefs
# compress little: on a simulated 34 744-cell season, /daily/class_prob (25, 34 744, 4) took
# 14 MB and 0.02 s uncompressed, 12 MB and 0.53 s with gzip-1, 11 MB and 0.50 s with gzip-1 and
# the shuffle filter, 13 MB and 0.28 s with lzf; on 400 000 cells of a random stream 160 MB in
# 0.3 s against 143 MB in 6.8 s with gzip-1 (one h5py write each, 2-core x86_64, 2026-12-17).
# So none by default; per-day chunks when compressed, so that one day's map reads alone.
COMPRESSIONS = {"none": {}, "gzip": {"compression": "gzip", "compression_opts": 1, "shuffle": True},
                "lzf": {"compression": "lzf"}}


def _write_large(f: h5py.File, name: str, data: np.ndarray, compression: str) -> None:
    """``data`` (float32 class probabilities, ``(D, N, 4)`` or ``(M, 4)``) as ``name``."""
    options = dict(COMPRESSIONS[compression])
    if options and data.size:
        options["chunks"] = (1, min(data.shape[1], 65536), data.shape[2]) if data.ndim == 3 else \
            (min(data.shape[0], 262144), data.shape[1])
    f.create_dataset(name, data=data, **options)


def write_beliefs(path: str | os.PathLike, result, counts: np.ndarray, counts_std: np.ndarray,
                  params: dict, season_path: str | None = None, smoothed: dict | None = None,
                  timeline: dict | None = None, filter: str = "paper",
                  counts_std_rates: np.ndarray | None = None, first_belief: str = "model",
                  compression: str = "none", fit: dict | None = None,
                  down_time_gap: float = UNTRACKED_GAP_DAYS, counts_std_eq8: np.ndarray | None = None,
                  misfit: dict | None = None) -> None:
    """Write a replay's outputs (a ``ReplayResult`` and its daily totals) atomically.

    ``smoothed`` (optional) maps ``class_prob``, ``daily_class_prob``, ``daily_counts`` and
    ``daily_counts_std`` to arrays for the ``/smoothed`` group; ``timeline`` the columns of
    the Viterbi brood table for ``/timeline``; ``filter`` which filter made the beliefs
    (``replay(filter=...)``); ``counts_std_rates`` the totals' sd with the rates' uncertainty
    (``bands.rate_bands``; ``smoothed`` may hold ``daily_counts_std_rates`` too);
    ``first_belief`` a newly mapped cell's belief (``premap.FIRST_BELIEFS``); ``compression``
    that of the class probabilities, a name of ``COMPRESSIONS``; ``fit`` what a fit of the
    parameters to the season itself reported (``replay --fit``), kept as the ``fit`` attribute;
    ``down_time_gap`` the gap that read the season's robot down-times (``beefilter.untracked``);
    ``counts_std_eq8`` Eq. 8's sd alone where ``counts_std`` holds the model's misfit too, with
    ``misfit`` the shares that made it (``misfit.MisfitShares.to_dict``; ``smoothed`` may hold
    ``daily_counts_std_eq8``), kept as the ``misfit`` attribute.
    """
    # np.asarray, not astype: what is already at the file's dtype is written without a copy (at
    # 7.5 million rows the (M, 4) class probabilities alone are 120 MB of fresh pages to fill)
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r}: expected one of {tuple(COMPRESSIONS)}")
    with atomic_h5(path) as f:
        f.attrs.update(format=BELIEFS_FORMAT, version=VERSION, time_unit="day",
                       parameters=json.dumps(params, sort_keys=True), filter=filter, first_belief=first_belief,
                       down_time_gap=float(down_time_gap))
        if season_path is not None:
            f.attrs["season"] = str(season_path)
        if fit is not None:
            f.attrs["fit"] = json.dumps(fit, sort_keys=True)
        if misfit is not None:
            f.attrs["misfit"] = json.dumps(misfit, sort_keys=True)
        _write_large(f, "posterior/class_prob", np.asarray(result.posterior_class_prob, np.float32), compression)
        f["posterior/integrated"] = np.asarray(result.integrated, bool)
        f["posterior/log_normalizer"] = np.asarray(result.log_normalizer, np.float32)
        f["daily/t"] = np.asarray(result.daily_t, np.float64)
        _write_large(f, "daily/class_prob", np.asarray(result.daily_class_prob, np.float32), compression)
        f["daily/observed"] = np.asarray(result.daily_observed, bool)
        f["daily/counts"] = np.asarray(counts, np.float64)
        f["daily/counts_std"] = np.asarray(counts_std, np.float64)
        f["daily/counts_std_eq8"] = np.asarray(counts_std if counts_std_eq8 is None else counts_std_eq8, np.float64)
        if counts_std_rates is not None:
            f["daily/counts_std_rates"] = np.asarray(counts_std_rates, np.float64)
        f["final/state"] = np.asarray(result.final_state, np.float32)
        f["final/clock"] = np.asarray(result.final_clock, np.float64)
        for name, value in (smoothed or {}).items():
            if name.endswith("class_prob"):
                _write_large(f, f"smoothed/{name}", np.asarray(value, np.float32), compression)
            else:
                f[f"smoothed/{name}"] = value
        for name, value in (timeline or {}).items():
            f[f"timeline/{name}"] = value


@dataclasses.dataclass(frozen=True)
class Beliefs:
    """A beliefs file in memory (see ``write_beliefs``)."""

    posterior_class_prob: np.ndarray
    daily_t: np.ndarray
    daily_class_prob: np.ndarray
    daily_observed: np.ndarray
    counts: np.ndarray
    counts_std: np.ndarray
    final_state: np.ndarray
    final_clock: np.ndarray
    parameters: dict
    season: str | None
    smoothed: dict | None = None  # the /smoothed group, where the replay smoothed
    timeline: dict | None = None  # the /timeline group (Viterbi brood episodes)
    counts_std_rates: np.ndarray | None = None  # (D, 4) with the rates' uncertainty (--rate-bands)
    integrated: np.ndarray | None = None  # (M,) whether each observation passed its gate
    filter: str = "paper"  # the brood model's name (files without the attribute: the paper's)
    down_time_gap: float = UNTRACKED_GAP_DAYS  # what read the robot's down-times (files without it: the default)
    counts_std_eq8: np.ndarray | None = None  # (D, 4) Eq. 8's sd alone (files without it: counts_std is)
    misfit: dict | None = None  # the misfit shares in counts_std (beefilter.misfit); None: Eq. 8's alone
    fit: dict | None = None  # what the fit of the parameters to the season reported (fit.fit_summary); None: no fit


def read_beliefs(path: str | os.PathLike) -> Beliefs:
    """Read and validate a beliefs file written by ``beefilter replay``."""
    path = Path(path)
    with _open_checked(path, BELIEFS_FORMAT, "beliefs") as f:
        post = _read(f, "posterior/class_prob", np.float32, (4,))
        dt = _read(f, "daily/t", np.float64)
        d = dt.shape[0]
        state = _read(f, "final/state", np.float32, (43,))
        n = state.shape[0]
        daily = _read(f, "daily/class_prob", np.float32, (n, 4), d)
        seen = _read(f, "daily/observed", np.bool_, (n,), d)
        counts = _read(f, "daily/counts", np.float64, (4,), d)
        std = _read(f, "daily/counts_std", np.float64, (4,), d)
        clock = _read(f, "final/clock", np.float64, (), n)
        params = json.loads(f.attrs.get("parameters", "{}"))
        season = f.attrs.get("season")
        smoothed = timeline = None
        if "smoothed" in f:
            smoothed = {
                "class_prob": _read(f, "smoothed/class_prob", np.float32, (4,), post.shape[0]),
                "daily_class_prob": _read(f, "smoothed/daily_class_prob", np.float32, (n, 4), d),
                "daily_counts": _read(f, "smoothed/daily_counts", np.float64, (4,), d),
                "daily_counts_std": _read(f, "smoothed/daily_counts_std", np.float64, (4,), d)}
            if "smoothed/daily_counts_std_eq8" in f:
                smoothed["daily_counts_std_eq8"] = _read(f, "smoothed/daily_counts_std_eq8", np.float64, (4,), d)
            if "smoothed/daily_counts_std_rates" in f:
                smoothed["daily_counts_std_rates"] = _read(f, "smoothed/daily_counts_std_rates", np.float64, (4,), d)
        rates = _read(f, "daily/counts_std_rates", np.float64, (4,), d) if "daily/counts_std_rates" in f else None
        if "timeline" in f:
            timeline = {k: f[f"timeline/{k}"][()] for k in f["timeline"]}
        integrated = _read(f, "posterior/integrated", np.bool_, (), post.shape[0])
        model = f.attrs.get("filter", "paper")
        model = model.decode() if isinstance(model, bytes) else str(model)
        gap = float(f.attrs.get("down_time_gap", UNTRACKED_GAP_DAYS))
        eq8 = _read(f, "daily/counts_std_eq8", np.float64, (4,), d) if "daily/counts_std_eq8" in f else std
        misfit = json.loads(f.attrs["misfit"]) if "misfit" in f.attrs else None
        fit = json.loads(f.attrs["fit"]) if "fit" in f.attrs else None
    return Beliefs(post, dt, daily, seen, counts, std, state, clock, params, season, smoothed, timeline, rates,
                   integrated, model, gap, eq8, misfit, fit)


def read_beliefs_with_season(beliefs_path: str | os.PathLike, season_path: str | os.PathLike | None = None
                             ) -> tuple[Beliefs, Season, Path]:
    """A beliefs file and the season it was replayed from (``season_path``, else the one the
    beliefs file records), checked to match in cells and observations.

    Returns:
        ``(beliefs, season, season_path)``.

    Raises:
        ValueError: naming the files, when none is recorded or they do not match.
    """
    beliefs = read_beliefs(beliefs_path)
    season_path = Path(season_path) if season_path else (Path(beliefs.season) if beliefs.season else None)
    if season_path is None:
        raise ValueError(f"{beliefs_path}: no season recorded; pass --season")
    season = read_season(season_path)
    if season.num_cells != beliefs.final_state.shape[0]:
        raise ValueError(f"{beliefs_path}: /final/state has {beliefs.final_state.shape[0]} cells but "
                         f"{season_path} has {season.num_cells}")
    if len(season.observations) != beliefs.posterior_class_prob.shape[0]:
        raise ValueError(f"{beliefs_path}: /posterior/class_prob has {beliefs.posterior_class_prob.shape[0]} rows but "
                         f"{season_path} has {len(season.observations)} observations")
    return beliefs, season, season_path
