"""Markdown report with PNG plots, and the JSON summary, of an `Assessment`.

Files written into the output directory: report.md, summary.json, op_kl.png (the OP's
marginals over the samples and its KL convergence), cells.png (cell verdicts over two state
axes), pfd.png (the interval estimate with its bootstrap band against the number of
missions, Monte Carlo with its Clopper-Pearson bound against the number of runs, and the
partitions estimate with its bootstrap bound against the number of sub-cells).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from shield.reliability.assess import Assessment
from shield.reliability.report_partitions import partition_details, partition_lines

__all__ = ["summary", "write_report"]

STATUS_COLOURS = {
    "verified": "#2ca02c",
    "partial": "#bcbd22",
    "unknown": "#ff7f0e",
    "violated": "#d62728",
}


def summary(a: Assessment) -> dict[str, Any]:
    """The `--json` object: missions, cells, pfd, pfd_upper and the Monte Carlo figures."""
    mc = a.monte_carlo
    pfd, pfd_upper = a.reported_pfd
    return {
        "missions": int(a.samples.shape[0]),
        "cells": len(a.cells),
        "pfd": float(pfd),
        "pfd_upper": float(pfd_upper),
        "mc_samples": 0 if mc is None else mc.n_samples,
        "mc_pfd": None if mc is None else float(mc.pfd),
        "mc_pfd_upper": None if mc is None else float(mc.pfd_upper),
    }


def _details(a: Assessment) -> dict[str, Any]:
    e = a.estimate
    statuses = Counter(r.status for r in a.run.results)
    return {
        **summary(a),
        "reliability": 1.0 - e.pfd,
        "reliability_lower": 1.0 - e.pfd_upper,
        "confidence": e.confidence,
        "verified_mass": e.verified_mass,
        "failing_mass": e.failing_mass,
        "uncovered_mass": e.uncovered_mass,
        "union_complete": e.union_complete,
        "cell_status": dict(statuses),
        "cells_cached": a.run.n_cached,
        "bootstrap_replicates": int(e.bootstrap_pfd.size),
        "profile": a.profile.description,
        "conservative_vs_monte_carlo": a.conservative,
        "reported_estimate": a.settings.reported,
        "cells_pfd": e.pfd,
        "cells_pfd_upper": e.pfd_upper,
        "certified_safe_mass": a.certified_mass,
        **partition_details(a),
        **_vmc_details(a),
        "seconds": a.seconds,
        "kl": [{"n": p.n_samples, "kl": p.kl, "stderr": p.stderr} for p in a.kl],
        "problems": [] if a.logs is None else [vars(p) for p in a.logs.problems],
    }


_REPORTED = {
    "partitions": "partitions (OP mass x share of sub-cells not proven safe)",
    "cells": "interval (cell mass)",
    "verified-mc": "verified Monte Carlo",
}


def _vmc_details(a: Assessment) -> dict[str, Any]:
    v = a.verified_mc
    if v is None:
        return {}
    return {
        "verified_mc_pfd": v.pfd,
        "verified_mc_pfd_upper": v.pfd_upper,
        "verified_mc_binomial_upper": v.binomial_upper,
        "verified_mc_unproven": v.unproven,
        "verified_mc_contradictions": v.contradictions,
        "verified_mc_cell_status": v.statuses,
    }


def _plot_axes(a: Assessment) -> tuple[int, int]:
    """Two state axes to draw cells over: x and y when both vary, else the widest two."""
    active = list(a.profile.active_dims)
    names = a.state_names
    if "x" in names and "y" in names and {names.index("x"), names.index("y")} <= set(active):
        return names.index("x"), names.index("y")
    spread = np.ptp(a.samples, axis=0)
    order = [int(i) for i in np.argsort(-spread)]
    return (order[0], order[1]) if len(order) > 1 else (order[0], order[0])


def _plot_op_kl(a: Assessment, path: Path) -> None:
    import matplotlib.pyplot as plt

    active = [int(j) for j in a.profile.active_dims][:4]
    fig, axes = plt.subplots(1, len(active) + 1, figsize=(3.2 * (len(active) + 1), 3.0))
    p = a.profile
    for ax, j in zip(axes[:-1], active, strict=False):
        xs = np.linspace(a.samples[:, j].min(), a.samples[:, j].max(), 200)
        pad = 3 * p.scales[:, j].max()
        xs = np.linspace(xs[0] - pad, xs[-1] + pad, 300)
        z = (xs[:, None] - p.means[None, :, j]) / p.scales[None, :, j]
        dens = (np.exp(-0.5 * z * z) / (math.sqrt(2 * math.pi) * p.scales[None, :, j])) @ p.weights
        ax.hist(a.samples[:, j], bins=20, density=True, color="#cccccc", label="missions")
        ax.plot(xs, dens, color="#1f77b4", label="OP")
        ax.set_xlabel(a.state_names[j])
        ax.set_title(f"OP marginal: {a.state_names[j]}", fontsize=9)
    axes[0].legend(fontsize=7)
    ax = axes[-1]
    if a.kl:
        n = [q.n_samples for q in a.kl]
        kl = [q.kl for q in a.kl]
        se = [q.stderr for q in a.kl]
        ax.errorbar(n, kl, yerr=se, marker="o", capsize=2)
    else:
        ax.text(
            0.5,
            0.5,
            f"fewer than {2 * a.settings.kl_step}\nmissions",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("missions")
    ax.set_ylabel("KL(new fit || fit 50 before) [nats]")
    ax.set_title("OP convergence", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_cells(a: Assessment, path: Path) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    i, j = _plot_axes(a)
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    order = {"verified": 0, "partial": 1, "unknown": 2, "violated": 3}
    ranked = sorted(range(len(a.cells)), key=lambda k: order[a.run.results[k].status])
    for k in ranked:
        r = a.run.results[k]
        lo, hi = a.cells.lo[k], a.cells.hi[k]
        ax.add_patch(
            Rectangle(
                (lo[i], lo[j]),
                hi[i] - lo[i],
                hi[j] - lo[j],
                alpha=0.35,
                facecolor=STATUS_COLOURS[r.status],
                edgecolor="none",
            )
        )
    ax.scatter(a.samples[:, i], a.samples[:, j], s=4, color="k", label="mission starts")
    if a.cells.kind == "radius":
        # Cells can be too small to see: mark each cell's centre in its verdict's colour too.
        colours = [STATUS_COLOURS[r.status] for r in a.run.results]
        ax.scatter(
            a.cells.centres[:, i],
            a.cells.centres[:, j],
            s=14,
            c=colours,
            marker="s",
            alpha=0.8,
            zorder=3,
        )
    for status, colour in STATUS_COLOURS.items():
        ax.add_patch(Rectangle((0, 0), 0, 0, facecolor=colour, alpha=0.5, label=status))
    ax.autoscale_view()
    ax.set_xlabel(a.state_names[i])
    ax.set_ylabel(a.state_names[j])
    ax.set_title("cell verdicts (projection; overlapping cells drawn over each other)", fontsize=8)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_pfd(a: Assessment, path: Path) -> None:
    import matplotlib.pyplot as plt

    e = a.estimate
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    if a.cells.kind == "radius" and len(a.cells):
        n = a.cells.sample_index + 1
        ax.plot(n, e.prefix_pfd, color="#d62728", label="interval pfd (cells of first n missions)")
        ax.fill_between(
            n,
            e.prefix_lower,
            e.prefix_upper,
            color="#d62728",
            alpha=0.2,
            label=f"bootstrap {e.confidence:.0%} band",
        )
    else:
        ax.axhline(e.pfd, color="#d62728", label="interval pfd (grid)")
        ax.axhline(e.pfd_upper, color="#d62728", ls="--", label="bootstrap upper bound")
    if a.monte_carlo is not None:
        n, p, up = a.monte_carlo.running()
        ax.plot(n, p, color="#1f77b4", label="Monte Carlo pfd (first n runs)")
        ax.plot(n, up, color="#1f77b4", ls="--", label="Clopper-Pearson upper")
    if a.verified_mc is not None:
        n, p, up = a.verified_mc.running()
        ax.plot(n, p, color="#2ca02c", label="verified Monte Carlo pfd (draws not proven safe)")
        ax.plot(n, up, color="#2ca02c", ls="--", label="its Clopper-Pearson upper")
    part = a.partitions
    if part is not None and part.running_n.size:
        n = part.running_n
        ax.plot(
            n, part.running_pfd, color="#9467bd", lw=2, label="partitions pfd (first n sub-cells)"
        )
        ax.plot(n, part.running_upper, color="#9467bd", ls="--", label="its bootstrap upper")
        ax.plot(
            n, part.running_mc, color="#9467bd", ls=":", label="stratified Monte Carlo, same draws"
        )
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("samples (missions: interval; draws: Monte Carlo curves; sub-cells: partitions)")
    ax.set_ylabel("probability of failure per docking")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _reason_lines(a: Assessment, top: int = 5) -> list[str]:
    """The verifier's most frequent reasons for the cells it did not verify."""
    reasons = Counter(
        r.reason.split("; ", 1)[1]
        for r in a.run.results
        if r.status != "verified" and "; " in r.reason
    )
    if not reasons:
        return []
    lines = ["| cells | why not verified (most frequent) |", "|---|---|"]
    lines += [f"| {n} | {why} |" for why, n in reasons.most_common(top)]
    return [*lines, ""]


def _fmt(p: float | None) -> str:
    return "n/a" if p is None else f"{p:.4g}"


def write_report(a: Assessment, out_dir: str | Path) -> Path:
    """Write report.md, summary.json and the plots into out_dir; returns report.md's path."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _plot_op_kl(a, out / "op_kl.png")
    _plot_cells(a, out / "cells.png")
    _plot_pfd(a, out / "pfd.png")
    details = _details(a)
    (out / "summary.json").write_text(json.dumps(details, indent=2, default=float) + "\n")
    e, mc, s = a.estimate, a.monte_carlo, a.settings
    lines = [
        "# Reliability report",
        "",
        f"Generated {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC. System: {a.system_description}",
        "",
        "## Estimate",
        "",
        "| quantity | value |",
        "|---|---|",
        *(
            [
                f"| **pfd, partitions estimate** (the default; see its section) |"
                f" **{_fmt(a.partitions.pfd)}** |",
                f"| its bootstrap upper ({a.partitions.confidence:.0%}) |"
                f" {_fmt(a.partitions.pfd_upper)} |",
                f"| **certified safe OP mass** (every state in it proven safe; the only"
                f" non-statistical figure) | {_fmt(a.certified_mass)} |",
            ]
            if a.partitions is not None
            else []
        ),
        f"| probability of failure per docking, pfd (interval-based, cell mass) | {_fmt(e.pfd)} |",
        f"| pfd upper bound ({e.confidence:.0%}, bootstrap over missions, "
        f"{e.bootstrap_pfd.size} replicates) | {_fmt(e.pfd_upper)} |",
        f"| reliability = 1 - pfd | {_fmt(1 - e.pfd)} |",
        f"| reliability lower bound = 1 - pfd upper | {_fmt(1 - e.pfd_upper)} |",
        f"| OP mass verified safe | {_fmt(e.verified_mass)} |",
        f"| OP mass in cells not verified (counted as failure) | {_fmt(e.failing_mass)} |",
        f"| OP mass outside every cell (counted as failure) | {_fmt(e.uncovered_mass)} |",
    ]
    if mc is not None:
        lines += [
            f"| Monte Carlo pfd ({mc.failures} failures in {mc.n_samples} runs) | {_fmt(mc.pfd)} |",
            f"| Monte Carlo Clopper-Pearson upper ({mc.confidence:.0%}) | {_fmt(mc.pfd_upper)} |",
        ]
    v = a.verified_mc
    if v is not None:
        lines += [
            f"| verified Monte Carlo pfd ({v.unproven} of the {v.n_samples} Monte Carlo draws"
            f" not proven safe, a cell of half-width {s.radius} around each) | {_fmt(v.pfd)} |",
            f"| verified Monte Carlo upper ({v.confidence:.0%}: Clopper-Pearson"
            f" {_fmt(v.binomial_upper)}, bootstrap over missions) | {_fmt(v.pfd_upper)} |",
            f"| draws that failed in simulation although proven safe (must be 0) |"
            f" {v.contradictions} |",
        ]
    lines += [
        "",
        f"The summary's pfd is the {_REPORTED[s.reported]} estimate.",
    ]
    lines += [
        "",
        "![pfd against samples](pfd.png)",
        "",
        "In the plot, purple is the partitions estimate (the paper's sum over coarse partitions,"
        " each partition's failure the share of its sampled sub-cells the verifier did not"
        " prove safe; dashed: its bootstrap bound; dotted: Monte Carlo on the same draws), red"
        " the cell-mass estimate (OP mass of the verified cells; near 1 in 8 dimensions)."
        " Blue is plain Monte Carlo with its Clopper-Pearson bound and green verified Monte"
        " Carlo (Monte Carlo's draws, each counted failing unless its cell is proven safe).",
        "",
        *partition_lines(a),
    ]
    if mc is not None and not a.conservative:
        lines += [
            "**Warning:** Monte Carlo finds more failures than the interval bound allows: the"
            " verifier's model and the simulator disagree; do not use this estimate.",
            "",
        ]
    if not e.union_complete:
        lines += [
            "Note: the union of cells exceeded its piece budget; the verified mass is a"
            " lower bound (the pfd stays an upper bound).",
            "",
        ]
    statuses = Counter(r.status for r in a.run.results)
    cells_desc = (
        f"boxes of half-width {s.radius} around each mission's initial state"
        if a.cells.kind == "radius"
        else f"a grid, {s.grid} cells per varying component"
    )
    lines += [
        "## Cells and local verdicts",
        "",
        f"{len(a.cells)} cells: {cells_desc}. Verdicts: "
        + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
        + f". Splitting budget {s.split_budget} verifier boxes per cell; {a.run.n_cached} cells"
        f" from the cache. A cell that is not verified counts as failing (as in the paper).",
        "",
        "![cell verdicts](cells.png)",
        "",
        *_reason_lines(a),
        "## Operational profile",
        "",
        f"{a.profile.description}, fitted on {a.samples.shape[0]} missions. Fixed components "
        f"(point mass): {', '.join(a.state_names[j] for j in a.profile.fixed_dims) or 'none'}.",
        "",
        *(
            [
                f"| missions | KL to the fit {s.kl_step} missions before [nats] | std. error |",
                "|---|---|---|",
                *[f"| {p.n_samples} | {p.kl:.4g} | {p.stderr:.2g} |" for p in a.kl],
            ]
            if a.kl
            else [f"Fewer than {2 * s.kl_step} missions: no KL convergence yet."]
        ),
        "",
        "![operational profile and KL convergence](op_kl.png)",
        "",
        "## Inputs",
        "",
    ]
    if a.logs is not None:
        outcomes = Counter(m.outcome or "no end event" for m in a.logs.missions)
        lines += [
            f"{len(a.logs.files_read)} file(s) read, {len(a.logs.missions)} missions; logged "
            "outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + ".",
            "",
        ]
        if a.logs.problems:
            lines += ["| file | problem | detail | file skipped |", "|---|---|---|---|"]
            lines += [
                f"| {p.path} | {p.kind} | {p.detail} | {'yes' if p.skipped else 'no'} |"
                for p in a.logs.problems
            ]
            lines.append("")
    lines += [
        "Timings [s]: " + ", ".join(f"{k} {v:.2f}" for k, v in a.seconds.items()),
        "",
        "How to read this: pfd counts every initial state the verifier could not prove safe as a"
        " failure, so it over-estimates the failure probability under the fitted OP; the upper"
        " bound adds the uncertainty of the OP itself (it was fitted from a finite number of"
        " missions). Monte Carlo samples the same OP through the simulator and is the baseline."
        " Verified Monte Carlo takes Monte Carlo's own draws and counts every draw whose"
        " surrounding cell the verifier did not prove safe as a failure: on the same draws it"
        " is never below Monte Carlo, and it does not need the proven cells to hold OP mass"
        " (in 8 dimensions the cells the verifier can prove over a whole mission hold almost"
        " none, so the interval estimate stays near 1).",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
