"""``ahrsref demo --out DIR``: simulate -> calibrate -> smooth -> score -> report."""

from __future__ import annotations

import argparse
from typing import Any

from ahrsref.cli.calibrate import summary as calibration_summary
from ahrsref.cli.common import quiet_parent, run_summary, seed
from ahrsref.cli.smooth import summary as smooth_summary


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("demo", parents=[quiet_parent()],
                              help="simulate -> calibrate -> smooth -> score -> report on a built-in simulated FMS run")
    p.add_argument("--out", required=True, help="folder for DIR/run, DIR/calibration_run and DIR/report")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0 to 4294967295 (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.eval.report import text_table
    from ahrsref.pipelines.demo import demo

    done = demo(args.out, seed=args.seed)
    print(run_summary(done.run, done.run_dir))
    print("demo: simulated the paper's FMS run (condition I: heading +30 deg at 16 knots, 180 s).")
    print(calibration_summary(done.calibration))
    print(smooth_summary(done.smoothed))
    print(text_table(done.score))
    print(f"demo: wrote {done.report_dir} (report.md, report.html, metrics.json, plots, recording.rrd, evo zip); "
          "the EKF is the seed paper's filter replayed on the simulated data (ahrsref replay).")
    return 0
