"""``ahrsref smooth RUN [--calibration FILE]``: writes RUN/attitude/smoothed.parquet."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from ahrsref.cli.common import quiet_parent


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("smooth", parents=[quiet_parent()],
                              help="smooth a run into attitude/smoothed (GTSAM attitude model)")
    p.add_argument("run", help="run folder")
    p.add_argument("--calibration", default=None,
                   help="calibration JSON (default RUN/calibration.json when it exists)")
    p.add_argument("--params", default=None, help="smoother parameters (TOML; fields of SmootherParams)")
    p.add_argument("--model", choices=("attitude", "nav", "auto"), default="auto",
                   help="attitude, nav (preintegrated accelerometer too), or auto: nav unless the run has a "
                        "forward speed (default auto)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes solving independent windows at once (default: the cores this process may use; "
                        "the result does not depend on it)")
    p.set_defaults(func=run)


def _mag_line(result: Any) -> str:
    h, s, f = result.hard_iron_ut, result.hard_iron_sigma_ut, result.field_n_ut
    if not np.isfinite(h).all():
        return ""
    sig = f" +- ({s[0]:.1f}, {s[1]:.1f}, {s[2]:.1f})" if np.isfinite(s).all() else ""
    dip = np.degrees(np.arctan2(f[2], np.hypot(f[0], f[1])))
    return (f"smooth: residual hard iron ({h[0]:.1f}, {h[1]:.1f}, {h[2]:.1f}){sig} uT; field "
            f"{np.linalg.norm(f):.1f} uT, dip {dip:.1f} deg\n")


def _heading_line(reference: str) -> str:
    if reference != "relative":
        return ""
    return ("smooth: heading relative: no magnetometer, the gyro's heading from 0 at the start (sigma_yaw is "
            "relative to it); meta.json smoothed_heading = relative, score aligns it\n")


def summary(done: Any) -> str:
    """The lines ``smooth`` prints for a `SmoothRunResult`."""
    result, out = done.result, done.path
    cal = str(done.calibration_path) if done.calibration_path is not None else "none"
    bias_deg_h = np.degrees(result.mean_gyro_bias_rad_s) * 3600
    sig = np.degrees(result.median_sigma_rpy_rad)
    return (f"smooth: {result.model} model, heading {result.heading_reference}, {result.keyframes} "
            f"keyframes, {result.iterations} iterations, graph error "
            f"{result.initial_error:.4g} -> {result.final_error:.4g}\n"
            f"smooth: mean gyro bias ({bias_deg_h[0]:.1f}, {bias_deg_h[1]:.1f}, {bias_deg_h[2]:.1f}) deg/h; "
            f"median sigma roll/pitch/yaw {sig[0]:.3f} / {sig[1]:.3f} / {sig[2]:.3f} deg; "
            f"speed: {result.speed_source}; calibration: {cal}\n"
            + _heading_line(result.heading_reference) +
            f"smooth: gyro density used {result.gyro_noise_rad_s_rthz:.3g} rad/s/sqrt(Hz) (white noise at the "
            f"starting rest: {result.gyro_noise_measured_rad_s_rthz:.3g})\n"
            + _mag_line(result) + f"smooth: wrote {out}")


def default_workers() -> int:
    """The cores this process may run on (at least 1)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def run(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_meta
    from ahrsref.errors import InputError
    from ahrsref.pipelines.smooth import smooth_run
    from ahrsref.smoother import load_params

    read_meta(args.run)  # a missing run folder is named before a parameter file
    params = load_params(args.params)
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise InputError(f"--workers {args.workers}: expected a whole number of processes, at least 1")
    done = smooth_run(args.run, args.calibration, params, args.model, workers)
    print(summary(done), file=sys.stderr)
    return 0
