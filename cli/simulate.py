"""``ahrsref simulate PROFILE --out RUN``: a simulated run with its EKF replay."""

from __future__ import annotations

import argparse
from typing import Any

from ahrsref.cli.common import positive_float, quiet_parent, run_summary, seed
from ahrsref.datasets.simulate import PROFILES


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("simulate", parents=[quiet_parent()], help="simulate a test profile of the seed paper")
    p.add_argument("profile", choices=PROFILES, metavar="PROFILE", help=" | ".join(PROFILES))
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0 to 4294967295 (default 0)")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="seconds (default: static 300, kinematic 300, fms 180, mission 3600)")
    p.add_argument("--condition", choices=("I", "II"), default="I",
                   help="fms only: I = heading +30 deg, II = -30 deg (default I)")
    p.add_argument("--sensor", default=None,
                   help="TOML file overriding SensorModel fields (noise, biases, field_ut, dip_deg, ...)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import write_run
    from ahrsref.datasets.sensor_model import load_sensor_model
    from ahrsref.pipelines.simulate import simulate_run

    sensor = None if args.sensor is None else load_sensor_model(args.sensor)
    sim = simulate_run(args.profile, seed=args.seed, duration_s=args.duration, condition=args.condition,
                       sensor=sensor)
    out = write_run(sim.run, args.out)
    print(run_summary(sim.run, out))
    return 0
