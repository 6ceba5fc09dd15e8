"""A family of simulated worlds: named ``SeasonConfig`` presets that break the paper's
assumptions one at a time, and one that breaks them all.

A number measured on one simulator is a hypothesis about real hives.  Each world here
departs from what the paper's model assumes in one way that real observation hives are
known to, so that a model change can be judged on all of them at once
(``experiments/robustness.py``).  ``docs/worlds.md`` says what each assumes and where its
numbers come from; ``describe(name)`` gives the same text in one line.

``paper`` is the simulator's default: development with the chain's own stage lengths and
a quarter day of jitter, one image per cell and scan, honey capped before the season.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

from .simulate import SeasonConfig


class World(NamedTuple):
    """A named world: its config changes against ``SeasonConfig()`` and what they stand for."""

    changes: dict
    assumes: str


# Development from the literature: worker egg 3 d, larva 5.5-6 d, capped about 12 d; drones
# larva about 6.5 d, capped about 14.5 d (e.g. Winston 1987, The Biology of the Honey Bee,
# Table 4.1; Gullan & Cranston 2014).  Spread: half a day per stage, within the ranges given.
_LITERATURE = dict(egg_days=3.0, larva_days=(5.75, 6.5), capped_days=(12.0, 14.5), duration_sd=0.5)
# 462 partially overlapping tiles (§3.2): a cell is in 2-4 images of one scan, 150-300 rows
# per cell per season; the images are minutes apart, so a bee on the cell often stays.
_OVERLAP = dict(tile_overlap=0.9, occlusion_persistence=0.6)
# Capped honey whose caps C can take for brood: honey capped during the season was seen open
# first, so it is in the map (the paper's Fig. 14 map misses only honey capped before).
_CAPPED_HONEY = dict(honey_capping_share=0.5, c_capped_honey=0.15)
# Nectar back-filled into emptied cells at the nest rim, late in the season (the paper's
# season ends in September, §5.7.1), capped some days later; cells cleaned for a while
# after emergence or removal before the queen can lay again.
_BACKFILL = dict(backfill_share=0.35, backfill_rim=0.6, backfill_capping_days=6.0,
                 cleaning_days=1.0, cleaning_extra_days=1.5)
# The images of a cell in one scan are minutes apart and show it the same way, so a
# classifier that errs on one often errs on the others: the overlap world with the noise of a
# cell's B and C scores kept between a scan's images with probability 0.8.  No source gives
# the share; the paper's detectors are scored per image (Tables 3, 4, A.9-A.10).
_CORRELATED = dict(_OVERLAP, score_persistence=0.8)
# A queen whose laying is limited by free clean cells: she could lay twice the paper's rate.
_CROWDED = dict(eggs_per_day=150.0, cleaning_extra_days=1.0)
# Robot down-times: three day-long gaps with neither scans nor queen tracking.
_DOWNTIME = dict(downtimes=3, downtime_days=1.25)

WORLDS: dict[str, World] = {
    "paper": World({}, "the paper's chain: stage lengths 3 / 5 / 13 (worker) and 7 / 14 (drone) days "
                       "with 0.25 d jitter; one image per cell and scan; capped honey never in the map"),
    "literature": World(_LITERATURE, "development as the literature gives it: worker larva 5.75 d, capped "
                                     "12 d; drone larva 6.5 d, capped 14.5 d; 0.5 d spread per stage"),
    "overlap": World(_OVERLAP, "overlapping tiles: each cell in about 3 images per scan (150-300 rows per "
                               "cell), occlusion kept between a scan's images with probability 0.6"),
    "correlated": World(_CORRELATED, "overlapping tiles as in overlap, and a classifier's error on a cell kept "
                                     "between a scan's images with probability 0.8 (rows not independent)"),
    "capped_honey": World(_CAPPED_HONEY, "half the capped honey is capped during the season, so it is in "
                                         "the map, and C calls its caps capped brood 15% of the time"),
    "backfill": World(_BACKFILL, "35% of emptied nest-rim cells back-filled with nectar and capped ~6 d "
                                 "later; cleaning 1 d + Exp(1.5 d) before a cell can be laid in again"),
    "crowded": World(_CROWDED, "laying limited by free clean cells: the queen could lay 150 eggs a day"),
    "downtime": World(_DOWNTIME, "three robot down-times of 1.25 d: no scans and no queen tracking"),
    "field": World({**_LITERATURE, **_OVERLAP, **_CAPPED_HONEY, **_BACKFILL, **_DOWNTIME},
                   "every departure above at once but correlated and crowded"),
}
WORLD_NAMES = tuple(WORLDS)


def world_config(name: str, **overrides) -> SeasonConfig:
    """The ``SeasonConfig`` of world ``name``, with ``overrides`` applied on top.

    Raises:
        ValueError: for an unknown world, naming the known ones.
    """
    if name not in WORLDS:
        raise ValueError(f"unknown world {name!r}; known: {', '.join(WORLD_NAMES)}")
    return dataclasses.replace(SeasonConfig(), **{**WORLDS[name].changes, **overrides})


def describe(name: str) -> str:
    """One line: what world ``name`` assumes."""
    return WORLDS[name].assumes
