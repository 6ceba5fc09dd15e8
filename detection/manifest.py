"""The scan manifest that ``beefilter map`` reads (docs/formats.md, "Scan manifest").

A JSON file naming two CSV tables, paths relative to the manifest's folder::

    {"format": "beefilter.scans", "version": 1, "tiles": "tiles.csv", "queen": "queen.csv",
     "hive": {"width": 420, "height": 220, "margin": 30}, "t0": "2024-08-15T00:00:00", "side": 0}

``tiles.csv``: ``scan, tile, time, x_mm, y_mm, image, mm_per_px``, one row per tile image
(time in days since ``t0``; camera position of the image centre in the hive frame, y up).
``queen.csv`` (optional): ``time, x_mm, y_mm, heading_deg, image``, one row per frame.
A position must lie within the hive rectangle widened by ``margin`` mm (the robot's
operational space exceeds the comb, §4.1).  Every problem is reported as
``file:line: field: what``; with ``skip_bad`` the row is skipped and counted instead.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np

TILE_FIELDS = ("scan", "tile", "time", "x_mm", "y_mm", "image", "mm_per_px")
QUEEN_FIELDS = ("time", "x_mm", "y_mm", "heading_deg", "image")


@dataclasses.dataclass(frozen=True)
class TileRows:
    scan: np.ndarray        # (R,) int
    tile: np.ndarray        # (R,) int
    time: np.ndarray        # (R,) float days
    camera: np.ndarray      # (R, 2) mm
    image: list[Path]
    mm_per_px: np.ndarray   # (R,)
    line: np.ndarray        # (R,) line in the tiles table, for messages
    source: Path            # the tiles table


@dataclasses.dataclass(frozen=True)
class QueenRows:
    time: np.ndarray        # (F,) days
    xy: np.ndarray          # (F, 2) mm
    heading: np.ndarray     # (F,) deg
    image: list[Path]
    line: np.ndarray        # (F,) line in the queen table, for messages
    source: Path            # the queen table


@dataclasses.dataclass(frozen=True)
class Manifest:
    path: Path
    tiles: TileRows
    queen: QueenRows | None
    t0: str | None
    side: int | None
    skipped: int            # rows skipped under skip_bad


class BadRow(ValueError):
    pass


def _parse(path: Path, line: int, row: dict, fields: tuple[str, ...], kinds: dict, base: Path, bounds) -> dict:
    out = {}
    for f in fields:
        v = row.get(f)
        if v is None or str(v).strip() == "":
            raise BadRow(f"{path}:{line}: field {f!r} is missing")
        try:
            out[f] = kinds[f](v)
        except ValueError:
            raise BadRow(f"{path}:{line}: field {f!r}: {v!r} is not a {kinds[f].__name__}") from None
        if kinds[f] is float and not np.isfinite(out[f]):
            raise BadRow(f"{path}:{line}: field {f!r}: {v!r} is not finite")
    (x0, x1), (y0, y1) = bounds
    if not (x0 <= out["x_mm"] <= x1 and y0 <= out["y_mm"] <= y1):
        raise BadRow(f"{path}:{line}: position ({out['x_mm']}, {out['y_mm']}) mm is outside the hive "
                     f"[{x0}, {x1}] x [{y0}, {y1}]")
    image = base / out["image"]
    if not image.is_file():
        raise BadRow(f"{path}:{line}: field 'image': {image} does not exist")
    out["image"] = image
    if "mm_per_px" in out and out["mm_per_px"] <= 0:
        raise BadRow(f"{path}:{line}: field 'mm_per_px' must be positive")
    return out


def _table(path: Path, fields, kinds, base: Path, bounds, skip_bad: bool) -> tuple[list[dict], int]:
    if not path.is_file():
        raise ValueError(f"{path}: table named by the manifest does not exist")
    rows, skipped = [], 0
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [f for f in fields if f not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}:1: header lacks columns {missing} (expected {list(fields)})")
        for line, row in enumerate(reader, start=2):
            try:
                rows.append(dict(_parse(path, line, row, fields, kinds, base, bounds), line=line))
            except BadRow as e:
                if not skip_bad:
                    raise
                warnings.warn(f"skipped: {e}", stacklevel=2)
                skipped += 1
    return rows, skipped


def read_manifest(path: str | Path, skip_bad: bool = False) -> Manifest:
    """Read and check a scan manifest (see the module docstring)."""
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable JSON manifest ({e})") from e
    if spec.get("format") != "beefilter.scans":
        raise ValueError(f"{path}: 'format' must be 'beefilter.scans', got {spec.get('format')!r}")
    if "tiles" not in spec:
        raise ValueError(f"{path}: the manifest names no 'tiles' table")
    hive = spec.get("hive", {})
    w, h, m = float(hive.get("width", 420.0)), float(hive.get("height", 220.0)), float(hive.get("margin", 30.0))
    bounds = ((-m, w + m), (-m, h + m))
    base = path.parent
    kinds = {"scan": int, "tile": int, "time": float, "x_mm": float, "y_mm": float, "image": str,
             "mm_per_px": float, "heading_deg": float}
    rows, skipped = _table(base / spec["tiles"], TILE_FIELDS, kinds, base, bounds, skip_bad)
    if not rows:
        raise ValueError(f"{base / spec['tiles']}: no usable tile rows")
    tiles = TileRows(np.array([r["scan"] for r in rows]), np.array([r["tile"] for r in rows]),
                     np.array([r["time"] for r in rows]), np.array([[r["x_mm"], r["y_mm"]] for r in rows]),
                     [r["image"] for r in rows], np.array([r["mm_per_px"] for r in rows]),
                     np.array([r["line"] for r in rows]), base / spec["tiles"])
    queen = None
    if spec.get("queen"):
        qrows, qskipped = _table(base / spec["queen"], QUEEN_FIELDS, kinds, base, bounds, skip_bad)
        skipped += qskipped
        order = np.argsort([r["time"] for r in qrows], kind="stable")
        qrows = [qrows[i] for i in order]
        queen = QueenRows(np.array([r["time"] for r in qrows]), np.array([[r["x_mm"], r["y_mm"]] for r in qrows]).reshape(-1, 2),
                          np.array([r["heading_deg"] for r in qrows]), [r["image"] for r in qrows],
                          np.array([r["line"] for r in qrows]), base / spec["queen"])
    return Manifest(path, tiles, queen, spec.get("t0"), spec.get("side"), skipped)
