"""``ahrsref replay RUN [--params FILE] [--name NAME] [--calibration FILE]``: the seed paper's EKF."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from ahrsref.cli.common import quiet_parent


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("replay", parents=[quiet_parent()],
                              help="replay the seed paper's EKF on a run's raw data")
    p.add_argument("run", help="run folder")
    p.add_argument("--params", default=None, help="EKF parameters (TOML; fields of EkfParams)")
    p.add_argument("--name", default="replay", help="attitude table to write (default replay)")
    p.add_argument("--calibration", default=None,
                   help="calibration JSON (default RUN/calibration.json when it exists)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.filters.ekf import load_params
    from ahrsref.pipelines.replay import check_replay_name, replay_run

    name = check_replay_name(args.name)
    params = load_params(args.params)
    done = replay_run(args.run, params, args.calibration, name)
    res = done.result
    cal = done.calibration_path if done.calibration_path is not None else "none"
    b = np.degrees(res.gyro_bias_rad_s[-1]) * 3600
    print(f"replay: EKF over {res.t_s.size} samples; final gyro bias ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) deg/h; "
          f"calibration: {cal}\nreplay: wrote {done.path}", file=sys.stderr)
    return 0
