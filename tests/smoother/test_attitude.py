"""Attitude-model smoother on simulated runs: accuracy, honest sigma, bias, determinism,
the gyro timing convention, the graph's own magnetometer states, partial field coverage."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning
from ahrsref.smoother import SmootherParams, smooth_attitude


@pytest.mark.parametrize(("profile", "condition"), [("fms", "I"), ("fms", "II"), ("static", "I"),
                                                    ("kinematic", "I")])
def test_accuracy_and_coverage(sim, true_calibration, errors_deg, profile: str, condition: str):
    run = sim(profile, 21, condition=condition).run
    res = smooth_attitude(run, calibration=true_calibration(run))
    err = errors_deg(res.q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[0] <= 0.1 and rms[1] <= 0.1, rms
    assert rms[2] <= 0.5, rms
    coverage = np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
    assert (coverage >= 0.95).all(), coverage
    assert np.allclose(np.linalg.norm(res.q_nb_wxyz, axis=1), 1.0)


def test_static_recovers_gyro_bias_within_3_sigma(sim, true_calibration):
    s = sim("static", 8)
    res = smooth_attitude(s.run, calibration=true_calibration(s.run))
    # the gyro-only model cannot tell the Earth rate from bias: compare with their sum
    truth = s.gyro_bias_rad_s + s.earth_rate_b_rad_s
    mid = slice(3000, 27000)
    z = np.abs(res.gyro_bias_rad_s[mid] - truth[mid]) / res.gyro_bias_sigma_rad_s[mid]
    assert np.mean(z <= 3.0) > 0.95, np.mean(z <= 3.0)
    err_deg_h = np.degrees(np.abs(res.gyro_bias_rad_s[mid] - truth[mid]).mean(axis=0)) * 3600
    assert (err_deg_h < 20.0).all(), err_deg_h  # truth is about 100 deg/h per axis


def test_magnetometer_errors_stay_out_of_tilt(sim, errors_deg):
    """Uncalibrated hard iron ruins heading but not roll and pitch (heading-only factor)."""
    run = sim("fms", 5).run
    err = errors_deg(smooth_attitude(run, SmootherParams(mag_states="off")).q_nb_wxyz, run)
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert rms[2] > 3.0  # the hard iron is really there
    assert rms[0] < 0.15 and rms[1] < 0.15, rms


def test_same_input_same_output(sim):
    run = sim("fms", 2, 30).run
    a = smooth_attitude(run, SmootherParams()).table()
    b = smooth_attitude(run, SmootherParams()).table()
    assert a.equals(b)


def test_gyro_timing_convention(sim, true_calibration, errors_deg):
    """A gyro stamped at the end of its interval, declared so, smooths like the original;
    declared wrongly, the attitude lags the turns by about one sample's rotation."""
    s = sim("kinematic", 6, 120)
    run = s.run
    cal = true_calibration(run)
    base = errors_deg(smooth_attitude(run, calibration=cal).q_nb_wxyz, run)
    late = copy.deepcopy(run)
    late.imu[["gx", "gy", "gz"]] = np.vstack([late.imu[["gx", "gy", "gz"]].to_numpy()[:1],
                                             late.imu[["gx", "gy", "gz"]].to_numpy()[:-1]])
    late.meta["gyro_sample_covers"] = "previous_interval"
    declared = errors_deg(smooth_attitude(late, calibration=cal).q_nb_wxyz, run)
    late.meta["gyro_sample_covers"] = "next_interval"
    wrong = errors_deg(smooth_attitude(late, calibration=cal).q_nb_wxyz, run)
    worst = lambda e: float(np.abs(e).max())  # noqa: E731
    assert abs(worst(declared) - worst(base)) < 0.01
    # one sample (10 ms) of lag in a 20-28 deg/s U-turn is 0.2-0.28 deg of yaw, of which the
    # heading factors pull part back: the mean yaw error against the turn's direction
    yaw_rate = s.omega_b_rad_s[:, 2]
    turn = np.abs(yaw_rate) > np.radians(20.0)
    assert turn.sum() > 300  # the profile's U-turns

    def lag(e: np.ndarray) -> float:
        return float(np.mean(-e[turn, 2] * np.sign(yaw_rate[turn])))

    assert lag(wrong) > lag(declared) + 0.1, (lag(wrong), lag(declared))


@pytest.mark.parametrize(("profile", "axes"), [("fms", 2), ("static", 3)])
def test_hard_iron_and_dip_estimated_in_the_graph(sim, errors_deg, profile: str, axes: int):
    """Uncalibrated hard iron: the graph's own states recover it and the heading.

    Only the soft iron is applied, so the residual the graph sees is S @ h.
    fms turns in yaw only (the z hard iron is not observable: only x, y are
    checked); the static profile also tilts, which makes z and the dip observable.
    """
    run = sim(profile, 21).run
    truth = run.meta["simulation"]
    soft = np.asarray(truth["soft_iron"])
    res = smooth_attitude(run, calibration={"mag": {"soft_iron": truth["soft_iron"]}})
    expected = soft @ np.asarray(truth["hard_iron_uT"])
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


def test_magnetometer_coverage(sim, true_calibration):
    """A field over half the run: a warning and no heading factor, still a finite attitude
    (a part with no field at all is refused: tests/cli/test_smooth.py)."""
    run = sim("fms", 8, 40).run
    short = Run(imu=run.imu, meta=run.meta, mag=run.mag[run.mag.t <= 20.0].reset_index(drop=True),
                aiding=run.aiding)
    with pytest.warns(AhrsrefWarning, match=r"magnetometer covers 5\d % of 0.00-40.00 s; no heading factor"):
        res = smooth_attitude(short, calibration=true_calibration(run))
    assert np.isfinite(res.q_nb_wxyz).all()
