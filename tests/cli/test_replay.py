"""`ahrsref replay`: writes attitude/NAME with sigmas; bad parameter files, the run's own
tables and unphysical sigmas are refused with one line and nothing written."""

from __future__ import annotations

from pathlib import Path

from ahrsref.cli import main
from ahrsref.datasets.run import read_attitude, write_run


def test_replay_command(sim, tmp_path: Path, capsys):
    run = sim("fms", 2, 40.0).run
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


def test_replay_refuses_the_run_s_own_tables_and_unphysical_sigmas(sim, tmp_path: Path, capsys):
    run_dir = write_run(sim("fms", 3, 20.0).run, tmp_path / "r")
    before = (run_dir / "attitude" / "truth.parquet").read_bytes()
    assert main(["--quiet", "replay", str(run_dir), "--name", "truth"]) == 2
    assert "the run's own truth table" in capsys.readouterr().err
    assert (run_dir / "attitude" / "truth.parquet").read_bytes() == before
    (tmp_path / "p.toml").write_text("sigma_accel_rad = 1e-12\n")
    assert main(["--quiet", "replay", str(run_dir), "--params", str(tmp_path / "p.toml")]) == 2
    assert "expected a value in [0.003, 10]" in capsys.readouterr().err
    assert main(["--quiet", "replay", str(run_dir), "--params", str(tmp_path)]) == 2  # a folder
    assert "cannot read the EKF parameters file" in capsys.readouterr().err
