"""Run folders: exact round trip, every validation path, exit code 2 and no partial output."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import Run, read_run, write_attitude, write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.errors import AhrsrefWarning, InputError


@pytest.fixture(scope="module")
def small_run() -> Run:
    return simulate("fms", seed=7, duration_s=20.0).run


@pytest.fixture
def run_dir(tmp_path: Path, small_run: Run) -> Path:
    return write_run(small_run, tmp_path / "run")


def test_round_trip_is_exact(small_run: Run, run_dir: Path):
    back = read_run(run_dir)
    pd.testing.assert_frame_equal(back.imu, small_run.imu, check_exact=True)
    pd.testing.assert_frame_equal(back.mag, small_run.mag, check_exact=True)
    assert set(back.attitude) == {"truth", "ekf"}
    for k, df in small_run.attitude.items():
        pd.testing.assert_frame_equal(back.attitude[k], df, check_exact=True)
    for k, df in small_run.aiding.items():
        pd.testing.assert_frame_equal(back.aiding[k], df, check_exact=True)
    assert back.meta == json.loads(json.dumps(small_run.meta))
    assert json.loads((run_dir / "meta.json").read_text())["schema"] == 1


def test_scored_and_write_attitude_round_trip(small_run: Run, tmp_path: Path):
    t = small_run.t_s
    run = Run(imu=small_run.imu, meta=small_run.meta,
              scored=pd.DataFrame({"t": t, "scored": t > 5.0}))
    d = write_run(run, tmp_path / "r")
    assert read_run(d).scored["scored"].to_numpy().tolist() == (t > 5.0).tolist()
    att = small_run.attitude["truth"].iloc[:, :5].copy()
    att["sigma_roll"] = att["sigma_pitch"] = att["sigma_yaw"] = 0.001
    write_attitude(d, "smoothed", att)
    pd.testing.assert_frame_equal(read_run(d).attitude["smoothed"], att, check_exact=True)


def _break(run_dir: Path, table: str, fn) -> None:
    path = run_dir / f"{table}.parquet"
    df = pd.read_parquet(path)
    df = fn(df)
    df.to_parquet(path, index=False)


@pytest.mark.parametrize(
    ("table", "change", "match"),
    [
        ("imu", lambda d: d.drop(columns=["gy"]), r"imu.parquet: missing column 'gy'"),
        ("imu", lambda d: d.iloc[:0], r"imu.parquet: table is empty"),
        ("imu", lambda d: d.assign(t=d.t.to_numpy()[::-1].copy()), r"column 't' goes backwards"),
        ("imu", lambda d: d.assign(t=np.r_[d.t.to_numpy()[:10], d.t.to_numpy()[9:-1]]),
         r"1 duplicate time stamp\(s\), first t=0.090000"),
        ("imu", lambda d: d.assign(gx=np.degrees(d.gx), gy=np.degrees(d.gy), gz=np.degrees(d.gz) + 300),
         r"gyro columns gx, gy, gz look like deg/s .* expected rad/s"),
        ("imu", lambda d: d.assign(ax=d.ax / 9.80665, ay=d.ay / 9.80665, az=d.az / 9.80665),
         r"accelerometer columns ax, ay, az look like g \(median \|a\| 1.00"),
        ("imu", lambda d: d.assign(ax=d.ax * 1000), r"median \|a\| .* expected about 9.81 m/s\^2"),
        ("imu", lambda d: d.assign(gx=np.where(np.arange(len(d)) % 10 == 0, np.nan, d.gx)),
         r"rows \(10.0 %\) have NaN or inf values \(first in column 'gx'\)"),
        ("imu", lambda d: d.assign(ax="x"), r"column 'ax' is not numeric"),
        ("mag", lambda d: d.assign(mx=d.mx * 1000, my=d.my * 1000, mz=d.mz * 1000), r"looks like nT"),
        ("mag", lambda d: d.assign(mx=d.mx * 10, my=d.my * 10, mz=d.mz * 10), r"looks like mG"),
        ("mag", lambda d: d.assign(mx=d.mx / 100, my=d.my / 100, mz=d.mz / 100), r"looks like Gauss"),
        ("attitude/ekf", lambda d: d.assign(qw=d.qw * 1.1),
         r"attitude/ekf.parquet: quaternion at row \d+ has norm 1.0"),
        ("attitude/ekf", lambda d: d.drop(columns=["qz"]), r"missing column 'qz'"),
        ("aiding/speed", lambda d: d.drop(columns=["speed_m_s"]), r"missing column 'speed_m_s'"),
    ],
)
def test_validation_errors(run_dir: Path, table: str, change, match: str, capsys):
    _break(run_dir, table, change)
    with pytest.raises(InputError, match=match):
        read_run(run_dir)
    assert main(["info", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ahrsref info: error: ") and "Traceback" not in err[0]


def test_few_nans_are_dropped_with_a_warning(run_dir: Path):
    _break(run_dir, "imu", lambda d: d.assign(az=np.where(np.arange(len(d)) == 100, np.nan, d.az)))
    with pytest.warns(AhrsrefWarning, match=r"dropped 1 row\(s\) with NaN or inf values \(first in column 'az'\)"):
        run = read_run(run_dir)
    assert len(run.imu) == 2000 and np.isfinite(run.imu.to_numpy()).all()


def test_gap_is_a_warning_listing_it(run_dir: Path):
    _break(run_dir, "imu", lambda d: d.drop(index=range(500, 560)).reset_index(drop=True))
    with pytest.warns(AhrsrefWarning, match=r"1 gap\(s\) longer than 5 x the median interval .*: 4.990-5.600 s"):
        read_run(run_dir)


def test_reference_nan_rows_are_kept(run_dir: Path):
    _break(run_dir, "attitude/truth",
           lambda d: d.assign(qw=np.where(d.t.between(3, 4), np.nan, d.qw)))
    att = read_run(run_dir).attitude["truth"]
    assert att.qw.isna().sum() == 101 and len(att) == 2001


def test_bad_files(run_dir: Path, tmp_path: Path):
    p = run_dir / "imu.parquet"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(InputError, match=r"imu.parquet: not a readable Parquet file"):
        read_run(run_dir)
    with pytest.raises(InputError, match=r"no such run folder"):
        read_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"not a run folder \(no meta.json\)"):
        read_run(tmp_path / "empty")


@pytest.mark.parametrize(
    ("meta", "match"),
    [
        ('{"schema": 2, "name": "x"}', r"schema 2 is not one this version reads \(expected 1\)"),
        ('{"schema": 1, "nav_frame": "ENU"}', r"nav_frame 'ENU', expected 'NED'"),
        ('{"schema": 1, "body_frame": "XYZ"}', r"body_frame 'XYZ'"),
        ("{not json", r"meta.json: not valid JSON"),
        ('{"schema": 1, "gyro_sample_covers": "middle"}', r"gyro_sample_covers 'middle', expected one of"),
    ],
)
def test_bad_meta(run_dir: Path, meta: str, match: str):
    (run_dir / "meta.json").write_text(meta)
    with pytest.raises(InputError, match=match):
        read_run(run_dir)


def test_write_refuses_foreign_folder_and_leaves_nothing(small_run: Run, tmp_path: Path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="is not empty and is not a run folder"):
        write_run(small_run, foreign)
    assert [p.name for p in foreign.iterdir()] == ["keep.txt"]
    bad = Run(imu=small_run.imu, meta=small_run.meta, attitude={"bad name/x": small_run.attitude["ekf"]})
    with pytest.raises(InputError, match="not usable as a file name"):
        write_run(bad, tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["foreign"]


def test_cli_exit_2_one_line_no_traceback(run_dir: Path, tmp_path: Path):
    shutil.rmtree(run_dir / "attitude")
    exe = Path(sys.executable).with_name("ahrsref")
    r = subprocess.run([str(exe), "export", "tum", str(run_dir), "ekf", "--out", str(tmp_path / "x.tum")],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no attitude table 'ekf'" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "x.tum").exists()
    r = subprocess.run([str(exe), "simulate", "fms", "--out", str(tmp_path / "s"), "--duration", "-3"],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()
