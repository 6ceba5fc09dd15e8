"""The model's own misfit in the bands of the daily totals.

Eq. 8's sd, ``sqrt(sum p (1 - p))``, is the spread of the totals if the model were right.  Across
the simulated worlds (``beefilter.worlds``) the totals are off by more than that on most days:
the model's fixed stage lengths, its one laying rate for every empty nest cell all season, its
sensors' rates against a world's own.  That error is a bias of the model, not noise of the cells,
and no season says how large it is.  This module adds it as a discrepancy term (Kennedy and
O'Hagan 2001), an sd proportional to the total:

    sd = sqrt(Eq. 8² + (share · total)²),

one ``share`` per way of replaying (filter, default or fitted parameters), pass (filtered or
smoothed), class and part of the season: the first ``EARLY_DAYS`` after the season's first row,
while the brood in the comb was laid before the robot began and the filter knows its stage only
from its first belief, and the rest.  ``experiments.misfit`` calibrates each share as the smallest
that puts the truth inside ±2 sd on at least ``COVERAGE`` of the days of that part in every season
of every world of the family (``calibrate_share``; each season on its own, since the bands are
to hold for each season a user replays, not for a world's seasons pooled) and stores them in
``misfit.json`` beside this module, with the command, date and machine that made them.  Its leave-one-world-out table (experiments/README.md) measures the
coverage a season of a world outside the calibration gets.  A hive further from the family than
its worlds are from each other may need more: the shares are the family's, not the hive's.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

COVERAGE = 0.9  # the share of days the truth should lie inside ±2 sd
EARLY_DAYS = 8.3  # laying to capping, §5.7.1: until then some brood counted was laid before the first scan
MISFIT_PATH = Path(__file__).resolve().parent / "misfit.json"
# way name: (filter, fitted to the season); "generative, fitted" is what replay --fit and
# replay --params of a fit's file run (each newly mapped cell from premap, their default)
WAYS: dict[str, tuple[str, bool]] = {"generative": ("generative", False),
                                     "generative, fitted": ("generative", True),
                                     "paper": ("paper", False),
                                     "long_run": ("long_run", False)}
PASSES = ("filtered", "smoothed")
BANDS = ("misfit", "eq8")  # replay --band: Eq. 8's sd with the misfit, or alone


@dataclasses.dataclass(frozen=True)
class MisfitShares:
    """The misfit sd of each class's total as a share of it, for one way of replaying.

    filtered, smoothed: ``(2, 4)`` shares of other, egg, larva, capped brood in the season's first
    ``EARLY_DAYS`` (row 0) and after (row 1)."""

    way: str
    filtered: tuple[tuple[float, ...], tuple[float, ...]]
    smoothed: tuple[tuple[float, ...], tuple[float, ...]]
    source: str  # the command, date and machine that calibrated them

    def of(self, pass_name: str) -> np.ndarray:
        """``(2, 4)`` the shares of ``"filtered"`` or ``"smoothed"``."""
        if pass_name not in PASSES:
            raise ValueError(f"pass {pass_name!r}: expected one of {PASSES}")
        return np.asarray(getattr(self, pass_name), dtype=np.float64)

    def daily(self, pass_name: str, daily_t: np.ndarray, start: float) -> np.ndarray:
        """``(D, 4)`` each day's shares of ``pass_name``: the early row before ``start +
        EARLY_DAYS`` (``start`` the season's first row), the late one after."""
        return shares_by_day(self.of(pass_name), np.asarray(daily_t, dtype=np.float64) - start)

    def to_dict(self) -> dict:
        return {"way": self.way, "filtered": [list(r) for r in self.filtered],
                "smoothed": [list(r) for r in self.smoothed], "early_days": EARLY_DAYS, "source": self.source}


def shares_by_day(shares: np.ndarray, since: np.ndarray) -> np.ndarray:
    """``(D, 4)``: row 0 of ``(2, 4)`` ``shares`` on the days whose time since the season's first
    row, ``since`` ``(D,)``, is below ``EARLY_DAYS``, row 1 on the others."""
    shares = np.asarray(shares, dtype=np.float64)
    return np.where(np.asarray(since, dtype=np.float64)[:, None] < EARLY_DAYS, shares[0], shares[1])


def way_of(filter: str, fitted: bool) -> str | None:
    """The name in ``WAYS`` of replaying with ``filter`` at default (``fitted`` False) or fitted
    parameters; None where no way was calibrated (a fit of a filter other than the generative)."""
    for name, (f, is_fitted) in WAYS.items():
        if f == filter and is_fitted == fitted:
            return name
    return None


def load_shares(way: str | None, path: str | Path | None = None) -> MisfitShares | None:
    """The calibrated shares of ``way`` from the misfit file (default ``MISFIT_PATH``), or None
    where it holds none.

    Raises:
        ValueError: naming the file, for a file that is not a misfit file or a way whose shares
            are not 2 rows (early, late) of 4 finite non-negative numbers per pass.
    """
    path = Path(MISFIT_PATH if path is None else path)
    if way is None or not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a JSON misfit file ({e})") from None
    ways = doc.get("ways") if isinstance(doc, dict) else None
    if not isinstance(ways, dict):
        raise ValueError(f"{path}: no 'ways' object (written by python -m experiments.misfit --write)")
    if way not in ways:
        return None
    entry = ways[way]
    if not isinstance(entry, dict):
        raise ValueError(f"{path}: ways/{way} must map each pass to its shares, got {entry!r}")
    shares = {}
    for p in PASSES:
        try:
            value = np.asarray(entry.get(p, []), dtype=np.float64)
        except (TypeError, ValueError):  # ragged or not numbers
            value = np.zeros(0)
        if value.shape != (2, 4) or not np.isfinite(value).all() or (value < 0).any():
            raise ValueError(f"{path}: ways/{way}/{p} must be 2 rows (early, late) of 4 finite non-negative "
                             f"shares, got {entry.get(p)!r}")
        shares[p] = tuple(tuple(float(x) for x in row) for row in value)
    return MisfitShares(way, shares["filtered"], shares["smoothed"], str(doc.get("source", path)))


def misfit_sd(own_sd: np.ndarray, totals: np.ndarray, share: np.ndarray) -> np.ndarray:
    """``(D, 4)`` sd of the totals with the misfit: ``sqrt(own_sd² + (share · totals)²)``.

    own_sd, totals: ``(D, 4)`` Eq. 8's sd and the expected totals; share: ``(4,)`` or each day's
    ``(D, 4)`` (``MisfitShares.daily``).  A total
    below one cell counts as one, so an empty class keeps a band of ``share`` cells."""
    scale = np.maximum(np.asarray(totals, dtype=np.float64), 1.0)
    return np.hypot(np.asarray(own_sd, dtype=np.float64), np.asarray(share, dtype=np.float64) * scale)


def reported_sd(shares: MisfitShares | None, pass_name: str, own_sd: np.ndarray, totals: np.ndarray,
                daily_t: np.ndarray, start: float) -> np.ndarray:
    """``(D, 4)`` the sd ``replay`` reports for one pass: ``misfit_sd`` with ``shares``' days
    (``MisfitShares.daily``), or Eq. 8's ``own_sd`` itself where ``shares`` is None."""
    if shares is None:
        return own_sd
    return misfit_sd(own_sd, totals, shares.daily(pass_name, daily_t, start))


def needed_share(est: np.ndarray, own_sd: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``(D, 4)`` the smallest share that puts each day's truth within ±2 ``misfit_sd``:
    ``sqrt(max(r² / 4 - o², 0))`` with ``r`` the error and ``o`` Eq. 8's sd, both relative to the
    (at least one cell) total."""
    scale = np.maximum(np.asarray(est, dtype=np.float64), 1.0)
    half = np.abs(np.asarray(true, dtype=np.float64) - est) / scale / 2
    o = np.asarray(own_sd, dtype=np.float64) / scale
    return np.sqrt(np.maximum(half - o, 0.0)) * np.sqrt(half + o)  # the product, not squares: no underflow


def calibrate_share(blocks: list[np.ndarray], coverage: float = COVERAGE) -> np.ndarray:
    """``(4,)`` the smallest share that covers the truth on at least ``coverage`` of the days of
    every block.

    blocks: one ``(3, D, 4)`` per calibration season (``experiments.misfit``: every season of
    every world): the estimated totals, their Eq. 8 sd and the true totals.  Within a block the
    ``ceil(coverage · D)``-th smallest ``needed_share`` of each class is the least share covering
    that many days."""
    if not 0 < coverage <= 1:
        raise ValueError(f"coverage {coverage}: expected a share in (0, 1]")
    if not blocks:
        raise ValueError("calibrate_share: no calibration blocks")
    out = np.zeros(4)
    for block in blocks:
        est, sd, true = np.asarray(block, dtype=np.float64)
        if est.shape[0] == 0:
            continue
        need = np.sort(needed_share(est, sd, true), axis=0)
        k = max(math.ceil(coverage * need.shape[0] - 1e-9), 1)
        # the rounding of sqrt must not drop that day, nor an error too small to halve (a denormal)
        out = np.maximum(out, np.nextafter(need[k - 1] * (1 + 1e-9), np.inf))
    return out


def calibrate_split(blocks: list[np.ndarray], since: list[np.ndarray], coverage: float = COVERAGE) -> np.ndarray:
    """``(2, 4)`` ``calibrate_share`` of the days before ``EARLY_DAYS`` and of those after.

    since: per block ``(D,)`` each day's time since the season's first row."""
    early = [b[:, np.asarray(t) < EARLY_DAYS] for b, t in zip(blocks, since)]
    late = [b[:, np.asarray(t) >= EARLY_DAYS] for b, t in zip(blocks, since)]
    return np.stack([calibrate_share(early, coverage), calibrate_share(late, coverage)])


def misfit_file_record(shares: dict[str, dict[str, list]], command: str, machine: str,
                       worlds: list[str], seeds: dict[str, int]) -> dict:
    """The content of a misfit file: per way the ``(2, 4)`` shares of each pass, and where they
    came from."""
    for way, by_pass in shares.items():
        if way not in WAYS or set(by_pass) != set(PASSES):
            raise ValueError(f"misfit shares: unexpected way {way!r} or passes {sorted(by_pass)}")
    return {"source": f"`{command}`, {time.strftime('%Y-%m-%d')}, {machine}", "coverage": COVERAGE,
            "calibration": "each share the least covering the truth on `coverage` of the days of every season "
                           "of every world, each season on its own",
            "early_days": EARLY_DAYS, "worlds": list(worlds), "seeds": dict(seeds),
            "ways": {w: {p: np.asarray(s, dtype=np.float64).reshape(2, 4).tolist() for p, s in v.items()}
                     for w, v in shares.items()}}


def write_misfit(record: dict, path: str | Path | None = None) -> None:
    """Write a misfit file (default ``MISFIT_PATH``) atomically."""
    from .params import atomic_write_text

    atomic_write_text(Path(MISFIT_PATH if path is None else path), json.dumps(record, indent=1) + "\n")
