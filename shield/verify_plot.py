"""Plot of `rovshield verify --plot`: reach boxes of two states over simulated trajectories.

Drawn the way the peer tools' papers show them: one rectangle per control step (the box at
the sampling instant), the initial set, the goal box, avoid boxes, sampled trajectories
(batched RK4 from the box corners and random points) and a counterexample if there is one.
matplotlib is imported lazily (Agg backend, no display).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_reach"]


def plot_reach(
    path: str | Path,
    spec: Any,
    problem: Any,
    lower: np.ndarray,
    upper: np.ndarray,
    states: tuple[int, int],
    counterexample: Any = None,
    n_trajectories: int = 60,
) -> None:
    """Write a PNG of the boxes lower/upper (K+1, n) projected on `states` (i, j)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from shield.reach.simulate import sample_initial_states, simulate_batch

    i, j = states
    figure, axes = plt.subplots(figsize=(7, 6), dpi=110)
    for k in range(lower.shape[0]):
        if not (np.all(np.isfinite(lower[k, [i, j]])) and np.all(np.isfinite(upper[k, [i, j]]))):
            continue
        axes.add_patch(
            Rectangle(
                (lower[k, i], lower[k, j]),
                upper[k, i] - lower[k, i],
                upper[k, j] - lower[k, j],
                facecolor="tab:green" if k else "tab:blue",
                edgecolor="darkgreen" if k else "navy",
                alpha=0.35,
                linewidth=0.8,
            )
        )
    goal = getattr(spec, "goal", None)
    if goal is not None:
        g_lo = np.where(np.isfinite(goal.lo), goal.lo, np.nanmin(lower, axis=0))
        g_hi = np.where(np.isfinite(goal.hi), goal.hi, np.nanmax(upper, axis=0))
        axes.add_patch(
            Rectangle(
                (g_lo[i], g_lo[j]),
                g_hi[i] - g_lo[i],
                g_hi[j] - g_lo[j],
                fill=False,
                edgecolor="tab:orange",
                linewidth=2.0,
                label="goal",
            )  # fmt: skip
        )
    for box in getattr(spec, "avoid", ()):
        a_lo = np.where(np.isfinite(box.lo), box.lo, np.nanmin(lower, axis=0))
        a_hi = np.where(np.isfinite(box.hi), box.hi, np.nanmax(upper, axis=0))
        axes.add_patch(
            Rectangle(
                (a_lo[i], a_lo[j]),
                a_hi[i] - a_lo[i],
                a_hi[j] - a_lo[j],
                facecolor="tab:red",
                alpha=0.3,
                label="avoid",
            )  # fmt: skip
        )
    rng = np.random.default_rng(0)
    starts = sample_initial_states(problem.initial_lo, problem.initial_hi, n_trajectories, rng, 16)
    with np.errstate(all="ignore"):
        runs = simulate_batch(problem, starts, substeps=10)
    for b in range(runs.states.shape[0]):
        axes.plot(runs.states[b, :, i], runs.states[b, :, j], color="black", linewidth=0.4,
                  alpha=0.5)  # fmt: skip
    if counterexample is not None:
        axes.plot(counterexample.states[:, i], counterexample.states[:, j], color="tab:red",
                  linewidth=1.5, label="counterexample")  # fmt: skip
    axes.set_xlabel(spec.states[i])
    axes.set_ylabel(spec.states[j])
    axes.set_title(f"{spec.name}: reach boxes at sampling instants ({lower.shape[0] - 1} steps)")
    axes.autoscale_view()
    handles, labels = axes.get_legend_handles_labels()
    if handles:
        axes.legend(loc="best")
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)
