"""From a scan manifest to a season file: detection, the spatial map, and sensors B, C and E.

Scans are processed in time order.  Every tile image is read once for detection (only the
mapping class: fully visible cells) and, with an open-brood model, sensor B on 128 x 128
crops of its detections.  The first ``n_init`` scans build the initial map (Algorithms 2-3),
every later one updates it (Algorithm 4); with a capped-brood model, sensor C classifies
crops where a cell of the updated map is in full view of a tile image but was not detected
there (the image is read a second time).  C is not produced for the ``n_init`` scans, whose
map only exists once they are all in.  With an egg-laying model and a queen table, sensor E
comes from the queen's stops voted onto the final map (§4.4.4 assumes a settled map).

Cell indices change with every map update; each observation is re-indexed to the final
map through the chain of ``A_{s-1,s}``.  Observations of cells that were later removed
(false detections judged by ``MapConfig.min_hit_rate``) are dropped and counted.
"""
from __future__ import annotations

import dataclasses
import warnings
from typing import Callable

import cv2
import numpy as np

from beefilter.observations import Observations
from beefilter.season import Season
from beefilter.sensors import SENSOR_B, SENSOR_C, SENSOR_E

from .cellmap import CellMap, MapConfig, remap
from .classify import OnnxClassifier, crop, upright
from .egg_laying import EggLayingConfig, egg_laying_events
from .hough import Detections
from .initial_map import build_initial_map
from .manifest import Manifest
from .map_update import judge_young, update_map
from .scans import ScanDetections, TileGrid, hive_to_pixel, pixel_to_hive


@dataclasses.dataclass(frozen=True)
class Sensors:
    """The detector (image -> fully visible cells, px) and the optional classifier models."""

    detector: Callable[[np.ndarray], Detections]
    open_brood: OnnxClassifier | None = None
    capped: OnnxClassifier | None = None
    egg: OnnxClassifier | None = None
    crop_diameters: float = 1.5  # crop side in cell diameters

    def unavailable(self, has_queen: bool) -> list[str]:
        out = []
        if self.open_brood is None:
            out.append("B (no open-brood model)")
        if self.capped is None:
            out.append("C (no capped-brood model)")
        if self.egg is None or not has_queen:
            out.append("E (" + ("no egg-laying model" if self.egg is None else "no queen table") + ")")
        return out


@dataclasses.dataclass(frozen=True)
class MapReport:
    scans: int
    images: int
    detections: int
    cells: int
    unavailable: list[str]
    skipped: int
    dropped_observations: int
    distance: np.ndarray  # detection-to-cell distances of the updates (Fig. A.18), mm


class _Images:
    """Reads tile images, raising (or, with ``skip_bad``, warning and counting) on bad files."""

    def __init__(self, manifest: Manifest, skip_bad: bool):
        self.manifest, self.skip_bad, self.skipped = manifest, skip_bad, 0

    def read(self, row: int, source: str = "tiles") -> np.ndarray | None:
        rows = self.manifest.tiles if source == "tiles" else self.manifest.queen
        image = cv2.imread(str(rows.image[row]), cv2.IMREAD_COLOR)
        if image is None:
            msg = f"{rows.source}:{rows.line[row]}: image {rows.image[row]} is not readable"
            if not self.skip_bad:
                raise ValueError(msg)
            warnings.warn(f"skipped: {msg}", stacklevel=2)
            self.skipped += 1
        return image


def _crops(image: np.ndarray, centres_px: np.ndarray, radii_px: np.ndarray, size: int, diameters: float) -> np.ndarray:
    return np.stack([crop(image, c, max(8.0, diameters * 2 * r), size) for c, r in zip(centres_px, radii_px)]) \
        if len(centres_px) else np.zeros((0, size, size, 3), np.uint8)


def build_season(manifest: Manifest, sensors: Sensors, config: MapConfig = MapConfig(), skip_bad: bool = False,
                 egg_config: EggLayingConfig = EggLayingConfig(),
                 progress: Callable[[int, int], None] | None = None) -> tuple[Season, MapReport]:
    """The season file's content from a manifest (see the module docstring)."""
    rows, images = manifest.tiles, _Images(manifest, skip_bad)
    tile_ids, tile_of_row = np.unique(rows.tile, return_inverse=True)
    scan_ids = sorted(np.unique(rows.scan), key=lambda s: rows.time[rows.scan == s].min())
    n_tiles, done, total = len(tile_ids), 0, len(rows.scan)
    scans, b_obs, shapes = [], [], {}
    for s, sid in enumerate(scan_ids):
        member = np.flatnonzero(rows.scan == sid)
        member = member[np.argsort(tile_of_row[member], kind="stable")]
        tiles, xys, radii, b_scores = [], [], [], []
        tile_time, camera = np.full(n_tiles, np.nan), np.full((n_tiles, 2), np.nan)
        for r in member:
            k = tile_of_row[r]
            image = images.read(r)
            done += 1
            if progress:
                progress(done, total)
            if image is None:
                continue
            shapes[k] = (image.shape[1], image.shape[0])
            tile_time[k], camera[k] = rows.time[r], rows.camera[r]
            det = sensors.detector(image)
            px = np.stack([det.center_x, det.center_y], 1)
            tiles.append(np.full(len(det), k))
            xys.append(pixel_to_hive(det.center_x, det.center_y, rows.camera[r], shapes[k], rows.mm_per_px[r]))
            radii.append(det.radius * rows.mm_per_px[r])
            if sensors.open_brood is not None:
                b_scores.append(sensors.open_brood.scores(
                    _crops(image, px, det.radius, sensors.open_brood.size, sensors.crop_diameters)))
        scan = ScanDetections(_concat(tiles, np.int64), _concat(xys, np.float64, (2,)), _concat(radii, np.float64),
                              tile_time, camera)
        scans.append(scan)
        b_obs.append(_concat(b_scores, np.float32) if sensors.open_brood is not None else None)
    if not shapes:
        raise ValueError(f"{manifest.path}: no readable tile image")
    mm = float(np.median(rows.mm_per_px))
    footprint = np.asarray(next(iter(shapes.values())), float) * mm
    centres = np.array([np.nanmean(np.vstack([sc.camera[k] for sc in scans]), axis=0) for k in range(n_tiles)])
    grid = TileGrid(np.nan_to_num(centres), footprint)
    n_init = min(config.n_init, len(scans))
    cells, assignment = build_initial_map(scans[:n_init], grid, config)
    versions = [0] * n_init  # the map version each scan's indices refer to
    new_of_old: list[np.ndarray] = []
    c_rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []  # per tile: times, cells, scores, version
    distances = []
    for s in range(n_init, len(scans)):
        update = update_map(cells, scans[s], s, footprint, config)
        new_of_old.append(update.new_of_old)
        cells = update.cells
        assignment.append(update.assignment)
        versions.append(len(new_of_old))
        distances.append(update.distance[np.isfinite(update.distance)])
        if sensors.capped is not None:
            c_rows += _capped_observations(manifest, images, scans[s], update, cells, tile_of_row, scan_ids[s],
                                           shapes, sensors, len(new_of_old))
    final_index, cells = judge_young(cells, len(scans) - 1, config)
    new_of_old.append(final_index)
    # to_final[v]: the final index of every cell of map version v
    to_final = [np.arange(len(cells))]
    for step in reversed(new_of_old):
        nxt = to_final[0]
        to_final.insert(0, remap(nxt, step))
    t, cell, sensor, score, conf = [], [], [], [], []
    dropped = 0
    for s, scan in enumerate(scans):
        if b_obs[s] is None or not len(scan):
            continue
        f = remap(to_final[versions[s]], assignment[s])
        ok = f >= 0
        dropped += int((~ok).sum())
        t.append(scan.tile_time[scan.tile[ok]])
        cell.append(f[ok])
        sensor.append(np.full(ok.sum(), SENSOR_B))
        score.append(b_obs[s][ok])
        conf.append(np.ones(ok.sum()))
    for times, c, sc, v in c_rows:
        f = to_final[v][c]
        ok = f >= 0
        dropped += int((~ok).sum())
        t.append(times[ok]), cell.append(f[ok]), sensor.append(np.full(ok.sum(), SENSOR_C))
        score.append(sc[ok]), conf.append(np.ones(ok.sum()))
    if sensors.egg is not None and manifest.queen is not None and len(manifest.queen.time):
        e = _egg_observations(manifest, images, cells, sensors.egg, egg_config)
        t.append(e["time"] / 86400.0), cell.append(e["cell"]), sensor.append(np.full(len(e["cell"]), SENSOR_E))
        score.append(e["score"]), conf.append(e["position_confidence"])
    t = _concat(t, np.float64)
    order = np.argsort(t, kind="stable")
    obs = Observations.from_arrays(t[order], _concat(cell, np.int64)[order], _concat(sensor, np.uint8)[order],
                                   _concat(score, np.float32)[order], _concat(conf, np.float32)[order])
    side = None if manifest.side is None else np.full(len(cells), int(manifest.side), np.int8)
    season = Season(cells.xy, cells.radius, obs.validate(len(cells), f"{manifest.path} (mapped observations)"),
                    side, manifest.t0)
    report = MapReport(len(scans), total - images.skipped, int(sum(len(s) for s in scans)), len(cells),
                       sensors.unavailable(manifest.queen is not None), manifest.skipped + images.skipped, dropped,
                       np.concatenate(distances) if distances else np.zeros(0))
    return season, report


def _concat(parts: list, dtype, tail: tuple = ()) -> np.ndarray:
    """Concatenated ``parts`` as ``dtype`` (an empty ``(0, *tail)`` array when there are none)."""
    return np.concatenate([np.asarray(p, dtype) for p in parts]) if parts else np.zeros((0, *tail), dtype)


def _capped_observations(manifest, images, scan: ScanDetections, update, cells: CellMap, tile_of_row, scan_id,
                         shapes, sensors: Sensors, version: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """Sensor C: cells of the updated map in full view of a tile image but not detected in it."""
    rows, out = manifest.tiles, []
    xy, radius = cells.xy, cells.radius
    for r in np.flatnonzero(rows.scan == scan_id):
        k = tile_of_row[r]
        shift = update.translation[k]
        if not np.isfinite(shift[0]) or k not in shapes:
            continue
        w, h = shapes[k]
        mm = rows.mm_per_px[r]
        px = hive_to_pixel(xy + shift, rows.camera[r], (w, h), mm)
        rad = radius / mm
        inside = (px[:, 0] > rad) & (px[:, 0] < w - rad) & (px[:, 1] > rad) & (px[:, 1] < h - rad)
        seen = update.assignment[scan.of_tile(k)]
        expected = np.setdiff1d(np.flatnonzero(inside), seen[seen >= 0])
        if not expected.size:
            continue
        image = images.read(r)
        if image is None:
            continue
        scores = sensors.capped.scores(_crops(image, px[expected], rad[expected], sensors.capped.size,
                                              sensors.crop_diameters))
        out.append((np.full(expected.size, rows.time[r]), expected, scores, version))
    return out


def _egg_observations(manifest, images, cells: CellMap, model: OnnxClassifier, config: EggLayingConfig):
    q = manifest.queen

    def frame_scores(frames: np.ndarray) -> np.ndarray:
        crops = []
        for i in frames:
            image = images.read(int(i), "queen")
            if image is None:
                continue
            image = upright(image, float(q.heading[i]))
            h, w = image.shape[:2]
            side = min(h, w)
            crops.append(crop(image, np.array([w / 2, h / 2]), side, model.size))
        return model.scores(np.stack(crops)) if crops else np.zeros(1, np.float32)

    return egg_laying_events(q.time * 86400.0, q.xy, q.heading, cells.xy, frame_scores, config)
