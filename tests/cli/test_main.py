"""The entry point: every command registered; the installed `ahrsref` command's error contract
(exit 2, one line on stderr, no traceback, no partial output)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from ahrsref.cli import build_parser, main
from ahrsref.datasets.run import write_run


def test_every_command_of_the_contract():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {"simulate", "import", "export", "info", "smooth", "calibrate", "score",
                                "replay", "tune", "demo"}


def test_bad_input_is_one_line_exit_2(tmp_path: Path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("ahrsref info: error:") and "no such run folder" in err


def test_cli_exit_2_one_line_no_traceback(sim, tmp_path: Path):
    run_dir = write_run(sim("fms", 7, 20.0, ekf=True).run, tmp_path / "run")
    shutil.rmtree(run_dir / "attitude")
    exe = Path(sys.executable).with_name("ahrsref")
    r = subprocess.run([str(exe), "export", "tum", str(run_dir), "ekf", "--out", str(tmp_path / "x.tum")],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no attitude table 'ekf'" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "x.tum").exists()
    r = subprocess.run([str(exe), "simulate", "fms", "--out", str(tmp_path / "s"), "--duration", "-3"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()
