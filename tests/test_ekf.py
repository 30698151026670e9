"""The replayed EKF: the seed spec on simulated runs, G-slave in turns, the
replay command and its parameter checks."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import read_attitude, write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.eval.align import body_rates
from ahrsref.filters.ekf import EkfParams, replay
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg


def _cal(run) -> dict:
    s = run.meta["simulation"]
    return {"mag": {"hard_iron_uT": s["hard_iron_uT"], "soft_iron": s["soft_iron"]}}


def _err(run, q: np.ndarray) -> np.ndarray:
    qt = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    return wrap_angle_deg(np.degrees(quat_to_euler_zyx(q) - quat_to_euler_zyx(qt)))[:, ::-1]


@pytest.mark.parametrize(("profile", "condition"), [("static", "I"), ("kinematic", "I"), ("fms", "I"), ("fms", "II")])
def test_ekf_meets_the_seed_spec(profile: str, condition: str):
    run = simulate(profile, seed=5, condition=condition).run
    e = _err(run, replay(run, calibration=_cal(run)).q_nb_wxyz)[run.t_s > 30.0]
    mx = np.abs(e).max(axis=0)
    assert mx[0] < 1.0 and mx[1] < 1.0 and mx[2] < 3.0, mx


def test_static_bias_converges():
    sim = simulate("static", seed=6)
    res = replay(sim.run, calibration=_cal(sim.run))
    truth = sim.gyro_bias_rad_s + sim.earth_rate_b_rad_s
    err_deg_h = np.degrees(np.abs(res.gyro_bias_rad_s[-1000:] - truth[-1000:]).mean(axis=0)) * 3600
    assert (err_deg_h < 30.0).all(), err_deg_h  # from a 100 deg/h turn-on bias per axis


def test_gslave_keeps_tilt_in_turns_without_a_speed():
    run = simulate("fms", seed=21).run
    qt = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    turn = np.abs(np.degrees(body_rates(run.t_s, qt)[:, 2])) > 1.0
    roll = {}
    for gs in (False, True):
        p = dataclasses.replace(EkfParams(), gslave=gs, use_speed=False)
        roll[gs] = float(np.sqrt(np.mean(_err(run, replay(run, p, _cal(run)).q_nb_wxyz)[turn, 0] ** 2)))
    assert roll[False] > 0.5 and roll[True] < 0.25, roll  # the centripetal term tilts it, G-slave holds


def test_replay_command(tmp_path: Path, capsys):
    run = simulate("fms", seed=2, duration_s=40.0).run
    run_dir = write_run(run, tmp_path / "r")
    assert main(["--quiet", "replay", str(run_dir), "--name", "mine"]) == 0
    t = read_attitude(run_dir, "mine")
    assert {"sigma_roll", "sigma_pitch", "sigma_yaw"} <= set(t.columns) and len(t) == len(run.imu)
    for bad, match in (("nope = 1\n", "unknown EKF parameter 'nope'"),
                       ("sigma_mag_rad = -1.0\n", "expected a positive number"),
                       ("gslave = 1\n", "expected true or false"),
                       ("mag_update_every = 2.5\n", "expected a whole number")):
        (tmp_path / "p.toml").write_text(bad)
        capsys.readouterr()
        assert main(["--quiet", "replay", str(run_dir), "--params", str(tmp_path / "p.toml"), "--name", "x"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and match in err, err
        assert not (run_dir / "attitude" / "x.parquet").exists()


def test_replay_refuses_the_run_s_own_tables_and_unphysical_sigmas(tmp_path: Path, capsys):
    run_dir = write_run(simulate("fms", seed=3, duration_s=20.0).run, tmp_path / "r")
    before = (run_dir / "attitude" / "truth.parquet").read_bytes()
    assert main(["--quiet", "replay", str(run_dir), "--name", "truth"]) == 2
    assert "the run's own truth table" in capsys.readouterr().err
    assert (run_dir / "attitude" / "truth.parquet").read_bytes() == before
    (tmp_path / "p.toml").write_text("sigma_accel_rad = 1e-12\n")
    assert main(["--quiet", "replay", str(run_dir), "--params", str(tmp_path / "p.toml")]) == 2
    assert "expected a value in [0.003, 10]" in capsys.readouterr().err
    assert main(["--quiet", "replay", str(run_dir), "--params", str(tmp_path)]) == 2  # a folder
    assert "cannot read the EKF parameters file" in capsys.readouterr().err


def test_late_magnetometer_heading_recovers():
    """A field that starts at 100 s: the filter starts level with an open heading and
    locks on when the field comes (it used to start from a field extrapolated back)."""
    run = simulate("fms", seed=1).run
    run.mag = run.mag[run.mag["t"] >= 100.0].reset_index(drop=True)
    with pytest.warns(Warning, match="covers"):
        res = replay(run, calibration=_cal(run))
    e = _err(run, res.q_nb_wxyz)
    late = run.t_s > 120.0
    assert np.sqrt(np.mean(e[late, 2] ** 2)) < 1.0
