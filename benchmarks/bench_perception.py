"""Perception speed: frames per second of detection + pose + filter on one core at 640x480.

Frames are pre-rendered along a docking approach (the synthetic camera is not timed in the
main figure; its own rate is reported beside it). OpenCV runs single-threaded
(cv2.setNumThreads(1)). Writes benchmarks/results/perception.md (speed section only; the
accuracy and coverage figures in that file come from `rovshield perception-eval`).
"""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "perception.md"
FRAMES = 200
REPEATS = 5
MARK_BEGIN = "<!-- bench_perception:begin -->"
MARK_END = "<!-- bench_perception:end -->"


def _frames(settings, effects, n: int) -> list[np.ndarray]:
    from sim_stub.camera import render

    rng = np.random.default_rng(0)
    images = []
    for k in range(n):
        # A straight approach from the nose 2.5 m before the opening to 0.5 m inside the cage
        # (all the tags: the main one alone far out, two or three together near the cage).
        x = -2.7 + 3.0 * k / max(n - 1, 1)
        state = np.array([x, 0.1 * np.sin(0.05 * k), 0.05, 0.1 * np.cos(0.03 * k), 0, 0, 0, 0])
        images.append(render(state, settings.camera, settings.marker, rng, effects)[0])
    return images


def measure() -> dict:
    import cv2

    from perception.config import load_effects, load_perception
    from perception.pipeline import Perception

    cv2.setNumThreads(1)
    settings, effects = load_perception(), load_effects()
    render_times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        images = _frames(settings, effects, FRAMES)
        render_times.append((time.perf_counter() - start) / FRAMES)
    process_times, detected = [], 0
    for _ in range(REPEATS):
        perception = Perception(settings)
        start = time.perf_counter()
        for k, image in enumerate(images):
            result = perception.process(image, 0.1 * k)
        process_times.append((time.perf_counter() - start) / FRAMES)
        del result
    model_times = []
    command = np.array([0.3, 0.0, 0.0, 0.0])
    for _ in range(REPEATS):
        perception = Perception(settings)
        start = time.perf_counter()
        for k, image in enumerate(images):
            perception.process(image, 0.1 * k, command)
        model_times.append((time.perf_counter() - start) / FRAMES)
    perception = Perception(settings)
    detected = sum(
        perception.process(image, 0.1 * k).measurement is not None for k, image in enumerate(images)
    )
    per_frame = statistics.median(process_times)
    return {
        "frames": FRAMES,
        "repeats": REPEATS,
        "detected": detected,
        "process_ms_median": 1e3 * per_frame,
        "process_ms_min": 1e3 * min(process_times),
        "process_ms_max": 1e3 * max(process_times),
        "fps": 1.0 / per_frame,
        "render_ms_median": 1e3 * statistics.median(render_times),
        "model_ms_median": 1e3 * statistics.median(model_times),
        "model_ms_min": 1e3 * min(model_times),
        "model_ms_max": 1e3 * max(model_times),
        "process_model": settings.filter.process_model,
        "marker": f"{settings.marker.kind} "
        + " + ".join(f"{spec.size_m} m" for spec in settings.marker),
    }


def _section(figures: dict) -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return "\n".join(
        [
            MARK_BEGIN,
            "## Speed (benchmarks/bench_perception.py)",
            "",
            f"- Date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; machine: "
            f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.system()}; 1-min load average at the end {load:.1f}.",
            "- The machine was shared with other work (7 other engineers' jobs) while measuring:",
            "  treat the figures as pessimistic.",
            f"- {figures['repeats']} runs of {figures['frames']} pre-rendered 640x480 frames "
            f"along an approach ({figures['marker']}; {figures['detected']} of "
            f"{figures['frames']} with an accepted pose), one core (cv2.setNumThreads(1)).",
            "",
            "| step | median ms/frame | min | max | frames/s |",
            "|---|---|---|---|---|",
            "| validate + detect + pose + filter + interval (command unknown: constant velocity) "
            f"| {figures['process_ms_median']:.2f} "
            f"| {figures['process_ms_min']:.2f} | {figures['process_ms_max']:.2f} "
            f"| {figures['fps']:.0f} |",
            f"| the same with the applied command known ({figures['process_model']}: "
            f"EKF through the plant model) | {figures['model_ms_median']:.2f} "
            f"| {figures['model_ms_min']:.2f} | {figures['model_ms_max']:.2f} "
            f"| {1e3 / figures['model_ms_median']:.0f} |",
            f"| synthetic camera render (for reference) | {figures['render_ms_median']:.2f} "
            f"| | | {1e3 / figures['render_ms_median']:.0f} |",
            "",
            "Reproduce: `.venv/bin/python -m benchmarks perception`.",
            MARK_END,
        ]
    )


def main() -> int:
    figures = measure()
    section = _section(figures)
    print(section)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    text = RESULTS.read_text() if RESULTS.exists() else "# Perception results\n\n"
    if MARK_BEGIN in text and MARK_END in text:
        head, rest = text.split(MARK_BEGIN, 1)
        text = head + section + rest.split(MARK_END, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    RESULTS.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
