"""Named parameters of the brood model and their readable JSON file.

``ModelParams`` holds every number of the transition model (§4.4.1) and the three sensor
models (§5.5, Tables 6-8) in their natural, readable space.  It is a frozen dataclass
registered as a JAX pytree, so it can be passed through ``jit``/``grad``/``vmap``.  The
registration waits for JAX to be imported (``_RegisterWhenJaxLoads``): reading, checking
and writing parameter files (``beefilter params``) needs only this module, and JAX costs a
fresh process seconds to import.

Sensor tables are parameterised as *classifier confusion rates before noise* plus the
noise weight, because that is how §5.5.1-5.5.2 build them ("a normalised confusion matrix
... we incorporated 20% of uniformly distributed noise"):

    p(open brood | egg or larva) = (1 - b_noise) * b_open_given_brood + b_noise / 2

The defaults are solved from the published tables so that the noisy rates equal Tables
6 and 7 exactly (0.848 / 0.257 for B, 0.872 / 0.166 for C).  Table 7 prints
``otherwise | capped = 0.127``; its column then sums to 0.999, a rounding in the paper:
we use the complement 0.128.

The gating thresholds of §5.5.2-5.5.3 are not parameters of the likelihood but decision
rules; they live in ``Gates`` and are never differentiated.
"""
from __future__ import annotations

import contextlib
import dataclasses
import importlib.abc
import importlib.util
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator


_NOISE_B = 0.2
_NOISE_C = 0.2


def _denoise(p: float, noise: float) -> float:
    return (p - noise / 2.0) / (1.0 - noise)


@dataclasses.dataclass(frozen=True)
class ModelParams:
    """All numeric parameters of the brood filter (natural space).

    Attributes (defaults from the paper):
        egg_cannibalism: total probability that an egg is removed during its 3-day stage (0.05, §4.4.1).
        larva_cannibalism: same for the larval stage (0.01).
        capped_cannibalism: same for the capped stage (0.001).
        egg_emergence: per-day probability that an *other* cell receives an egg (0.05); in the
            generative model, an *other* cell of the brood nest (``nest_share``).
        worker_drone_ratio: worker:drone odds at the egg→larva branch (20:1).
        early_emergence: probability that capped brood emerges one day before its stage's
            last day (at the end of capped day 12 of 13 for a worker, 13 of 14 for a drone).
            The paper's chain gives every stage its literature length exactly; development
            times spread by hours around it, and a chain with fixed lengths can explain an
            emptied cell before the last day only as capped-brood cannibalism.  Not in the
            paper: the default 0 is its chain, and a fit leaves it there unless asked to train
            it (``beefilter fit --train early_emergence``), starting from
            ``constrain.BOUNDARY_START``, since a logit cannot leave 0.
        uncertainty: weight of the uniform mixture added before each update ("5% uncertainty").
        b_open_given_brood: sensor B's pre-noise rate of "open brood" for egg/larva cells.
        b_open_given_other: sensor B's pre-noise rate of "open brood" for *other* cells.
        b_noise: uniform noise mixed into sensor B's 2x2 table (0.2, §5.5.1).
        b_given_capped: likelihood of either B outcome for a capped cell (bracketed 0.001, Table 6).
        c_capped_given_capped: sensor C's pre-noise rate of "capped" for capped cells.
        c_capped_given_other: sensor C's pre-noise rate of "capped" for egg/larva/other cells.
        c_noise: uniform noise mixed into sensor C's table (0.2, §5.5.2).
        e_correct: p(egg-laying, correct position | egg day 1) (0.808, Table 8).
        e_incorrect: p(egg-laying, incorrect position | egg day 1) (0.023, Table 8).
        e_given_other: p(egg-laying | any other state) (bracketed 0.001, Table 8).
        open_detection: probability that an imaged open cell (egg, larva, other) is detected,
            giving a B row, rather than missed (occluded by a bee or not found), giving a C row.
            The paper's filter never reads it: Table 6 leaves a missed open cell out of the
            model (its "no observation" entry is 0 for open classes).  Only the generative
            model does (``beefilter.generative``: the unsupervised objective and
            ``replay(filter="generative")``), and the belief of a cell not yet in the map
            (``beefilter.premap``).  Default 0.6: YOLOv5's recall is 0.905 on fully visible
            cells and 0.837 on partly occluded ones (Tables 3-4), and a cell under a bee is
            not detected at all, which the paper calls "a high level of occlusions" (§1)
            without a share; 0.6 assumes about a third of open cells covered per image.
            Across the simulated worlds (bees on 30-50 % of cells) it beat 0.905, 0.7 and
            0.5 (experiments/README.md, robustness); the unsupervised fit learns it.
        laying_seen: probability that a laying is recorded as a candidate E event at all (the
            queen tracked at the time and her stop found).  Table 8 is conditional on a
            candidate ("we do omit the performance of candidate selection", §5.5.3), so the
            paper's filter never reads it; the generative model needs it to score the days on
            which no E row came (``beefilter.generative``).  Default: the queen's tracked share,
            58.1% (§3.4).
        false_candidate_rate: probability per cell and day of a candidate E event on a cell
            where no egg is laid (a false candidate or a mispositioned one); generative model
            only.  Default: false candidates are 170/220 of the true ones
            (§5.5.3), about 1 650 beside the paper's 2 136 layings, over ~7 400 mapped cells
            and 25 days: 0.009.
        new_cell_empty: weight of *other* in a cell's belief at its first row, beside the
            chain's long-run distribution (generative model only, ``generative.first_belief``).
            A cell enters the map at its first detection, and capped brood is never detected,
            so a cell first seen mid-season has most often just emerged.  No published value:
            the default is the midpoint, and the unsupervised fit learns it.
        nest_share: probability that a newly mapped cell lies in the brood nest, where the
            chain runs; otherwise it is a storage cell (honey or pollen), *other* all season
            and never laid in (generative model only, ``generative.first_mixture``).  The
            paper's chain gives every cell one egg-emergence rate; averaged over storage
            cells it makes a quick relaying in the nest look rare.  No published value: the
            default is the midpoint.
        storage_detection: ``open_detection`` of a storage cell (bees crowd the brood nest,
            so its cells are occluded more often); generative model only.  Default: that of
            the nest.  A storage cell whose honey is capped is not detected at all; at 0.905
            a long run of misses made such a cell capped brood (capped F1 72 in the ``field``
            world against 95 at 0.6), and below ``open_detection`` storage explains the
            nest's misses instead.
        backfill_share: share of the cells emptied each day (brood emerged or removed) that
            bees back-fill with nectar, storage cells from then on (generative model only,
            ``generative``: the storage lane takes in that share of the day's inflow to *other*
            from brood states).  At the rim of a shrinking nest bees store nectar in emptied
            cells and later cap it: without this path the model can explain a cell that has just
            emerged and is then never detected again only by a new laying.  Default 0: the
            paper's chain, where no nest cell turns into storage; the unsupervised fit learns it.
        honey_capping: probability per day that the bees cap an open storage cell's honey
            (generative model only, ``generative.storage_matrix``).  Capped honey is not
            detected again, and C scores it as any cell that is not capped brood.
        backfill_capping: probability per day that the bees cap a back-filled cell's nectar
            (generative model only, ``generative.storage_matrix``).  Apart from
            ``honey_capping``: the comb's old storage cells stay open for weeks while nectar
            back-filled at the nest rim is capped days later, and one rate for both made a
            back-filled cell's silence look like brood laid unseen.  Default 0; the
            unsupervised fit learns it.
        scan_echo: probability that a B or C row repeats the outcome of the previous row of
            its sensor on the same cell in the same scan (less than ``echo.SCAN_DAYS`` before)
            instead of a fresh draw from Table 6 or 7 (generative model only,
            ``beefilter.echo``).  A scan's overlapping tiles image a cell minutes apart, and a
            classifier that errs on a cell's look errs again.  Default 0: the paper's rows,
            independent given the state; the unsupervised fit learns it.
    """

    egg_cannibalism: Any = 0.05
    larva_cannibalism: Any = 0.01
    capped_cannibalism: Any = 0.001
    egg_emergence: Any = 0.05
    worker_drone_ratio: Any = 20.0
    early_emergence: Any = 0.0
    uncertainty: Any = 0.05
    b_open_given_brood: Any = _denoise(0.848, _NOISE_B)
    b_open_given_other: Any = _denoise(0.257, _NOISE_B)
    b_noise: Any = _NOISE_B
    b_given_capped: Any = 0.001
    c_capped_given_capped: Any = _denoise(0.872, _NOISE_C)
    c_capped_given_other: Any = _denoise(0.166, _NOISE_C)
    c_noise: Any = _NOISE_C
    e_correct: Any = 0.808
    e_incorrect: Any = 0.023
    e_given_other: Any = 0.001
    open_detection: Any = 0.6
    laying_seen: Any = 0.581
    false_candidate_rate: Any = 0.009
    new_cell_empty: Any = 0.5
    nest_share: Any = 0.5
    storage_detection: Any = 0.6
    backfill_share: Any = 0.0
    honey_capping: Any = 0.0
    backfill_capping: Any = 0.0
    scan_echo: Any = 0.0

    def replace(self, **changes: Any) -> "ModelParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _register_pytree() -> None:
    import jax

    jax.tree_util.register_dataclass(ModelParams)


class _RegisterWhenJaxLoads(importlib.abc.MetaPathFinder):
    """Registers ``ModelParams`` right after ``jax`` itself has been imported, before anything
    can trace it: finds jax's own spec and wraps its loader's ``exec_module``."""

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        sys.meta_path.remove(self)  # once; the lookup below must not come back here
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            _register_pytree()

        spec.loader.exec_module = exec_then_register
        return spec


if "jax" in sys.modules:
    _register_pytree()
else:
    sys.meta_path.insert(0, _RegisterWhenJaxLoads())


@dataclasses.dataclass(frozen=True)
class Gates:
    """Decision thresholds on network scores (§5.5.2-5.5.3); fixed, not differentiable.

    Attributes:
        b_positive: a B score above this is the outcome "open brood", otherwise "other".
        c_if_larva: C is integrated when the current estimate is larva and the score exceeds this.
        c_otherwise: C is integrated when the estimate is not capped brood and the score exceeds this.
        c_if_capped: C is integrated when the estimate *is* capped brood and the score exceeds
            this.  The paper's gate never integrates C then (``math.inf``, ``PAPER_GATES``):
            the filter loses nothing, it already says capped, but the chain it leaves to the
            smoother and to Viterbi then holds no evidence that a capped cell is still capped.
            After the 5% uniform mixture has spread a cell's capped phase over all 27 capped
            states, the smoother puts its emergence anywhere in that silent stretch and turns
            the second half of many capped stages into *other*.  A confirming C row keeps
            them capped (``experiments/robustness.py``).
        e_positive: an E event is integrated (and resets the clock) only above this score.
    """

    b_positive: float = 0.5
    c_if_larva: float = 0.5
    c_otherwise: float = 0.8
    c_if_capped: float = 0.8
    e_positive: float = 0.5


PAPER_GATES = Gates(c_if_capped=math.inf)  # §5.5.2's gates exactly

# Allowed closed/open ranges: (low, high, low_inclusive, high_inclusive).
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "egg_cannibalism": (0.0, 1.0, True, False),
    "larva_cannibalism": (0.0, 1.0, True, False),
    "capped_cannibalism": (0.0, 1.0, True, False),
    "egg_emergence": (0.0, 1.0, True, True),
    "worker_drone_ratio": (0.0, math.inf, False, False),
    "early_emergence": (0.0, 1.0, True, False),
    "uncertainty": (0.0, 1.0, True, False),
    "b_open_given_brood": (0.0, 1.0, True, True),
    "b_open_given_other": (0.0, 1.0, True, True),
    "b_noise": (0.0, 1.0, True, True),
    "b_given_capped": (0.0, 1.0, True, True),
    "c_capped_given_capped": (0.0, 1.0, True, True),
    "c_capped_given_other": (0.0, 1.0, True, True),
    "c_noise": (0.0, 1.0, True, True),
    "e_correct": (0.0, 1.0, True, True),
    "e_incorrect": (0.0, 1.0, True, True),
    "e_given_other": (0.0, 1.0, True, True),
    "open_detection": (0.0, 1.0, True, True),
    "laying_seen": (0.0, 1.0, True, False),
    "false_candidate_rate": (0.0, 1.0, True, False),
    "new_cell_empty": (0.0, 1.0, True, True),
    "nest_share": (0.0, 1.0, True, True),
    "storage_detection": (0.0, 1.0, True, True),
    "backfill_share": (0.0, 1.0, True, False),
    "honey_capping": (0.0, 1.0, True, False),
    "backfill_capping": (0.0, 1.0, True, False),
    "scan_echo": (0.0, 1.0, True, False),
}
PARAM_NAMES = tuple(f.name for f in dataclasses.fields(ModelParams))
assert set(_RANGES) == set(PARAM_NAMES)


def param_range(name: str) -> tuple[float, float]:
    """``(low, high)``: the edges of parameter ``name``'s range (``ModelParams``)."""
    lo, hi, _, _ = _RANGES[name]
    return lo, hi


FORMAT = "beefilter.params"
VERSION = 1


def _check_value(name: str, value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: parameter {name!r} must be a number, got {value!r}")
    v = float(value)
    lo, hi, lo_in, hi_in = _RANGES[name]
    ok = math.isfinite(v) or (hi == math.inf and v < hi)
    ok = ok and (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
    if not ok:
        lb, rb = ("[" if lo_in else "("), ("]" if hi_in else ")")
        raise ValueError(f"{where}: parameter {name!r} = {v!r} is outside {lb}{lo}, {hi}{rb}")
    return v


def params_from_dict(d: dict[str, Any], where: str = "parameters") -> ModelParams:
    """Validated ``ModelParams`` from a mapping; missing keys keep the paper's defaults.

    Raises:
        ValueError: on an unknown key or a value out of its range, naming both.
    """
    unknown = sorted(set(d) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"{where}: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                         f"known: {', '.join(PARAM_NAMES)}")
    values = {k: _check_value(k, v, where) for k, v in d.items()}
    p = ModelParams(**values)
    if p.e_correct + p.e_incorrect > 1.0 + 1e-9:
        raise ValueError(f"{where}: e_correct + e_incorrect = {p.e_correct + p.e_incorrect} exceeds 1")
    return p


def save_params(params: ModelParams, path: str | os.PathLike, extra: dict[str, Any] | None = None) -> None:
    """Write ``params`` as a readable JSON file, atomically (temporary file then rename)."""
    doc = {"format": FORMAT, "version": VERSION, "parameters": params.to_dict()}
    if extra:
        doc.update(extra)
    text = json.dumps(doc, indent=2) + "\n"
    atomic_write_text(Path(path), text)


def params_filter(path: str | os.PathLike) -> str | None:
    """The brood model a parameter file's parameters are for (its ``"filter"``, written by
    ``beefilter params`` and ``beefilter fit``), or None where it names none (a flat file, or one
    written before files recorded it).  Read after ``load_params`` has checked the file.

    Raises:
        ValueError: where ``"filter"`` is not a model name of ``beefilter.choices``.
    """
    from .choices import MODEL_NAMES

    doc = json.loads(Path(path).read_text())
    name = doc.get("filter") if isinstance(doc, dict) and "parameters" in doc else None
    if name is not None and name not in MODEL_NAMES:
        raise ValueError(f"{path}: filter {name!r} is not one of {MODEL_NAMES}")
    return name


def params_fit(path: str | os.PathLike) -> dict | None:
    """The record of the fit that made a parameter file (its ``fit``, written by ``beefilter
    fit``), or None where it has none."""
    doc = json.loads(Path(path).read_text())
    fit = doc.get("fit") if isinstance(doc, dict) else None
    return fit if isinstance(fit, dict) else None


def season_fitted(path: str | os.PathLike) -> bool:
    """Whether a parameter file holds a likelihood fit of a season (``beefilter fit`` with
    its default objective, or the joint one): what ``replay --fit`` replays at, each newly mapped cell from premap."""
    from .choices import LIKELIHOOD_OBJECTIVES

    return (params_fit(path) or {}).get("objective") in LIKELIHOOD_OBJECTIVES


def params_down_time_gap(path: str | os.PathLike) -> float | None:
    """The gap that read the robot's down-times in the fit a parameter file records (its
    ``fit.down_time_gap``, ``inf`` for a recorded null), or None where it records none."""
    fit = params_fit(path)
    if fit is None or "down_time_gap" not in fit:
        return None
    gap = fit["down_time_gap"]
    if gap is None:
        return float("inf")
    if not isinstance(gap, (int, float)) or not gap > 0:
        raise ValueError(f"{path}: fit.down_time_gap {gap!r} is not a positive number of days")
    return float(gap)


def load_params(path: str | os.PathLike) -> ModelParams:
    """Read a parameter file written by ``save_params`` (or by hand).

    The file is either ``{"format": "beefilter.params", "version": 1, "parameters": {...}}``
    or a flat ``{name: value}`` mapping.  Keys left out keep the paper's defaults.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: parameter file not found") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a JSON object at the top level")
    if "parameters" in doc:
        if doc.get("format", FORMAT) != FORMAT:
            raise ValueError(f"{path}: format {doc.get('format')!r} is not {FORMAT!r}")
        if doc.get("version", VERSION) != VERSION:
            raise ValueError(f"{path}: version {doc.get('version')!r} not supported (expected {VERSION})")
        doc = doc["parameters"]
        if not isinstance(doc, dict):
            raise ValueError(f"{path}: 'parameters' must be an object")
    return params_from_dict(doc, where=str(path))


def new_file_mode() -> int:
    """The permissions ``open(path, "w")`` gives a new file (``0o666`` less the umask): a
    temporary file from ``tempfile.mkstemp`` is private (``0o600``), and renamed into place it
    would leave a season, beliefs or parameter file unreadable to the group that shares it."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary name in ``path``'s folder to write, renamed to ``path`` (with a plain
    write's permissions) when the block ends, removed if it raises: nothing half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write text to ``path`` through a temporary file in the same folder, then rename."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(text)
