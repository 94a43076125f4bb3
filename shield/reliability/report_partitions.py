"""The partitions estimate's part of the report: summary.json keys and the report.md section."""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reliability.assess import Assessment

__all__ = ["partition_details", "partition_lines"]


def _fmt(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.4g}"


def partition_details(a: Assessment) -> dict[str, Any]:
    p = a.partitions
    if p is None:
        return {}
    return {
        "partitions_pfd": p.pfd,
        "partitions_pfd_upper": p.pfd_upper,
        "partitions_stratified_mc_pfd": p.stratified_mc,
        "partitions_uncovered_mass": p.uncovered,
        "partitions_count": len(p.parts),
        "partitions_bins": list(p.parts.bins),
        "partitions_subcells": p.n_subcells,
        "partitions_subcell_status": p.subcell_status,
        "partitions_proven_whole": int(p.proven_whole.sum()),
        "partitions_contradictions": p.contradictions,
        "partitions_bootstrap_replicates": int(p.bootstrap_pfd.size),
        "partitions_table": [
            {
                "lo": lo.tolist(),
                "hi": hi.tolist(),
                "mass": float(g),
                "subcells": int(n),
                "failure": float(f),
                "mc_failure": float(m),
                "whole": w,
            }
            for lo, hi, g, n, f, m, w in zip(
                p.parts.lo,
                p.parts.hi,
                p.parts.mass,
                p.n_sub,
                p.failure,
                p.mc_rate,
                p.whole_status,
                strict=True,
            )
        ],
    }


def partition_lines(a: Assessment) -> list[str]:
    """The partitions section of report.md: the estimate, then the table per partition."""
    p = a.partitions
    if p is None:
        return []
    names = a.state_names
    split = [j for j, b in enumerate(p.parts.bins) if b > 1 and p.parts.hi[0, j] > p.parts.lo[0, j]]
    order = np.argsort(-p.parts.mass)[:32]
    lines = [
        "## Partitions estimate",
        "",
        f"{len(p.parts)} partitions: a grid of "
        + (" x ".join(f"{p.parts.bins[j]} ({names[j]})" for j in split) or "one cell")
        + " over the missions' range widened by "
        f"{a.settings.partitions.margin if a.settings.partitions else '?'} OP kernel widths;"
        f" {p.n_subcells} sub-cells (half-width {a.settings.radius}, around draws from the OP"
        f" conditioned on each partition), verdicts {p.subcell_status};"
        f" {int(p.proven_whole.sum())} partitions proven whole.",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| pfd = sum_i G(C_i) f_i + uncovered | {_fmt(p.pfd)} |",
        f"| pfd upper ({p.confidence:.0%}, bootstrap: OP refitted on resampled missions x"
        f" the sub-cell verdicts, {p.bootstrap_pfd.size} replicates) | {_fmt(p.pfd_upper)} |",
        f"| reliability = 1 - pfd (lower bound 1 - pfd upper) | {_fmt(1 - p.pfd)}"
        f" ({_fmt(1 - p.pfd_upper)}) |",
        f"| stratified Monte Carlo on the same draws, sum_i G(C_i) mc_i + uncovered | "
        f"{_fmt(p.stratified_mc)} |",
        f"| OP mass outside every partition (counted as failure) | {_fmt(p.uncovered)} |",
        f"| sub-cell draws that failed in simulation although proven safe (must be 0) |"
        f" {p.contradictions} |",
        f"| **certified safe OP mass** (union of every box proven safe; given the fitted OP the"
        f" only statement here that is not statistical) | {_fmt(a.certified_mass)} |",
        "",
        "The upper bound is a percentile bootstrap (approximate coverage): it carries the"
        " sampling uncertainty of the OP fit (missions resampled, OP refitted, masses"
        f" recomputed) and of each partition's verdicts ({p.verdict_bootstrap}), not the error"
        " of a wrong OP model, nor a change of the distribution inside a partition.",
        "",
        "| partition (" + ", ".join(names[j] for j in split) + ") | G(C_i) | sub-cells |"
        " f_i (not proven) | mc_i (simulated) | whole partition |",
        "|---|---|---|---|---|---|",
    ]
    for i in order:
        box = ", ".join(f"[{p.parts.lo[i, j]:.3g}, {p.parts.hi[i, j]:.3g}]" for j in split)
        lines.append(
            f"| {box} | {p.parts.mass[i]:.4g} | {p.n_sub[i]} | {p.failure[i]:.3g} |"
            f" {p.mc_rate[i]:.3g} | {p.whole_status[i]} |"
        )
    if len(p.parts) > order.size:
        lines.append(f"| ({len(p.parts) - order.size} lighter partitions not shown) | | | | | |")
    return [*lines, ""]
