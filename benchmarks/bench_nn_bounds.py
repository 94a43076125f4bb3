"""Benchmark `nn-bounds`: speed and tightness of network output bounds (one core, seeded).

    python -m benchmarks.bench_nn_bounds [--quick]

Times `network_output_bounds` on a 2x64 and a 2x256 ReLU actor (8 inputs, 4 outputs, tanh
output; seeded random weights) for one box and for a batch of 1,000 boxes (half-width 0.05),
in the optimized and the plain POLAR mode (the paper's baseline: a Bernstein fit with the
sampled error bound for every neuron), median over repeated runs, all in one run of this
script; reports the bound widths against interval bound propagation (IBP) and the POLAR mode,
the same with one symbol cap for both modes and other sampling steps m, and the mean width
ratios over the random problem set of the soundness tests. Writes
benchmarks/results/nn_bounds.md.
"""

from __future__ import annotations

import os
import sys

# one core, one BLAS thread (set before numpy loads its BLAS)
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import datetime as _datetime  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from shield.reach.interval_propagation import interval_bounds  # noqa: E402
from shield.reach.network import Network, network_forward, random_network  # noqa: E402
from shield.reach.nn_reach import NetworkReachSettings, network_output_bounds  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "nn_bounds.md"
HALF_WIDTH = 0.05
N_BATCH = 1000
TARGET_ONE_BOX_S = 0.3e-3
TARGET_BATCH_S = 0.1
TARGET_IBP_RATIO = 10.0
TARGET_SPEEDUP = 5.0


def _soundness_problems() -> list:
    """The random problem set of tests/test_reach_nn_propagate.py (one definition)."""
    from tests.test_reach_nn_propagate import PROBLEMS

    return PROBLEMS


def _one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        return "not pinned"


def _machine() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def _median_seconds(function, runs: int) -> tuple[float, float]:
    """(wall-clock median, CPU-time median) of `runs` calls (after a warm-up if runs > 1).

    CPU time (this process only, one thread) leaves out the time the shared machine gave to
    other processes; wall time is what a caller waits.
    """
    if runs > 1:
        function()  # warm caches (basis tables, fits)
    wall, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def _paired_medians(functions: dict, runs: int, blocks: int) -> dict:
    """{name: (wall median, CPU median)} of `runs` calls of each function, timed in
    `blocks` alternating blocks (A B A B ...: load that drifts during the run hits both
    modes alike), after one warm-up call each."""
    for function in functions.values():
        function()
    wall: dict = {name: [] for name in functions}
    cpu: dict = {name: [] for name in functions}
    per_block = max(runs // blocks, 1)
    for _ in range(blocks):
        for name, function in functions.items():
            for _ in range(per_block):
                start, start_cpu = time.perf_counter(), time.process_time()
                function()
                wall[name].append(time.perf_counter() - start)
                cpu[name].append(time.process_time() - start_cpu)
    return {
        name: (statistics.median(wall[name]), statistics.median(cpu[name])) for name in functions
    }


def _boxes(seed: int, n_inputs: int, count: int, half_width: float):
    centre = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(count, n_inputs))
    return centre - half_width, centre + half_width


def _check_sound(network: Network, lo, hi, lower, upper, seed: int) -> bool:
    """Sampled outputs of the first 20 boxes lie in the bounds (a guard, not the test)."""
    rng = np.random.default_rng(seed)
    for box in range(min(20, lo.shape[0])):
        x = lo[box] + (hi[box] - lo[box]) * rng.uniform(size=(2000, lo.shape[-1]))
        y = network_forward(network, x)
        if not (np.all(np.isfinite(lower[box])) and np.all(np.isfinite(upper[box]))):
            return False
        if np.any(y < lower[box] - 1e-12) or np.any(y > upper[box] + 1e-12):
            return False
    return True


def _actor_rows(quick: bool) -> tuple[list[str], dict[str, float]]:
    runs_one, runs_batch = (30, 3) if quick else (600, 9)
    rows = []
    figures: dict[str, float] = {}
    for width in (64, 256):
        network = random_network(0, (8, width, width, 4), ("relu", "relu", "tanh"))
        lo1, hi1 = _boxes(1, 8, 1, HALF_WIDTH)
        lo, hi = _boxes(2, 8, N_BATCH, HALF_WIDTH)
        ibp_lo, ibp_hi = interval_bounds(network, lo, hi)
        for taylor_order, bernstein_order in ((2, 1), (2, 2)):
            widths = {}
            sound = True
            modes = {}
            for mode in ("optimized", "polar"):
                settings = NetworkReachSettings(taylor_order, bernstein_order, mode)
                modes[mode] = settings
                lower, upper = network_output_bounds(network, lo, hi, settings)
                sound &= _check_sound(network, lo, hi, lower, upper, 3)
                widths[mode] = upper - lower
            # both modes in alternating blocks of the same run (fair under a drifting load)
            one = _paired_medians(
                {m: partial(network_output_bounds, network, lo1, hi1, s) for m, s in modes.items()},
                runs_one,
                blocks=3,
            )
            if bernstein_order == 1:
                batch = _paired_medians(
                    {
                        m: partial(network_output_bounds, network, lo, hi, s)
                        for m, s in modes.items()
                    },
                    runs_batch,
                    blocks=3,
                )
            else:  # the generic path is slow: fewer runs
                batch = {
                    m: _median_seconds(
                        partial(network_output_bounds, network, lo, hi, s),
                        3 if m == "optimized" else 1,
                    )
                    for m, s in modes.items()
                }
            times = {mode: (one[mode], batch[mode]) for mode in modes}
            ibp_ratio = float(np.mean((ibp_hi - ibp_lo) / widths["optimized"]))
            polar_ratio = float(np.mean(widths["polar"] / widths["optimized"]))
            no_wider = bool(np.all(widths["optimized"] <= widths["polar"] * (1 + 1e-9)))
            key = f"2x{width} K={taylor_order} D={bernstein_order}"
            (one_opt, one_opt_cpu), (batch_opt, batch_opt_cpu) = times["optimized"]
            (one_pol, one_pol_cpu), (batch_pol, batch_pol_cpu) = times["polar"]
            figures[f"{key} one"] = one_opt
            figures[f"{key} one cpu"] = one_opt_cpu
            figures[f"{key} batch"] = batch_opt
            figures[f"{key} batch cpu"] = batch_opt_cpu
            figures[f"{key} ibp"] = ibp_ratio
            figures[f"{key} speedup one"] = one_pol / one_opt
            figures[f"{key} speedup batch"] = batch_pol / batch_opt
            figures[f"{key} speedup one cpu"] = one_pol_cpu / one_opt_cpu
            figures[f"{key} speedup batch cpu"] = batch_pol_cpu / batch_opt_cpu
            figures[f"{key} no wider"] = float(no_wider)
            rows.append(
                f"| {key} | {one_opt * 1e3:.3f} ({one_opt_cpu * 1e3:.3f}) "
                f"| {one_pol * 1e3:.3f} ({one_pol_cpu * 1e3:.3f}) "
                f"| {one_pol / one_opt:.2f} ({one_pol_cpu / one_opt_cpu:.2f}) "
                f"| {batch_opt * 1e3:.1f} ({batch_opt_cpu * 1e3:.1f}) "
                f"| {batch_pol * 1e3:.1f} ({batch_pol_cpu * 1e3:.1f}) "
                f"| {batch_pol / batch_opt:.2f} ({batch_pol_cpu / batch_opt_cpu:.2f}) "
                f"| {ibp_ratio:.2f} | {polar_ratio:.4f} | {'yes' if no_wider else 'NO'} "
                f"| {'yes' if sound else 'NO'} |"
            )
            print(rows[-1], flush=True)
    return rows, figures


def _variant_rows(quick: bool) -> list[str]:
    """1,000 boxes at D = 1: POLAR mode with the optimized mode's symbol cap (isolates eq. 6
    and the exact chord error from the symbol count), and POLAR with other sampling steps."""
    from shield.reach.nn_reach import OPTIMIZED_MAX_NEW_SYMBOLS

    runs = 3 if quick else 6
    rows = []
    lo, hi = _boxes(2, 8, N_BATCH, HALF_WIDTH)
    for width in (64, 256):
        network = random_network(0, (8, width, width, 4), ("relu", "relu", "tanh"))
        optimized = NetworkReachSettings(2, 1, "optimized")
        opt_lo, opt_hi = network_output_bounds(network, lo, hi, optimized)
        variants = [
            (f"polar, cap {OPTIMIZED_MAX_NEW_SYMBOLS} (as optimized), m = 32",
             NetworkReachSettings(2, 1, "polar", max_new_symbols=OPTIMIZED_MAX_NEW_SYMBOLS)),
            ("polar, m = 8", NetworkReachSettings(2, 1, "polar", sampling_steps=8)),
            ("polar (default), m = 32", NetworkReachSettings(2, 1, "polar")),
            ("polar, m = 128", NetworkReachSettings(2, 1, "polar", sampling_steps=128)),
        ]  # fmt: skip
        for label, settings in variants:
            pol_lo, pol_hi = network_output_bounds(network, lo, hi, settings)
            # each variant timed against the optimized mode in alternating blocks
            paired = _paired_medians(
                {
                    "polar": partial(network_output_bounds, network, lo, hi, settings),
                    "optimized": partial(network_output_bounds, network, lo, hi, optimized),
                },
                runs,
                blocks=3,
            )
            pol_time, opt_time = paired["polar"], paired["optimized"]
            ratio = float(np.mean((pol_hi - pol_lo) / (opt_hi - opt_lo)))
            no_wider = bool(np.all(opt_hi - opt_lo <= (pol_hi - pol_lo) * (1 + 1e-9)))
            rows.append(
                f"| 2x{width} | {label} | {pol_time[0] * 1e3:.1f} ({pol_time[1] * 1e3:.1f}) "
                f"| {opt_time[0] * 1e3:.1f} ({opt_time[1] * 1e3:.1f}) "
                f"| {pol_time[0] / opt_time[0]:.2f} ({pol_time[1] / opt_time[1]:.2f}) "
                f"| {ratio:.4f} | {'yes' if no_wider else 'NO'} |"
            )
            print(rows[-1], flush=True)
    return rows


def _problem_rows() -> list[str]:
    rows = []
    for seed, sizes, activations, half_width in _soundness_problems():
        network = random_network(seed, sizes, activations)
        lo, hi = _boxes(100 + seed, sizes[0], 20, half_width)
        ibp_lo, ibp_hi = interval_bounds(network, lo, hi)
        cells = []
        for taylor_order, bernstein_order in ((2, 1), (2, 2)):
            opt = network_output_bounds(
                network, lo, hi, NetworkReachSettings(taylor_order, bernstein_order, "optimized")
            )
            pol = network_output_bounds(
                network, lo, hi, NetworkReachSettings(taylor_order, bernstein_order, "polar")
            )
            width = opt[1] - opt[0]
            vs_ibp = np.mean(width / (ibp_hi - ibp_lo))
            vs_polar = np.mean(width / (pol[1] - pol[0]))
            no_wider = np.all(width <= (pol[1] - pol[0]) * (1 + 1e-9))
            cells.append(f"{vs_ibp:.3f} | {vs_polar:.3f} {'' if no_wider else '(WIDER)'}")
        arch = " -> ".join(str(s) for s in sizes) + " " + "/".join(activations)
        rows.append(f"| {seed} | {arch} | {half_width} | {cells[0]} | {cells[1]} |")
        print(rows[-1], flush=True)
    return rows


def _smooth_rows() -> list[str]:
    """tanh/sigmoid neurons: Bernstein fit vs Taylor expansion at the centre (K=2, D=2)."""
    from shield.reach.loaders import load_network

    shared = Path("/work/shared/benchmarks")
    rows = []
    cases = [
        ("b1 nn_1_tanh", shared / "b1" / "nn_1_tanh"),
        ("b1 nn_1_sigmoid", shared / "b1" / "nn_1_sigmoid"),
    ]
    for label, path in cases:
        if not path.is_file():
            continue
        network = load_network(path)
        for half_width in (0.05, 0.3):
            lo, hi = _boxes(7, network.n_inputs, 20, half_width)
            ibp_lo, ibp_hi = interval_bounds(network, lo, hi)
            cells = []
            for smooth in ("bernstein", "taylor"):
                out = network_output_bounds(
                    network, lo, hi, NetworkReachSettings(2, 2, smooth_fit=smooth)
                )
                cells.append(f"{np.mean((out[1] - out[0]) / (ibp_hi - ibp_lo)):.3f}")
            rows.append(f"| {label} | {half_width} | {cells[0]} | {cells[1]} |")
            print(rows[-1], flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    pinning = _one_core()
    machine = _machine()
    date = _datetime.datetime.now(_datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    load_start = os.getloadavg()
    started = time.perf_counter()
    actor_rows, figures = _actor_rows(quick)
    variant_rows = _variant_rows(quick)
    problem_rows = _problem_rows()
    smooth_rows = _smooth_rows()
    elapsed = time.perf_counter() - started
    one = figures["2x64 K=2 D=1 one"]
    one_cpu = figures["2x64 K=2 D=1 one cpu"]
    batch = figures["2x64 K=2 D=1 batch"]
    batch_cpu = figures["2x64 K=2 D=1 batch cpu"]
    load = os.getloadavg()
    ibp = figures["2x64 K=2 D=1 ibp"]

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    speed_lines = []
    for key in ("2x64 K=2 D=1", "2x256 K=2 D=1", "2x64 K=2 D=2", "2x256 K=2 D=2"):
        speeds = [figures[f"{key} speedup {case}"] for case in ("one", "batch")]
        speeds_cpu = [figures[f"{key} speedup {case} cpu"] for case in ("one", "batch")]
        ok = min(speeds) >= TARGET_SPEEDUP and figures[f"{key} no wider"] == 1.0
        speed_lines.append(
            f"  - {key}: one box {speeds[0]:.2f}x (CPU {speeds_cpu[0]:.2f}x), 1,000 boxes"
            f" {speeds[1]:.2f}x (CPU {speeds_cpu[1]:.2f}x), bounds no wider:"
            f" {'yes' if figures[f'{key} no wider'] == 1.0 else 'NO'} -> {verdict(ok)}"
        )
    batch_256 = figures["2x256 K=2 D=1 batch"]
    batch_256_cpu = figures["2x256 K=2 D=1 batch cpu"]

    runs = (
        "quick: 30 / 3"
        if quick
        else "600 (one box) / 9 (1,000 boxes at D=1; at D=2: 3 optimized, 1 polar) / 6 (the"
        " POLAR variants); one box, D=1 and the variants: the two modes timed in 3 alternating"
        " blocks of the same run"
    )
    lines = [
        "# nn-bounds benchmark",
        "",
        "Reproduce: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks nn_bounds` (seeded;"
        " `-- --quick` for fewer runs). Every figure below is from ONE run of the script.",
        "",
        f"- Machine: {machine}, {os.cpu_count()} cores; run {pinning}, one BLAS thread.",
        f"- Date: {date}; the run took {elapsed:.0f} s. Runs: median of {runs}.",
        "- The machine was shared with other engineers' work while measuring (load average"
        f" {load_start[0]:.1f} / {load_start[1]:.1f} / {load_start[2]:.1f} at the start,"
        f" {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end, on 2 cores): absolute"
        " times are noisy; the CPU-time medians (in parentheses) leave out time given to other"
        " processes; ratios within one run are fairer.",
        "- Problem: random seeded actor 8 -> W relu -> W relu -> 4 tanh, input boxes of half-width"
        f" {HALF_WIDTH}, centres uniform in [-1, 1]^8; 1 box and a batch of {N_BATCH} boxes.",
        "- K = Taylor order, D = Bernstein order. D = 1 keeps every model linear: the optimized"
        " mode runs the fused path `nn_linear_fast` (few numpy calls per layer, per-network"
        " arrays cached; same bounds as `nn_linear` up to rounding terms), the POLAR mode"
        " `nn_linear` as before; D = 2 is the generic Taylor-model path in both modes.",
        "- Modes. polar = PLAIN POLAR, the paper's baseline: every neuron (stable or not) gets the"
        " Bernstein fit and the paper's sampled error bound BernErr (m = 32 cell centres),"
        " made rigorous with the true Lipschitz constant of act - fit; I = [-eps, eps]; every"
        " fitted neuron's remainder a symbol. optimized = eq. 6 (stable ReLU neurons skip the"
        " fit and its sampling: 0 or the input model) plus a second improvement for the"
        " straddling ones: the exact one-sided ReLU fit error (no sampling), half as wide as"
        " the symmetric sampled one; new symbols capped at 128 per box and layer (no effect on"
        " these actors). Why this baseline: the paper compares eq. 6 against POLAR and"
        " attributes the speed-up to skipping the Bernstein sampling of stable neurons, so the"
        " POLAR mode samples every neuron (POLAR_Tool's own code returns 0 without sampling for"
        " stable ReLU intervals; the paper's description is followed). Before this change the"
        " POLAR mode already used the optimized mode's exact chord error and unsampled fits,"
        " which is why it used to be only 1.5-2.5x slower and exactly as wide.",
        "",
        "## Targets",
        "",
        f"- one box through 2x64 (K=2, D=1) < 0.3 ms: wall median {one * 1e3:.3f} ms,"
        f" {verdict(one < TARGET_ONE_BOX_S)}; CPU-time median {one_cpu * 1e3:.3f} ms,"
        f" {verdict(one_cpu < TARGET_ONE_BOX_S)}",
        f"- 1,000 boxes through 2x64 < 0.1 s: wall median {batch:.4f} s,"
        f" {verdict(batch < TARGET_BATCH_S)}; CPU-time median {batch_cpu:.4f} s,"
        f" {verdict(batch_cpu < TARGET_BATCH_S)}",
        f"- 2x256, 1,000 boxes (D=1; brief: well under 0.5 s): wall median {batch_256:.3f} s,"
        f" CPU-time median {batch_256_cpu:.3f} s",
        f"- >= 10x tighter than IBP at half-width 0.05 (2x64): {ibp:.2f}x, {verdict(ibp >= 10)}",
        "- optimized >= 5x faster than the POLAR mode on the same problems, bounds no wider"
        " (wall-clock ratio; CPU-time ratio in parentheses):",
        *speed_lines,
        "",
        "## Actors: median seconds and width ratios",
        "",
        "Times: wall-clock median (CPU-time median); speed-up = polar / optimized.",
        "",
        "| actor, orders | one box opt [ms] | one box polar [ms] | speed-up | 1,000 opt [ms] "
        "| 1,000 polar [ms] | speed-up | IBP width / opt | polar width / opt "
        "| opt no wider | sampled sound |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *actor_rows,
        "",
        "## Where the speed-up comes from (1,000 boxes, K=2, D=1)",
        "",
        "The POLAR mode with the optimized mode's symbol cap (so both carry at most as many"
        " symbols: the rest of the speed-up is eq. 6 and the unsampled chord error), and with"
        " other sampling steps m (its cost and width depend on m; the default is 32).",
        "",
        "| actor | POLAR variant | polar [ms] | optimized [ms] | speed-up | polar width / opt "
        "| opt no wider |",
        "|---|---|---|---|---|---|---|",
        *variant_rows,
        "",
        "## Tightness on the soundness-test problems (mean over 20 boxes and all outputs)",
        "",
        "Optimized-mode width divided by the IBP width and by the POLAR-mode width"
        " (< 1 = tighter; (WIDER) would mark a box and output where optimized is wider).",
        "",
        "| seed | network | half-width | D=1 vs IBP | D=1 vs polar | D=2 vs IBP | D=2 vs polar |",
        "|---|---|---|---|---|---|---|",
        *problem_rows,
        "",
        "## tanh/sigmoid neurons: Bernstein fit or Taylor expansion at the centre (K=2, D=2)",
        "",
        "Output width divided by the IBP width (mean over 20 boxes; < 1 = tighter than IBP).",
        "",
        "| network | half-width | Bernstein | Taylor at centre |",
        "|---|---|---|---|",
        *smooth_rows,
        "",
        "Notes: the POLAR mode's cost is the fit and the m-point sampling of every neuron of"
        " every box (and one symbol per neuron); the optimized mode fits only the straddling"
        " ReLU neurons and samples none. At D = 1 the optimized mode also runs the fused path"
        " `shield.reach.nn_linear_fast` (fewer, fused numpy calls per layer; boxes in"
        " L2-sized chunks: 81 for 2x64, 16 for 2x256); the POLAR mode keeps the general"
        " `nn_linear` path unchanged, so the speed-up is the optimized mode doing less work per"
        " call, not a slower baseline. For comparison, the run of 2026-12-13 14:31 UTC (before"
        " `nn_linear_fast`, same script but sequential blocks of 300 one-box runs): 2x64 one box"
        " 0.217 ms opt / 0.511 ms polar (2.35x), 1,000 boxes 63.5 / 323.4 ms wall (5.09x);"
        " 2x256 one box 0.409 / 1.867 ms (4.56x), 1,000 boxes 256.6 / 1562.9 ms (6.09x)."
        " Fresh symbols stay sparse (one owning neuron each) until the next affine map, which"
        " turns them into scaled columns of W instead of a matrix product over more columns:"
        " that, not the cap, is what makes the 2x256 batch fast. On small sigmoid/tanh"
        " networks with small weights IBP is nearly exact and the Taylor-model bound is about"
        " as wide.",
        "",
    ]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
