"""Attitude-model smoother on simulated runs: accuracy, honest sigma, bias, determinism, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import Run, read_run, write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.errors import AhrsrefWarning
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.smoother import SmootherParams, smooth_attitude


def true_calibration(run: Run) -> dict:
    sim = run.meta["simulation"]
    return {"mag": {"hard_iron_uT": sim["hard_iron_uT"], "soft_iron": sim["soft_iron"]}}


def errors_deg(q_est: np.ndarray, run: Run) -> np.ndarray:
    """(N, 3) roll, pitch, yaw error [deg] (Euler differences, wrapped)."""
    q_true = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    d = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q_est) - quat_to_euler_zyx(q_true)))
    return d[:, ::-1]


@pytest.mark.parametrize(("profile", "condition"), [("fms", "I"), ("fms", "II"), ("static", "I"),
                                                    ("kinematic", "I")])
def test_accuracy_and_coverage(profile: str, condition: str):
    run = simulate(profile, seed=21, condition=condition).run
    res = smooth_attitude(run, calibration=true_calibration(run))
    err = errors_deg(res.q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] <= 0.1 and rms[1] <= 0.1, rms
    assert rms[2] <= 0.5, rms
    coverage = np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
    assert (coverage >= 0.95).all(), coverage
    assert np.allclose(np.linalg.norm(res.q_nb_wxyz, axis=1), 1.0)


def test_static_recovers_gyro_bias_within_3_sigma():
    sim = simulate("static", seed=8)
    res = smooth_attitude(sim.run, calibration=true_calibration(sim.run))
    # the gyro-only model cannot tell the Earth rate from bias: compare with their sum
    truth = sim.gyro_bias_rad_s + sim.earth_rate_b_rad_s
    mid = slice(3000, 27000)
    z = np.abs(res.gyro_bias_rad_s[mid] - truth[mid]) / res.gyro_bias_sigma_rad_s[mid]
    assert np.mean(z <= 3.0) > 0.95, np.mean(z <= 3.0)
    err_deg_h = np.degrees(np.abs(res.gyro_bias_rad_s[mid] - truth[mid]).mean(axis=0)) * 3600
    assert (err_deg_h < 20.0).all(), err_deg_h  # truth is about 100 deg/h per axis


def test_magnetometer_errors_stay_out_of_tilt():
    """Uncalibrated hard iron ruins heading but not roll and pitch (heading-only factor)."""
    run = simulate("fms", seed=5).run
    err = errors_deg(smooth_attitude(run, SmootherParams(mag_states="off")).q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[2] > 3.0  # the hard iron is really there
    assert rms[0] < 0.15 and rms[1] < 0.15, rms


def test_same_input_same_output():
    run = simulate("fms", seed=2, duration_s=30).run
    a = smooth_attitude(run, SmootherParams()).table()
    b = smooth_attitude(run, SmootherParams()).table()
    assert a.equals(b)


def test_cli_smooth_writes_smoothed_and_uses_run_calibration(tmp_path: Path):
    run = simulate("fms", seed=4, duration_s=60).run
    d = write_run(run, tmp_path / "run")
    (d / "calibration.json").write_text(json.dumps(true_calibration(run)))
    assert main(["smooth", str(d), "-q"]) == 0
    back = read_run(d)
    sm = back.attitude["smoothed"]
    assert {"sigma_roll", "sigma_pitch", "sigma_yaw", "bias_gx"} <= set(sm.columns)
    err = errors_deg(sm[["qw", "qx", "qy", "qz"]].to_numpy(), back)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.5


@pytest.mark.parametrize(
    ("setup", "match"),
    [
        (lambda d: (d / "mag.parquet").unlink(), "no magnetometer"),
        (lambda d: (d / "calibration.json").write_text('{"mag": {"hard_iron_uT": [1, 2]}}'),
         r"mag.hard_iron_uT must be finite numbers of shape \(3,\)"),
        (lambda d: (d / "calibration.json").write_text("{oops"), "calibration.json: not valid JSON"),
        (lambda d: (d / "p.toml").write_text("keyframe_rate = 5\n"), "unknown smoother parameter 'keyframe_rate'"),
    ],
)
def test_smooth_bad_input_exit_2(tmp_path: Path, setup, match: str, capsys):
    d = write_run(simulate("fms", seed=1, duration_s=10).run, tmp_path / "run")
    setup(d)
    args = ["smooth", str(d)] + (["--params", str(d / "p.toml")] if (d / "p.toml").exists() else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    import re

    assert len(err) == 1 and re.search(match, err[0]), err
    assert not (d / "attitude" / "smoothed.parquet").exists()


def test_flipped_accelerometer_is_refused(tmp_path: Path, capsys):
    run = simulate("fms", seed=3, duration_s=20).run
    run.imu[["ax", "ay", "az"]] *= -1.0
    d = write_run(run, tmp_path / "run")
    assert main(["smooth", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "accelerometer looks sign-flipped" in err[0] and "dip_deg says +60" in err[0]


def test_gyro_timing_convention():
    """A gyro stamped at the end of its interval, declared so, smooths like the original."""
    run = simulate("kinematic", seed=6, duration_s=120).run
    cal = true_calibration(run)
    base = errors_deg(smooth_attitude(run, calibration=cal).q_nb_wxyz, run)
    late = simulate("kinematic", seed=6, duration_s=120).run
    late.imu[["gx", "gy", "gz"]] = np.vstack([late.imu[["gx", "gy", "gz"]].to_numpy()[:1],
                                             late.imu[["gx", "gy", "gz"]].to_numpy()[:-1]])
    late.meta["gyro_sample_covers"] = "previous_interval"
    declared = errors_deg(smooth_attitude(late, calibration=cal).q_nb_wxyz, run)
    late.meta["gyro_sample_covers"] = "next_interval"
    wrong = errors_deg(smooth_attitude(late, calibration=cal).q_nb_wxyz, run)
    worst = lambda e: float(np.abs(e).max())  # noqa: E731
    assert abs(worst(declared) - worst(base)) < 0.01
    # one sample (10 ms) of lag in a 28 deg/s U-turn is about 0.28 deg
    assert worst(wrong) > worst(declared) + 0.1, (worst(wrong), worst(declared))


def test_split_at_gap_matches_whole_run_away_from_it():
    run = simulate("fms", seed=12, duration_s=150).run
    cal = true_calibration(run)
    whole = smooth_attitude(run, calibration=cal)
    t = run.t_s
    keep = ~((t > 74.0) & (t < 76.0))
    gapped = Run(imu=run.imu[keep].reset_index(drop=True), meta=run.meta, mag=run.mag[keep].reset_index(drop=True),
                 aiding=run.aiding)
    with pytest.warns(AhrsrefWarning, match=r"1 gap\(s\) longer than 1 s \(74.00-76.00 s\); smoothed as separate"):
        split = smooth_attitude(gapped, calibration=cal)
    from ahrsref.geometry import quat_angle, quat_conjugate, quat_multiply

    diff = np.degrees(quat_angle(quat_multiply(split.q_nb_wxyz, quat_conjugate(whole.q_nb_wxyz[keep]))))
    far = np.abs(t[keep] - 75.0) > 20.0
    assert diff[far].max() < 0.05, diff[far].max()


def test_windowed_solve_matches_whole():
    run = simulate("fms", seed=13, duration_s=180).run
    cal = true_calibration(run)
    whole = smooth_attitude(run, calibration=cal)
    windowed = smooth_attitude(run, SmootherParams(window_s=70.0, window_overlap_s=20.0), calibration=cal)
    from ahrsref.geometry import quat_angle, quat_conjugate, quat_multiply

    diff = np.degrees(quat_angle(quat_multiply(windowed.q_nb_wxyz, quat_conjugate(whole.q_nb_wxyz))))
    assert diff.max() < 0.05, diff.max()
    err = errors_deg(windowed.q_nb_wxyz, run)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.5


def test_gyro_scale_and_misalignment_rounds():
    """Rounds of the gyro-matrix fit recover the x/y scale and misalignment a
    simulated gyro has (the z scale only in part: see the README)."""
    from ahrsref.datasets.simulate import SensorModel

    e_true = np.array([[0.01, 0.005, 0.0], [-0.004, -0.01, 0.003], [0.002, 0.0, 0.02]])
    sim = simulate("static", seed=4, sensor=SensorModel(gyro_scale_misalignment=tuple(map(tuple, e_true))))
    cal = true_calibration(sim.run)
    off = smooth_attitude(sim.run, calibration=cal)
    fit = smooth_attitude(sim.run, SmootherParams(gyro_scale_rounds=3), calibration=cal)
    resid = fit.gyro_matrix @ (np.eye(3) + e_true) - np.eye(3)
    xy = resid[:2, :2]
    assert np.abs(xy).max() < 0.003, resid  # was up to 0.01
    assert np.abs(resid).max() < 0.019  # z scale: 2 % before
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(errors_deg(fit.q_nb_wxyz, sim.run)[:, 2]) < rms(errors_deg(off.q_nb_wxyz, sim.run)[:, 2])


def test_nav_model_on_a_simulated_run():
    """The navigation model meets the attitude targets too (rate table: no speed stream)."""
    from ahrsref.smoother import smooth_nav

    run = simulate("static", seed=22).run
    run.aiding = {}  # a rate table: no vehicle speed
    res = smooth_nav(run, calibration=true_calibration(run))
    assert res.model == "nav"
    err = errors_deg(res.q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] <= 0.1 and rms[1] <= 0.1 and rms[2] <= 0.5, rms
    coverage = np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
    assert (coverage >= 0.95).all(), coverage


def test_model_choice():
    from ahrsref.smoother import choose_model

    fms = simulate("fms", seed=1, duration_s=5).run
    assert choose_model(fms, "auto") == "attitude"  # aiding/speed: a vehicle
    fms.aiding = {}
    fms.meta = {k: v for k, v in fms.meta.items() if k != "nominal_speed_m_s"}
    assert choose_model(fms, "auto") == "nav"
    assert choose_model(fms, "attitude") == "attitude"


def test_short_last_interval_joins_the_previous():
    """A last keyframe interval of a few samples is merged (no stiff tiny factor)."""
    run = simulate("fms", seed=2, duration_s=30.03).run  # 3004 samples: 4 after the last 10 Hz keyframe
    res = smooth_attitude(run)
    gaps = np.diff(res.keyframe_t_s)
    assert gaps.min() > 0.05 and abs(res.keyframe_t_s[-1] - run.t_s[-1]) < 1e-9


@pytest.mark.parametrize(("trial", "limit_deg"), [("14_undisturbed_slow_translation_with_breaks_B", 0.5),
                                                  ("21_undisturbed_fast_combined", 3.5)])
def test_broad_trial_accuracy(broad_dir: Path, trial: str, limit_deg: float):
    """Real data: BROAD total RMSE (its own metric) under what offlineVQF reaches (0.36 and 5.24 deg)."""
    from ahrsref.datasets.broad import import_broad
    from ahrsref.geometry import quat_conjugate, quat_multiply
    from ahrsref.smoother import smooth

    src = broad_dir / f"{trial}.hdf5"
    if not src.is_file():
        pytest.skip(f"{src} absent")
    run = import_broad(src)
    res = smooth(run)  # auto: nav (no speed stream)
    assert res.model == "nav"
    q_ref = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
    ok = run.scored["scored"].to_numpy() & np.isfinite(q_ref).all(axis=1)
    e = quat_multiply(res.q_nb_wxyz[ok], quat_conjugate(q_ref[ok]))
    total = np.degrees(2 * np.arccos(np.clip(np.abs(e[:, 0]), 0, 1)))
    assert np.sqrt(np.mean(total**2)) < limit_deg


def test_params_file(tmp_path: Path):
    from ahrsref.errors import InputError
    from ahrsref.smoother import load_params

    (tmp_path / "p.toml").write_text("gyro_scale_error = 0.0\nhard_iron_rounds = 1\nkeyframe_rate_hz = 20\n"
                                     "use_speed = false\n")
    p = load_params(tmp_path / "p.toml")
    assert p.gyro_scale_error == 0.0 and p.hard_iron_rounds == 1 and p.keyframe_rate_hz == 20 and not p.use_speed
    for bad, match in (("keyframe_rate_hz = 0", "keyframe_rate_hz = 0, expected a positive number"),
                       ("hard_iron_rounds = -1", "expected a number >= 0"),
                       ("use_speed = 1", "expected true or false"),
                       ("gyro_noise_rad_s_rthz = 'x'", "expected a number")):
        (tmp_path / "b.toml").write_text(bad + "\n")
        with pytest.raises(InputError, match=match):
            load_params(tmp_path / "b.toml")


def test_windowing_edge_cases_solve():
    cal = None
    for duration, params in ((110.0, SmootherParams(window_s=70.0, window_overlap_s=20.0)),
                             (30.0, SmootherParams(window_s=10.0, window_overlap_s=0.001)),
                             (63.96, SmootherParams()), (7.99, SmootherParams())):
        run = simulate("fms", seed=5, duration_s=duration).run
        res = smooth_attitude(run, params, cal)
        assert res.q_nb_wxyz.shape == (len(run.imu), 4) and np.isfinite(res.q_nb_wxyz).all(), duration


def test_magnetometer_coverage(tmp_path: Path, capsys):
    run = simulate("fms", seed=8, duration_s=40).run
    short = Run(imu=run.imu, meta=run.meta, mag=run.mag[run.mag.t <= 20.0].reset_index(drop=True),
                aiding=run.aiding)
    with pytest.warns(AhrsrefWarning, match=r"magnetometer covers 5\d % of 0.00-40.00 s; no heading factor"):
        res = smooth_attitude(short, calibration=true_calibration(run))
    assert np.isfinite(res.q_nb_wxyz).all()
    # a part (after a gap) with no field at all: one clear line, exit 2
    keep = ~((run.t_s > 24.0) & (run.t_s < 26.0))
    gapped = Run(imu=run.imu[keep].reset_index(drop=True), meta=run.meta,
                 mag=run.mag[run.mag.t <= 22.0].reset_index(drop=True), aiding=run.aiding)
    d = write_run(gapped, tmp_path / "run")
    assert main(["smooth", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "the magnetometer has no sample in 26.00-40.00 s" in err[-1]


def test_calibration_key_misspelled(tmp_path: Path, capsys):
    d = write_run(simulate("fms", seed=1, duration_s=10).run, tmp_path / "run")
    (d / "calibration.json").write_text('{"mag": {"hard_iron_ut": [1, 2, 3]}, "notes": "extra keys are fine"}')
    assert main(["smooth", str(d)]) == 2
    assert "key mag.'hard_iron_ut' looks like mag.'hard_iron_uT'" in capsys.readouterr().err


def test_gyro_noise_from_the_starting_rest():
    """The white noise measured over the first rest; it raises the density only when larger."""
    from ahrsref.datasets.simulate import SensorModel

    quiet = simulate("static", seed=3, duration_s=120).run
    res = smooth_attitude(quiet)
    assert abs(res.gyro_noise_measured_rad_s_rthz / 1.7e-4 - 1.0) < 0.1  # the simulated density
    assert res.gyro_noise_rad_s_rthz == SmootherParams().gyro_noise_rad_s_rthz  # below the floor: unchanged
    noisy = simulate("static", seed=3, duration_s=25, sensor=SensorModel(gyro_noise_rad_s_rthz=5e-3)).run  # all rest
    res = smooth_attitude(noisy, SmootherParams(rest_gyro_std_rad_s=0.2))  # a rest test that fits this sensor
    assert abs(res.gyro_noise_measured_rad_s_rthz / 5e-3 - 1.0) < 0.1
    assert res.gyro_noise_rad_s_rthz == res.gyro_noise_measured_rad_s_rthz


@pytest.mark.parametrize(("profile", "axes"), [("fms", 2), ("static", 3)])
def test_hard_iron_and_dip_estimated_in_the_graph(profile: str, axes: int):
    """Uncalibrated hard iron: the graph's own states recover it and the heading.

    Only the soft iron is applied, so the residual the graph sees is S @ h.
    fms turns in yaw only (the z hard iron is not observable: only x, y are
    checked); the static profile also tilts, which makes z and the dip observable.
    """
    run = simulate(profile, seed=21).run
    sim = run.meta["simulation"]
    soft = np.asarray(sim["soft_iron"])
    res = smooth_attitude(run, calibration={"mag": {"soft_iron": sim["soft_iron"]}})
    expected = soft @ np.asarray(sim["hard_iron_uT"])
    tol = np.maximum(3 * res.hard_iron_sigma_ut, 0.5)[:axes]
    assert (np.abs(res.hard_iron_ut - expected)[:axes] <= tol).all(), (res.hard_iron_ut, expected, tol)
    assert (res.hard_iron_sigma_ut[:2] < 2.0).all(), res.hard_iron_sigma_ut  # z: about 3 uT with tilt
    err = errors_deg(res.q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[2] <= 0.5 and rms[0] <= 0.1 and rms[1] <= 0.1, rms
    coverage = np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
    assert (coverage >= 0.95).all(), coverage
    if axes == 3:
        f = res.field_n_ut
        dip = np.degrees(np.arctan2(f[2], np.hypot(f[0], f[1])))
        assert abs(dip - run.meta["magnetic"]["dip_deg"]) < 1.0, dip
        assert abs(np.linalg.norm(f) - run.meta["magnetic"]["field_uT"]) < 1.0, f


def test_mag_states_rule():
    """auto: states for an uncalibrated field only (BROAD measured worse with them)."""
    run = simulate("fms", seed=3, duration_s=30).run
    cal = true_calibration(run)
    assert np.isfinite(smooth_attitude(run).hard_iron_ut).all()
    assert np.isnan(smooth_attitude(run, calibration=cal).hard_iron_ut).all()
    assert np.isfinite(smooth_attitude(run, SmootherParams(mag_states="on"), calibration=cal).hard_iron_ut).all()
    poor = {"mag": dict(cal["mag"], coverage="poor")}  # calibrate's plane fallback: the hard iron stays open
    assert np.isfinite(smooth_attitude(run, calibration=poor).hard_iron_ut).all()
    run.meta["magnetometer_calibrated"] = True
    assert np.isnan(smooth_attitude(run).hard_iron_ut).all()


def test_nav_model_with_vehicle_aiding():
    """Body-frame velocity and depth in the navigation model: a vehicle's turns
    and speed changes are explained by motion, and the targets hold."""
    from ahrsref.smoother import smooth_nav

    run = simulate("mission", seed=21, duration_s=300).run
    assert {"speed", "depth"} <= set(run.aiding)
    res = smooth_nav(run, calibration=true_calibration(run))
    err = errors_deg(res.q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] <= 0.1 and rms[1] <= 0.1 and rms[2] <= 0.5, rms
    coverage = np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
    assert (coverage >= 0.95).all(), coverage


def test_mag_states_param_and_meta_checked(tmp_path: Path):
    from ahrsref.datasets.validate import validate_meta
    from ahrsref.errors import InputError
    from ahrsref.smoother import load_params

    (tmp_path / "p.toml").write_text('mag_states = "maybe"\n')
    with pytest.raises(InputError, match="mag_states = 'maybe', expected one of auto, on, off"):
        load_params(tmp_path / "p.toml")
    (tmp_path / "p.toml").write_text('mag_states = "off"\n')
    assert load_params(tmp_path / "p.toml").mag_states == "off"
    from ahrsref.calibration.model import load_calibration

    (tmp_path / "c.json").write_text('{"mag": {"hard_iron_uT": [0, 0, 0], "coverage": "fair"}}')
    with pytest.raises(InputError, match=r"mag\.coverage 'fair', expected"):
        load_calibration(tmp_path / "c.json")
    with pytest.raises(InputError, match="magnetometer_calibrated 'yes', expected true or false"):
        validate_meta({"schema": 1, "magnetometer_calibrated": "yes"}, "meta.json")
