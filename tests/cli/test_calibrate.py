"""`ahrsref calibrate`: the command and a smooth that applies its output, degenerate and NaN
field samples, output paths that would destroy data, a JSON without NaN."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.calibration import calibrate_mag
from ahrsref.cli import main
from ahrsref.datasets.run import read_attitude, write_run
from ahrsref.errors import InputError
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.smoother import SmootherParams, smooth_attitude


def test_calibrate_command_and_smooth_applies_it(sim, tmp_path: Path, capsys):
    """Calibrate on a tumble of the sensor, then smooth the fms run with it."""
    write_run(sim("tumble", 10).run, tmp_path / "cal")
    fms = sim("fms", 10).run
    write_run(fms, tmp_path / "fms")
    assert main(["--quiet", "calibrate", str(tmp_path / "cal"), "--out", str(tmp_path / "c.json")]) == 0
    err = capsys.readouterr().err
    assert "full fit, coverage good" in err
    cal = json.loads((tmp_path / "c.json").read_text())
    assert set(cal["mag"]) >= {"hard_iron_uT", "soft_iron", "field_norm_uT", "residual_pct", "coverage"}
    assert len(cal["gyro_bias_rad_s"]) == 3
    assert sorted(p.name for p in (tmp_path / "c_plots").iterdir()) == [
        "mag_horizontal.png", "mag_norm_hist.png", "mag_sphere.png"]
    assert main(["--quiet", "smooth", str(tmp_path / "fms"), "--calibration", str(tmp_path / "c.json")]) == 0
    q = read_attitude(tmp_path / "fms", "smoothed")[["qw", "qx", "qy", "qz"]].to_numpy()
    q_true = fms.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    err_deg = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q) - quat_to_euler_zyx(q_true)))
    assert np.sqrt(np.mean(err_deg[:, 0] ** 2)) < 0.5  # heading
    # and without it (states off, raw field) the heading is far off: the calibration did the work
    raw = smooth_attitude(fms, SmootherParams(mag_states="off"))
    e_raw = wrap_angle_deg(np.degrees(quat_to_euler_zyx(raw.q_nb_wxyz) - quat_to_euler_zyx(q_true)))
    assert np.sqrt(np.mean(e_raw[:, 0] ** 2)) > 5.0


@pytest.mark.parametrize(("case", "match"), [
    ("few", "30 samples, a calibration needs at least 50"),
    ("one_direction", "the field points the same way in every sample"),
])
def test_degenerate_input_exit_2(sim, tmp_path: Path, capsys, case: str, match: str):
    rng = np.random.default_rng(0)
    if case == "few":
        mag = rng.normal(size=(30, 3)) * 20 + 30
    else:
        mag = np.array([20.0, 5.0, 40.0]) + rng.normal(scale=0.2, size=(3000, 3))
    run = copy.deepcopy(sim("static", 1, max(2.0, mag.shape[0] / 100.0)).run)
    n = min(len(run.mag), mag.shape[0])
    run.mag = pd.DataFrame({"t": run.mag["t"].to_numpy()[:n], "mx": mag[:n, 0], "my": mag[:n, 1],
                            "mz": mag[:n, 2]})
    run_dir = write_run(run, tmp_path / "run")
    assert main(["--quiet", "calibrate", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert not (run_dir / "calibration.json").exists() and not (run_dir / "calibration_plots").exists()


def test_nan_field_samples(sim, tmp_path: Path, capsys):
    """A few NaN rows: dropped with a warning, and the fit still works; many: exit 2."""
    run = copy.deepcopy(sim("tumble", 11).run)
    mag = run.mag.copy()
    mag.loc[100:104, "mx"] = np.nan  # 5 of 12001 rows
    run.mag = mag
    write_run(run, tmp_path / "few")
    assert main(["--quiet", "calibrate", str(tmp_path / "few")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "NaN" in err and "coverage good" in err
    mag.loc[100:2000, "my"] = np.nan
    run.mag = mag
    write_run(run, tmp_path / "many")
    assert main(["--quiet", "calibrate", str(tmp_path / "many")]) == 2
    assert "NaN" in capsys.readouterr().err
    with pytest.raises(InputError, match="not finite"):
        calibrate_mag(np.full((100, 3), np.nan))


@pytest.mark.parametrize(("args", "match"), [
    (["--plots", "{keep}"], "holds files calibrate did not write (important.txt)"),
    (["--plots", "{run}"], "is inside --plots"),
    (["--out", "{run}/meta.json"], "would overwrite a table of the run"),
    (["--out", "{run}"], "expected a .json file path"),
    (["--out", "{file}/c.json"], "is a file, expected a folder"),
    (["--plots", "{file}"], "exists and is not a folder"),
])
def test_output_paths_that_would_destroy_data_are_refused(sim, tmp_path: Path, capsys, args: list[str],
                                                          match: str):
    run_dir = write_run(sim("tumble", 2).run, tmp_path / "run")
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "important.txt").write_text("x")
    (tmp_path / "afile").write_text("x")
    before = sorted(p.name for p in run_dir.iterdir())
    fmt = {"keep": str(tmp_path / "keep"), "run": str(run_dir), "file": str(tmp_path / "afile")}
    assert main(["--quiet", "calibrate", str(run_dir), *[a.format(**fmt) for a in args]]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert (tmp_path / "keep" / "important.txt").read_text() == "x"
    assert sorted(p.name for p in run_dir.iterdir()) == before  # nothing written, nothing removed
    assert not [p for p in tmp_path.rglob(".*") if p.name not in (".", "..")]  # no temporary files left


def test_json_has_no_nan(sim, tmp_path: Path):
    """A run without rest: no dip (null in the JSON, which has no NaN), no gyro bias key."""
    run = copy.deepcopy(sim("tumble", 5).run)
    cut = (run.imu["t"] > 11.0) & (run.imu["t"] < 109.0)
    run.imu = run.imu[cut].reset_index(drop=True)
    run.mag = run.mag[(run.mag["t"] > 11.0) & (run.mag["t"] < 109.0)].reset_index(drop=True)
    run.attitude = {}
    run.aiding = {}
    run_dir = write_run(run, tmp_path / "run")
    assert main(["--quiet", "calibrate", str(run_dir)]) == 0
    text = (run_dir / "calibration.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    cal = json.loads(text)
    assert cal["mag"]["dip_deg"] is None and "gyro_bias_rad_s" not in cal and cal["gyro"]["estimable"] is False
