"""CSV / Parquet import through a column map: odd units and frames import to the SI/NED original."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import read_run
from ahrsref.geometry import (
    attitude_frd_to_flu,
    attitude_ned_to_enu,
    frd_to_flu,
    quat_to_euler_zyx,
)

MAP = """
[time]
column = "time_ms"
unit = "ms"

[frames]
nav = "ENU"
body = "FLU"

[imu]
gyro = ["wx", "wy", "wz"]
gyro_unit = "deg/s"
accel = ["fx", "fy", "fz"]
accel_unit = "g"

[mag]
columns = ["bx", "by", "bz"]
unit = "mG"

[attitude.truth]
quaternion = ["q_x", "q_y", "q_z", "q_w"]
order = "xyzw"

[attitude.ekf]
euler = ["yaw_deg", "pitch_deg", "roll_deg"]
euler_unit = "deg"

[aiding.speed]
column = "speed_kn"
scale = 0.5144444444444445

[meta]
name = "odd units"
"""


@pytest.fixture(scope="module")
def original(sim):
    """Read only (the session's cached simulation)."""
    return sim("kinematic", 11, 30.0, ekf=True).run


def odd_table(run) -> pd.DataFrame:
    t = run.t_s
    gyro = frd_to_flu(np.degrees(run.omega_b_rad_s))
    acc = frd_to_flu(run.f_b_m_s2 / 9.80665)
    mag = frd_to_flu(run.mag[["mx", "my", "mz"]].to_numpy() * 10.0)
    q_truth = attitude_ned_to_enu(attitude_frd_to_flu(run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()))
    q_ekf = attitude_ned_to_enu(attitude_frd_to_flu(run.attitude["ekf"][["qw", "qx", "qy", "qz"]].to_numpy()))
    ypr = np.degrees(quat_to_euler_zyx(q_ekf))
    speed = np.full(len(t), np.nan)
    sp = run.aiding["speed"]
    speed[np.searchsorted(t, sp.t.to_numpy())] = sp.speed_m_s.to_numpy() / 0.5144444444444445
    return pd.DataFrame({
        "time_ms": t * 1000.0, "wx": gyro[:, 0], "wy": gyro[:, 1], "wz": gyro[:, 2],
        "fx": acc[:, 0], "fy": acc[:, 1], "fz": acc[:, 2], "bx": mag[:, 0], "by": mag[:, 1], "bz": mag[:, 2],
        "q_x": q_truth[:, 1], "q_y": q_truth[:, 2], "q_z": q_truth[:, 3], "q_w": q_truth[:, 0],
        "yaw_deg": ypr[:, 0], "pitch_deg": ypr[:, 1], "roll_deg": ypr[:, 2], "speed_kn": speed,
    })


def same_rotation(a: pd.DataFrame, b: pd.DataFrame, tol: float) -> None:
    qa = a[["qw", "qx", "qy", "qz"]].to_numpy()
    qb = b[["qw", "qx", "qy", "qz"]].to_numpy()
    dot = np.abs(np.sum(qa * qb, axis=1))
    assert np.max(1.0 - dot) < tol


def check_same(imported, run) -> None:
    np.testing.assert_allclose(imported.t_s, run.t_s, atol=1e-9, rtol=0)
    np.testing.assert_allclose(imported.omega_b_rad_s, run.omega_b_rad_s, atol=1e-9, rtol=0)
    np.testing.assert_allclose(imported.f_b_m_s2, run.f_b_m_s2, atol=1e-9, rtol=0)
    np.testing.assert_allclose(imported.mag.to_numpy(), run.mag.to_numpy(), atol=1e-9, rtol=0)
    same_rotation(imported.attitude["truth"], run.attitude["truth"], 1e-12)
    same_rotation(imported.attitude["ekf"], run.attitude["ekf"], 1e-12)
    np.testing.assert_allclose(imported.aiding["speed"].to_numpy(), run.aiding["speed"].to_numpy(), atol=1e-9)
    assert imported.meta["body_frame"] == "FRD" and imported.meta["name"] == "odd units"


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_odd_units_import_to_original(tmp_path: Path, original, fmt: str):
    df = odd_table(original)
    src = tmp_path / f"log.{fmt}"
    if fmt == "csv":
        df.to_csv(src, index=False, float_format="%.17g")
    else:
        df.to_parquet(src, index=False)
    (tmp_path / "map.toml").write_text(MAP)
    assert main(["import", fmt, str(src), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "r")]) == 0
    check_same(read_run(tmp_path / "r"), original)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda m: m.replace('"wy"', '"nope"'), r"log.csv: no column 'nope' \(named in .*map.toml \[imu\] gyro"),
        (lambda m: m.replace('gyro_unit = "deg/s"', 'gyro_unit = "rpm"'),
         r"\[imu\] gyro_unit = 'rpm', expected one of rad/s, deg/s"),
        (lambda m: m.replace('unit = "mG"', 'unit = "uT"'), r"magnetometer .* looks like mG"),
        (lambda m: m.replace('accel_unit = "g"', 'accel_unit = "m/s^2"'), r"look like g"),
        (lambda m: m.replace("[time]", "[tiem]"), r"map.toml: no \[time\] table"),
        (lambda m: m + "\n[[broken", r"map.toml: not valid TOML"),
    ],
)
def test_map_errors_exit_2(tmp_path: Path, original, edit, match: str, capsys):
    odd_table(original).to_csv(tmp_path / "log.csv", index=False)
    (tmp_path / "map.toml").write_text(edit(MAP))
    code = main(["import", "csv", str(tmp_path / "log.csv"), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    import re

    assert re.search(match, err[0]), err[0]
    assert not (tmp_path / "r").exists()


def test_csv_needs_map(tmp_path: Path, capsys):
    (tmp_path / "log.csv").write_text("t,a\n0,1\n")
    assert main(["import", "csv", str(tmp_path / "log.csv"), "--out", str(tmp_path / "r")]) == 2
    assert "needs --map" in capsys.readouterr().err


def test_wrong_quaternion_order_is_refused(tmp_path: Path, original, capsys):
    df = odd_table(original)
    df[["q_x", "q_y", "q_z", "q_w"]] = df[["q_x", "q_y", "q_z", "q_w"]] * 1.5
    df.to_csv(tmp_path / "log.csv", index=False)
    (tmp_path / "map.toml").write_text(MAP)
    assert main(["import", "csv", str(tmp_path / "log.csv"), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "r")]) == 2
    assert "[attitude.truth] quaternion at row 0 has norm 1.5" in capsys.readouterr().err
