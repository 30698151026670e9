"""The installed `ahrsref` command end to end: demo, export, errors."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import read_run
from ahrsref.datasets.tum import read_tum

EXE = str(Path(sys.executable).with_name("ahrsref"))


@pytest.mark.slow
def test_demo_from_another_directory(tmp_path: Path):
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    start = time.perf_counter()
    r = subprocess.run([EXE, "demo", "--out", str(tmp_path / "demo")], cwd=elsewhere,
                       capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - start
    assert r.returncode == 0, r.stderr
    assert elapsed < 60.0
    run = read_run(tmp_path / "demo" / "run")
    assert run.meta["source"]["profile"] == "fms" and run.meta["source"]["condition"] == "I"
    assert abs(run.duration_s - 180.0) < 1e-9
    assert list(elsewhere.iterdir()) == []
    # it calibrated (a tumbled calibration run of the same sensor), applied that, and reported
    demo = tmp_path / "demo"
    cal = (demo / "run" / "calibration.json").read_text()
    assert '"coverage": "good"' in cal
    report = (demo / "report" / "report.md").read_text()
    for name in ("mag_horizontal", "mag_sphere", "mag_norm_hist"):
        assert (demo / "report" / "calibration" / f"{name}.png").stat().st_size > 10_000
        assert f"calibration/{name}.png" in report
    assert "calibration: " + str(demo / "run" / "calibration.json") in r.stdout


def test_export_tum_round_trip(tmp_path: Path):
    assert main(["simulate", "static", "--duration", "20", "--out", str(tmp_path / "r"), "-q"]) == 0
    assert main(["export", "tum", str(tmp_path / "r"), "truth", "--out", str(tmp_path / "t.tum")]) == 0
    lines = (tmp_path / "t.tum").read_text().splitlines()
    assert lines[0].startswith("#") and len(lines[1].split()) == 8
    back = read_tum(tmp_path / "t.tum")
    truth = read_run(tmp_path / "r").attitude["truth"]
    np.testing.assert_allclose(back.t, truth.t, atol=1e-9)
    np.testing.assert_allclose(back[["qw", "qx", "qy", "qz"]], truth[["qw", "qx", "qy", "qz"]], atol=1e-11)


def test_bad_arguments_one_line_exit_2(tmp_path: Path):
    for args in (["simulate", "orbit", "--out", str(tmp_path / "x")],
                 ["import", "broad", str(tmp_path / "missing.hdf5"), "--out", str(tmp_path / "x")],
                 ["demo"]):
        r = subprocess.run([EXE, *args], capture_output=True, text=True, check=False)
        assert r.returncode == 2, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_version():
    r = subprocess.run([EXE, "--version"], capture_output=True, text=True, check=False)
    assert r.returncode == 0 and r.stdout.startswith("ahrsref ")


def test_progress_on_stderr_and_quiet(tmp_path: Path):
    base = ["simulate", "mission", "--duration", "1500", "--out"]
    loud = subprocess.run([EXE, *base, str(tmp_path / "a")], capture_output=True, text=True, check=False)
    assert loud.returncode == 0 and "simulate mission" in loud.stderr
    for args in (["--quiet", *base, str(tmp_path / "b")], [*base, str(tmp_path / "c"), "--quiet"]):
        quiet = subprocess.run([EXE, *args], capture_output=True, text=True, check=False)
        assert quiet.returncode == 0 and quiet.stderr == ""
