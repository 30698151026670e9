"""`ahrsref simulate`: every profile writes a valid run with the replayed EKF; a sensor file
sets the field and dip, and a bad one is refused with nothing written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import read_run
from ahrsref.datasets.simulate import PROFILES
from ahrsref.geometry import quat_conjugate, quat_multiply, quat_to_euler_zyx, quat_to_matrix


def quats(df) -> np.ndarray:
    return df[["qw", "qx", "qy", "qz"]].to_numpy()


@pytest.mark.parametrize("profile", PROFILES)
def test_cli_profiles_write_valid_runs(tmp_path: Path, profile: str):
    duration = "600" if profile == "mission" else None
    args = ["simulate", profile, "--out", str(tmp_path / "r"), "--seed", "9", "-q"]
    assert main(args + (["--duration", duration] if duration else [])) == 0
    run = read_run(tmp_path / "r")  # no warnings: pytest turns them into errors
    assert {"truth", "ekf"} <= set(run.attitude) and "speed" in run.aiding
    assert ("depth" in run.aiding) == (profile in ("fms", "mission"))
    q_err = quat_multiply(quats(run.attitude["ekf"]), quat_conjugate(quats(run.attitude["truth"])))
    ypr = np.degrees(quat_to_euler_zyx(q_err))
    rms = np.sqrt(np.mean(ypr[run.t_s > 30.0] ** 2, axis=0))  # the replayed EKF, after it converged
    assert rms[0] < 3.0 and rms[1] < 1.0 and rms[2] < 1.0, rms


def test_sensor_file_sets_field_and_dip(tmp_path: Path, capsys):
    (tmp_path / "s.toml").write_text("field_ut = 30.0\ndip_deg = 40.0\nhard_iron_ut = [0.0, 0.0, 0.0]\n"
                                     "soft_iron_distortion = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n")
    assert main(["simulate", "static", "--duration", "30", "--sensor", str(tmp_path / "s.toml"),
                 "--out", str(tmp_path / "r")]) == 0
    run = read_run(tmp_path / "r")
    mag = run.mag[["mx", "my", "mz"]].to_numpy()
    assert abs(np.linalg.norm(mag, axis=1).mean() - 30.0) < 0.05
    r_nb = quat_to_matrix(quats(run.attitude["truth"]))
    m_n = np.einsum("nij,nj->ni", r_nb, mag).mean(axis=0)
    assert abs(np.degrees(np.arctan2(m_n[2], np.hypot(m_n[0], m_n[1]))) - 40.0) < 0.1
    assert run.meta["magnetic"] == {"declination_deg": 0.0, "dip_deg": 40.0, "field_uT": 30.0}
    for bad, match in (("fieldut = 3", "unknown sensor field 'fieldut'"),
                       ("field_ut = 'x'", "field_ut = 'x', expected a number"),
                       ("hard_iron_ut = [1, 2]", "hard_iron_ut must be numbers of shape (3,)"),
                       ("soft_iron_distortion = [[1, 2, 0], [0, 1, 0], [0, 0, 1]]", "symmetric")):
        (tmp_path / "b.toml").write_text(bad + "\n")
        assert main(["simulate", "fms", "--sensor", str(tmp_path / "b.toml"), "--out", str(tmp_path / "x")]) == 2
        assert match in capsys.readouterr().err or pytest.fail(match)
        assert not (tmp_path / "x").exists()
