"""What every command shares: the argparse parser with one-line errors, the `--quiet` parent,
warning rendering, argument types and the run summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, NoReturn

from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def quiet_parent() -> argparse.ArgumentParser:
    """``--quiet`` after the command; SUPPRESS keeps a subcommand's default from overwriting a
    ``--quiet`` given before it."""
    common = Parser(add_help=False)
    common.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help="no progress bars")
    return common


def show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                 file: Any = None, line: str | None = None) -> None:
    """Warnings as one line on stderr."""
    if issubclass(category, AhrsrefWarning):
        print(f"warning: {message}", file=sys.stderr)
    else:  # a library's own warning: keep it short too
        print(f"warning: {category.__name__}: {message}", file=sys.stderr)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def seed(text: str) -> int:
    """A random seed: a whole number in [0, 2**32)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a seed in [0, 4294967295]")
    return value


def run_summary(run: Run, where: Path) -> str:
    """Two lines: the run's size, rate and body frame, and its tables."""
    parts = [f"{where}: {run.name}, {run.duration_s:.1f} s, {len(run.imu)} IMU samples at "
             f"{run.sample_rate_hz:.4g} Hz, body frame {run.meta.get('body_frame')}"]
    tables = ["imu"] + (["mag"] if run.mag is not None else [])
    tables += [f"attitude/{k}" for k in run.attitude] + [f"aiding/{k}" for k in run.aiding]
    tables += ["scored"] if run.scored is not None else []
    parts.append("  tables: " + ", ".join(tables))
    return "\n".join(parts)
