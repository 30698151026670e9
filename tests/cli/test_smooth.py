"""`ahrsref smooth`: writes attitude/smoothed with the run's calibration; bad input is one
line on stderr, exit 2, and no partial output."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import Run, read_run, write_run


def test_cli_smooth_writes_smoothed_and_uses_run_calibration(sim, true_calibration, errors_deg, tmp_path: Path):
    run = sim("fms", 4, 60).run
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
        (lambda d: (d / "calibration.json").write_text('{"mag": {"hard_iron_uT": [1, 2]}}'),
         r"mag.hard_iron_uT must be finite numbers of shape \(3,\)"),
        (lambda d: (d / "calibration.json").write_text("{oops"), "calibration.json: not valid JSON"),
        (lambda d: (d / "p.toml").write_text("keyframe_rate = 5\n"), "unknown smoother parameter 'keyframe_rate'"),
    ],
)
def test_smooth_bad_input_exit_2(sim, tmp_path: Path, setup, match: str, capsys):
    d = write_run(sim("fms", 1, 10).run, tmp_path / "run")
    setup(d)
    args = ["smooth", str(d)] + (["--params", str(d / "p.toml")] if (d / "p.toml").exists() else [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err
    assert not (d / "attitude" / "smoothed.parquet").exists()


def test_smooth_without_magnetometer_has_relative_heading(sim, tmp_path: Path, capsys):
    d = write_run(sim("fms", 3, 60).run, tmp_path / "run")
    (d / "mag.parquet").unlink()
    assert main(["smooth", str(d), "-q"]) == 0
    meta = json.loads((d / "meta.json").read_text())
    assert meta["smoothed_heading"] == "relative"
    assert "heading relative" in capsys.readouterr().err
    from ahrsref.datasets.validate import validate_meta
    from ahrsref.errors import InputError

    with pytest.raises(InputError, match="smoothed_heading 'north', expected one of magnetic, relative"):
        validate_meta(meta | {"smoothed_heading": "north"}, "meta.json")
    back = read_run(d)  # meta.json still valid; the table keeps the schema
    assert list(back.attitude["smoothed"].columns[:8]) == ["t", "qw", "qx", "qy", "qz", "sigma_roll", "sigma_pitch",
                                                           "sigma_yaw"]


def test_flipped_accelerometer_is_refused(sim, tmp_path: Path, capsys):
    run = copy.deepcopy(sim("fms", 3, 20).run)
    run.imu[["ax", "ay", "az"]] *= -1.0
    d = write_run(run, tmp_path / "run")
    assert main(["smooth", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "accelerometer looks sign-flipped" in err[0] and "dip_deg says +60" in err[0]


def test_part_without_field_exit_2(sim, tmp_path: Path, capsys):
    """A part (after a gap) with no field at all: one clear line, exit 2."""
    run = sim("fms", 8, 40).run
    keep = ~((run.t_s > 24.0) & (run.t_s < 26.0))
    gapped = Run(imu=run.imu[keep].reset_index(drop=True), meta=run.meta,
                 mag=run.mag[run.mag.t <= 22.0].reset_index(drop=True), aiding=run.aiding)
    d = write_run(gapped, tmp_path / "run")
    assert main(["smooth", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "the magnetometer has no sample in 26.00-40.00 s" in err[-1]


def test_calibration_key_misspelled(sim, tmp_path: Path, capsys):
    d = write_run(sim("fms", 1, 10).run, tmp_path / "run")
    (d / "calibration.json").write_text('{"mag": {"hard_iron_ut": [1, 2, 3]}, "notes": "extra keys are fine"}')
    assert main(["smooth", str(d)]) == 2
    assert "key mag.'hard_iron_ut' looks like mag.'hard_iron_uT'" in capsys.readouterr().err


def test_workers_must_be_at_least_one(sim, tmp_path: Path, capsys):
    d = write_run(sim("fms", 4, 60).run, tmp_path / "run")
    assert main(["smooth", str(d), "-q", "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers 0: expected a whole number of processes, at least 1" in err[0]
    assert not (d / "attitude" / "smoothed.parquet").exists()
