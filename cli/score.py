"""``ahrsref score RUN [RUN ...] --estimate NAME --reference NAME [--align ...] [--spec ...] --out DIR``."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from ahrsref.cli.common import quiet_parent
from ahrsref.errors import InputError


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("score", parents=[quiet_parent()], help="score an attitude table against a reference")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folder(s); several give a summary table too")
    p.add_argument("--estimate", required=True, help="attitude table to score (e.g. ekf)")
    p.add_argument("--reference", required=True, help="attitude table to score against (e.g. smoothed, reference)")
    p.add_argument("--align", default=None, help="estimate and remove: any of time,mount,heading (default none)")
    p.add_argument("--spec", default="roll_pitch=1,heading=3", help="limits in deg (default roll_pitch=1,heading=3)")
    p.add_argument("--out", required=True, help="folder for metrics.json, the report, plots, recording and zip")
    p.set_defaults(func=run)


def parse_spec(text: str) -> tuple[float, float]:
    """``roll_pitch=1,heading=3`` -> (1.0, 3.0)."""
    out = {"roll_pitch": 1.0, "heading": 3.0}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, _, val = part.partition("=")
        key = key.strip()
        if key not in out:
            raise InputError(f"--spec {text!r}: unknown limit {key!r} (expected roll_pitch=DEG,heading=DEG)")
        try:
            value = float(val)
        except ValueError:
            raise InputError(f"--spec {text!r}: {key} = {val!r}, expected a number of degrees") from None
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"--spec {text!r}: {key} = {val!r}, expected a positive number of degrees")
        out[key] = value
    return out["roll_pitch"], out["heading"]


def parse_align(text: str | None) -> set[str]:
    """``time,mount`` -> {"time", "mount"}."""
    what = {p.strip() for p in (text or "").split(",") if p.strip()}
    bad = what - {"time", "mount", "heading"}
    if bad:
        raise InputError(f"--align {text!r}: unknown {', '.join(sorted(bad))} (expected any of time,mount,heading)")
    return what


def run(args: argparse.Namespace) -> int:
    from ahrsref.eval.report import summary_text, text_table
    from ahrsref.pipelines.score import score_runs

    what = parse_align(args.align)
    rp, hd = parse_spec(args.spec)
    done = score_runs(args.runs, args.estimate, args.reference, args.out, what, rp, hd)
    for res in done.results:
        print(text_table(res))
    if len(done.results) > 1:
        print(summary_text(done.results))
    print(f"score: wrote {args.out}", file=sys.stderr)
    return 0
