"""Model checking: statistics a researcher can read, in the season and in seasons the model draws.

``check_season`` computes each statistic of ``STATISTICS`` on the season and on replicates
drawn from the model given the season (``beefilter.predictive``), and flags a statistic where
the season lies outside the replicates' range *and* differs from their mean by more than
``tolerance`` of it (at least the statistic's own floor): the first says the difference is
not chance, the second that it is large enough to matter.  Each flag comes with a reading
of what such a misfit usually means.

The statistics (rows are read as thresholded scores, as the filters read them):

- rows per day by sensor and outcome (B open / other, C capped / otherwise, E positive /
  negative): the rates at which the model explains what the robot sees;
- runs of capped C rows: a cell's C rows scored capped between two of its B rows (a C row
  scored otherwise may fall inside: a bee hides a capping; a B row ends the run, since a
  capped cell is not detected open), their number and their duration from the first to the
  last (days): capped brood lasts 12-14 days, capped honey all season;
- from a positive E row to the cell's next B row (days): how soon a laid egg is seen open;
- from a positive E row to the cell's next capped C row (days): laying to capping (§5.7.1
  measured 8.3 +- 1.0 d);
- of a cell's consecutive B rows less than ``PAIR_DAYS`` apart (the overlapping images of one
  scan), the share whose outcomes differ: at ``scan_echo`` 0 a model takes a cell's rows as
  independent given its state, and a classifier that repeats its error on the cell's look
  makes them agree more often than that (``beefilter.echo``);
- of a cell's consecutive B or C rows less than ``PAIR_DAYS`` apart, the share of different
  sensors (detected open in one image, missed in the other): the models draw each image's
  detection afresh given the state, and a bee that stays on a cell for a scan's images makes them
  agree more often than that.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .echo import DIFFERS, FRESH, SCAN_DAYS, echo_codes
from .model import MODELS
from .observations import Observations
from .params import Gates, ModelParams
from .predictive import draw_paths, draw_rows
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E, positive_outcome
from .untracked import UNTRACKED_GAP_DAYS


@dataclasses.dataclass(frozen=True)
class Statistic:
    """One statistic: its name, what it measures, its unit, the smallest difference that
    matters, and what a season above / below the model's range usually means."""

    name: str
    about: str
    unit: str
    floor: float
    high: str
    low: str


_PER_DAY = ("rows/day", 1.0)  # unit and floor of a rate
PAIR_DAYS = SCAN_DAYS  # 72 minutes: a scan's overlapping tiles are minutes apart, its scans hours
STATISTICS: tuple[Statistic, ...] = (
    Statistic("B_open_per_day", "B rows scored open brood", *_PER_DAY,
              "more open cells detected as brood than the model's brood and B table explain",
              "fewer open-brood detections than the model explains: less brood, or B or detection rates off"),
    Statistic("B_other_per_day", "B rows scored other", *_PER_DAY,
              "more detected empty cells than the model explains", "fewer detected empty cells than the model explains"),
    Statistic("C_capped_per_day", "C rows scored capped", *_PER_DAY,
              "more capped-looking misses than the model's capped brood explains (capped honey? a longer capped stage?)",
              "fewer capped-looking misses than the model's capped brood explains"),
    Statistic("C_otherwise_per_day", "C rows scored otherwise", *_PER_DAY,
              "more misses scored otherwise than the model explains: open cells missed (occlusion on the "
              "nest?) or cells capped but not as brood (capped honey?)",
              "fewer misses scored otherwise than the model explains"),
    Statistic("E_positive_per_day", "positive E rows", *_PER_DAY,
              "more positive laying events than the model's layings and laying_seen explain",
              "fewer positive laying events than the model's layings and laying_seen explain: it adds unseen "
              "layings (re-laying after cannibalism) to explain something else, such as development longer "
              "than its chain's"),
    Statistic("E_negative_per_day", "negative E rows", *_PER_DAY,
              "more negative candidates than false_candidate_rate explains",
              "fewer negative candidates than false_candidate_rate explains"),
    Statistic("capped_run_rows", "mean rows per run of capped C rows", "rows", 0.5,
              "capped runs hold more rows than the model's capped stage gives",
              "capped runs hold fewer rows than the model's capped stage gives (C misses capped cells more often?)"),
    Statistic("capped_run_mean", "mean duration of a run of capped C rows", "days", 0.5,
              "capped runs last longer than the model's capped stage", "capped runs end sooner than the model's"),
    Statistic("capped_run_p90", "90th percentile of that duration", "days", 1.0,
              "some cells stay capped far longer than capped brood (capped honey, or back-filled cells capped)",
              "the longest capped runs are shorter than the model's capped stage"),
    Statistic("laying_to_b_p50", "median days from a positive E row to the cell's next B row", "days", 0.25,
              "a laid cell is seen open later than the model expects (occlusion on the brood nest?)",
              "a laid cell is seen open sooner than the model expects"),
    Statistic("laying_to_b_p90", "90th percentile of that delay", "days", 0.5,
              "some laid cells go unseen for longer than the model expects (robot down-times?)",
              "laid cells are seen open sooner than the model expects"),
    Statistic("laying_to_capped_p50", "median days from a positive E row to the cell's next capped C row", "days",
              0.5, "capping comes later after a laying than the chain's egg and larva stages (longer development?)",
              "capping comes sooner after a laying than the chain's egg and larva stages"),
    Statistic("laying_to_capped_p90", "90th percentile of that delay", "days", 1.5,
              "capping comes late after some layings: development spreads more than the chain's",
              "capping never comes as late as the chain allows"),
    Statistic("B_pair_disagreement", f"share of a cell's consecutive B rows under {PAIR_DAYS} d apart (one scan's "
              "images) whose outcomes differ", "share", 0.02,
              "a scan's B rows of a cell disagree more often than the B table explains",
              "a scan's B rows of a cell agree more often than the model's do: the classifier repeats its "
              "error on the cell's look more than the model's scan_echo says (at 0 each row is new evidence; "
              "beefilter fit learns it, beefilter.echo)"),
    Statistic("detection_pair_switch", f"share of a cell's consecutive B or C rows under {PAIR_DAYS} d apart (one "
              "scan's images) of different sensors: detected in one image, missed in the other", "share", 0.02,
              "a scan's images of a cell switch between detected and missed more often than the model's "
              "detection rates explain",
              "a scan's images of a cell agree on whether it was detected more often than the model's do: bees "
              "that stay on a cell for the scan's images (the models draw each image's detection afresh, and "
              "scan_echo echoes only the outcome); the filters then read a run of misses as no open brood "
              "(experiments/README.md, 'Where the totals' error comes from')"),
)


def _quantile(x: np.ndarray, q: float) -> float:
    return float(np.quantile(x, q)) if x.size else float("nan")


def _next_after(key_from: np.ndarray, key_to: np.ndarray, cell_from: np.ndarray, cell_to: np.ndarray,
                t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """Days from each ``from`` row to the same cell's next ``to`` row (strictly later); NaN if none.
    ``key``: a number that orders rows by cell, then time."""
    if key_to.size == 0:
        return np.full(key_from.shape, np.nan)
    order = np.argsort(key_to, kind="stable")
    i = np.searchsorted(key_to[order], key_from, side="right")
    j = order[np.minimum(i, order.size - 1)]
    found = (i < order.size) & (cell_to[j] == cell_from)
    return np.where(found, t_to[j] - t_from, np.nan)


def _images_by_cell(obs: Observations) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(cell, t, sensor, score)`` of the B and C rows (a scan's images), sorted by cell, then time."""
    imaged = obs.sensor != SENSOR_E
    order = np.lexsort((obs.t[imaged], obs.cell[imaged]))
    return tuple(a[imaged][order] for a in (obs.cell, obs.t, obs.sensor, obs.score))


def _capped_runs(images: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and duration (days, first to last row) of every run of capped C rows: a cell's C
    rows scored capped between two of its B rows (module docstring).  ``images``:
    ``_images_by_cell``'s."""
    cell, t, sensor, score = images
    capped = (sensor == SENSOR_C) & positive_outcome(sensor, score)
    run = np.cumsum(np.r_[True, cell[1:] != cell[:-1]] | (sensor == SENSOR_B))
    run_of, rows = np.unique(run[capped], return_counts=True)
    first = np.full(run_of.shape, np.inf)
    last = np.full(run_of.shape, -np.inf)
    k = np.searchsorted(run_of, run[capped])
    np.minimum.at(first, k, t[capped])
    np.maximum.at(last, k, t[capped])
    return rows, last - first


def season_statistics(obs: Observations, num_days: int, gates: Gates = Gates()) -> dict[str, float]:
    """Every statistic of ``STATISTICS`` for the rows ``obs`` over ``num_days`` days."""
    out: dict[str, float] = {}
    positive = positive_outcome(obs.sensor, obs.score, gates)
    names = {SENSOR_B: ("B_open", "B_other"), SENSOR_C: ("C_capped", "C_otherwise"),
             SENSOR_E: ("E_positive", "E_negative")}
    for code, (pos, neg) in names.items():
        mine = obs.sensor == code
        hits = int((mine & positive).sum())
        out[f"{pos}_per_day"] = hits / max(num_days, 1)
        out[f"{neg}_per_day"] = (int(mine.sum()) - hits) / max(num_days, 1)
    images = _images_by_cell(obs)
    rows, duration = _capped_runs(images)
    out["capped_run_rows"] = float(rows.mean()) if rows.size else float("nan")
    out["capped_run_mean"] = float(duration.mean()) if duration.size else float("nan")
    out["capped_run_p90"] = _quantile(duration, 0.9)
    span = float(obs.t.max() - obs.t.min()) + 1.0 if len(obs) else 1.0
    key = obs.cell * (2.0 * span + 2.0) + (obs.t - (obs.t.min() if len(obs) else 0.0))
    laid = (obs.sensor == SENSOR_E) & positive
    for name, to in (("laying_to_b", obs.sensor == SENSOR_B),
                     ("laying_to_capped", (obs.sensor == SENSOR_C) & positive)):
        delay = _next_after(key[laid], key[to], obs.cell[laid], obs.cell[to], obs.t[laid], obs.t[to])
        delay = delay[np.isfinite(delay)]
        if name == "laying_to_capped":
            delay = delay[delay < 20.0]  # beyond any development: a capped row of a later brood
        out[f"{name}_p50"], out[f"{name}_p90"] = _quantile(delay, 0.5), _quantile(delay, 0.9)
    b = obs.sensor == SENSOR_B
    order = np.lexsort((obs.t[b], obs.cell[b]))
    cell = obs.cell[b][order]
    code = echo_codes(np.r_[True, cell[1:] != cell[:-1]], obs.t[b][order], obs.sensor[b][order], positive[b][order])
    pair = code != FRESH
    out["B_pair_disagreement"] = float((code[pair] == DIFFERS).mean()) if pair.any() else float("nan")
    out["detection_pair_switch"] = _detection_switch(images)
    return out


def _detection_switch(images: tuple[np.ndarray, ...]) -> float:
    """``detection_pair_switch`` (module docstring) of ``_images_by_cell``'s rows; NaN where no
    two images are that close."""
    cell, t, sensor, _ = images
    pair = (cell[1:] == cell[:-1]) & (t[1:] - t[:-1] < PAIR_DAYS)
    return float((sensor[1:] != sensor[:-1])[pair].mean()) if pair.any() else float("nan")


@dataclasses.dataclass(frozen=True)
class CheckRow:
    """One statistic's comparison: the season's value, the replicates' mean and range, the flag."""

    statistic: Statistic
    season: float
    model_mean: float
    model_low: float
    model_high: float
    flagged: bool

    @property
    def reading(self) -> str:
        """What the misfit usually means ('' when not flagged)."""
        if not self.flagged:
            return ""
        return self.statistic.high if self.season > self.model_mean else self.statistic.low


def compare(season: dict[str, float], replicates: list[dict[str, float]], tolerance: float = 0.05
            ) -> list[CheckRow]:
    """One ``CheckRow`` per statistic (module docstring for the flag)."""
    rows = []
    for stat in STATISTICS:
        reps = np.array([r[stat.name] for r in replicates], np.float64)
        reps = reps[np.isfinite(reps)]
        value = season[stat.name]
        if reps.size == 0 or not np.isfinite(value):
            rows.append(CheckRow(stat, value, float("nan"), float("nan"), float("nan"), False))
            continue
        mean, low, high = float(reps.mean()), float(reps.min()), float(reps.max())
        outside = value < low or value > high
        large = abs(value - mean) > max(tolerance * abs(mean), stat.floor)
        rows.append(CheckRow(stat, float(value), mean, low, high, bool(outside and large)))
    return rows


def check_season(obs: Observations, num_cells: int, params: ModelParams | None = None, draws: int = 20,
                 seed: int = 0, tolerance: float = 0.05, gates: Gates = Gates(),
                 progress: Callable[[int], None] | None = None,
                 down_time_gap: float = UNTRACKED_GAP_DAYS) -> list[CheckRow]:
    """Compare the season's statistics with ``draws`` seasons drawn from the model given it.

    Args:
        obs: the season's rows; num_cells: ``N``.
        params: the model's parameters (a beliefs file's, or a fit's; default the generative
            model's, ``BroodModel.default_params``).
        draws: replicate seasons; the flag needs the season outside all of them.
        tolerance: the relative difference below which a statistic is never flagged.
        progress: called with 1 after each replicate.
        down_time_gap: the gap that reads a robot down-time (``replay.replay``'s).

    Returns:
        one ``CheckRow`` per statistic of ``STATISTICS``.
    """
    params = MODELS["generative"].default_params() if params is None else params
    num_days = int(np.floor(obs.t.max()) - np.floor(obs.t.min())) + 1 if len(obs) else 0
    paths = draw_paths(obs, num_cells, params, draws, seed, gates, down_time_gap)
    replicates = []
    for r in range(draws):
        replicates.append(season_statistics(draw_rows(obs, paths, r, params, seed, gates), num_days, gates))
        if progress:
            progress(1)
    return compare(season_statistics(obs, num_days, gates), replicates, tolerance)


def format_check(rows: list[CheckRow]) -> str:
    """A plain-text table of ``rows`` and, under it, a reading of every flagged statistic."""
    lines = [f"{'statistic':<22} {'season':>9} {'model mean':>10} {'model range':>19}  unit",
             "-" * 72]
    for r in rows:
        rng = f"{r.model_low:8.2f} - {r.model_high:8.2f}"
        lines.append(f"{r.statistic.name:<22} {r.season:9.2f} {r.model_mean:10.2f} {rng:>19}  "
                     f"{r.statistic.unit}{'  MISFIT' if r.flagged else ''}")
    flagged = [r for r in rows if r.flagged]
    lines.append("")
    if not flagged:
        lines.append("no misfit: every statistic lies within the model's seasons or close to their mean")
    for r in flagged:
        lines.append(f"misfit {r.statistic.name} ({r.statistic.about}): {r.reading}")
    return "\n".join(lines)
