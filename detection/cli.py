"""The front end's commands of ``beefilter``: ``detect`` (images -> cells JSON) and ``map``
(scan manifest -> season file).  Registered by ``beefilter.cli``."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings
from pathlib import Path

import numpy as np

EXIT_OK = 0


def _detector(args):
    """The image -> cells callable the options ask for; ``mapping_only`` (the map pipeline)
    keeps the cells that were seen (the ONNX detector's mapping class, the lattice detector's
    circles without its inferred cells)."""
    from .hough import HoughConfig, detect_cells_hough
    from .lattice import LatticeConfig, detect_cells_lattice, seen_only

    if args.detector == "onnx":
        if not args.model:
            raise ValueError("--detector onnx needs --model M.onnx")
        from .onnx_detector import OnnxDetector

        det = OnnxDetector(args.model, fmt=args.detector_format, score_threshold=args.score_threshold)
        return lambda image, mapping_only=True: det.detect(image, mapping_only=mapping_only)
    hough = HoughConfig(pitch_px=args.pitch, border=args.border)
    if args.detector == "hough":
        return lambda image, mapping_only=True: detect_cells_hough(image, hough)
    config = LatticeConfig(hough=hough)
    if args.min_sharpness is not None:
        config = dataclasses.replace(config, min_sharpness=args.min_sharpness)

    def lattice(image, mapping_only=True):
        cells = detect_cells_lattice(image, config)
        return seen_only(cells) if mapping_only else cells

    return lattice


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of at least 0")
    return value


def _add_detector_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", choices=("lattice", "hough", "onnx"), default="lattice",
                   help="lattice (default): Circle Hough Transform circles kept, completed and rejected against the "
                        "comb's hexagonal lattice, no model (detect also writes the cells it infers between seen ones, "
                        "labelled inferred; map reads seen cells only); hough: the circles alone; onnx: a YOLOv5/YOLOv8 "
                        "export (--model)")
    p.add_argument("--model", type=Path, help="ONNX detector for --detector onnx")
    p.add_argument("--detector-format", choices=("auto", "yolov5", "yolov8"), default="auto",
                   help="the ONNX output layout; auto reads the model's metadata and refuses to guess")
    p.add_argument("--score-threshold", type=float, default=0.5)
    p.add_argument("--pitch", type=float, help="lattice, hough: cell pitch in pixels (default: estimated from each image)")
    p.add_argument("--border", choices=("keep", "drop"), default="keep",
                   help="lattice, hough: cells cut by the image border: keep them, labelled partially_occluded, or drop them")
    p.add_argument("--min-sharpness", type=_non_negative, metavar="SHARE",
                   help="lattice: drop cells where the image holds less than SHARE of its typical cell's fine detail, "
                        "parts of the comb out of focus (default: LatticeConfig.min_sharpness, 0.5; 0 keeps them; "
                        "detection.focus)")


def _cmd_detect(args) -> int:
    import cv2

    from beefilter.params import atomic_write_text

    detect = _detector(args)
    out = {}
    for path in args.images:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR if args.detector == "onnx" else cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"{path}: not a readable image")
        det = detect(image, mapping_only=False)
        out[str(path)] = det.to_records()
        print(f"{path}: {len(det)} cells")
    atomic_write_text(Path(args.output), json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.output}")
    return EXIT_OK


def _cmd_map(args) -> int:
    from tqdm import tqdm

    from beefilter.params import atomic_write_text
    from beefilter.season import write_season

    from .cellmap import MapConfig
    from .classify import OnnxClassifier
    from .manifest import read_manifest
    from .pipeline import Sensors, build_season

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        manifest = read_manifest(args.manifest, skip_bad=args.skip_bad)
        model = lambda p: OnnxClassifier(p, args.activation) if p else None  # noqa: E731
        sensors = Sensors(_detector(args), model(args.open_brood_model), model(args.capped_model), model(args.egg_model))
        start = time.perf_counter()
        with tqdm(total=len(manifest.tiles.scan), unit="image", desc="map", disable=args.quiet) as bar:
            season, report = build_season(manifest, sensors, MapConfig(n_init=args.n_init), skip_bad=args.skip_bad,
                                          progress=lambda done, total: bar.update(done - bar.n))
    for w in caught:
        print(f"warning: {w.message}")
    write_season(args.output, season)
    counts = np.bincount(season.observations.sensor, minlength=3)
    print(f"{report.scans} scans, {report.images} images, {report.detections} detections -> {report.cells} cells "
          f"in {time.perf_counter() - start:.1f} s")
    print(f"observations: B {counts[0]}, C {counts[1]}, E {counts[2]}; "
          f"dropped {report.dropped_observations} observation(s) of cells later removed from the map")
    if report.unavailable:
        print("sensors unavailable: " + "; ".join(report.unavailable))
    if report.skipped:
        print(f"skipped {report.skipped} bad row(s) or image(s) (--skip-bad)")
    print(f"wrote {args.output}")
    if args.report:
        q = np.quantile(report.distance, [0.5, 0.9, 0.99]).tolist() if len(report.distance) else []
        atomic_write_text(Path(args.report), json.dumps({
            "scans": report.scans, "images": report.images, "detections": report.detections, "cells": report.cells,
            "unavailable": report.unavailable, "skipped": report.skipped,
            "dropped_observations": report.dropped_observations,
            "detection_to_cell_mm_quantiles_50_90_99": q}, indent=1) + "\n")
    return EXIT_OK


def add_commands(sub) -> None:
    """Add ``detect`` and ``map`` to the ``beefilter`` subcommands."""
    t = sub.add_parser("detect", help="detect comb cells in image(s): CHT circles checked against the comb's lattice "
                                      "(default), the CHT alone, or an ONNX detector")
    t.add_argument("images", nargs="+", type=Path)
    t.add_argument("-o", "--output", required=True, help="JSON: {image: [{center_x, center_y, radius, score, label}]}")
    _add_detector_options(t)
    t.set_defaults(func=_cmd_detect)

    m = sub.add_parser("map", help="scan manifest -> season file (detection, spatial map, sensors B/C/E)")
    m.add_argument("manifest", type=Path, help="scan manifest JSON (docs/formats.md)")
    m.add_argument("-o", "--output", required=True, type=Path, help="season file to write (.h5)")
    _add_detector_options(m)
    m.add_argument("--open-brood-model", type=Path, help="ONNX classifier for sensor B")
    m.add_argument("--capped-model", type=Path, help="ONNX classifier for sensor C")
    m.add_argument("--egg-model", type=Path, help="ONNX classifier for sensor E (needs the manifest's queen table)")
    m.add_argument("--activation", choices=("probability", "sigmoid", "softmax"), default="probability",
                   help="how to read the classifiers' outputs")
    m.add_argument("--n-init", type=int, default=20, help="scans that build the initial map (20, §4.3.3)")
    m.add_argument("--skip-bad", action="store_true", help="skip bad rows and images with a warning and a count")
    m.add_argument("--report", type=Path, help="also write a JSON summary (counts, Fig. A.18 distance quantiles)")
    m.add_argument("-q", "--quiet", action="store_true")
    m.set_defaults(func=_cmd_map)
