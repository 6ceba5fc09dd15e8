"""Figures and a text summary from a beliefs file (Fig. 14 and Fig. 16 of the paper)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .season import Beliefs, Season  # noqa: E402
from .states import CLASS_NAMES, class_probs  # noqa: E402

CLASS_COLORS = ("#d62728", "#1f77b4", "#9467bd", "#2ca02c")  # other, egg, larva, capped (Fig. 14)


def plot_totals(beliefs: Beliefs, path: Path, truth_t=None, truth_counts=None) -> None:
    """Expected totals per class with +-2 sd bands over time (Fig. 16), log scale."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = band_sd(beliefs)
    for k, name in enumerate(CLASS_NAMES):
        mu = beliefs.counts[:, k]
        sd = drawn[:, k]
        ax.plot(beliefs.daily_t, mu, color=CLASS_COLORS[k], label=name)
        ax.fill_between(beliefs.daily_t, np.maximum(mu - 2 * sd, 0.5), mu + 2 * sd, color=CLASS_COLORS[k], alpha=0.25)
        if truth_counts is not None:
            ax.plot(truth_t, truth_counts[:, k], color=CLASS_COLORS[k], ls=":", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("day of season")
    ax.set_ylabel("expected number of cells")
    title = "Comb state over time\nbands ±2 sd: " + band_name(beliefs)
    ax.set_title(title + ("; dotted: simulator truth" if truth_counts is not None else ""), fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def band_sd(beliefs: Beliefs) -> np.ndarray:
    """``(D, 4)`` the widest sd a beliefs file holds: with the rates where it has them."""
    return beliefs.counts_std if beliefs.counts_std_rates is None else beliefs.counts_std_rates


def band_name(beliefs: Beliefs) -> str:
    """What the reported band of a beliefs file holds: Eq. 8, the model's misfit, the rates."""
    parts = ["Eq. 8"] + (["the model's misfit"] if beliefs.misfit is not None else []) + \
        (["the rates"] if beliefs.counts_std_rates is not None else [])
    return ", ".join(parts)


def plot_comb_map(beliefs: Beliefs, season: Season, path: Path) -> None:
    """Final comb map: each cell coloured by its most likely class (Fig. 14)."""
    cls = np.asarray(class_probs(beliefs.final_state)).argmax(axis=1)
    observed = np.isfinite(beliefs.final_clock)
    fig, ax = plt.subplots(figsize=(9, 5))
    for k, name in enumerate(CLASS_NAMES):
        m = (cls == k) & observed
        ax.scatter(season.xy[m, 0], season.xy[m, 1], s=6, color=CLASS_COLORS[k], label=f"{name} ({m.sum()})")
    ax.scatter(season.xy[~observed, 0], season.xy[~observed, 1], s=6, color="#bbbbbb", label="never observed")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title("Final comb map: most likely class per cell")
    ax.legend(loc="upper right", fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parameters_text(fit: dict | None) -> str:
    """Which parameters a replay ran at: its fit to the season (``Beliefs.fit``) or those given."""
    if fit is None:
        return "at the parameters replay was given (not fitted by it)"
    before, after = fit.get("validation_before", {}), fit.get("validation_after", {})
    score = ""
    if "loglik_per_obs" in before and "loglik_per_obs" in after:
        score = (f", held-out log-likelihood per row {before['loglik_per_obs']:.4f} -> "
                 f"{after['loglik_per_obs']:.4f}")
    return f"at its parameters fitted to this season ({fit.get('objective', '?')} objective, best step " \
           f"{fit.get('best_step', '?')}{score})"


def summary_text(beliefs: Beliefs, season: Season) -> str:
    """A short plain-text summary of a replay."""
    obs = season.observations
    lines = [f"cells: {season.num_cells}, observations: {len(obs)} "
             f"(B {int((obs.sensor == 0).sum())}, C {int((obs.sensor == 1).sum())}, E {int((obs.sensor == 2).sum())})",
             f"season: day {obs.t[0]:.2f} to {obs.t[-1]:.2f}" if len(obs) else "season: empty",
             f"model: the {beliefs.filter} filter, {parameters_text(beliefs.fit)}",
             "", f"expected totals (± sd: {band_name(beliefs)}) at the last day boundary:"]
    if beliefs.daily_t.size:
        sd = band_sd(beliefs)
        for k, name in enumerate(CLASS_NAMES):
            eq8 = "" if beliefs.misfit is None else f" (Eq. 8 alone ± {beliefs.counts_std_eq8[-1, k]:.1f})"
            lines.append(f"  {name:<13} {beliefs.counts[-1, k]:8.1f} ± {sd[-1, k]:.1f}{eq8}")
    cls = np.asarray(class_probs(beliefs.final_state)).argmax(axis=1)
    lines.append("")
    lines.append("final map, most likely class: " + ", ".join(
        f"{name} {int((cls == k).sum())}" for k, name in enumerate(CLASS_NAMES)))
    return "\n".join(lines) + "\n"
