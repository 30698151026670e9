"""Calibration: magnetometer fits and coverage, gyro bias from rest, accelerometer
six-position fit, WMM comparison, the calibrate command and its bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ahrsref.calibration import calibrate, calibrate_mag
from ahrsref.calibration.inertial import rest_spans
from ahrsref.cli import main
from ahrsref.datasets.run import write_run
from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.errors import InputError
from ahrsref.geometry import G0_M_S2, quat_to_euler_zyx, wrap_angle_deg
from ahrsref.pipelines import calibrate_with_check
from ahrsref.smoother import SmootherParams, smooth_attitude

MG = 1e-3 * G0_M_S2


def _raw(run) -> np.ndarray:
    return run.mag[["mx", "my", "mz"]].to_numpy()


def test_full_sphere_recovers_hard_and_soft_iron():
    run = simulate("tumble", seed=4).run
    truth = run.meta["simulation"]
    cal = calibrate_mag(_raw(run))
    assert cal.coverage == "good" and cal.fit == "full"
    assert np.abs(cal.hard_iron_ut - np.asarray(truth["hard_iron_uT"])).max() < 0.5
    assert cal.residual_pct <= 1.0
    soft = np.asarray(truth["soft_iron"])
    np.testing.assert_allclose(cal.soft_iron, soft / np.linalg.det(soft) ** (1 / 3), atol=0.01)
    # the field itself: |S (raw - h)| is the simulated 50 uT up to det(S) = 1
    assert abs(cal.field_norm_ut - 50.0 * np.linalg.det(soft) ** (-1 / 3)) < 0.5


@pytest.mark.parametrize("fit", ["sphere", "diag", "full"])
def test_constrained_fits(fit: str):
    run = simulate("tumble", seed=5).run
    cal = calibrate_mag(_raw(run), fit)
    assert cal.fit == fit
    off = cal.soft_iron - np.diag(np.diag(cal.soft_iron))
    if fit == "sphere":
        np.testing.assert_allclose(cal.soft_iron, np.eye(3))
    if fit in ("sphere", "diag"):
        assert np.abs(off).max() == 0.0
    assert np.allclose(cal.soft_iron, cal.soft_iron.T) and abs(np.linalg.det(cal.soft_iron) - 1) < 1e-9
    # a symmetric soft iron of a few percent: the full fit's residual is the noise, the others' are not
    assert (cal.residual_pct < 1.0) == (fit == "full"), cal.residual_pct


def test_auto_takes_sphere_without_soft_iron():
    ident = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    run = simulate("tumble", seed=6, sensor=SensorModel(soft_iron_distortion=ident)).run
    cal = calibrate_mag(_raw(run))
    assert cal.fit == "sphere"
    assert np.abs(cal.hard_iron_ut - np.array([12.0, -7.0, 4.0])).max() < 0.5


@pytest.mark.parametrize("profile", ["static", "mission"])
def test_vehicle_like_coverage_is_poor_and_z_is_not_trusted(profile: str):
    """Yaw all round, tilt within +-10 deg: the thin direction is body z."""
    run = simulate(profile, seed=3, duration_s=600.0).run
    for fit in ("auto", "full"):
        cal = calibrate_mag(_raw(run), fit)
        assert cal.coverage == "poor" and cal.fit == "plane"
        assert cal.unobserved_axis is not None and abs(cal.unobserved_axis[2]) > 0.99
        assert cal.hard_iron_sigma_ut[2] >= 10.0  # not reported as measured
        js = cal.to_json()
        assert js["coverage"] == "poor" and "hard_iron_unobserved_axis" in js
    assert any("not used" in n for n in calibrate_mag(_raw(run), "full").notes)


def test_six_position_accelerometer_and_gyro_bias():
    sensor = SensorModel(accel_scale_error=(0.003, -0.002, 0.004))
    sim = simulate("sixpos", seed=7, sensor=sensor)
    res = calibrate(sim.run)
    acc = res.accel
    assert acc.estimable and acc.positions == 6
    true_b = np.asarray(sim.run.meta["simulation"]["accel_bias_m_s2"])
    assert np.abs(acc.bias_m_s2 - true_b).max() < 0.3 * MG, (acc.bias_m_s2 - true_b) / MG
    assert np.abs(acc.scale_error - np.asarray(sensor.accel_scale_error)).max() < 1e-3
    # gyro: within 3 sigma of the truth over the rest samples (bias + the Earth rate seen there)
    spans = rest_spans(sim.run.t_s, sim.run.imu[["gx", "gy", "gz"]].to_numpy(), sim.run.f_b_m_s2)
    idx = np.concatenate([np.arange(a, b) for a, b in spans])
    truth = (sim.gyro_bias_rad_s + sim.earth_rate_b_rad_s)[idx].mean(axis=0)
    assert res.gyro is not None
    assert (np.abs(res.gyro.bias_rad_s - truth) <= 3 * res.gyro.sigma_rad_s).all()
    assert (res.gyro.sigma_rad_s < np.radians(5.0 / 3600)).all()  # a real estimate: under 5 deg/h (bias ~100)


def test_accelerometer_not_estimable_says_why():
    res = calibrate(simulate("fms", seed=1).run)
    assert not res.accel.estimable and "six-position" in res.accel.reason
    assert res.to_json()["accel"] == {"estimable": False, "reason": res.accel.reason,
                                      "positions": res.accel.positions}


def test_wmm_comparison():
    """A sensor simulated with the model's own field and dip: both differences vanish."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=52.5, glon=13.4, alt=0.0, time=2026.95)
    sensor = SensorModel(field_ut=r.f / 1000.0, dip_deg=r.i)
    run = simulate("tumble", seed=8, sensor=sensor).run
    run.meta["location"] = {"lat_deg": 52.5, "lon_deg": 13.4, "alt_m": 0.0}
    run.meta["date"] = "2026-12-13"
    res = calibrate(run)
    assert res.wmm is not None and res.wmm["model"].startswith("WMM")
    soft = np.asarray(run.meta["simulation"]["soft_iron"])
    # the fit's field is the true one up to det(S) = 1
    assert abs(res.wmm["field_diff_uT"] - r.f / 1000.0 * (np.linalg.det(soft) ** (-1 / 3) - 1)) < 0.3
    assert abs(res.wmm["dip_diff_deg"]) < 0.5


def test_smoother_residual_beside_the_fit():
    res = calibrate_with_check(simulate("tumble", seed=9).run)
    assert np.isfinite(res.smoother_residual_ut).all()
    assert np.abs(res.smoother_residual_ut).max() < 0.5  # the fit leaves almost nothing
    assert "smoother_residual_hard_iron_uT" in res.to_json()["mag"]


def test_calibrate_command_and_smooth_applies_it(tmp_path: Path, capsys):
    """Calibrate on a tumble of the sensor, then smooth the fms run with it."""
    write_run(simulate("tumble", seed=10).run, tmp_path / "cal")
    fms = simulate("fms", seed=10).run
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
    from ahrsref.datasets.run import read_attitude

    q = read_attitude(tmp_path / "fms", "smoothed")[["qw", "qx", "qy", "qz"]].to_numpy()
    q_true = fms.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    err_deg = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q) - quat_to_euler_zyx(q_true)))
    assert np.sqrt(np.mean(err_deg[:, 0] ** 2)) < 0.5  # heading
    # and without it (states off, raw field) the heading is far off: the calibration did the work
    raw = smooth_attitude(fms, SmootherParams(mag_states="off"))
    e_raw = wrap_angle_deg(np.degrees(quat_to_euler_zyx(raw.q_nb_wxyz) - quat_to_euler_zyx(q_true)))
    assert np.sqrt(np.mean(e_raw[:, 0] ** 2)) > 5.0


def _mag_only_run(tmp_path: Path, mag: np.ndarray) -> Path:
    import pandas as pd

    run = simulate("static", seed=1, duration_s=max(2.0, mag.shape[0] / 100.0)).run
    n = min(len(run.mag), mag.shape[0])
    run.mag = pd.DataFrame({"t": run.mag["t"].to_numpy()[:n], "mx": mag[:n, 0], "my": mag[:n, 1],
                            "mz": mag[:n, 2]})
    return write_run(run, tmp_path / "run")


@pytest.mark.parametrize(("case", "match"), [
    ("few", "30 samples, a calibration needs at least 50"),
    ("one_direction", "the field points the same way in every sample"),
])
def test_degenerate_input_exit_2(tmp_path: Path, capsys, case: str, match: str):
    rng = np.random.default_rng(0)
    if case == "few":
        mag = rng.normal(size=(30, 3)) * 20 + 30
    else:
        mag = np.array([20.0, 5.0, 40.0]) + rng.normal(scale=0.2, size=(3000, 3))
    run_dir = _mag_only_run(tmp_path, mag)
    assert main(["--quiet", "calibrate", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and match in err, err
    assert not (run_dir / "calibration.json").exists() and not (run_dir / "calibration_plots").exists()


def test_nan_field_samples(tmp_path: Path, capsys):
    """A few NaN rows: dropped with a warning, and the fit still works; many: exit 2."""
    run = simulate("tumble", seed=11).run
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
def test_output_paths_that_would_destroy_data_are_refused(tmp_path: Path, capsys, args: list[str], match: str):
    run_dir = write_run(simulate("tumble", seed=2).run, tmp_path / "run")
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


def test_spikes_are_dropped_and_diverged_fits_never_reported():
    run = simulate("tumble", seed=3).run
    raw = _raw(run).copy()
    raw[[100, 5000, 9000], 0] = 1e4  # three wild samples
    with pytest.warns(Warning, match="3 spike samples dropped"):
        cal = calibrate_mag(raw)
    assert cal.fit == "full" and np.abs(cal.hard_iron_ut - np.array([12.0, -7.0, 4.0])).max() < 0.5
    # a noisy 30 deg arc must not pass as coverage of the sphere, nor give a wild hard iron
    rng = np.random.default_rng(0)
    yaw = np.radians(np.linspace(0.0, 30.0, 6000))
    arc = np.column_stack([25 * np.cos(yaw), 25 * np.sin(yaw), np.full(yaw.size, 43.3)]) + np.array([12.0, -7.0, 4.0])
    arc += rng.normal(scale=1.0, size=arc.shape)
    c = calibrate_mag(arc)
    assert c.coverage == "poor" and np.isfinite(c.hard_iron_ut).all() and np.linalg.norm(c.hard_iron_ut) < 100


def test_plane_soft_iron_keeps_the_horizontal_field_size():
    """Level yaw-only turns: the plane fit's soft iron has det 1 (its scale is not seen)."""
    run = simulate("static", seed=3, duration_s=600.0).run
    cal = calibrate_mag(_raw(run))
    assert cal.fit == "plane" and abs(np.linalg.det(cal.soft_iron) - 1.0) < 1e-6


def test_json_has_no_nan(tmp_path: Path):
    """A run without rest: no dip (null in the JSON, which has no NaN), no gyro bias key."""
    sim = simulate("tumble", seed=5).run
    cut = (sim.imu["t"] > 11.0) & (sim.imu["t"] < 109.0)
    sim.imu = sim.imu[cut].reset_index(drop=True)
    sim.mag = sim.mag[(sim.mag["t"] > 11.0) & (sim.mag["t"] < 109.0)].reset_index(drop=True)
    sim.attitude = {}
    sim.aiding = {}
    run_dir = write_run(sim, tmp_path / "run")
    assert main(["--quiet", "calibrate", str(run_dir)]) == 0
    text = (run_dir / "calibration.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    cal = json.loads(text)
    assert cal["mag"]["dip_deg"] is None and "gyro_bias_rad_s" not in cal and cal["gyro"]["estimable"] is False
