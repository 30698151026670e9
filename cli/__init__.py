"""The ``ahrsref`` command (layer 5): parse, validate, call a pipeline, render, exit code.

One module per command (`simulate`, `import_`, `export`, `info`, `smooth`,
`calibrate`, `replay`, `score`, `tune`, `batch`, `demo`), each with
``add_parser(subparsers)`` and ``run(args) -> int``; the work is done by
`ahrsref.pipelines` and the libraries below it.

Exit codes: 0 success; 2 bad input or arguments (one line on stderr naming the
file, column or value and what is expected); 1 an internal error (traceback);
130 interrupted. A command that fails leaves no partial output behind.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from ahrsref.cli import batch, calibrate, demo, export, import_, info, replay, score, simulate, smooth, tune
from ahrsref.cli.common import Parser, show_warning
from ahrsref.errors import AhrsrefError, AhrsrefWarning

#: The commands in the order ``--help`` lists them.
COMMANDS = (simulate, import_, export, smooth, calibrate, replay, score, tune, batch, info, demo)

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from ahrsref import __version__

    parser = Parser(prog="ahrsref",
                    description="Offline reference attitude for MEMS AHRS runs, and scoring against it.")
    parser.add_argument("--quiet", "-q", action="store_true", default=False, help="no progress bars")
    parser.add_argument("--version", action="version", version=f"ahrsref {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ahrsref.progress import set_quiet

    set_quiet(bool(getattr(args, "quiet", False)))
    with warnings.catch_warnings():
        warnings.simplefilter("always", AhrsrefWarning)
        warnings.showwarning = show_warning
        try:
            code: int = args.func(args)
            sys.stdout.flush()  # a closed pipe shows here, not at exit
        except AhrsrefError as exc:
            return _say(args.command, f"error: {exc}", 2)
        except KeyboardInterrupt:
            return _say(args.command, "interrupted", 130)
        except BrokenPipeError:  # the reader of stdout went away (``| head``): nothing more to say
            _silence_stdout()
            return 0
        except MemoryError:
            return _say(args.command, "error: out of memory (the input or its --duration is too large for "
                        "this machine)", 2)
        except OSError as exc:  # the machine refused: permission, disk full, file-size limit, a vanished path
            from ahrsref.atomic import visible

            where = f"{visible(exc.filename)}: " if exc.filename else ""
            return _say(args.command, f"error: {where}{exc.strerror or exc}", 2)
    return code


def _say(command: str, text: str, code: int) -> int:
    """One line on stderr (control characters escaped: a path with a newline stays one line); the code."""
    line = "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in f"ahrsref {command}: {text}")
    try:
        print(line, file=sys.stderr)
    except OSError:  # stderr itself is gone
        pass
    return code


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's flush at exit raises nothing."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
