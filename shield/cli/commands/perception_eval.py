"""`rovshield perception-eval`: score perception against the synthetic camera.

Renders frames along simulated docking approaches (shield.plant.simulate, a noisy approach
controller), runs the perception pipeline and reports the position / yaw errors and the
observation interval's empirical coverage, per state and joint, over valid estimates.
"""

from __future__ import annotations

import argparse
import json
import sys

NAME = "perception-eval"
HELP = "Perception vs. the synthetic camera: pose errors and interval coverage."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=1000, help="frames to render (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (>= 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--perception-config", default=None, help="perception TOML file")
    parser.add_argument("--camera-config", default=None, help="camera TOML file")
    parser.add_argument("--cage-config", default=None, help="cage TOML file (marker)")
    parser.add_argument(
        "--marker-kind", choices=("apriltag", "qr"), default=None, help="override cage.toml"
    )
    parser.add_argument(
        "--controller",
        choices=("approach", "policy"),
        default="approach",
        help="what drives the simulated runs: a noisy approach controller or the shipped policy",
    )
    parser.add_argument(
        "--model-mismatch",
        type=float,
        default=0.0,
        metavar="F",
        help="simulate the truth with thrust -F, damping +F, mass +F/2 (0 <= F < 1)",
    )
    parser.add_argument(
        "--process-model",
        choices=("constant_velocity", "vehicle_model"),
        default=None,
        help="override configs/perception.toml [filter] process_model",
    )
    parser.add_argument(
        "--calibrate",
        type=int,
        default=0,
        metavar="N",
        help="instead: fit the noise model from N single-frame poses and print its TOML table",
    )


def run(args: argparse.Namespace) -> int:
    if not 0.0 <= args.model_mismatch < 1.0:
        print(
            f"perception-eval: --model-mismatch must be in [0, 1), got {args.model_mismatch}",
            file=sys.stderr,
        )
        return 2
    if args.frames < 1 or args.seed < 0 or args.calibrate < 0:
        print(
            f"perception-eval: --frames must be >= 1 (got {args.frames}), --seed >= 0 "
            f"(got {args.seed}) and --calibrate >= 0 (got {args.calibrate})",
            file=sys.stderr,
        )
        return 2
    import dataclasses

    from perception.config import (
        ConfigError,
        load_camera,
        load_effects,
        load_marker,
        load_perception,
    )

    try:
        marker = load_marker(args.cage_config)
        if args.marker_kind:
            marker = dataclasses.replace(marker, kind=args.marker_kind)
        settings = load_perception(
            args.perception_config, camera=load_camera(args.camera_config), marker=marker
        )
        effects = load_effects(args.camera_config)
        if args.process_model:
            settings = dataclasses.replace(
                settings,
                filter=dataclasses.replace(settings.filter, process_model=args.process_model),
            )
    except ConfigError as error:
        print(f"perception-eval: {error}", file=sys.stderr)
        return 2
    if args.calibrate:
        return _calibrate(settings, effects, args)
    from perception.evaluation import evaluate

    try:
        report = evaluate(
            settings,
            effects,
            args.frames,
            args.seed,
            controller=args.controller,
            mismatch=args.model_mismatch,
        ).as_json()
    except (FileNotFoundError, ValueError) as error:
        print(f"perception-eval: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
        return 0
    coverage = report["coverage"]
    print(f"frames {report['frames']}, detected {report['detected']}, valid {report['valid']}")
    print(
        f"position error median {_fmt(report['position_error_median_m'])} m, "
        f"yaw error median {_fmt(report['yaw_error_median_deg'])} deg"
    )
    print(f"coverage: target {coverage['target']}, joint {_fmt(coverage['joint'])}")
    for name, value in coverage["per_state"].items():
        width = report["interval_width_median"][name]
        print(f"  {name:>3}: coverage {_fmt(value)}, median width {_fmt(width)}")
    print("by band (true nose position; median full widths):")
    for row in report["bands"]:
        widths = " ".join(f"{k} {_fmt(v)}" for k, v in row["width_median"].items())
        print(
            f"  {row['band']:>12}: frames {row['frames']}, valid {row['valid']}, "
            f"joint {_fmt(row['joint_coverage'])}; {widths}"
        )
    return 0


def _calibrate(settings, effects, args: argparse.Namespace) -> int:
    from perception.calibration import fit_noise_model, measure_errors

    samples = measure_errors(settings, effects, args.calibrate, args.seed)
    if len(samples.range_m) < 50:
        print(
            f"perception-eval: only {len(samples.range_m)} of {args.calibrate} poses measured; "
            "need at least 50 to calibrate",
            file=sys.stderr,
        )
        return 2
    model = fit_noise_model(samples, settings.interval.coverage)
    names = ("x_m", "y_m", "z_m", "psi_rad")
    report = {
        "kind": settings.marker.kind,
        "attempts": samples.attempts,
        "accepted": int(len(samples.range_m)),
        "margin": model.margin,
        "angle_gain": model.angle_gain,
        "coefficients": dict(zip(names, model.coefficients, strict=True)),
        "binned_rms": samples.binned_rms(),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"# {report['accepted']} of {report['attempts']} poses measured")
    for row in report["binned_rms"]:
        print(f"# range {row['range_m']:.2f} m: rms {[round(v, 5) for v in row['rms']]}")
    print(f"[noise.{settings.marker.kind}]")
    print(f"margin = {model.margin:.3f}")
    print(f"angle_gain = {model.angle_gain}")
    for name, row in report["coefficients"].items():
        print(f"{name} = [{', '.join(f'{v:.5f}' for v in row)}]")
    return 0


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"
