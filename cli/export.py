"""``ahrsref export tum RUN NAME --out FILE``: an attitude table as a TUM trajectory."""

from __future__ import annotations

import argparse
from typing import Any

from ahrsref.cli.common import quiet_parent


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("export", parents=[quiet_parent()], help="export an attitude table")
    p.add_argument("format", choices=("tum",), metavar="FORMAT", help="tum")
    p.add_argument("run", help="run folder")
    p.add_argument("name", help="attitude table name (e.g. ekf, reference, truth)")
    p.add_argument("--out", required=True, help="file to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_attitude, read_meta
    from ahrsref.datasets.tum import write_tum

    read_meta(args.run)
    df = read_attitude(args.run, args.name)
    n = write_tum(df, args.out)
    print(f"{args.out}: {n} poses of attitude/{args.name} (TUM, positions zero)")
    return 0
