"""The paper's evaluations as functions over seasons and beliefs (any season, not only
simulated ones), and scripts that run them on simulated seasons (`python -m experiments.NAME`)."""
