"""``ahrsref import FORMAT SRC --out RUN [--map MAP.toml]``: a log into a run folder."""

from __future__ import annotations

import argparse
from typing import Any

from ahrsref.cli.common import quiet_parent, run_summary
from ahrsref.errors import InputError


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("import", parents=[quiet_parent()], help="import a log into a run folder")
    p.add_argument("format", choices=("broad", "csv", "parquet"), metavar="FORMAT",
                   help="broad | csv | parquet")
    p.add_argument("src", help="file to import")
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--map", default=None, help="column map (TOML) for csv and parquet")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import write_run

    if args.format == "broad":
        from ahrsref.datasets.broad import import_broad

        if args.map is not None:
            raise InputError("--map is not used with the broad format (its layout is fixed)")
        imported = import_broad(args.src)
    else:
        from ahrsref.datasets.tabular import import_table

        if args.map is None:
            raise InputError(f"import {args.format} needs --map MAP.toml (see the README's map format)")
        imported = import_table(args.src, args.map, args.format)
    out = write_run(imported, args.out)
    print(run_summary(imported, out))
    return 0
