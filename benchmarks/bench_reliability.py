"""Reliability benchmarks: the paper's computing-time table, cells/s, and the pipeline's parts.

`python -m benchmarks reliability` (or `python benchmarks/bench_reliability.py`). Sizes come
from environment variables so that a quick run and the full paper-size run share one script:

    REL_BENCH_INTERVALS   initial intervals per mode for the time table (paper: 500)
    REL_BENCH_STEPS       control steps per interval (default: configs/reliability.toml)
    REL_BENCH_CELLS       cells for the cells/s figures
    REL_BENCH_RAY         1 to include Ray with two local workers

Results go to benchmarks/results/reliability.md (+ reliability_width.png).
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _env_int(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


def _intervals(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n initial intervals around states drawn from the plant's OP (configs/profile.toml)."""
    from shield.plant.profile import load_profile

    centres = load_profile().sample(np.random.default_rng(seed), n)
    radius = np.array([0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01, 0.01])
    return centres - radius, centres + radius


def _time_table(n: int, steps: int) -> tuple[list[str], dict]:
    """Per-interval reach time in POLAR mode and in the 3-case ("optimized") mode."""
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
        f"### Computing time per initial interval ({n} intervals, {steps} steps, 1 process)",
        "",
        "| seconds | POLAR | 3-case (ours) |",
        "|---|---|---|",
    ]
    for name, fn in (
        ("Mean", statistics.mean),
        ("Var", statistics.pvariance),
        ("Max", max),
        ("Min", min),
    ):
        lines.append(f"| {name} | {fn(out['polar']):.4g} | {fn(out['optimized']):.4g} |")
    for mode in ("polar", "optimized"):
        counts = {v: widths[mode][1].count(v) for v in sorted(set(widths[mode][1]))}
        lines.append(f"\nVerdicts, {mode}: {counts}")
    how = "measured" if n == 500 else f"extrapolated from these {n} (not run)"
    lines.append(
        f"\nTotal for the paper's 500 intervals, {how}: POLAR {total['polar']:.0f} s, "
        f"3-case {total['optimized']:.0f} s."
    )
    _plot_widths(widths, RESULTS / "reliability_width.png")
    lines += ["", "![mean box width over steps](reliability_width.png)", ""]
    return lines, out


def _single_thread(threadpool_limits, n: int, steps: int) -> list[str]:
    with threadpool_limits(1):
        return _time_table(n, steps)[0]


def _plot_widths(widths: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ratio) = plt.subplots(1, 2, figsize=(10, 3.5))
    for mode, (w, _) in widths.items():
        ax.plot(np.arange(w.size), w, label="POLAR" if mode == "polar" else "3-case (ours)")
    ax.set_yscale("log")
    ax.set_xlabel("control step")
    ax.set_ylabel("median over intervals of mean box width")
    ax.legend()
    polar, ours = widths["polar"][0], widths["optimized"][0]
    ratio.plot(np.arange(polar.size), polar / ours, color="k")
    ratio.axhline(1.0, color="grey", lw=0.5)
    ratio.set_xlabel("control step")
    ratio.set_ylabel("width ratio POLAR / 3-case")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cells_per_second(n_cells: int, steps: int, use_ray: bool) -> list[str]:
    from threadpoolctl import threadpool_limits

    from shield.reliability.docking import docking_system, load_reliability_config
    from shield.reliability.executor import ExecutorSettings, run_cells
    from shield.reliability.verdicts import VerifyCells

    lo, hi = _intervals(n_cells, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "reliability.toml"
        from shield.reliability.docking import DEFAULT_CONFIG

        text = DEFAULT_CONFIG.read_text()
        cfg.write_text(text.replace("steps = 200", f"steps = {steps}"))
        fn = VerifyCells(docking_system(cfg).verifier)
        rows = []
        runs = [
            ("1 core (serial)", ExecutorSettings(kind="serial", chunk_size=8, progress=False)),
            (
                "2 cores (local pool)",
                ExecutorSettings(kind="local", workers=2, chunk_size=8, progress=False),
            ),
        ]
        if use_ray:
            runs.append(
                ("Ray, 2 local workers", ExecutorSettings(kind="ray", chunk_size=8, progress=False))
            )
        full = VerifyCells(docking_system().verifier)
        t = time.perf_counter()
        with threadpool_limits(1):
            run_cells(
                full,
                lo[:16],
                hi[:16],
                ExecutorSettings(kind="serial", chunk_size=8, progress=False),
            )
        full_seconds = time.perf_counter() - t
        horizon = f"1 core, configured {load_reliability_config().steps}-step horizon"
        for name, settings in runs:
            if settings.kind == "ray":
                import ray

                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
            t = time.perf_counter()
            # One BLAS thread in this process too, so that "1 core" means one core.
            with threadpool_limits(1):
                run_cells(fn, lo, hi, settings)
            seconds = time.perf_counter() - t
            if settings.kind == "ray":
                ray.shutdown()
            rows.append((name, n_cells / seconds, seconds))
        rows.append(
            (
                f"{horizon} (stops at the first unproven step; 16 cells)",
                16 / full_seconds,
                full_seconds,
            )
        )
    lines = [
        f"### Cells verified per second ({n_cells} cells, {steps} steps, chunks of 8)",
        "",
        "| executor | cells/s | wall s | 10,000 cells (extrapolated) |",
        "|---|---|---|---|",
    ]
    for name, rate, seconds in rows:
        lines.append(f"| {name} | {rate:.3g} | {seconds:.1f} | {10_000 / rate / 3600:.2f} h |")
    lines.append("")
    return lines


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
    n_cells = _env_int("REL_BENCH_CELLS", 64)
    use_ray = os.environ.get("REL_BENCH_RAY", "1") == "1"
    from shield.reliability.docking import load_reliability_config

    steps = _env_int("REL_BENCH_STEPS", load_reliability_config().steps)
    started = time.perf_counter()
    machine = platform.processor() or platform.machine()
    lines = [
        "# Reliability benchmarks",
        "",
        f"Date {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; machine: {machine}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}. The machine was shared"
        " with other work (8 engineers' tests and builds) while measuring,"
        " so times are noisy upper estimates. One run of each measurement.",
        "",
    ]
    lines += _pipeline()
    from threadpoolctl import threadpool_limits

    for name, part in (
        # One core, as in the paper's table: one process, one BLAS thread.
        ("time table", lambda: _single_thread(threadpool_limits, n_intervals, steps)),
        ("cells/s", lambda: _cells_per_second(n_cells, steps, use_ray)),
    ):
        try:
            lines += part()
        except Exception as exc:  # noqa: BLE001 - the results file says what could not run
            lines += [f"### {name}: not measured", "", f"{type(exc).__name__}: {exc}", ""]
    lines += [
        "Notes: the time for 10,000 cells is extrapolated from the measured rate, not run. The",
        "time table and cells/s use a short horizon (REL_BENCH_STEPS) because the verifier's",
        "boxes outgrow the cage test after ~12-16 steps from any cell; the configured mission",
        "horizon (configs/reliability.toml) is measured as well: each cell stops at its first",
        "unproven step, so its cost is that of those steps. Sizes: REL_BENCH_INTERVALS,",
        "REL_BENCH_CELLS, REL_BENCH_STEPS, REL_BENCH_RAY.",
        "",
        f"Total benchmark time {time.perf_counter() - started:.0f} s.",
        "",
        f"Command: `REL_BENCH_INTERVALS={n_intervals} REL_BENCH_CELLS={n_cells} "
        f"REL_BENCH_STEPS={steps} REL_BENCH_RAY={int(use_ray)} "
        ".venv/bin/python -m benchmarks reliability`",
    ]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "reliability.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
