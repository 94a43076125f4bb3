"""Reliability benchmarks: the paper's computing-time table, the assessment of a demo-like log
set, cells/s on one core, two and Ray, a measured 10,000-cell run, and the pipeline's parts.

`python -m benchmarks reliability` (or `python benchmarks/bench_reliability.py`). Sizes come
from environment variables so that a quick run and the full run share one script:

    REL_BENCH_INTERVALS   initial intervals per mode for the time table (paper: 500)
    REL_BENCH_TAYLOR      intervals for the same table on the Taylor-model engine (0: skip)
    REL_BENCH_STEPS       control steps per interval (default: configs/reliability.toml)
    REL_BENCH_RADIUS      half-width of the intervals / cells in every component (0.005)
    REL_BENCH_MISSIONS    missions of the demo-like log set (0: skip the assessment)
    REL_BENCH_SPLIT       split budget (verifier boxes per cell) of that assessment (8)
    REL_BENCH_CELLS       cells for the cells/s figures
    REL_BENCH_BIG         cells of the measured large run on the two-core pool (0: skip)
    REL_BENCH_RAY         1 to include Ray with two local workers
    REL_BENCH_SUBCELLS    sub-cells of the partitions estimate in that assessment (1000)
    REL_BENCH_BINS        partition bins to compare there, ";"-separated lists of 8 (default:
                          configs/reliability.toml's); the first is the assessment's own
    REL_BENCH_PARTS       comma-separated parts to run (pipeline, table, taylor, assessment,
                          cells); when set, the results are appended to the results file as a
                          new dated section instead of replacing it

Results go to benchmarks/results/reliability.md (+ reliability_width.png).
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _timing_table(out: dict) -> list[str]:
    """The paper's computing-time table: mean / variance / max / min seconds per mode."""
    lines = ["| seconds | POLAR | 3-case (ours) |", "|---|---|---|"]
    for name, fn in (
        ("Mean", statistics.mean),
        ("Var", statistics.pvariance),
        ("Max", max),
        ("Min", min),
    ):
        lines.append(f"| {name} | {fn(out['polar']):.4g} | {fn(out['optimized']):.4g} |")
    return lines


def _engine_mtimes() -> dict[str, float]:
    root = Path(__file__).resolve().parents[1] / "shield" / "runtime"
    return {p.name: p.stat().st_mtime for p in sorted(root.glob("*.py"))}


def _env_int(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


def _radius() -> float:
    return float(os.environ.get("REL_BENCH_RADIUS", "0.005"))


def _intervals(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n initial intervals around states drawn from the plant's OP (configs/profile.toml)."""
    from shield.plant.profile import load_profile

    centres = load_profile().sample(np.random.default_rng(seed), n)
    radius = np.full(8, _radius())
    return centres - radius, centres + radius


def _config_with(tmp: str, steps: int, **values: str) -> Path:
    """A copy of configs/reliability.toml with the horizon and `key = value` lines replaced."""
    from shield.reliability.docking import DEFAULT_CONFIG

    lines = DEFAULT_CONFIG.read_text().replace("steps = 200", f"steps = {steps}").splitlines()
    for key, value in values.items():
        lines = [f"{key} = {value}" if ln.split("=")[0].strip() == key else ln for ln in lines]
    path = Path(tmp) / "reliability.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _affine_time_table(n: int, steps: int) -> tuple[list[str], dict]:
    """Per-interval time of the affine engine (one interval per call, as in the paper's table)
    over the mission, in POLAR mode and in the 3-case mode; widths of the end-of-step boxes."""
    from shield.reliability.docking import DEFAULT_CONFIG, _problem_parts
    from shield.reliability.fast_engine import fast_verify_cells
    from shield.runtime.fast_reach import FastReachSettings

    problem, _, config = _problem_parts(str(DEFAULT_CONFIG))
    check = problem.properties[0].hook
    lo, hi = _intervals(n)
    out, widths, verdicts, docked = {}, {}, {}, {}
    for mode in ("polar", "optimized"):
        settings = FastReachSettings(
            substeps=config.integration_substeps,
            max_generators=config.max_generators,
            control_symbols=config.control_symbols,
            mode=mode,
        )
        times, w, ok, when = [], [], [], []
        for i in range(n):
            t = time.perf_counter()
            r = fast_verify_cells(
                problem.dynamics,
                problem.network,
                check,
                lo[i : i + 1],
                hi[i : i + 1],
                steps,
                problem.control_period,
                settings,
                max_width=config.max_width_m,
                record_boxes=True,
            )
            times.append(time.perf_counter() - t)
            w.append(np.mean(r.end_upper[0] - r.end_lower[0], axis=1))
            ok.append(bool(r.verified[0]))
            when.append(int(r.docked_step[0]))
        out[mode] = times
        widths[mode] = (np.nanmedian(np.array(w), axis=0), [])
        verdicts[mode] = sum(ok)
        docked[mode] = [k for k in when if k > 0]
    lines = [
        f"### Computing time per initial interval, affine engine ({n} intervals of half-width "
        f"{_radius()}, up to {steps} steps: a cell stops when its whole box is docked or a step"
        " is not proven; 1 process)",
        "",
        *_timing_table(out),
    ]
    for mode in ("polar", "optimized"):
        d = docked[mode]
        span = f", docked at steps {min(d)}-{max(d)} (median {int(np.median(d))})" if d else ""
        lines.append(f"\nVerified whole missions, {mode}: {verdicts[mode]} of {n}{span}")
    lines.append(
        f"\nTotal for 500 intervals: POLAR {500 * statistics.mean(out['polar']):.0f} s, "
        f"3-case {500 * statistics.mean(out['optimized']):.0f} s"
        + (" (measured)." if n == 500 else f" (extrapolated from {n}).")
    )
    _plot_widths(widths, RESULTS / "reliability_width.png")
    lines += ["", "![median box width over steps](reliability_width.png)", ""]
    return lines, out


def _time_table(n: int, steps: int) -> tuple[list[str], dict]:
    """Per-interval reach time of the Taylor-model engine in POLAR and 3-case mode."""
    from shield.reach.closed_loop import reach
    from shield.reliability.docking import DEFAULT_CONFIG, _problem_parts

    problem, settings, _ = _problem_parts(str(DEFAULT_CONFIG))
    problem = replace(problem, steps=steps)
    lo, hi = _intervals(n)
    out, widths = {}, {}
    for mode in ("polar", "optimized"):
        s = replace(settings, mode=mode, search="never", stop_when_unproven=False)
        times, verdicts, w = [], [], []
        for i in range(n):
            p = replace(problem, initial_lo=lo[i], initial_hi=hi[i])
            t = time.perf_counter()
            r = reach(p, s)
            times.append(time.perf_counter() - t)
            verdicts.append(type(r.verdict).__name__)
            width = np.full(steps + 1, np.nan)
            k = r.upper.shape[0]
            width[:k] = np.mean(r.upper - r.lower, axis=1)
            w.append(width)
        out[mode] = times
        widths[mode] = (np.nanmedian(np.array(w), axis=0), verdicts)
    total = {m: 500 * statistics.mean(t) for m, t in out.items()}
    lines = [
        f"### Computing time per initial interval, Taylor-model engine ({n} intervals, "
        f"{steps} steps, 1 process)",
        "",
        *_timing_table(out),
    ]
    for mode in ("polar", "optimized"):
        counts = {v: widths[mode][1].count(v) for v in sorted(set(widths[mode][1]))}
        lines.append(f"\nVerdicts, {mode}: {counts}")
    how = "measured" if n == 500 else f"extrapolated from these {n} (not run)"
    lines.append(
        f"\nTotal for the paper's 500 intervals, {how}: POLAR {total['polar']:.0f} s, "
        f"3-case {total['optimized']:.0f} s."
    )
    lines.append("")
    return lines, out


def _single_thread(threadpool_limits, table, n: int, steps: int) -> list[str]:
    with threadpool_limits(1):
        return table(n, steps)[0]


def _plot_widths(widths: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ratio) = plt.subplots(1, 2, figsize=(10, 3.5))
    for mode, (w, _) in widths.items():
        ax.plot(np.arange(w.size), w, label="POLAR" if mode == "polar" else "3-case (ours)")
    ax.set_yscale("log")
    ax.set_xlabel("control step")
    ax.set_ylabel("mean end-of-step box width\n(median over intervals still flying)")
    ax.legend()
    polar, ours = widths["polar"][0], widths["optimized"][0]
    ratio.plot(np.arange(polar.size), polar / ours, color="k")
    ratio.axhline(1.0, color="grey", lw=0.5)
    ratio.set_xlabel("control step")
    ratio.set_ylabel("width ratio POLAR / 3-case")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _run_rate(fn, lo, hi, settings) -> tuple[float, float, dict]:
    """(cells/s, wall seconds, status counts) of one run_cells call, one BLAS thread here."""
    from collections import Counter

    from threadpoolctl import threadpool_limits

    from shield.reliability.executor import run_cells

    if settings.kind == "ray":
        import ray

        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    t = time.perf_counter()
    try:
        with threadpool_limits(1):
            report = run_cells(fn, lo, hi, settings)
    finally:
        if settings.kind == "ray":
            import ray

            ray.shutdown()
    seconds = time.perf_counter() - t
    return lo.shape[0] / seconds, seconds, dict(Counter(r.status for r in report.results))


def _cells_per_second(n_cells: int, steps: int, use_ray: bool, n_big: int) -> list[str]:
    from shield.reliability.docking import docking_system
    from shield.reliability.executor import ExecutorSettings
    from shield.reliability.verdicts import VerifyCells

    lo, hi = _intervals(max(n_cells, n_big), seed=1)
    chunk = 16
    with tempfile.TemporaryDirectory() as tmp:
        fn = VerifyCells(docking_system(_config_with(tmp, steps)).verifier)
        runs = [
            ("1 core (serial)", ExecutorSettings(kind="serial", chunk_size=chunk, progress=False)),
            (
                "2 cores (local pool)",
                ExecutorSettings(kind="local", workers=2, chunk_size=chunk, progress=False),
            ),
        ]
        if use_ray:
            runs.append(
                (
                    "Ray, 2 local workers",
                    ExecutorSettings(kind="ray", chunk_size=chunk, progress=False),
                )
            )
        rows = [(name, *_run_rate(fn, lo[:n_cells], hi[:n_cells], st)) for name, st in runs]
        big = None
        if n_big:
            # progress on stderr: a long run shows cells done, rate and time left
            settings = ExecutorSettings(kind="local", workers=2, chunk_size=chunk, progress=True)
            big = _run_rate(fn, lo[:n_big], hi[:n_big], settings)
    lines = [
        f"### Cells verified per second ({n_cells} cells of half-width {_radius()} around OP "
        f"draws, horizon {steps} steps, chunks of {chunk}, one BLAS thread per process)",
        "",
        "| executor | cells/s | wall s | verdicts | 10,000 cells at this rate |",
        "|---|---|---|---|---|",
    ]
    for name, rate, seconds, statuses in rows:
        lines.append(
            f"| {name} | {rate:.3g} | {seconds:.1f} | {statuses} | {10_000 / rate / 60:.1f} min |"
        )
    if big is not None:
        rate, seconds, statuses = big
        lines += [
            "",
            f"**Measured large run: {n_big} cells on the 2-core local pool in {seconds:.0f} s "
            f"({seconds / 60:.1f} min, {rate:.3g} cells/s); verdicts {statuses}.**",
        ]
    lines.append("")
    return lines


def _assessment(n_missions: int) -> list[str]:
    """The whole assessment on a demo-like log set: missions drawn from configs/profile.toml
    (as `make demo` does), written to and read from MCAP, the shipped system, 2 workers."""
    from shield.plant.profile import load_profile
    from shield.reliability.assess import AssessmentSettings, assess
    from shield.reliability.docking import docking_system
    from shield.reliability.executor import ExecutorSettings
    from shield.reliability.logs import MissionRecord, write_mission_log
    from shield.reliability.partition_estimate import load_partition_settings

    x = load_profile().sample(np.random.default_rng(7), n_missions)
    partitions = load_partition_settings()
    partitions = replace(partitions, subcells=_env_int("REL_BENCH_SUBCELLS", partitions.subcells))
    bin_sets = [
        tuple(int(b) for b in group.split(","))
        for group in os.environ.get("REL_BENCH_BINS", "").split(";")
        if group.strip()
    ] or [partitions.bins]
    settings = AssessmentSettings(
        radius=_radius(),
        split_budget=_env_int("REL_BENCH_SPLIT", 8),
        mc_samples=1000,
        partitions=replace(partitions, bins=bin_sets[0]),
        executor=ExecutorSettings(kind="local", workers=2, chunk_size=16, progress=False),
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "missions.mcap"
        write_mission_log(
            path,
            [MissionRecord(f"m{i}", s.tolist(), None, i * 10**10) for i, s in enumerate(x)],
        )
        t = time.perf_counter()
        cpu = time.process_time()
        a = assess([path], docking_system(), settings)
        seconds = time.perf_counter() - t
        cpu = time.process_time() - cpu
        others = [_other_bins(a, replace(partitions, bins=b)) for b in bin_sets[1:]]
    e, mc, v, p = a.estimate, a.monte_carlo, a.verified_mc, a.partitions
    statuses = {k: sum(r.status == k for r in a.run.results) for k in ("verified", "partial")}
    statuses |= {k: sum(r.status == k for r in a.run.results) for k in ("unknown", "violated")}
    verified = statuses["verified"]
    lines = [
        f"### Assessment of a demo-like log set ({n_missions} missions drawn from "
        f"configs/profile.toml, cells of half-width {_radius()}, split budget "
        f"{settings.split_budget} boxes per cell, 200-step missions)",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| cells verified (whole mission, docked without contact) | {verified} of {len(a.cells)}"
        f" ({verified / len(a.cells):.1%}); all verdicts {statuses} |",
        f"| OP mass of the verified cells (KDE over 8 components) | {e.verified_mass:.3g} |",
        f"| interval pfd / bootstrap upper (cell masses) | {e.pfd:.4g} / {e.pfd_upper:.4g} |",
        f"| Monte Carlo pfd / Clopper-Pearson upper ({mc.n_samples} runs) | {mc.pfd:.4g} / "
        f"{mc.pfd_upper:.4g} |",
        f"| verified Monte Carlo: draws not proven safe | {v.unproven} of {v.n_samples} "
        f"(cells {v.statuses}) |",
        f"| verified Monte Carlo pfd / upper (binomial {v.binomial_upper:.4g}, bootstrap) | "
        f"{v.pfd:.4g} / {v.pfd_upper:.4g} |",
        f"| simulated failures inside proven-safe cells (must be 0) | {v.contradictions} |",
        f"| **partitions pfd / bootstrap upper** ({len(p.parts)} partitions, bins "
        f"{list(p.parts.bins)}, {p.n_subcells} sub-cells {p.subcell_status}, "
        f"{int(p.proven_whole.sum())} proven whole; the default `--estimate`) | "
        f"**{p.pfd:.4g} / {p.pfd_upper:.4g}** |",
        f"| stratified Monte Carlo on the sub-cells' draws (+ uncovered {p.uncovered:.2g}) | "
        f"{p.stratified_mc:.4g} |",
        f"| sub-cell draws failed in simulation although proven safe (must be 0); partitions"
        f" with mc_i > f_i | {p.contradictions}; {int(np.sum(p.mc_rate > p.failure))} |",
        f"| certified safe OP mass (union of every proven box; the only non-statistical"
        f" figure) | {a.certified_mass:.3g} |",
        f"| conservative vs Monte Carlo | {a.conservative} |",
        f"| wall time (2 workers) | {seconds:.0f} s (CPU of the main process {cpu:.0f} s): "
        + ", ".join(f"{k} {val:.0f}" for k, val in a.seconds.items())
        + " |",
        "",
        "Per partition (G = OP mass, f = share of sub-cells not proven safe, mc = share failing"
        " in simulation):",
        "",
        "| partition | G | sub-cells | f | mc | whole |",
        "|---|---|---|---|---|---|",
    ]
    split = [j for j, b in enumerate(p.parts.bins) if b > 1]
    names = a.state_names
    for i in np.argsort(-p.parts.mass):
        box = ", ".join(
            f"{names[j]} [{p.parts.lo[i, j]:.2f}, {p.parts.hi[i, j]:.2f}]" for j in split
        )
        lines.append(
            f"| {box} | {p.parts.mass[i]:.3g} | {p.n_sub[i]} | {p.failure[i]:.3f} | "
            f"{p.mc_rate[i]:.3f} | {p.whole_status[i]} |"
        )
    lines.append("")
    if others:
        lines += [
            "Other partition bins on the same missions and OP (same sub-cell budget):",
            "",
            "| bins | partitions | sub-cells | pfd | upper | stratified MC | wall s |",
            "|---|---|---|---|---|---|---|",
            *others,
            "",
        ]
    return lines


def _other_bins(a, partitions) -> str:
    """One table row: the partitions estimate with other bins on the assessment's OP."""
    from shield.reliability.docking import docking_system
    from shield.reliability.partition_estimate import run_partition_estimate
    from shield.reliability.verdicts import VerifyCells

    system = docking_system()
    s = a.settings
    t = time.perf_counter()
    p = run_partition_estimate(
        a.profile,
        a.samples,
        VerifyCells(system.verifier, s.split_budget),
        system.failure_fn,
        np.asarray(s.radius, dtype=np.float64),
        partitions,
        s.profile,
        s.estimate.confidence,
        s.estimate.bootstrap,
        s.estimate.seed,
        s.executor,
    )
    seconds = time.perf_counter() - t
    return (
        f"| {list(partitions.bins)} | {len(p.parts)} | {p.n_subcells} | {p.pfd:.4g} | "
        f"{p.pfd_upper:.4g} | {p.stratified_mc:.4g} | {seconds:.0f} |"
    )


def _pipeline() -> list[str]:
    """The parts that do not need the verifier: logs, OP, union + estimate, Monte Carlo."""
    from shield.reliability.estimate import EstimateSettings, estimate_pfd
    from shield.reliability.kl import kl_convergence
    from shield.reliability.logs import MissionRecord, read_flight_logs, write_mission_log
    from shield.reliability.partitions import clip_to_support, radius_cells
    from shield.reliability.profile import fit_profile
    from shield.reliability.reference import ThresholdVerifier
    from shield.reliability.verdicts import VerifyCells

    lo, hi = _intervals(500, seed=2)
    x = 0.5 * (lo + hi)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.mcap"
        write_mission_log(
            path,
            [MissionRecord(f"m{i}", s.tolist(), "docked", i * 10**10) for i, s in enumerate(x)],
        )
        t = time.perf_counter()
        read_flight_logs([path])
        rows.append(("read 500 missions from MCAP", time.perf_counter() - t))
    t = time.perf_counter()
    profile = fit_profile(x)
    rows.append(("fit KDE (Scott), 500 x 8", time.perf_counter() - t))
    t = time.perf_counter()
    kl_convergence(x)
    rows.append(("KL convergence, 9 refits + MC KL", time.perf_counter() - t))
    cells = radius_cells(x, np.array([0.05, 0.05, 0.05, 0.03, 0.03, 0.03, 0.03, 0.03]))
    clo, chi, _ = clip_to_support(cells.lo, cells.hi, profile)
    results = VerifyCells(ThresholdVerifier(-1.6))(clo, chi)
    t = time.perf_counter()
    estimate_pfd(profile, cells, results, x, settings=EstimateSettings(bootstrap=200))
    rows.append(("estimate: exact union of 500 cells + 200 bootstraps", time.perf_counter() - t))
    lines = ["### Pipeline parts (no verifier)", "", "| part | seconds |", "|---|---|"]
    lines += [f"| {name} | {s:.3f} |" for name, s in rows]
    try:
        from shield.reliability.docking import docking_system
        from shield.reliability.montecarlo import monte_carlo

        system = docking_system()
        t = time.perf_counter()
        monte_carlo(profile, system.failure_fn, 1000)
        s = time.perf_counter() - t
        lines.append(f"| Monte Carlo, 1000 missions x 200 steps (vectorised) | {s:.3f} |")
    except Exception as exc:  # noqa: BLE001 - report, do not hide
        lines.append(f"| Monte Carlo | not measured: {exc} |")
    lines.append("")
    return lines


def main() -> int:
    n_intervals = _env_int("REL_BENCH_INTERVALS", 500)
    n_taylor = _env_int("REL_BENCH_TAYLOR", 0)
    n_missions = _env_int("REL_BENCH_MISSIONS", 500)
    n_cells = _env_int("REL_BENCH_CELLS", 256)
    n_big = _env_int("REL_BENCH_BIG", 10_000)
    use_ray = os.environ.get("REL_BENCH_RAY", "1") == "1"
    from shield.reliability.docking import load_reliability_config

    steps = _env_int("REL_BENCH_STEPS", load_reliability_config().steps)
    started = time.perf_counter()
    engine_mtimes = _engine_mtimes()
    machine = platform.processor() or platform.machine()
    load = os.getloadavg()
    lines = [
        "# Reliability benchmarks",
        "",
        f"Date {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; machine: {machine}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}; load average at the start"
        f" {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min). The machine was shared"
        " with other work (other engineers' tests and builds) while measuring,"
        " so times are noisy upper estimates. One run of each measurement.",
        "",
        "Engine: configs/reliability.toml (`verifier.engine`, substeps, generators); "
        "no observation noise (Monte Carlo runs the policy on the true state).",
        "",
    ]
    selected = {x.strip() for x in os.environ.get("REL_BENCH_PARTS", "").split(",") if x.strip()}
    unknown = selected - {"pipeline", "table", "taylor", "assessment", "cells"}
    if unknown:
        raise SystemExit(f"REL_BENCH_PARTS: unknown parts {sorted(unknown)}")

    def wanted(part: str) -> bool:
        return not selected or part in selected

    if wanted("pipeline"):
        lines += _pipeline()
    from threadpoolctl import threadpool_limits

    parts = []
    if wanted("table"):
        # One core, as in the paper's table: one process, one BLAS thread.
        parts.append(
            (
                "time table",
                lambda: _single_thread(threadpool_limits, _affine_time_table, n_intervals, steps),
            )
        )
    if n_taylor and wanted("taylor"):
        parts.append(
            (
                "Taylor time table",
                lambda: _single_thread(threadpool_limits, _time_table, n_taylor, 10),
            )
        )
    if n_missions and wanted("assessment"):
        parts.append(("assessment", lambda: _assessment(n_missions)))
    if wanted("cells"):
        parts.append(("cells/s", lambda: _cells_per_second(n_cells, steps, use_ray, n_big)))
    for name, part in parts:
        try:
            lines += part()
        except Exception as exc:  # noqa: BLE001 - the results file says what could not run
            lines += [f"### {name}: not measured", "", f"{type(exc).__name__}: {exc}", ""]
    end_load = os.getloadavg()
    lines += [
        "Notes. Cells: boxes of half-width REL_BENCH_RADIUS in all 8 components; a cell is",
        "verified when every integration step's box clears the cage and the whole box is docked",
        "before the horizon (a mission ends there, as in the simulator). The interval pfd sums",
        "the OP mass of verified cells: in 8 dimensions a box of half-width 0.005 holds ~1e-12",
        "of the fitted OP however many cells verify, so that pfd stays 1. Verified Monte Carlo",
        "(shield/reliability/verified_mc.py) verifies a cell around each of Monte Carlo's own",
        "draws and counts every draw not proven safe as a failure: never below Monte Carlo on the",
        "same draws; its gap to Monte Carlo is the draws whose cell holds a colliding start found",
        "by the search (violated, though the draw itself did not collide) or is not proven.",
        "The partitions estimate (the default --estimate) sums, over a coarse grid, each",
        "partition's exact OP mass times the share of its sub-cells (cells around draws from",
        "the OP conditioned on the partition) not proven safe, plus the mass outside the grid;",
        "the stratified Monte Carlo simulates the same draws, so it can never exceed it.",
        "The table's times are for one interval per call; batched (chunks of 16, the cells/s",
        "table) a cell costs several times less.",
        "",
        *(
            [
                "The engine code (shield/runtime) changed while this ran (another engineer's",
                "work): each process used the version it imported; compare rows with care.",
                "",
            ]
            if _engine_mtimes() != engine_mtimes
            else ["The engine code (shield/runtime) did not change during the run.", ""]
        ),
        f"Load average at the end {end_load[0]:.1f} / {end_load[1]:.1f} / {end_load[2]:.1f}."
        f" Total benchmark time {time.perf_counter() - started:.0f} s.",
        "",
        f"Command: `REL_BENCH_INTERVALS={n_intervals} REL_BENCH_TAYLOR={n_taylor} "
        f"REL_BENCH_MISSIONS={n_missions} REL_BENCH_SPLIT={_env_int('REL_BENCH_SPLIT', 8)} "
        f"REL_BENCH_CELLS={n_cells} REL_BENCH_BIG={n_big} "
        f"REL_BENCH_STEPS={steps} REL_BENCH_RADIUS={_radius()} REL_BENCH_RAY={int(use_ray)}"
        + "".join(
            f" {k}={shlex.quote(os.environ[k])}"
            for k in ("REL_BENCH_SUBCELLS", "REL_BENCH_BINS", "REL_BENCH_PARTS")
            if k in os.environ
        )
        + " .venv/bin/python -m benchmarks reliability`",
    ]
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / "reliability.md"
    if selected and path.exists():
        # A partial run adds a dated section; the earlier measurements stay.
        lines[0] = f"## Partial run ({', '.join(sorted(selected))})"
        path.write_text(path.read_text().rstrip("\n") + "\n\n" + "\n".join(lines) + "\n")
    else:
        path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
