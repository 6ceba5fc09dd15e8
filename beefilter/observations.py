"""The observation stream: one row per sensor reading, sorted by time.

``Observations`` is the in-memory form of the season file's ``/observations`` group
(docs/formats.md).  ``validate`` is the single place where a stream is checked, for the
Python API and for files alike: the first offending row is named, nothing is dropped.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .sensors import SENSOR_NAMES


@dataclasses.dataclass(frozen=True)
class Observations:
    """A time-sorted stream of ``M`` observations.

    Attributes:
        t: ``(M,)`` float64 time in days since the season's ``t0``, non-decreasing.
        cell: ``(M,)`` int64 index of the observed cell, in ``[0, num_cells)``.
        sensor: ``(M,)`` uint8 sensor code: 0 = B, 1 = C, 2 = E.
        score: ``(M,)`` float32 network probability of the sensor's positive class, in [0, 1].
        position_confidence: ``(M,)`` float32 E's vote share in [0, 1] (1.0 for B and C).
    """

    t: np.ndarray
    cell: np.ndarray
    sensor: np.ndarray
    score: np.ndarray
    position_confidence: np.ndarray

    @staticmethod
    def from_arrays(t, cell, sensor, score, position_confidence=None) -> "Observations":
        """Build a stream with the canonical dtypes (no validation: see ``validate``)."""
        t = np.asarray(t, dtype=np.float64)
        conf = np.ones_like(t, dtype=np.float32) if position_confidence is None else position_confidence
        return Observations(t, np.asarray(cell, dtype=np.int64), np.asarray(sensor, dtype=np.uint8),
                            np.asarray(score, dtype=np.float32), np.asarray(conf, dtype=np.float32))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def take(self, index) -> "Observations":
        """The rows ``index`` (a mask or integer array), as a new stream."""
        return Observations(*(getattr(self, f.name)[index] for f in dataclasses.fields(self)))

    def validate(self, num_cells: int, source: str = "observations") -> "Observations":
        """Check the stream against ``num_cells``; return it unchanged when valid.

        Raises:
            ValueError: naming ``source``, the field and the first bad row.
        """
        m = len(self)
        for f in dataclasses.fields(self):
            a = getattr(self, f.name)
            if a.ndim != 1 or a.shape[0] != m:
                raise ValueError(f"{source}/{f.name}: shape {a.shape}, expected ({m},) like {source}/t")
        # One reduction per check; the row-by-row masks only where a check fails.
        t = self.t
        if m and not np.isfinite(t.min() + t.max()):
            _first_bad(source, "t", ~np.isfinite(t), "time is not finite")
        if m > 1 and (t[1:] < t[:-1]).any():
            _first_bad(source, "t", np.concatenate([[False], np.diff(t) < 0]),
                       "times are not sorted (earlier than the previous row)", t)
        if m and (self.cell.min() < 0 or self.cell.max() >= num_cells):
            _first_bad(source, "cell", (self.cell < 0) | (self.cell >= num_cells),
                       f"cell index out of range [0, {num_cells})", self.cell)
        if m and self.sensor.max() >= len(SENSOR_NAMES):
            _first_bad(source, "sensor", self.sensor >= len(SENSOR_NAMES),
                       "unknown sensor code (expected 0 = B, 1 = C, 2 = E)", self.sensor)
        for name in ("score", "position_confidence"):
            a = getattr(self, name)
            if m and not (a.min() >= 0 and a.max() <= 1):  # NaN fails both comparisons
                _first_bad(source, name, ~np.isfinite(a), "value is NaN or infinite", a)
                _first_bad(source, name, (a < 0) | (a > 1), "value is outside [0, 1]", a)
        return self


def _first_bad(source: str, name: str, bad: np.ndarray, what: str, values: np.ndarray | None = None) -> None:
    if bad.any():
        row = int(np.argmax(bad))
        shown = "" if values is None else f" (value {values[row]!r})"
        raise ValueError(f"{source}/{name}: row {row}: {what}{shown}")
