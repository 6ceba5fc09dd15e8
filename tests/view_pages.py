"""A small two-sided season replayed with smoothing, for the viewer's tests."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from beefilter.cli import main
from beefilter.season import write_season
from beefilter.simulate import SeasonConfig, simulate_season, write_truth


@dataclasses.dataclass(frozen=True)
class ViewFiles:
    season_path: Path
    truth_path: Path
    beliefs_path: Path
    season: object
    truth: object


def make_view_files(folder: Path) -> ViewFiles:
    """A 8-day ``paper``-world season whose right half is recorded as comb side 1, its truth,
    and its beliefs file from ``beefilter replay --smooth``."""
    season, truth = simulate_season(SeasonConfig(days=8.0, full_scans=24), seed=3)
    side = (season.xy[:, 0] > np.median(season.xy[:, 0])).astype(np.int8)
    season = dataclasses.replace(season, side=side)
    s, t, b = folder / "season.h5", folder / "season.truth.h5", folder / "beliefs.h5"
    write_season(s, season)
    write_truth(t, truth)
    assert main(["replay", str(s), "-o", str(b), "--smooth", "-q", "--no-fit"]) == 0
    return ViewFiles(s, t, b, season, truth)
