"""``ahrsref export FORMAT RUN [NAME ...] --out FILE``: a run's tables in another tool's format.

* ``tum RUN NAME``: one attitude table as a TUM trajectory (evo), positions zero;
* ``mcap RUN [NAME ...]``: imu, mag and the attitude tables (all, or those named) as
  ROS 2 messages in ENU / FLU (REP-103) in one ``.mcap`` file (Foxglove), see
  `ahrsref.datasets.mcap`.

The file is written beside ``--out`` and moved onto it when complete, so an
existing file is replaced atomically. Refused (exit 2): an ``--out`` that is a
folder, has a file on its way, or lies inside a run folder (RUN's, or any folder
with a meta.json: a run's tables are never export targets), and an mcap ``--out``
not ending in ``.mcap``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ahrsref.cli.common import quiet_parent
from ahrsref.errors import InputError


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("export", parents=[quiet_parent()],
                              help="export a run's tables (TUM for evo, MCAP for Foxglove)")
    p.add_argument("format", choices=("tum", "mcap"), metavar="FORMAT",
                   help="tum: one attitude table as a TUM trajectory; mcap: imu, mag and attitude tables as "
                        "ROS 2 messages (ENU/FLU)")
    p.add_argument("run", help="run folder")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="attitude table name (e.g. ekf, reference, truth): exactly one for tum; for mcap the "
                        "tables to include (default: all)")
    p.add_argument("--out", required=True, help="file to write (an existing file is replaced atomically)")
    p.set_defaults(func=run)


def check_out_file(out: str, run_dir: str, suffix: str | None = None) -> Path:
    """``--out`` as a path, after refusing a folder, a file on its way, a place inside a run folder
    or (with ``suffix``) another suffix."""
    from ahrsref.outputs import check_out

    return check_out(out, "file", runs=[run_dir], suffix=suffix)


def _tum(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_attitude, read_meta
    from ahrsref.datasets.tum import write_tum

    if len(args.names) != 1:
        raise InputError(f"export tum: expected one attitude table NAME after the run folder, got "
                         f"{len(args.names)}")
    (name,) = args.names
    read_meta(args.run)
    df = read_attitude(args.run, name)
    check_out_file(args.out, args.run)
    n = write_tum(df, args.out)
    print(f"{args.out}: {n} poses of attitude/{name} (TUM, positions zero)")
    return 0


def _mcap(args: argparse.Namespace) -> int:
    from ahrsref.datasets.mcap import write_mcap
    from ahrsref.datasets.run import read_run

    run = read_run(args.run)
    out = check_out_file(args.out, args.run, ".mcap")
    done = write_mcap(run, out, args.names or None)
    total = sum(done.topics.values())
    print(f"{out}: {total} messages (MCAP, ROS 2, ENU/FLU per REP-103): "
          + ", ".join(f"{t} {n}" for t, n in done.topics.items()))
    return 0


def run(args: argparse.Namespace) -> int:
    return _mcap(args) if args.format == "mcap" else _tum(args)
