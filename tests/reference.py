"""A deliberately simple reference filter, written straight from the paper.

One cell, one event at a time, numpy float64, readable over fast.  It shares nothing
with the engine but the documented state order and the documented choices of
``beefilter.sensors`` (outcome thresholds, C's gate on the predicted belief, the
uncertainty as a uniform mixture over 43 states).  Paper: §4.4.1 Eq. 2-5, §5.5.
"""
from __future__ import annotations

import math

import numpy as np

# beefilter.untracked's: a gap of over this many days between consecutive rows of the comb is a
# down-time of the robot, whose days carry no day weight
UNTRACKED_GAP_DAYS = 0.75

# State layout of Table 2 (same documented order as beefilter.states).
LAYOUT = [("other", 1), ("egg", 3), ("larva_w", 5), ("larva_d", 7), ("capped_w", 13), ("capped_d", 14)]
START = {}
_i = 0
for _name, _n in LAYOUT:
    START[_name] = _i
    _i += _n
N_STATES = _i
CLASS_OF = np.zeros(N_STATES, dtype=int)
for _name, _cls in (("egg", 1), ("larva_w", 2), ("larva_d", 2), ("capped_w", 3), ("capped_d", 3)):
    CLASS_OF[START[_name]:START[_name] + dict(LAYOUT)[_name]] = _cls


def transition_matrix(p) -> np.ndarray:
    """Dense 43x43 chain of §4.4.1, rows = from, columns = to."""
    T = np.zeros((N_STATES, N_STATES))
    T[0, 0] = 1.0 - p["egg_emergence"]
    T[0, START["egg"]] = p["egg_emergence"]

    def stage(name, n, total, next_states, early=0.0):
        c = 1.0 - (1.0 - total) ** (1.0 / n)  # Eq. 5: 1 - (1 - c)^n = total
        s = START[name]
        for d in range(n):
            T[s + d, 0] += c
            if d == n - 2:  # the adult may leave a day early: one more way to *other*
                T[s + d, 0] += (1.0 - c) * early
                T[s + d, s + d + 1] += (1.0 - c) * (1.0 - early)
            elif d < n - 1:
                T[s + d, s + d + 1] += 1.0 - c
            else:
                for target, share in next_states:
                    T[s + d, target] += (1.0 - c) * share

    r = p["worker_drone_ratio"]
    stage("egg", 3, p["egg_cannibalism"], [(START["larva_w"], r / (r + 1)), (START["larva_d"], 1 / (r + 1))])
    stage("larva_w", 5, p["larva_cannibalism"], [(START["capped_w"], 1.0)])
    stage("larva_d", 7, p["larva_cannibalism"], [(START["capped_d"], 1.0)])
    early = p.get("early_emergence", 0.0)
    stage("capped_w", 13, p["capped_cannibalism"], [(0, 1.0)], early)  # emergence of the adult
    stage("capped_d", 14, p["capped_cannibalism"], [(0, 1.0)], early)
    return T


def class_probs(b: np.ndarray) -> np.ndarray:
    return np.array([b[CLASS_OF == k].sum() for k in range(4)])


# Scores are float32 in the season file; thresholds are compared at that precision.
HALF, HIGH = np.float32(0.5), np.float32(0.8)


def likelihood(p, sensor: int, score: np.float32, conf: float) -> np.ndarray:
    """p(z | state) for one observation (Tables 6-8 with the documented choices)."""
    per_class = np.zeros(4)  # other, egg, larva, capped
    if sensor == 0:  # B: open brood vs other, capped cells get the "no observation" leak
        n = p["b_noise"]
        brood = (1 - n) * p["b_open_given_brood"] + n / 2
        other = (1 - n) * p["b_open_given_other"] + n / 2
        if score > HALF:
            per_class[:] = [other, brood, brood, p["b_given_capped"]]
        else:
            per_class[:] = [1 - other, 1 - brood, 1 - brood, p["b_given_capped"]]
        return per_class[CLASS_OF]
    if sensor == 1:  # C: capped vs otherwise
        n = p["c_noise"]
        cap = (1 - n) * p["c_capped_given_capped"] + n / 2
        oth = (1 - n) * p["c_capped_given_other"] + n / 2
        per_class[:] = [oth, oth, oth, cap] if score > HALF else [1 - oth, 1 - oth, 1 - oth, 1 - cap]
        return per_class[CLASS_OF]
    row = np.full(N_STATES, p["e_given_other"])
    row[START["egg"]] = conf * p["e_correct"] + (1 - conf) * p["e_incorrect"]
    return row


class ReferenceCell:
    """One map cell: its belief and its clock.

    The time of the last prediction is ``anchor + days_done``: the anchor is the first
    observation or the last egg-laying reset, and whole days are counted from it.
    """

    def __init__(self, c_if_capped: float = HIGH, start: np.ndarray | None = None):
        self.c_if_capped = c_if_capped  # beefilter.params.Gates.c_if_capped (inf: the paper's gate)
        self.start = np.full(N_STATES, 1.0 / N_STATES) if start is None else start  # the first belief
        self.belief = None
        self.anchor = None
        self.days_done = 0

    def days_to(self, t: float) -> int:
        return math.floor(t - self.anchor) - self.days_done

    def predicted(self, t: float, T: np.ndarray) -> np.ndarray:
        b = self.belief.copy()
        for _ in range(self.days_to(t)):
            b = b @ T
        return b

    def observe(self, p, T, t, sensor, score, conf) -> np.ndarray:
        if self.belief is None:  # uniform initialisation at the first observation (the paper)
            self.belief = self.start.copy()
            self.anchor, self.days_done, self.first_t = t, 0, t
        k = self.days_to(t)
        for _ in range(k):  # Eq. 2 once per whole day
            self.belief = self.belief @ T
        self.days_done += k
        cls = int(np.argmax(class_probs(self.belief)))
        if sensor == 0:
            use = True
        elif sensor == 1:
            use = (cls == 2 and score > HALF) or (cls != 3 and score > HIGH) or (cls == 3 and score > self.c_if_capped)
        else:
            use = score > HALF
        if use:
            u = p["uncertainty"]
            b = (1 - u) * self.belief + u / N_STATES
            post = b * likelihood(p, sensor, score, conf)  # Eq. 3
            self.belief = post / post.sum() if post.sum() > 1e-300 else b
            if sensor == 2:
                self.anchor, self.days_done = t, 0  # egg-laying resets the clock (§5.5.3)
        return class_probs(self.belief)


def generative_likelihood(p, sensor: int, score: np.float32, conf: float, repeat: bool = False,
                          untracked: bool = False) -> np.ndarray:
    """p(row | state) of beefilter.generative, written from its docstring: Tables 6-8 with
    negative outcomes, times detection (B) / miss (C) and candidate (E) factors; ``repeat``:
    a positive E row after another in the same clock step, a candidate that found no laying
    (r on egg day 1, whose day carried no 1 - r); ``untracked``: an E row in a clock step that
    carried no day weight (the robot down), so q on egg day 1 (r for a repeat) and r elsewhere."""
    capped = CLASS_OF == 3
    q, r = p["laying_seen"], p["false_candidate_rate"]
    if sensor == 0:
        row = likelihood(p, 0, score, conf)
        row[~capped] *= p["open_detection"]
        return row
    if sensor == 1:
        row = likelihood(p, 1, score, conf)
        row[~capped] *= 1 - p["open_detection"]
        row[capped] *= max(1 - 2 * p["b_given_capped"], 0.0)
        return row
    if score > HALF:
        row = likelihood(p, 2, score, conf)
    else:
        row = np.full(N_STATES, 1 - p["e_given_other"])
        row[START["egg"]] = 1 - p["e_correct"] - p["e_incorrect"]
    if untracked:
        row = row * r
        row[START["egg"]] *= 1.0 if repeat else q / r  # egg day 1: r, or q
        return row
    row = row * r / (1 - r)
    row[START["egg"]] *= (1 - r) if repeat else (q / (1 - q)) / (r / (1 - r))  # egg day 1: r, or q / (1 - q)
    return row


def first_belief(p: dict, T: np.ndarray) -> np.ndarray:
    """A newly mapped cell under beefilter.generative: the chain's long-run distribution
    (a uniform belief after 256 days) mixed with *other* by new_cell_empty."""
    start = np.full(N_STATES, 1.0 / N_STATES) @ np.linalg.matrix_power(T, 256)
    w = p["new_cell_empty"]
    return (1 - w) * start / start.sum() + w * np.eye(N_STATES)[START["other"]]


def storage_likelihood(p, sensor: int, score: np.float32, conf: float, untracked: bool = False) -> np.ndarray:
    """p(row | storage cell), (open storage, capped honey, back-filled nectar): *other*'s entry
    of generative_likelihood, detected with storage_detection when open storage, with
    open_detection when back-filled (a nest cell), and as rarely as capped brood when capped;
    C scores capped honey as *other*, B as capped brood."""
    other = START["other"]
    open_ = generative_likelihood({**p, "open_detection": p["storage_detection"]}, sensor, score, conf,
                                  untracked=untracked)[other]
    if sensor == 0:
        honey = likelihood(p, 0, score, conf)[START["capped_w"]]
    elif sensor == 1:
        honey = likelihood(p, 1, score, conf)[other] * max(1 - 2 * p["b_given_capped"], 0.0)
    else:
        honey = generative_likelihood(p, 2, score, conf, untracked=untracked)[other]
    filled = generative_likelihood(p, sensor, score, conf, untracked=untracked)[other]
    return np.array([open_, honey, filled])


class GenerativeCell(ReferenceCell):
    """A cell under beefilter.generative: a nest cell with probability nest_share, whose first
    belief is the long-run distribution mixed with *other* (new_cell_empty), each whole day
    weighted by "no E row" (1 - laying_seen entering egg day 1, 1 - false_candidate_rate
    elsewhere); or else a storage cell, *other* for ever: open storage, detected with
    storage_detection and capped as honey with honey_capping; or back-filled nectar, which each
    day takes in backfill_share of the nest cells emptied that day and is capped as honey with
    backfill_capping (capped honey stays capped).
    Every row integrated, no uniform mixture; a positive E resets the clock.  ``belief`` and
    ``store`` are the joint weights of the nest states and of the storage lanes (open, honey,
    back-filled)."""

    def __init__(self, p, start: np.ndarray | None = None, windows=()):
        super().__init__()
        self.windows = list(windows)  # (start, end) of the robot's down-times: untracked days
        self.first = start  # (46,) nest states and storage lanes at the first row, or None for the model's
        self.w = np.full(N_STATES, 1 - p["false_candidate_rate"])
        self.w[START["egg"]] = 1 - p["laying_seen"]
        self.keep = 1 - p["false_candidate_rate"]
        self.fill = p.get("backfill_share", 0.0)
        self.capping = p.get("honey_capping", 0.0)
        self.filled_capping = p.get("backfill_capping", 0.0)
        self.echo = p.get("scan_echo", 0.0)
        self.last = {}  # sensor (B 0, C 1) -> (time, positive) of the cell's last row of it

    def untracked(self, j: int) -> bool:
        """The step that day j of the clock starts (from anchor + j + 1 to anchor + j + 2) has its
        midpoint in a down-time: the prediction into it carries no weight."""
        mid = self.anchor + j + 1.5
        return any(a <= mid < b for a, b in self.windows)

    def day(self, b: np.ndarray, store: np.ndarray, T: np.ndarray, untracked: bool = False
            ) -> tuple[np.ndarray, np.ndarray]:
        """One whole day: the nest's step and weight (none on an untracked day); of the cells
        it empties (a brood state to *other*), the back-filled share goes to the back-filled
        lane instead, weighted like *other*; open storage is capped as honey with honey_capping,
        back-filled nectar with backfill_capping."""
        o = START["other"]
        w = np.ones(N_STATES) if untracked else self.w
        keep = 1.0 if untracked else self.keep
        flow = self.fill * w[o] * (b @ T[:, o] - b[o] * T[o, o])
        b = (b @ T) * w
        b[o] -= flow
        open_, honey, filled = store
        h, f = self.capping, self.filled_capping
        return b, np.array([open_ * (1 - h) * keep, (honey + open_ * h + filled * f) * keep,
                            filled * (1 - f) * keep + flow])

    def folded(self, nest: np.ndarray, store: np.ndarray) -> np.ndarray:
        b = nest.copy()
        b[START["other"]] += store.sum()
        return b / b.sum()

    def predicted(self, t: float, T: np.ndarray) -> np.ndarray:
        b, store = self.belief.copy(), self.store.copy()
        for j in range(self.days_to(t)):
            b, store = self.day(b, store, T, self.untracked(self.days_done + j))
        return self.folded(b, store)

    def state(self) -> np.ndarray:
        return self.folded(self.belief, self.store)

    def observe(self, p, T, t, sensor, score, conf) -> np.ndarray:
        if self.belief is None:
            if self.first is None:
                self.belief = p["nest_share"] * first_belief(p, T)
                self.store = np.array([1 - p["nest_share"], 0.0, 0.0])
            else:
                self.belief, self.store = self.first[:N_STATES].copy(), self.first[N_STATES:N_STATES + 3].copy()
            # the first clock step is weighted like any day: no E row, but for the step's own
            self.belief, self.store = self.belief * self.w, self.store * self.keep
            self.anchor, self.days_done, self.first_t, self.laid = t, 0, t, False
            self.first_step = True  # its weight is in the first belief
        k = self.days_to(t)
        for j in range(k):
            self.belief, self.store = self.day(self.belief, self.store, T, self.untracked(self.days_done + j))
        self.days_done += k
        self.laid = self.laid and k == 0
        self.first_step = self.first_step and k == 0
        positive_e = sensor == 2 and score > HALF
        # the step this row falls in, from anchor + days_done: untracked if its midpoint is in a down-time
        step_mid = self.anchor + self.days_done + 0.5
        untracked = not self.first_step and any(a <= step_mid < b for a, b in self.windows)
        nest = generative_likelihood(p, sensor, score, conf, repeat=positive_e and self.laid,
                                     untracked=sensor == 2 and untracked)
        store = storage_likelihood(p, sensor, score, conf, untracked=sensor == 2 and untracked)
        if sensor != 2:
            # an echo of the last row of its sensor in the scan (beefilter.echo): with
            # probability scan_echo the classifier repeats that row's outcome, else draws anew
            positive = bool(score > HALF)
            flipped = np.float32(0.0 if positive else 1.0)
            other_nest = generative_likelihood(p, sensor, flipped, conf)
            other_store = storage_likelihood(p, sensor, flipped, conf)
            before = self.last.get(sensor)
            if before is not None and t - before[0] < 0.05:
                e = self.echo
                same = before[1] == positive
                nest = (1 - e) * nest + (e * (nest + other_nest) if same else 0.0)
                store = (1 - e) * store + (e * (store + other_store) if same else 0.0)
            self.last[sensor] = (t, positive)
        post = self.belief * nest
        post_store = self.store * store
        z = post.sum() + post_store.sum()
        self.log_z = np.log(z)
        self.belief, self.store = post / z, post_store / z
        if positive_e:
            self.first_step = self.first_step and t == self.anchor  # a reset at the first row keeps its step
            self.anchor, self.days_done, self.laid = t, 0, True
        return class_probs(self.state())


def reference_replay(p: dict, num_cells: int, t, cell, sensor, score, conf, days, generative: bool = False,
                     c_if_capped: float = HIGH, long_run: bool = False, first=None):
    """Events in global time order; snapshots at each day boundary from obs strictly before.
    ``generative``: cells follow ``GenerativeCell`` instead of the paper's filter, and each
    observation's log normaliser is returned as a fourth output.  ``c_if_capped``: C's gate
    when the estimate is capped (``math.inf`` for the paper's gates).  ``long_run``: the paper's
    filter with ``first_belief`` as a new cell's belief (beefilter.model's ``long_run``).
    ``first``: ``(table (G, 46), group (N,))``, cell i's first belief is ``table[group[i]]``
    (its 43 brood states for the paper's filter)."""
    T = transition_matrix(p)
    start = first_belief(p, T) if long_run else None
    starts = [None] * num_cells if first is None else [np.asarray(first[0], np.float64)[g] for g in first[1]]
    # the robot's down-times: gaps of more than UNTRACKED_GAP_DAYS between consecutive rows of the stream
    windows = [(t[m - 1], t[m]) for m in range(1, len(t)) if t[m] - t[m - 1] > UNTRACKED_GAP_DAYS]
    cells = [GenerativeCell(p, starts[i], windows) if generative
             else ReferenceCell(c_if_capped, start if starts[i] is None else starts[i][:N_STATES])
             for i in range(num_cells)]
    posts = np.zeros((len(t), 4))
    log_z = np.zeros(len(t))
    daily = np.full((len(days), num_cells, 4), 0.25)
    d = 0
    for m in range(len(t)):
        while d < len(days) and days[d] <= t[m]:
            for i, c in enumerate(cells):
                if c.belief is not None:
                    daily[d, i] = class_probs(c.predicted(days[d], T))
            d += 1
        posts[m] = cells[cell[m]].observe(p, T, t[m], int(sensor[m]), np.float32(score[m]), float(conf[m]))
        log_z[m] = getattr(cells[cell[m]], "log_z", 0.0)
    for d in range(d, len(days)):
        for i, c in enumerate(cells):
            if c.belief is not None:
                daily[d, i] = class_probs(c.predicted(days[d], T))
    # The final state is the filter's at its clock: after the last event, which is the last
    # day boundary for cells observed before it.
    final = []
    for c in cells:
        if c.belief is None:
            final.append(np.full(N_STATES, 1 / N_STATES))
        elif len(days) and c.first_t < days[-1]:
            final.append(c.predicted(days[-1], T))
        else:
            final.append(c.state() if generative else c.belief)
    final = np.array(final)
    return (posts, daily, final, log_z) if generative else (posts, daily, final)
