"""The 43-state space of the brood model (paper §4.4.1, Table 2, Fig. A.17).

Every cell belief in the project is a ``(num_cells, 43)`` array whose columns follow
this fixed order (``STATE_NAMES``):

====== ============================ ===== ======= ===============
index  state                        class sex     day in stage
====== ============================ ===== ======= ===============
0      ``other``                    other none    0
1-3    ``egg_d1`` .. ``egg_d3``     egg   none    1..3
4-8    ``larva_w_d1`` .. ``_d5``    larva worker  1..5
9-15   ``larva_d_d1`` .. ``_d7``    larva drone   1..7
16-28  ``capped_w_d1`` .. ``_d13``  capped worker 1..13
29-42  ``capped_d_d1`` .. ``_d14``  capped drone  1..14
====== ============================ ===== ======= ===============

The four content classes are numbered ``OTHER=0, EGG=1, LARVA=2, CAPPED=3`` everywhere
(beliefs files, annotations, season truth).  ``class_probs`` is the one 43→4 aggregation.
"""
from __future__ import annotations

from typing import Final

import jax.numpy as jnp
import numpy as np

NUM_STATES: Final = 43
NUM_CLASSES: Final = 4
OTHER, EGG, LARVA, CAPPED = 0, 1, 2, 3
CLASS_NAMES: Final = ("other", "egg", "larva", "capped_brood")
NONE, WORKER, DRONE = 0, 1, 2
SEX_NAMES: Final = ("none", "worker", "drone")

# Stage durations in days (Table 2): the literature values the chain is built from.
EGG_DAYS: Final = 3
LARVA_DAYS: Final = {WORKER: 5, DRONE: 7}
CAPPED_DAYS: Final = {WORKER: 13, DRONE: 14}


def _layout() -> tuple[list[str], list[int], list[int], list[int]]:
    names, classes, sexes, days = ["other"], [OTHER], [NONE], [0]

    def run(prefix: str, cls: int, sex: int, n: int) -> None:
        for d in range(1, n + 1):
            names.append(f"{prefix}_d{d}")
            classes.append(cls)
            sexes.append(sex)
            days.append(d)

    run("egg", EGG, NONE, EGG_DAYS)
    run("larva_w", LARVA, WORKER, LARVA_DAYS[WORKER])
    run("larva_d", LARVA, DRONE, LARVA_DAYS[DRONE])
    run("capped_w", CAPPED, WORKER, CAPPED_DAYS[WORKER])
    run("capped_d", CAPPED, DRONE, CAPPED_DAYS[DRONE])
    return names, classes, sexes, days


_names, _classes, _sexes, _days = _layout()
STATE_NAMES: Final = tuple(_names)
STATE_CLASS: Final = np.asarray(_classes, dtype=np.int32)  # (43,)
STATE_SEX: Final = np.asarray(_sexes, dtype=np.int32)  # (43,)
STATE_DAY: Final = np.asarray(_days, dtype=np.int32)  # (43,)
assert len(STATE_NAMES) == NUM_STATES


def index(name: str) -> int:
    """Column of the state called ``name`` (e.g. ``"larva_d_d7"``)."""
    return STATE_NAMES.index(name)


EGG_FIRST: Final = index("egg_d1")
EGG_LAST: Final = index(f"egg_d{EGG_DAYS}")
LARVA_FIRST: Final = {s: index(f"larva_{c}_d1") for s, c in ((WORKER, "w"), (DRONE, "d"))}
LARVA_LAST: Final = {s: index(f"larva_{c}_d{LARVA_DAYS[s]}") for s, c in ((WORKER, "w"), (DRONE, "d"))}
CAPPED_FIRST: Final = {s: index(f"capped_{c}_d1") for s, c in ((WORKER, "w"), (DRONE, "d"))}
CAPPED_LAST: Final = {s: index(f"capped_{c}_d{CAPPED_DAYS[s]}") for s, c in ((WORKER, "w"), (DRONE, "d"))}

# (43, 4) one-hot aggregation matrix; float32 for the engine.
CLASS_MATRIX: Final = np.eye(NUM_CLASSES, dtype=np.float32)[STATE_CLASS]


def class_probs(beliefs: jnp.ndarray) -> jnp.ndarray:
    """Aggregate state beliefs to class probabilities.

    Args:
        beliefs: ``(..., 43)`` probabilities over states.

    Returns:
        ``(..., 4)`` probabilities of (other, egg, larva, capped brood).
    """
    return beliefs @ jnp.asarray(CLASS_MATRIX, dtype=beliefs.dtype)


def uniform_beliefs(num_cells: int, dtype=jnp.float32) -> jnp.ndarray:
    """``(num_cells, 43)`` uniform beliefs: the paper's initialisation (§4.4.1)."""
    return jnp.full((num_cells, NUM_STATES), 1.0 / NUM_STATES, dtype=dtype)
