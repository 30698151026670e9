"""`ahrsref demo` from another directory: simulate, calibrate on a tumble, smooth, score, report."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from ahrsref.datasets.run import read_run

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
