"""The demo's report: a Markdown page with PNG plots, from the missions and the MCAP logs.

Plots: the trajectories seen from above with the cage (both runs side by side), and for the
shielded run the decisions over time (approve / veto / fail closed) with their compute time,
and the reach boxes (x, y) of every vetoed decision.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from shield.demo.missions import MissionResult

__all__ = ["read_decisions", "write_report"]

_VERDICT_LEVEL = {"approve": 0, "veto": 1, "fail_closed": 2}


def read_decisions(log_folder: Path) -> list[dict]:
    """Every ShieldDecision in the run's MCAP files (decoded JSON, in log order)."""
    from mcap.reader import make_reader

    decisions = []
    for path in sorted(Path(log_folder).glob("*.mcap")):
        with path.open("rb") as handle:
            reader = make_reader(handle)
            for _schema, channel, message in reader.iter_messages():
                if channel.topic.endswith("/shield/decision"):
                    decisions.append(json.loads(message.data))
    return decisions


def _draw_cage(axis, cage) -> None:
    from matplotlib.patches import Rectangle

    for centre, half in zip(cage.wall_centres, cage.wall_half_extents, strict=True):
        if half[2] < half[0] and half[2] < half[1]:
            continue  # top and bottom walls would hide the cage's plan
        axis.add_patch(
            Rectangle(
                (centre[0] - half[0], centre[1] - half[1]), 2 * half[0], 2 * half[1], color="0.3"
            )
        )


def _trajectories(path: Path, results: dict[str, list[MissionResult]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from shield.plant import load_cage

    cage = load_cage()
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.5), squeeze=False)
    colours = {"docked": "tab:green", "collision": "tab:red", "timeout": "tab:orange"}
    for axis, (name, missions) in zip(axes[0], results.items(), strict=True):
        _draw_cage(axis, cage)
        for mission in missions:
            track = np.asarray(mission.trajectory, dtype=float).reshape(-1, 8)
            if track.size:
                axis.plot(track[:, 0], track[:, 1], color=colours[mission.outcome], lw=1.2)
                axis.plot(track[0, 0], track[0, 1], "o", color=colours[mission.outcome], ms=3)
        axis.set_title(f"{name.replace('_', ' ')}: green docked, red collision, orange timeout")
        axis.set_xlabel("x [m] (into the cage)")
        axis.set_ylabel("y [m]")
        axis.set_aspect("equal")
        axis.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _decisions(path: Path, decisions: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    if decisions:
        t0 = decisions[0]["stamp"]
        times = np.array([d["stamp"] - t0 for d in decisions])
        levels = np.array([_VERDICT_LEVEL[d["verdict"]] for d in decisions])
        top.scatter(times, levels, s=6, c=levels, cmap="RdYlGn_r", vmin=0, vmax=2)
        bottom.plot(times, [d["compute_ms"] for d in decisions], lw=0.8)
    top.set_yticks([0, 1, 2], ["approve", "veto", "fail closed"])
    top.set_title("shield decisions over time")
    bottom.set_ylabel("decision time [ms]")
    bottom.set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    out: Path,
    summaries: dict[str, dict],
    results: dict[str, list[MissionResult]],
    hil_note: str | None = None,
) -> Path:
    """Write out/report.md (+ PNGs and summary.json); return the report's path.

    hil_note: the line marking a hardware-in-the-loop run (None: the stub)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summaries, indent=2))
    _trajectories(out / "trajectories.png", results)
    title = "# rovshield demo (hardware in the loop)" if hil_note else "# rovshield demo"
    lines = [title, ""] + ([f"**{hil_note}**", ""] if hil_note else [])
    lines.append("| | " + " | ".join(summaries) + " |")
    lines.append("|---|" + "---|" * len(summaries))
    for row in ("missions", "docked", "collisions", "timeouts", "vetoes"):
        lines.append(f"| {row} | " + " | ".join(str(s[row]) for s in summaries.values()) + " |")
    for row in ("decision_ms_p50", "decision_ms_p99"):
        cells = [("-" if s[row] is None else f"{s[row]:.1f}") for s in summaries.values()]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    lines += ["", "![trajectories](trajectories.png)", ""]
    if "shield" in summaries:
        decisions = read_decisions(Path(summaries["shield"]["log"]))
        _decisions(out / "decisions.png", decisions)
        vetoes = [d for d in decisions if d["verdict"] != "approve"]
        reasons: dict[str, int] = {}
        for d in vetoes:
            reasons[d["reason"].split(" (")[0]] = reasons.get(d["reason"].split(" (")[0], 0) + 1
        lines += ["![decisions](decisions.png)", "", "Reasons of vetoes and fail-closed decisions:"]
        lines += [f"- {count} x {reason}" for reason, count in sorted(reasons.items())]
    for name, summary in summaries.items():
        lines.append(f"\nMCAP logs of `{name}`: `{summary['log']}`")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
