"""The entry point: every command registered, one-line errors with exit 2."""

from __future__ import annotations

from pathlib import Path

from ahrsref.cli import build_parser, main


def test_every_command_of_the_contract():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {"simulate", "import", "export", "info", "smooth", "calibrate", "score",
                                "replay", "tune", "demo"}


def test_bad_input_is_one_line_exit_2(tmp_path: Path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("ahrsref info: error:") and "no such run folder" in err
