"""Season simulator: a comb side, a queen, brood development and the robot's sensors.

No hive recording ships with the paper, so every experiment, test and benchmark runs on
seasons made here.  What it assumes, and where each default comes from:

* **Comb** (``comb.CombLayout``): 420 x 220 mm hexagonal lattice, worker and drone cells,
  brood nest / pollen / honey zones.  Capped honey is never seen open, so it never enters
  the map (as in the paper's Fig. 14); the season file holds the cells detected at least once.
* **Queen**: lays ``eggs_per_day`` eggs (Poisson) into empty brood-nest cells near her
  position, which follows a correlated random walk over the nest: laying is spatially
  clustered.  The default gives on the order of the paper's 2 136 detected layings in 25 days.
  A share ``dry_laying_share`` of laying behaviours deposit no egg (§5.7.1 observed such cases).
* **Development** jitters around the literature durations the filter assumes (egg 3, worker
  larva 5 / capped 13, drone larva 7 / capped 14 days) with ``duration_sd``: the filter's
  model is deliberately not exactly the world's.  Drones are laid in drone cells.
* **Cannibalism**: per-stage totals ``egg_cannibalism`` (0.29: with larval losses, the share
  of eggs never capped is near the paper's 31.4%, §5.7.1), ``larva_cannibalism``,
  ``capped_cannibalism``, at a uniform time within the stage.  Cells are reused after
  emergence or cannibalism, after a cleaning delay.  The season starts after a burn-in so
  that brood of every age is present on day 0.
* **Scans**: the queen is tracked ``tracked_share`` of the time (58.1%, §3.4) in alternating
  bouts; the other robot scans only while she rests, so scans are bunched and partial.
  ``full_scans`` complete scans of 462 tiles (73 on side 0, 103 on side 1, §3.4) cover the
  season; each cell is imaged with its tile.
* **Sensors**: an open, unoccluded cell is detected with ``detection_recall`` (YOLOv5 0.905,
  Table 3) and gives a B row; a mapped cell not detected gives a C row.  Bees occlude cells
  with ``occlusion`` (higher on the brood nest).  Scores are logit-normal with class-
  conditional means set so that the thresholded rates match Table 5 (B recall 0.776 split
  into egg 0.70 / larva 0.82; C recall 0.918 and a false-positive rate giving precision
  0.911 at the paper's class balance).  E rows come from laying behaviours while the queen
  is tracked (recall 0.989, Table 5), 97.2% on the right cell (212 of 218, §5.5.3), plus
  false candidates (queen stops, 170 of 390 candidates) scored mostly negative.

The defaults are the ``paper`` world.  Further knobs break its assumptions one at a time,
each off by default (``beefilter.worlds`` names the combinations, ``docs/worlds.md`` says
what each stands for): overlapping tiles, and occlusion and classifier errors kept between a
scan's images (``tile_overlap``, ``occlusion_persistence``, ``score_persistence``,
``beefilter.robot``), robot down-times,
capped honey that entered the map open and that C can take for brood, nest-rim cells
back-filled with nectar, and cleaning times with a spread.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import expit, ndtri

from . import states as S
from .comb import NEST, CombLayout, build_comb, nest_radius
from .observations import Observations
from .robot import downtime_windows, is_tracked, tile_times, tiles_of_cells, tracked_bouts
from .season import Season
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E

FATE_EGG, FATE_LARVA, FATE_CAPPED, FATE_EMERGED = 0, 1, 2, 3
FATE_NAMES = ("cannibalised_egg", "cannibalised_larva", "cannibalised_capped", "emerged")


@dataclasses.dataclass(frozen=True)
class SeasonConfig:
    """Every knob of the simulator, with the default's origin (see the module docstring)."""

    days: float = 25.0  # §3.4: 15 Aug - 9 Sep 2024
    burn_in_days: float = 50.0  # two drone developments (24 days): the cohort of the empty start fades
    layout: CombLayout = CombLayout()
    eggs_per_day: float = 75.0  # per side: ~2 136 detected layings on the two sides / (0.581 tracked * 25 days * 2)
    queen_step_mm: float = 6.0  # walk between layings (about one cell)
    queen_persistence: float = 0.8  # heading correlation of the walk
    laying_reach_mm: float = 9.0  # she lays into an empty cell this close, else keeps walking
    dry_laying_share: float = 0.035  # 75 of 2 136 events without an egg (§5.7.1)
    egg_days: float = 3.0
    larva_days: tuple[float, float] = (5.0, 7.0)  # worker, drone (Table 2)
    capped_days: tuple[float, float] = (13.0, 14.0)
    duration_sd: float = 0.25  # day-to-day biological jitter per stage
    egg_cannibalism: float = 0.29
    larva_cannibalism: float = 0.03
    capped_cannibalism: float = 0.005
    cleaning_days: float = 1.0  # before a freed cell can be laid in again
    cleaning_extra_days: float = 0.0  # mean of an exponential extra cleaning time (0: none)
    backfill_share: float = 0.0  # share of emptied nest-rim cells back-filled with nectar for good
    backfill_rim: float = 0.7  # normalised nest radius beyond which a cell is on the rim
    backfill_capping_days: float = np.inf  # mean days from back-filling to the honey's capping
    honey_capping_share: float = 0.0  # share of capped honey capped during the season (seen open first)
    c_capped_honey: float = 0.15  # C's rate of "capped" on a capped honey cell
    tracked_share: float = 0.581  # §3.4
    tracked_bout_minutes: float = 40.0
    full_scans: int = 73  # side 0; 103 on side 1 (§3.4)
    tile_overlap: float = 0.0  # tile footprint beyond its pitch (robot.tiles_of_cells; 0: one image per scan)
    occlusion_persistence: float = 0.0  # chance that a cell's next image in a scan keeps the first's bee
    score_persistence: float = 0.0  # chance that it keeps the first's classifier error (the same look)
    downtimes: int = 0  # robot down-times: no scan, no queen tracking
    downtime_days: float = 1.0
    occlusion_nest: float = 0.5
    occlusion_elsewhere: float = 0.3
    detection_recall: float = 0.905  # Table 3, YOLOv5, fully visible cells
    b_recall_egg: float = 0.70
    b_recall_larva: float = 0.82
    b_false_positive: float = 0.20  # Table 6 pre-noise rate of "open brood" for other cells
    c_recall: float = 0.918  # Table 5
    c_false_positive: float = 0.0147  # precision 0.911 at Table A.10's class balance
    c_recall_occluded: float = 0.3  # a bee on a capped cell hides most of the capping
    e_recall: float = 0.989  # Table 5
    e_right_cell: float = 212.0 / 218.0  # §5.5.3
    e_false_candidate_ratio: float = 170.0 / 220.0  # false / true candidates (§5.5.3)
    e_false_positive: float = 0.01
    score_spread: float = 1.5  # logit-scale sd of classifier scores
    t0: str = "2024-08-15T00:00:00"


@dataclasses.dataclass(frozen=True)
class Truth:
    """What really happened in a simulated season (cells indexed as in the season file).

    Attributes:
        obs_class: ``(M,)`` true class (0-3) of the observed cell at each observation.
        obs_correct_cell: ``(M,)`` for E rows, whether the event was positioned on the right cell.
        obs_visible: ``(M,)`` for B and C rows, whether no bee occluded the cell (what a human
            annotator of the image could see); False for E rows.
        cell_drone, cell_zone: ``(N,)`` cell type and zone.
        layings: dict of ``(L,)`` arrays, one row per egg: cell, t_lay, drone, t_larva,
            t_capped, t_end, fate (``FATE_NAMES``), detected (an E row was emitted).
        daily_t: ``(D,)``; daily_counts: ``(D, 4)`` true number of map cells per class.
        egg_cannibalism_rate: share of eggs laid in ``[0, days - 13]`` never capped.
    """

    obs_class: np.ndarray
    obs_correct_cell: np.ndarray
    obs_visible: np.ndarray
    cell_drone: np.ndarray
    cell_zone: np.ndarray
    layings: dict
    daily_t: np.ndarray
    daily_counts: np.ndarray
    egg_cannibalism_rate: float
    config: dict


def _scores(rng, positive: np.ndarray, spread: float, tpr, fpr, noise: np.ndarray | None = None) -> np.ndarray:
    """Logit-normal scores with P(score > 0.5) = tpr for positives and fpr for negatives;
    ``noise``: the standard normal draws to use (drawn here if None)."""
    mu = np.where(positive, spread * ndtri(np.asarray(tpr)), spread * ndtri(np.asarray(fpr)))
    noise = rng.standard_normal(positive.shape) if noise is None else noise
    return expit(mu + spread * noise).astype(np.float32)


def _lay_eggs(cfg: SeasonConfig, rng, xy, zone, drone):
    """The queen's laying behaviours from ``-burn_in`` to ``days``.

    She lays only into clean, free nest cells, so a crowded nest limits her rate.

    Returns:
        eggs: dict of per-egg arrays (cell, t_lay, drone, t_larva, t_capped, t_end, fate);
        dry: ``(cell, t)`` arrays of laying behaviours that left no egg;
        backfilled: ``(K,)`` time each cell was back-filled with nectar (inf: never).
    """
    on_rim = (zone == NEST) & (nest_radius(xy, cfg.layout) > cfg.backfill_rim)
    backfilled = np.full(len(xy), np.inf)
    nest = np.flatnonzero(zone == NEST)
    tree = cKDTree(xy[nest])
    free_at = np.full(len(xy), -np.inf)
    start, end = -cfg.burn_in_days, cfg.days
    times = np.sort(rng.uniform(start, end, rng.poisson(cfg.eggs_per_day * (end - start))))
    pos = xy[nest[rng.integers(len(nest))]].copy()
    heading = rng.uniform(0, 2 * np.pi)
    eggs, dry = [], []
    for t in times:
        cand = []
        for _ in range(20):  # walk until an empty nest cell is within reach
            heading += (1 - cfg.queen_persistence) * rng.uniform(-np.pi, np.pi) * 3
            pos = pos + cfg.queen_step_mm * np.array([np.cos(heading), np.sin(heading)])
            near = tree.query_ball_point(pos, cfg.laying_reach_mm)
            cand = [nest[i] for i in near if free_at[nest[i]] <= t]
            if cand:
                break
            if not near:  # she left the nest: she walks back in elsewhere
                pos = xy[nest[rng.integers(len(nest))]].copy()
        if not cand:  # nothing free around her: she crosses the nest to a free cell
            free = nest[free_at[nest] <= t]
            if not len(free):
                continue
            cand = [free[rng.integers(len(free))]]
            pos = xy[cand[0]].copy()
        c = cand[int(np.argmin(np.linalg.norm(xy[cand] - pos, axis=1)))]
        if rng.random() < cfg.dry_laying_share:
            dry.append((c, t))
            continue
        row = _develop(cfg, rng, c, t, bool(drone[c]))
        eggs.append(row)
        free_at[c] = row[5] + cfg.cleaning_days  # t_end
        if cfg.cleaning_extra_days > 0:
            free_at[c] += rng.exponential(cfg.cleaning_extra_days)
        if cfg.backfill_share > 0 and on_rim[c] and rng.random() < cfg.backfill_share:
            backfilled[c], free_at[c] = free_at[c], np.inf  # nectar from now on: never laid in again
    names = ("cell", "t_lay", "drone", "t_larva", "t_capped", "t_end", "fate")
    cols = list(zip(*eggs)) if eggs else [[]] * len(names)
    eggs_d = {k: np.asarray(v, dtype=np.int64 if k in ("cell", "fate") else
                            bool if k == "drone" else np.float64) for k, v in zip(names, cols)}
    dry_a = np.asarray(dry, dtype=np.float64).reshape(-1, 2)
    return eggs_d, (dry_a[:, 0].astype(np.int64), dry_a[:, 1]), backfilled


def _develop(cfg, rng, cell, t, is_drone):
    """One egg's development and fate: (cell, t, drone, t_larva, t_capped, t_end, fate)."""
    sd = cfg.duration_sd
    d_egg = max(0.5, cfg.egg_days + sd * rng.standard_normal())
    d_larva = max(1.0, cfg.larva_days[is_drone] + sd * rng.standard_normal())
    d_capped = max(2.0, cfg.capped_days[is_drone] + sd * rng.standard_normal())
    t_larva, t_capped = t + d_egg, t + d_egg + d_larva
    u = rng.random(3)
    if u[0] < cfg.egg_cannibalism:
        fate, t_end = FATE_EGG, t + rng.uniform(0, d_egg)
    elif u[1] < cfg.larva_cannibalism:
        fate, t_end = FATE_LARVA, t_larva + rng.uniform(0, d_larva)
    elif u[2] < cfg.capped_cannibalism:
        fate, t_end = FATE_CAPPED, t_capped + rng.uniform(0, d_capped)
    else:
        fate, t_end = FATE_EMERGED, t_capped + d_capped
    return (cell, t, is_drone, t_larva, t_capped, t_end, fate)


def latest_laying(layings: dict, cell: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's latest laying on its cell at or before its time (vectorised over rows).

    Args:
        layings: ``truth.layings``; cell, t: ``(M,)`` the rows' cells and times.

    Returns:
        ``(M,)`` indices into ``layings`` and ``(M,)`` bool: whether the row has such a laying
        (where not, its index is some other laying's).
    """
    key_l = layings["cell"] * 1e4 + (layings["t_lay"] + 1e3)
    order = np.argsort(key_l)
    idx = np.searchsorted(key_l[order], cell * 1e4 + (t + 1e3), side="right") - 1
    j = order[np.clip(idx, 0, None)]
    return j, (idx >= 0) & (layings["cell"][j] == cell)


def class_at(layings: dict, cell: np.ndarray, t: np.ndarray) -> np.ndarray:
    """True class of ``cell`` at time ``t`` (vectorised over rows)."""
    j, ok = latest_laying(layings, cell, t)
    cls = np.full(t.shape, S.OTHER, dtype=np.uint8)
    lay, larva, capped, end = (layings[k][j] for k in ("t_lay", "t_larva", "t_capped", "t_end"))
    alive = ok & (t >= lay) & (t < end)
    cls[alive & (t < larva)] = S.EGG
    cls[alive & (t >= larva) & (t < capped)] = S.LARVA
    cls[alive & (t >= capped)] = S.CAPPED
    return cls


def _honey_capping_times(cfg: SeasonConfig, rng, capped_honey: np.ndarray, backfilled: np.ndarray) -> np.ndarray:
    """``(K,)`` time each cell's honey is capped (inf: never; -inf: capped before the season).

    Capped honey is never seen open, so it enters the map only if it was capped during the
    season (``honey_capping_share``) or back-filled brood cells are capped later on."""
    t = np.where(capped_honey, -np.inf, np.inf)
    if cfg.honey_capping_share > 0:
        late = capped_honey & (rng.random(len(t)) < cfg.honey_capping_share)
        t[late] = rng.uniform(0.0, cfg.days, late.sum())
    if np.isfinite(cfg.backfill_capping_days):
        filled = np.isfinite(backfilled)
        t[filled] = backfilled[filled] + rng.exponential(cfg.backfill_capping_days, filled.sum())
    return t


def _persist_within_scans(values: np.ndarray, pair_cell: np.ndarray, scans: int, persistence: float,
                          rng) -> np.ndarray:
    """A cell's later images within one scan keep the first image's value (its occlusion: a
    bee sits for minutes; its classifier noise: the same cell looks the same minutes later)
    with probability ``persistence``.  ``values``: ``(scans * pairs,)``, scan-major.  At 0 it
    returns ``values`` and draws nothing, so a world without persistence keeps its stream."""
    if persistence <= 0:
        return values
    v = values.reshape(scans, len(pair_cell))
    first = np.r_[True, pair_cell[1:] != pair_cell[:-1]]
    head = np.maximum.accumulate(np.where(first, np.arange(len(pair_cell)), 0))
    keep = rng.random(v.shape) < persistence
    return np.where(keep & ~first, v[:, head], v).ravel()


def simulate_season(cfg: SeasonConfig = SeasonConfig(), seed: int = 0) -> tuple[Season, Truth]:
    """Simulate one comb side for ``cfg.days`` days.

    Returns:
        The season (cells detected at least once, their observation stream) and its truth.
    """
    rng = np.random.default_rng(seed)
    xy, radius, drone, zone, capped_honey = build_comb(cfg.layout, rng)
    eggs, (dry_cell, dry_t), backfilled = _lay_eggs(cfg, rng, xy, zone, drone)
    rest = np.stack(tracked_bouts(cfg.days, cfg.tracked_share, cfg.tracked_bout_minutes, rng))
    down = downtime_windows(cfg.days, cfg.downtimes, cfg.downtime_days, rng)
    tile_t = tile_times(cfg.days, cfg.full_scans, rest, down)
    n_all = len(xy)
    honey_capped_at = _honey_capping_times(cfg, rng, capped_honey, backfilled)

    # Each cell is imaged once per tile that holds it, in every full scan, at the tile's time.
    pair_cell, pair_tile = tiles_of_cells(xy, cfg.layout, cfg.tile_overlap)
    t_img = tile_t[:, pair_tile].ravel()  # (scans * pairs,)
    c_img = np.tile(pair_cell, cfg.full_scans)
    cls = class_at(eggs, c_img, t_img)
    honey_capped = t_img >= honey_capped_at[c_img]
    open_cell = (cls != S.CAPPED) & ~honey_capped
    occl = np.where(zone[c_img] == NEST, cfg.occlusion_nest, cfg.occlusion_elsewhere)
    visible = rng.random(t_img.shape) >= occl
    visible = _persist_within_scans(visible, pair_cell, cfg.full_scans, cfg.occlusion_persistence, rng)
    detected = open_cell & visible & (rng.random(t_img.shape) < cfg.detection_recall)
    first_seen = np.full(n_all, np.inf)
    np.minimum.at(first_seen, c_img[detected], t_img[detected])
    in_map = t_img >= first_seen[c_img]  # a cell is in the map from its first detection on
    b_rows, c_rows = detected & in_map, ~detected & in_map
    b_tpr = np.where(cls == S.EGG, cfg.b_recall_egg, cfg.b_recall_larva)
    def image_noise():
        # each image's classifier noise, kept between a scan's images of a cell; drawn in this
        # order, a world without score_persistence has the stream it always had
        z = rng.standard_normal(t_img.shape)
        return _persist_within_scans(z, pair_cell, cfg.full_scans, cfg.score_persistence, rng)

    b_score = _scores(rng, (cls == S.EGG) | (cls == S.LARVA), cfg.score_spread, b_tpr, cfg.b_false_positive,
                      image_noise())
    c_tpr = np.where(visible, cfg.c_recall, cfg.c_recall_occluded)
    c_fpr = np.where(honey_capped, cfg.c_capped_honey, cfg.c_false_positive)
    c_score = _scores(rng, cls == S.CAPPED, cfg.score_spread, c_tpr, c_fpr, image_noise())

    # Egg-laying candidates while the queen is tracked.
    lay_cell = np.concatenate([eggs["cell"], dry_cell])
    lay_t = np.concatenate([eggs["t_lay"], dry_t])
    seen = (lay_t >= 0) & is_tracked(lay_t, rest, down) & (lay_t >= first_seen[lay_cell])
    n_eggs = len(eggs["cell"])
    detected_egg = np.zeros(n_eggs, bool)
    detected_egg[np.flatnonzero(seen[:n_eggs])] = True
    e_cell, e_t = lay_cell[seen], lay_t[seen]
    right = rng.random(e_cell.shape) < cfg.e_right_cell
    mapped = np.flatnonzero(np.isfinite(first_seen))
    tree = cKDTree(xy[mapped])
    _, nb = tree.query(xy[e_cell], k=3)
    wrong = mapped[nb[np.arange(len(e_cell)), rng.integers(1, 3, len(e_cell))]]
    e_cell = np.where(right, e_cell, wrong)
    e_score = _scores(rng, np.ones(e_cell.shape, bool), cfg.score_spread, cfg.e_recall, 0.5)
    e_conf = np.where(right, rng.beta(8, 2, e_cell.shape), rng.beta(3, 3, e_cell.shape)).astype(np.float32)
    n_false = rng.poisson(cfg.e_false_candidate_ratio * len(e_cell))
    f_t = rng.uniform(0, cfg.days, n_false)
    f_t = f_t[is_tracked(f_t, rest, down)]
    f_cell = mapped[rng.integers(0, len(mapped), f_t.shape)]
    keep_f = f_t >= first_seen[f_cell]
    f_t, f_cell = f_t[keep_f], f_cell[keep_f]
    f_score = _scores(rng, np.zeros(f_t.shape, bool), cfg.score_spread, 0.5, cfg.e_false_positive)
    f_conf = rng.beta(3, 3, f_t.shape).astype(np.float32)

    t = np.concatenate([t_img[b_rows], t_img[c_rows], e_t, f_t])
    cell = np.concatenate([c_img[b_rows], c_img[c_rows], e_cell, f_cell])
    sensor = np.concatenate([np.full(b_rows.sum(), SENSOR_B), np.full(c_rows.sum(), SENSOR_C),
                             np.full(len(e_t), SENSOR_E), np.full(len(f_t), SENSOR_E)]).astype(np.uint8)
    score = np.concatenate([b_score[b_rows], c_score[c_rows], e_score, f_score])
    conf = np.concatenate([np.ones(b_rows.sum() + c_rows.sum(), np.float32), e_conf, f_conf])
    correct = np.concatenate([np.ones(b_rows.sum() + c_rows.sum(), bool), right, np.zeros(len(f_t), bool)])
    seen_clearly = np.concatenate([visible[b_rows], visible[c_rows], np.zeros(len(e_t) + len(f_t), bool)])
    order = np.argsort(t, kind="stable")
    new_index = np.full(n_all, -1)
    new_index[mapped] = np.arange(len(mapped))
    obs = Observations.from_arrays(t[order], new_index[cell[order]], sensor[order], score[order], conf[order])
    season = Season(xy[mapped], radius[mapped], obs, np.zeros(len(mapped), np.int8), cfg.t0)

    in_season = eggs["t_lay"] >= -cfg.larva_days[1] - cfg.capped_days[1] - cfg.egg_days
    lay = {k: v[in_season] for k, v in eggs.items()}
    lay["detected"] = detected_egg[in_season]
    lay_map = new_index[lay["cell"]]
    lay = {k: v[lay_map >= 0] for k, v in lay.items()}
    lay["cell"] = new_index[lay["cell"]]
    days = np.arange(1.0, np.floor(cfg.days) + 2)
    grid_c = np.tile(np.arange(len(mapped)), len(days))
    grid_cls = class_at(lay, grid_c, np.repeat(days, len(mapped)))
    counts = np.stack([np.bincount(row, minlength=4) for row in grid_cls.reshape(len(days), -1)])
    window = (lay["t_lay"] >= 0) & (lay["t_lay"] <= cfg.days - 13.0)
    rate = float(np.mean(lay["fate"][window] <= FATE_LARVA)) if window.any() else float("nan")
    truth = Truth(class_at(lay, obs.cell, obs.t), correct[order], seen_clearly[order], drone[mapped],
                  zone[mapped], lay, days, counts.astype(np.float64), rate, _config_dict(cfg))
    return season, truth


def _config_dict(cfg: SeasonConfig) -> dict:
    d = dataclasses.asdict(cfg)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def write_truth(path, truth: Truth) -> None:
    """Write a ``Truth`` next to its season file (HDF5, atomically; see docs/formats.md)."""
    import json

    from .season import atomic_h5

    with atomic_h5(path) as f:
        f.attrs.update(format="beefilter.truth", version=1, time_unit="day",
                       egg_cannibalism_rate=truth.egg_cannibalism_rate,
                       config=json.dumps(truth.config), fate_names=json.dumps(FATE_NAMES))
        f["observations/class"] = truth.obs_class.astype(np.uint8)
        f["observations/correct_cell"] = truth.obs_correct_cell.astype(bool)
        f["observations/visible"] = truth.obs_visible.astype(bool)
        f["cells/drone"] = truth.cell_drone.astype(bool)
        f["cells/zone"] = truth.cell_zone.astype(np.int8)
        for k, v in truth.layings.items():
            f[f"layings/{k}"] = v
        f["daily/t"] = truth.daily_t
        f["daily/counts"] = truth.daily_counts
