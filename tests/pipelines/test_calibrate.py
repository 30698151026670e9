"""calibrate_run: the level mask, the smoother's residual hard iron beside the fit, and the
JSON + plots written all or nothing."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.datasets.run import Run, write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.errors import InputError
from ahrsref.geometry import G0_M_S2
from ahrsref.pipelines import calibrate_run, calibrate_with_check
from ahrsref.pipelines.calibrate import LEVEL_TILT_DEG, level_mask


def test_level_mask_is_tilt_within_the_threshold():
    tilt_deg = np.array([0.0, 3.0, LEVEL_TILT_DEG - 0.1, LEVEL_TILT_DEG + 0.1, 30.0, 180.0])
    t = np.arange(tilt_deg.size, dtype=float)
    a = np.radians(tilt_deg)
    f_b = np.column_stack([G0_M_S2 * np.sin(a), np.zeros_like(a), -G0_M_S2 * np.cos(a)])  # pitched at rest
    imu = pd.DataFrame({"t": t, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": f_b[:, 0], "ay": f_b[:, 1], "az": f_b[:, 2]})
    mag = pd.DataFrame({"t": t, "mx": 20.0, "my": 0.0, "mz": 40.0})
    mask = level_mask(Run(imu=imu, meta={"name": "x"}, mag=mag))
    assert mask.tolist() == [True, True, True, False, False, True]  # upside down is level too


def test_smoother_residual_beside_the_fit(sim):
    res = calibrate_with_check(sim("tumble", 9).run)
    assert np.isfinite(res.smoother_residual_ut).all()
    assert np.abs(res.smoother_residual_ut).max() < 0.5  # the fit leaves almost nothing
    assert "smoother_residual_hard_iron_uT" in res.to_json()["mag"]


def test_calibrate_run_writes_json_and_plots(tmp_path: Path):
    run_dir = write_run(simulate("tumble", seed=21).run, tmp_path / "run")
    done = calibrate_run(run_dir)
    assert done.json_path == run_dir / "calibration.json"
    assert stat.S_IMODE(done.json_path.stat().st_mode) == 0o644
    cal = json.loads(done.json_path.read_text())
    truth = json.loads((run_dir / "meta.json").read_text())["simulation"]["hard_iron_uT"]
    assert np.abs(np.array(cal["mag"]["hard_iron_uT"]) - truth).max() < 0.2  # uT
    assert np.isfinite(done.calibration.smoother_residual_ut).all()
    assert sorted(p.name for p in done.plots) == ["mag_horizontal.png", "mag_norm_hist.png", "mag_sphere.png"]
    assert not [p for p in run_dir.iterdir() if p.name.startswith(".")]  # no temporary left


def test_refused_output_writes_nothing(tmp_path: Path):
    run_dir = write_run(simulate("tumble", seed=22, duration_s=30.0).run, tmp_path / "run")
    with pytest.raises(InputError, match=r"expected a \.json file path"):
        calibrate_run(run_dir, tmp_path / "cal.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
