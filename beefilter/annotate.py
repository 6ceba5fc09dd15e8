"""The retrospective annotation scheme of §5.4 / Fig. 11.

Capped brood is easy to see, so annotators first mark the capped cells among the images of
cells the map expected but did not detect (sensor C rows); from each capped sequence they
label the cell's earlier open-cell images (sensor B rows) with the development stages:

(a) no egg-laying detected before the capping: images from 8 days before capping are
    annotated (egg until 5.5 days before, "any open brood" around the egg/larva transition,
    larva in the last 4.5 days); images 10 to 8 days before are excluded (a drone's open
    stage is two days longer);
(b) an egg-laying event within 13 days before the capping: all images from the laying to the
    capping (egg for 2.5 days, any open brood until 3.5, larva after);
(c) an egg-laying event not followed by capping: the next two days are egg, the third is
    excluded.
Every other open-cell image is *other*.  C images that show no capping (occluded cells,
capped honey) are not states and get no label, as in Table A.10.

``annotate`` takes which C images show capped brood (``capped_sighting``): a person's
judgement on real data, the simulator's truth (capped and not occluded) on simulated seasons.
"""
from __future__ import annotations

import numpy as np

from .observations import Observations
from .season import Annotations
from .sensors import SENSOR_B, SENSOR_C, SENSOR_E

OTHER, EGG, LARVA, CAPPED, ANY_OPEN = 0, 1, 2, 3, 4
EXCLUDED = -1
SEQUENCE_GAP = 3.0  # capped sightings further apart than this start a new capped sequence


def capped_sequence_starts(obs: Observations, capped_sighting: np.ndarray) -> dict[int, np.ndarray]:
    """Per cell, the time of the first sighting of each capped sequence."""
    rows = np.flatnonzero(capped_sighting)
    starts: dict[int, list[float]] = {}
    last: dict[int, float] = {}
    for r in rows:  # time-sorted
        c, t = int(obs.cell[r]), float(obs.t[r])
        if c not in last or t - last[c] > SEQUENCE_GAP:
            starts.setdefault(c, []).append(t)
        last[c] = t
    return {c: np.asarray(v) for c, v in starts.items()}


def annotate(obs: Observations, capped_sighting: np.ndarray, cells: np.ndarray | None = None) -> tuple[Annotations, np.ndarray]:
    """Labels of §5.4 for the observations of ``cells`` (all cells by default).

    Returns:
        The annotations (label 0-4 per annotated row) and ``(A,)`` the observation row of each.
    """
    label = np.full(len(obs), EXCLUDED)
    is_b = obs.sensor == SENSOR_B
    chosen = np.ones(len(obs), bool) if cells is None else np.isin(obs.cell, cells)
    label[is_b & chosen] = OTHER
    label[(obs.sensor == SENSOR_C) & capped_sighting & chosen] = CAPPED
    laying = (obs.sensor == SENSOR_E) & (obs.score > np.float32(0.5))
    starts = capped_sequence_starts(obs, capped_sighting)
    by_cell = {c: np.flatnonzero(chosen & (obs.cell == c)) for c in np.unique(obs.cell[chosen])}
    for c, rows in by_cell.items():
        b_rows = rows[is_b[rows]]
        tb = obs.t[b_rows]
        lays = obs.t[rows[laying[rows]]]
        caps = starts.get(int(c), np.zeros(0))
        used_lays = set()
        for tc in caps:
            prior = lays[(lays < tc) & (lays >= tc - 13.0)]
            if prior.size:
                e = prior.max()
                used_lays.add(float(e))
                rel = tb - e
                sel = (tb >= e) & (tb < tc)
                label[b_rows[sel & (rel < 2.5)]] = EGG
                label[b_rows[sel & (rel >= 2.5) & (rel < 3.5)]] = ANY_OPEN
                label[b_rows[sel & (rel >= 3.5)]] = LARVA
            else:
                before = tc - tb
                label[b_rows[(before > 5.5) & (before <= 8.0)]] = EGG
                label[b_rows[(before > 4.5) & (before <= 5.5)]] = ANY_OPEN
                label[b_rows[(before > 0) & (before <= 4.5)]] = LARVA
                label[b_rows[(before > 8.0) & (before <= 10.0)]] = EXCLUDED
        for e in lays:
            if float(e) in used_lays or ((caps > e) & (caps <= e + 13.0)).any():
                continue
            rel = tb - e
            label[b_rows[(rel >= 0) & (rel < 2.0)]] = EGG
            label[b_rows[(rel >= 2.0) & (rel < 3.0)]] = EXCLUDED
    rows = np.flatnonzero(label >= 0)
    return Annotations(obs.t[rows], obs.cell[rows], label[rows].astype(np.uint8)), rows


def label_accuracy(labels: np.ndarray, true_class: np.ndarray) -> dict[str, float]:
    """How often each annotation label agrees with the true class (4 = egg or larva)."""
    out = {}
    for lab, name in ((OTHER, "other"), (EGG, "egg"), (LARVA, "larva"), (CAPPED, "capped_brood"),
                      (ANY_OPEN, "any_open_brood")):
        sel = labels == lab
        ok = np.isin(true_class[sel], (EGG, LARVA)) if lab == ANY_OPEN else true_class[sel] == lab
        out[name] = float(ok.mean()) if sel.any() else float("nan")
        out[f"n_{name}"] = int(sel.sum())
    return out
