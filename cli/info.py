"""``ahrsref info RUN``: check a run folder and summarise it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ahrsref.cli.common import quiet_parent, run_summary


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("info", parents=[quiet_parent()], help="check a run folder and summarise it")
    p.add_argument("run", help="run folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_run

    print(run_summary(read_run(args.run), Path(args.run)))
    return 0
