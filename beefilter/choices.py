"""The names the command line offers, importable without JAX or SciPy, so that ``beefilter
--help`` and a mistyped argument answer before any model is built.

Each tuple names what another module defines (``tests/test_cli.py`` checks that they agree):
the brood models of ``beefilter.model`` and where their default parameters differ from the
paper's (``BroodModel.default_params``, for ``beefilter params``), the worlds of ``beefilter.worlds``, a newly mapped
cell's first beliefs of ``beefilter.premap``, and the parameters ``beefilter.constrain``
keeps frozen in a fit unless told otherwise.
"""
from __future__ import annotations

MODEL_NAMES = ("paper", "long_run", "generative")
# What ``beefilter replay`` runs unless told otherwise: the variant that did best across the
# simulated worlds (experiments/README.md, robustness): the smallest worst-class totals error,
# smoothed in every world and filtered in 7 of 8, and smoothing that never loses F1 to its
# filter.  ``replay()`` in Python keeps the paper's filter as its default, the reference every
# other variant is measured against.
DEFAULT_MODEL = "generative"
# BroodModel.default_params as changes to ModelParams(): the generative model's laying rate is
# the brood nest's (generative.NEST_EGG_EMERGENCE), not the paper's over every *other* cell
MODEL_DEFAULT_CHANGES = {"paper": {}, "long_run": {}, "generative": {"egg_emergence": 0.15}}
WORLD_NAMES = ("paper", "literature", "overlap", "correlated", "capped_honey", "backfill", "crowded", "downtime", "field")
FIRST_BELIEFS = ("model", "premap")
# ``beefilter fit``'s objectives (``fit.FitConfig``); the two after the first score the
# generative model's likelihood, the joint one with the §5.4 annotations as a sensor (``beefilter.labels``)
OBJECTIVES = ("supervised", "unsupervised", "joint")
LIKELIHOOD_OBJECTIVES = ("unsupervised", "joint")
DEFAULT_FROZEN = ("b_noise", "c_noise", "b_given_capped", "e_given_other", "early_emergence")
