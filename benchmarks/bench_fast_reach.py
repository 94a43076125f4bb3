"""Tightness of the shield's fast reach against sampled trajectories, and its cost per row.

`python -m benchmarks fast_reach` writes benchmarks/results/fast_reach.md.

From x0 = (-1, 0, 0, 0, 0.3, 0, 0, 0) (1 m in front of the cage, moving in) and boxes of
SCALE x perception-like half-widths, step 1 the actor's command at x0, steps 2..10 either
the actor's Jacobian at x0 (a LINEAR controller: the network relaxation is exact, so the
whole gap is the integrator's) or the shipped actor, each seeing the state plus an error of
SCALE x 0.03. Whole-period box widths at steps 5 and 10 against 4,000 simulated
trajectories (corners included), for each FastReachSettings variant.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "fast_reach.md"
START = np.array([-1.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
HALF = np.array([0.012, 0.055, 0.02, 0.024, 0.07, 0.08, 0.06, 0.05])
SHOWN = (0, 1, 3, 4, 5, 7)  # x y psi u v r
SAMPLES = 4000


def _linear_controller(actor):
    """The actor's Jacobian at START as a one-layer affine Network (exact relaxation)."""
    from shield.reach.network import Layer, Network

    gain = np.zeros((4, 8))
    for i in range(8):
        e = np.zeros(8)
        e[i] = 1e-5
        gain[:, i] = (actor.act(START + e) - actor.act(START - e)) / 2e-5
    u0 = actor.act(START)
    return Network(layers=(Layer(gain, u0 - gain @ START, "affine"),))


def _sampled_widths(network, first, lo, hi, noise, params, rng) -> np.ndarray:
    """(10, 8) widths of the sampled states over each control period."""
    from shield.plant.simulate import simulate
    from shield.reach.network import network_forward

    x0 = rng.uniform(lo, hi, size=(SAMPLES, 8))
    x0[:64] = 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.sign(rng.uniform(-1, 1, (64, 8)))
    calls = {"k": 0, "u": None}

    def controller(states: np.ndarray) -> np.ndarray:
        if calls["k"] % 4 == 0:
            seen = states + rng.uniform(-noise, noise, states.shape)
            calls["u"] = (np.tile(first, (len(states), 1)) if calls["k"] == 0
                          else network_forward(network, seen))  # fmt: skip
        calls["k"] += 1
        return calls["u"]

    states = simulate(x0, controller, 40, params, dt_control=0.025, substeps=4, record=True).states
    return np.array([np.ptp(states[:, 4 * k : 4 * k + 5].reshape(-1, 8), axis=0)
                     for k in range(10)])  # fmt: skip


def _cells(widths: np.ndarray) -> str:
    return " | ".join(f"{w:.3f}" for w in widths[list(SHOWN)])


def main(argv: list[str] | None = None) -> int:
    import torch

    from policy.actor import actor_network, load_actor
    from shield.plant import BlueROVDynamics, load_vehicle
    from shield.runtime.fast_reach import FastReachSettings, fast_reach

    torch.set_num_threads(1)
    params = load_vehicle()
    dynamics = BlueROVDynamics(params)
    actor = load_actor()
    first = actor.act(START)
    variants = {
        "order 2": FastReachSettings(order=2),
        "order 3 (default)": FastReachSettings(),
        "order 3, substeps 2": FastReachSettings(substeps=2),
    }
    cases = [
        ("linear, 0.1x", _linear_controller(actor), 0.1),
        ("actor, 0.1x", actor_network(), 0.1),
        ("actor, 0.3x", actor_network(), 0.3),
    ]
    rows = []
    load_before = os.getloadavg()
    for name, network, scale in cases:
        lo, hi = START - scale * HALF, START + scale * HALF
        noise = np.full(8, 0.03 * scale)
        truth = _sampled_widths(network, first, lo, hi, noise, params, np.random.default_rng(0))
        for k in (5, 10):
            rows.append(f"| {name} | sampled ({SAMPLES}) | {k} | {_cells(truth[k - 1])} | |")
        for label, settings in variants.items():
            started = time.process_time()
            for _ in range(3):
                result = fast_reach(dynamics, network, lo[None], hi[None], first[None],
                                    np.ones(1, bool), 10, 0.1, noise,
                                    lambda a, b: np.zeros(len(a), int), settings)  # fmt: skip
            cpu_ms = (time.process_time() - started) / 3 * 1e3
            for k in (5, 10):
                box = np.full(8, np.inf)
                if result.steps_done[0] >= k:
                    box = result.period_upper[0, k - 1] - result.period_lower[0, k - 1]
                cells = _cells(box) if np.all(np.isfinite(box)) else " | ".join(["-"] * 6)
                note = f"{cpu_ms:.1f}" if k == 10 else ""
                if k == 10 and result.reasons[0]:
                    note += f" ({result.reasons[0]})"
                rows.append(f"| {name} | {label} | {k} | {cells} | {note} |")
    load_after = os.getloadavg()
    lines = [
        "# Fast reach tightness (shield/runtime/fast_reach.py)",
        "",
        f"- date: {datetime.now(UTC):%Y-%m-%d %H:%M UTC}; machine: "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, one row, "
        "3 runs for the CPU time",
        f"- SHARED machine: load average {load_before[0]:.1f} before, {load_after[0]:.1f} after "
        "(other engineers' work on the same 2 cores): CPU times are inflated by the load",
        "- reproduce: `OPENBLAS_NUM_THREADS=1 .venv/bin/python -m benchmarks fast_reach`",
        "- case: controller for steps 2..10, box scale (x perception half-widths "
        f"{HALF.tolist()}); whole-period box widths of x [m], y [m], psi [rad], u, v [m/s], "
        "r [rad/s]",
        "",
        "| case | engine | step | x | y | psi | u | v | r | CPU ms (10 steps) |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "Before this change (old a priori enclosure, order 2, measured 2026-12-13 14:30 UTC with "
        "the same script): linear 0.1x step 10: x 0.126, y 0.096, psi 0.106, u 0.069, v 0.241, "
        "r 0.336; actor 0.1x: not validated at step 8; actor 0.3x: not validated at step 5.",
        "",
        "SPEED's per-step cost work (fused CompiledRhs levels, stacked a priori / end-box "
        "bounds, leaner box check), measured back to back at load ~1 on 2026-12-13 14:58 UTC "
        "(before = the same script on a copy of the tree with the 14:35 fast_* / compiled_rhs "
        "/ affine_form / box_check files): every width above is unchanged; CPU ms of 10 steps "
        "before -> after: linear order 2 18.2 -> 14.4, order 3 19.6 -> 14.6, substeps 2 29.8 "
        "-> 20.6; actor order 3 24.0 -> 18.3, substeps 2 36.4 -> 27.3; actor 0.3x order 3 17.9 "
        "-> 13.5.",
    ]
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
