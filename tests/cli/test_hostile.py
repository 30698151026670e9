"""Hostile and careless input (issue 15): every case ends in exit 0 or 2 with one line naming the
problem, never a traceback or a signal, and nothing outside the requested output changes.

The reproductions start from a short simulated fms run, as the issue's did; each case changes a
copy. `test_fuzz.py` generates such inputs at random. The second half holds the issue's cases
that were tested only one layer down (a loader's InputError, not the command's exit 2 and one
line), through another command than the issue's (replay, import csv [meta]), or not at all (a
read-only run folder, the modes under umask 022, each writer's orphans, a time column in another
unit than declared).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ahrsref.cli import main
from ahrsref.datasets.run import read_run, write_run

EXE = str(Path(sys.executable).with_name("ahrsref"))


@pytest.fixture()
def run_dir(sim, tmp_path: Path) -> Path:
    return write_run(sim("fms", 1, 30.0).run, tmp_path / "R")


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under ``root`` (relative path -> sha256): what a command must leave alone."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def one_error_line(capsys_or_err, *words: str) -> str:
    """The one error line (warnings aside) of captured stderr or of a subprocess's stderr text,
    holding every one of ``words``; no traceback anywhere."""
    err = capsys_or_err if isinstance(capsys_or_err, str) else capsys_or_err.readouterr().err
    assert "Traceback" not in err, err
    errors = [line for line in err.strip().splitlines() if not line.startswith("warning:")]
    assert len(errors) == 1 and ": error: " in errors[0], err
    for w in words:
        assert w in errors[0], errors[0]
    return errors[0]


def edit_meta(run: Path, **changes: object) -> None:
    meta = json.loads((run / "meta.json").read_text())
    for key, val in changes.items():
        head, _, tail = key.partition("__")
        if tail:
            meta.setdefault(head, {})[tail] = val
        else:
            meta[head] = val
    (run / "meta.json").write_text(json.dumps(meta))


# ---------------------------------------------------------------------------------- meta.json


@pytest.mark.parametrize(("change", "words"), [
    ({"nominal_speed_m_s": float("inf")}, ("nominal_speed_m_s", "m/s")),
    ({"nominal_speed_m_s": 1e300}, ("nominal_speed_m_s",)),
    ({"nominal_speed_m_s": "fast"}, ("nominal_speed_m_s",)),
    ({"nominal_speed_m_s": -5.0}, ("nominal_speed_m_s",)),
    ({"nominal_speed_m_s": float("nan")}, ("nominal_speed_m_s",)),
    ({"magnetic": "strong"}, ("magnetic", "JSON object")),
    ({"magnetic__declination_deg": "east"}, ("magnetic.declination_deg", "[-180, 180] deg")),
    ({"magnetic__declination_deg": float("nan")}, ("magnetic.declination_deg",)),
    ({"location__lat_deg": 95.0}, ("location.lat_deg",)),
    ({"dvl__lever_arm_m": [0.0, 0.0]}, ("dvl.lever_arm_m", "3 numbers")),
    ({"name": "evil\nname"}, ("name", "printable")),
    ({"sample_rate_hz": 0.0}, ("sample_rate_hz",)),
])
@pytest.mark.parametrize("command", ["info", "smooth"])
def test_bad_meta_values_are_refused_by_every_reader(run_dir: Path, capsys, change, words, command):
    """`info` calls a run valid only if `smooth` can read it: one schema (validate.META_NUMBERS)."""
    edit_meta(run_dir, **change)
    before = tree_digest(run_dir)
    assert main(["--quiet", command, str(run_dir)]) == 2
    one_error_line(capsys, "meta.json", *words)
    assert tree_digest(run_dir) == before


def test_a_deeply_nested_meta_json_is_one_line(run_dir: Path, capsys):
    (run_dir / "meta.json").write_text("[" * 100_000 + "]" * 100_000)
    assert main(["info", str(run_dir)]) == 2
    one_error_line(capsys, "meta.json")
    deep: list = []
    for _ in range(40):  # 41 levels: parses, but is no run's metadata
        deep = [deep]
    (run_dir / "meta.json").write_text(json.dumps({"schema": 1, "source": {"a": deep}}))
    assert main(["info", str(run_dir)]) == 2
    one_error_line(capsys, "nested more than 32 levels")


def test_an_import_map_meta_goes_through_the_same_schema(tmp_path: Path, capsys):
    t = np.arange(0.0, 20.0, 0.01)
    csv = tmp_path / "log.csv"
    pd.DataFrame({"t": t, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81}).to_csv(csv, index=False)
    (tmp_path / "map.toml").write_text('[time]\ncolumn = "t"\n[imu]\ngyro = ["gx", "gy", "gz"]\n'
                                       'accel = ["ax", "ay", "az"]\n[meta]\nnominal_speed_m_s = "fast"\n')
    assert main(["import", "csv", str(csv), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "R")]) == 2
    one_error_line(capsys, "nominal_speed_m_s")
    assert not (tmp_path / "R").exists()


# ---------------------------------------------------------------------------------- output paths


def test_simulate_out_dot_and_a_file_on_the_way(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "fms", "--duration", "5", "--out", "."]) == 2
    one_error_line(capsys, "names no folder of its own")
    (tmp_path / "afile").write_text("x")
    assert main(["simulate", "fms", "--duration", "5", "--out", "afile/sub"]) == 2
    one_error_line(capsys, "afile is a file, expected a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_score_out_root_is_refused_before_any_work(run_dir: Path, capsys):
    assert main(["--quiet", "score", str(run_dir), "--estimate", "truth", "--reference", "truth", "--out", "/"]) == 2
    one_error_line(capsys, "--out /", "names no folder of its own")


def test_calibrate_never_writes_over_another_runs_tables(sim, run_dir: Path, tmp_path: Path, capsys):
    other = write_run(sim("static", 2, 20.0).run, tmp_path / "OTHER")
    before = tree_digest(other)
    for name in ("meta.json", "Meta.json"):
        assert main(["--quiet", "calibrate", str(run_dir), "--out", str(other / name)]) == 2
        one_error_line(capsys, "would overwrite a table of the run")
    assert tree_digest(other) == before
    # a calibration of one run written for another (a tumble's for the vehicle run) is a workflow
    tumble = write_run(sim("tumble", 3).run, tmp_path / "TUMBLE")
    assert main(["--quiet", "calibrate", str(tumble), "--out", str(other / "calibration.json")]) == 0
    after = tree_digest(other)
    assert {k: v for k, v in after.items() if k in before} == before and "calibration.json" in after
    read_run(other)  # still a run
    # a folder holding some project's meta.json (no imu.parquet) is no run folder
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "meta.json").write_text('{"project": "thesis"}')
    capsys.readouterr()
    assert main(["--quiet", "calibrate", str(tumble), "--out", str(proj / "results" / "cal.json")]) == 0


def test_paths_in_any_script_are_fine_control_characters_are_not(sim, run_dir: Path, tmp_path: Path, capsys):
    for name in ("méasures", "می\u200cخواهم", "a\xa0b"):
        assert main(["--quiet", "export", "tum", str(run_dir), "truth", "--out", str(tmp_path / name / "t.tum")]) == 0
    capsys.readouterr()
    for bad in ("x\n/..", "\n", "x\u2028y"):
        assert main(["--quiet", "export", "tum", str(run_dir), "truth", "--out", str(tmp_path / bad)]) == 2
        one_error_line(capsys, "the character")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    assert main(["--quiet", "export", "tum", str(run_dir), "truth", "--out", str(tmp_path / "loop" / "x")]) == 2
    one_error_line(capsys, "cannot be resolved")
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    assert main(["--quiet", "score", str(run_dir), "--estimate", "truth", "--reference", "truth",
                 "--out", str(tmp_path / "link")]) == 2
    one_error_line(capsys, "symbolic link")


def test_every_output_flag_refuses_a_run_table(run_dir: Path, tmp_path: Path, capsys):
    before = tree_digest(run_dir)
    for argv in (["export", "tum", str(run_dir), "truth", "--out", str(run_dir / "imu.parquet")],
                 ["export", "tum", str(run_dir), "truth", "--out", str(run_dir / "attitude")],
                 ["score", str(run_dir), "--estimate", "truth", "--reference", "truth", "--out", str(run_dir)],
                 ["simulate", "fms", "--duration", "5", "--out", str(run_dir / "sub")]):
        assert main(["--quiet", *argv]) == 2, argv
        one_error_line(capsys, "--out")
    assert tree_digest(run_dir) == before


# ---------------------------------------------------------------------------------- names


@pytest.mark.parametrize("name", ["evil\n", "TRUTH", "Ekf", " replay", "a/b"])
def test_replay_names_that_could_harm_are_refused(run_dir: Path, capsys, name: str):
    before = tree_digest(run_dir)
    assert main(["--quiet", "replay", str(run_dir), "--name", name]) == 2
    one_error_line(capsys)
    assert tree_digest(run_dir) == before


def test_a_table_with_an_unusable_name_is_left_out_with_a_warning(run_dir: Path):
    shutil.copy(run_dir / "attitude" / "truth.parquet", run_dir / "attitude" / "evil\n.parquet")
    with pytest.warns(UserWarning, match="not usable"):
        run = read_run(run_dir)
    assert set(run.attitude) == {"truth"}


# ---------------------------------------------------------------------------------- arguments, machine


@pytest.mark.parametrize(("argv", "words"), [
    (["simulate", "fms", "--seed", "-1"], ("--seed",)),
    (["simulate", "fms", "--duration", "1e9"], ("--duration", "GB of memory")),
])
def test_arguments_refused_up_front(tmp_path: Path, capsys, argv, words):
    code = main([*argv, "--out", str(tmp_path / "R")]) if argv[-1] != "-1" else None
    if code is None:  # argparse's own refusal exits
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--out", str(tmp_path / "R")])
        code = exc.value.code
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--seed" in err
    else:
        one_error_line(capsys, *words)
    assert code == 2 and not (tmp_path / "R").exists()


def test_the_machine_refusing_a_write_is_one_line(run_dir: Path, capsys, monkeypatch):
    """Permission, a full disk, a file-size limit: OSError from deep inside is one line, exit 2."""
    import errno

    import ahrsref.cli.smooth as smooth_cli

    def refuse(args):
        raise OSError(errno.EFBIG, os.strerror(errno.EFBIG), str(run_dir / "attitude" / "smoothed.parquet"))

    monkeypatch.setattr(smooth_cli, "run", refuse)  # add_parser binds the module's run when main builds it
    assert main(["smooth", str(run_dir)]) == 2
    one_error_line(capsys, "smoothed.parquet", "File too large")


def test_a_closed_pipe_is_no_traceback(run_dir: Path):
    proc = subprocess.Popen([EXE, "info", str(run_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # `| head -0`
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0 and "Traceback" not in err and "BrokenPipe" not in err, err


# ---------------------------------------------------------------------------------- wrong data


def test_time_in_nanoseconds_names_the_unit(run_dir: Path, capsys):
    imu = pd.read_parquet(run_dir / "imu.parquet")
    imu["t"] = (imu["t"] * 1e9).round().astype(np.int64)
    imu.to_parquet(run_dir / "imu.parquet")
    for command in ("info", "smooth"):
        assert main(["--quiet", command, str(run_dir)]) == 2
        one_error_line(capsys, "imu.parquet", "if t is in ns, 100 Hz")


def test_a_1_khz_imu_stamped_in_ms_is_no_1_hz_imu(run_dir: Path, capsys):
    """1 kHz in ms reads as 1 Hz, which the rate range allowed: an IMU below 5 Hz integrates no turn."""
    t = np.arange(0.0, 30.0, 0.001)
    imu = pd.DataFrame({"t": t * 1e3, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81})
    imu.to_parquet(run_dir / "imu.parquet")
    assert main(["--quiet", "info", str(run_dir)]) == 2
    one_error_line(capsys, "imu.parquet", "a rate of 1 Hz, outside [5, 40000] Hz", "if t is in ms, 1000 Hz")


def test_a_field_in_milliseconds_against_an_imu_in_seconds(run_dir: Path, capsys):
    mag = pd.read_parquet(run_dir / "mag.parquet")
    mag["t"] = mag["t"] * 1e3
    mag.to_parquet(run_dir / "mag.parquet")
    assert main(["--quiet", "smooth", str(run_dir)]) == 2
    one_error_line(capsys, "mag.parquet", "if t is in ms")


def test_a_reference_in_milliseconds_is_refused_not_interpolated(run_dir: Path, capsys):
    """Attitude tables have no sensor rate to check: truth stamped in ms was scored by interpolating
    three of its samples over the whole run (exit 0, 64 deg). Its span, 1000 times the IMU's, names it."""
    truth = pd.read_parquet(run_dir / "attitude" / "truth.parquet")
    truth["t"] = truth["t"] * 1e3
    truth.to_parquet(run_dir / "attitude" / "truth.parquet")
    out = str(run_dir.parent / "S")
    for argv in (["info", str(run_dir)], ["score", str(run_dir), "--estimate", "truth", "--reference", "truth",
                                          "--out", out]):
        assert main(["--quiet", *argv]) == 2
        one_error_line(capsys, "truth.parquet", "at 0.1 Hz is 1e+03 times as long as the IMU's 30.000 s",
                       "fits if t is in ms")
    assert not (run_dir.parent / "S").exists()


def test_an_aiding_table_on_another_clock_is_refused(run_dir: Path, capsys):
    """A speed log lying wholly after the run was held at its first value over the whole run (np.interp
    holds the ends) and smoothed with exit 0; the streamed reader refuses it as read_run does."""
    speed = pd.read_parquet(run_dir / "aiding" / "speed.parquet")
    speed["t"] = speed["t"] + 3600.0
    speed.to_parquet(run_dir / "aiding" / "speed.parquet")
    before = tree_digest(run_dir)
    for command in ("info", "smooth"):
        assert main(["--quiet", command, str(run_dir)]) == 2
        one_error_line(capsys, "speed.parquet", "runs +3600.000 s to +3630.000 s from the IMU's first sample, "
                       "which lies wholly outside the IMU's 30.000 s")
    assert tree_digest(run_dir) == before


def test_streams_on_the_imus_clock_but_longer_or_earlier_are_fine(run_dir: Path):
    """No false alarm where a log is right: one position fix taken before logging started, an hour
    of 1 Hz depth or of a 100 Hz reference beside a 30 s IMU clip, all on epoch-sized GPS stamps."""
    epoch = 1.4e9
    for path in run_dir.rglob("*.parquet"):
        df = pd.read_parquet(path)
        df.assign(t=df["t"] + epoch).to_parquet(path)
    pd.DataFrame({"t": [epoch - 2.0], "north_m": [0.0], "east_m": [0.0], "sigma_m": [5.0]}).to_parquet(
        run_dir / "aiding" / "position.parquet")
    hour = np.arange(-1800.0, 1800.0, 1.0) + epoch
    pd.DataFrame({"t": hour, "depth_m": 1.0}).to_parquet(run_dir / "aiding" / "depth.parquet")
    ref = pd.read_parquet(run_dir / "attitude" / "truth.parquet").iloc[:1]
    t_ref = np.arange(-1800.0, 1800.0, 0.01) + epoch
    pd.DataFrame({"t": t_ref, **{c: ref[c].iloc[0] for c in ("qw", "qx", "qy", "qz")}}).to_parquet(
        run_dir / "attitude" / "ins.parquet")
    run = read_run(run_dir)
    assert set(run.attitude) >= {"ins", "truth"} and len(run.aiding["depth"]) == 3600


def test_slow_long_logs_and_fixes_before_the_run_are_fine():
    """Relative stamps from 0 (where a ms rescale could land on the run): an hour of 0.5 Hz depth
    or 0.2 Hz USBL beside a 60 s clip, and fixes taken before logging (the smoother drops fixes
    outside its span) pass; a 1 kHz reference stamped in ms (1 Hz over 1000 times the run) does not."""
    from ahrsref.datasets.validate import check_run_overlap
    from ahrsref.errors import InputError

    imu = np.arange(0.0, 60.0, 0.01)
    check_run_overlap(imu, {"depth": np.arange(0.0, 3600.0, 2.0), "usbl": np.arange(0.0, 3600.0, 5.0)})
    with pytest.raises(InputError, match=r"at 1 Hz is 1e\+03 times as long as .* fits if t is in ms"):
        check_run_overlap(imu, {"ref": np.arange(0.0, 60.0, 0.001) * 1e3})


def test_position_fixes_before_logging_are_no_clock_error(run_dir: Path):
    pd.DataFrame({"t": [-10.0, -5.0], "north_m": 0.0, "east_m": 0.0, "sigma_m": 5.0}).to_parquet(
        run_dir / "aiding" / "position.parquet")
    assert len(read_run(run_dir).aiding["position"]) == 2


def test_a_table_wholly_outside_is_named_from_the_imus_first_sample(run_dir: Path, capsys):
    """On epoch-sized stamps the message stays readable: times from the IMU's first sample."""
    for path in run_dir.rglob("*.parquet"):
        df = pd.read_parquet(path)
        df.assign(t=df["t"] + 1.4e9 + (90.0 if path.name == "mag.parquet" else 0.0)).to_parquet(path)
    assert main(["info", str(run_dir)]) == 2
    one_error_line(capsys, "mag.parquet", "runs +90.000 s to +120.000 s from the IMU's first sample")


def test_an_import_with_streams_on_two_clocks_writes_nothing(sim, tmp_path: Path):
    """An importer's field stamped in us against an IMU in s is refused before anything is written."""
    from ahrsref.datasets.run import Run
    from ahrsref.errors import InputError

    run = sim("static", 2, 20.0).run
    assert run.mag is not None
    bad = Run(imu=run.imu, meta=run.meta, mag=run.mag.assign(t=run.mag["t"] * 1e6))
    with pytest.raises(InputError, match="if t is in us"):
        write_run(bad, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(("cal", "words"), [
    ({"mag": {"hard_iron_uT": [1e6, 0.0, 0.0]}}, ("mag.hard_iron_uT", "uT")),
    ({"gyro_bias_rad_s": [10.0, 0.0, 0.0]}, ("gyro_bias_rad_s", "rad/s")),
    ({"mag": {"soft_iron": [[100.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]}}, ("soft_iron", "gains")),
])
def test_implausible_calibrations_are_refused(run_dir: Path, tmp_path: Path, capsys, cal, words):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(cal))
    assert main(["--quiet", "smooth", str(run_dir), "--calibration", str(path)]) == 2
    one_error_line(capsys, *words)
    assert not (run_dir / "attitude" / "smoothed.parquet").exists()


def test_a_gyro_in_deg_s_is_caught_by_physics(run_dir: Path, capsys):
    """The fms run turns at most a few deg/s, so its rates in deg/s stay under the 2292 deg/s value
    test; the accelerometer's gravity direction turns 57 times less than such a gyro says."""
    imu = pd.read_parquet(run_dir / "imu.parquet")
    assert np.degrees(np.abs(imu[["gx", "gy", "gz"]].to_numpy())).max() < 15.0  # the issue: rates below 15 deg/s
    imu[["gx", "gy", "gz"]] = np.degrees(imu[["gx", "gy", "gz"]])
    imu.to_parquet(run_dir / "imu.parquet")
    for command in ("info", "smooth"):
        assert main(["--quiet", command, str(run_dir)]) == 2
        one_error_line(capsys, "look like deg/s, not rad/s")


def test_the_gyro_check_passes_real_data_in_rad_s(broad_dir: Path):
    """No false alarm on real logs: every BROAD trial as recorded (rad/s)."""
    from ahrsref.datasets.broad import import_broad
    from ahrsref.datasets.validate import check_gyro_consistency

    files = sorted(broad_dir.glob("*.hdf5"))  # the fixture skips where ../shared/data is absent
    from ahrsref.errors import InputError

    caught = 0
    for f in files:
        run = import_broad(f)
        check_gyro_consistency(run.t_s, run.omega_b_rad_s, run.f_b_m_s2, f.name)  # raises on a false alarm
        try:
            check_gyro_consistency(run.t_s, np.degrees(run.omega_b_rad_s), run.f_b_m_s2, f.name)
        except InputError as exc:
            assert "deg/s" in str(exc)
            caught += 1
    assert caught >= 0.7 * len(files), caught  # measured: 11 of the 14 development trials


@pytest.mark.parametrize("profile", ["static", "kinematic", "fms", "mission", "tumble", "sixpos"])
def test_a_gyro_offset_is_no_unit_error(sim, profile: str):
    """An uncalibrated MEMS gyro's zero-rate offset (here 0.35 rad/s, 20 deg/s, as the MPU-6050
    datasheet allows) turns the gyro's prediction but not gravity; the check fits it over the
    windows where gravity stayed put and removes it first. The same gyro in deg/s is still refused."""
    from ahrsref.datasets.validate import check_gyro_consistency
    from ahrsref.errors import InputError

    run = sim(profile, 1).run
    gyro = run.omega_b_rad_s + np.array([0.35, -0.2, 0.1])
    check_gyro_consistency(run.t_s, gyro, run.f_b_m_s2, profile)
    with pytest.raises(InputError, match="deg/s"):
        check_gyro_consistency(run.t_s, np.degrees(gyro), run.f_b_m_s2, profile)


def test_score_never_replaces_a_users_own_files(sim, tmp_path: Path, capsys):
    run = write_run(sim("fms", 4, 30.0, ekf=True).run, tmp_path / "R")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my own report")
    (mine / "metrics.json").write_text('{"mine": 1}')
    assert main(["--quiet", "score", str(run), "--estimate", "ekf", "--reference", "truth", "--out", str(mine)]) == 2
    one_error_line(capsys, "holds files score did not write", "metrics.json (not a score's)")
    assert (mine / "report.md").read_text() == "my own report"
    # an earlier score's folder is replaced as a whole: no zip of the earlier estimate is left
    out = tmp_path / "out"
    assert main(["--quiet", "score", str(run), "--estimate", "ekf", "--reference", "truth", "--out", str(out)]) == 0
    assert (out / "ekf_vs_truth.zip").is_file()
    assert main(["--quiet", "score", str(run), "--estimate", "truth", "--reference", "ekf", "--out", str(out)]) == 0
    zips = sorted(p.name for p in out.glob("*.zip"))
    assert zips == ["truth_vs_ekf.zip"], zips
    assert json.loads((out / "metrics.json").read_text())["estimate"] == "truth"
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(["--quiet", "score", str(run), "--estimate", "ekf", "--reference", "truth", "--out", str(out)]) == 2
    one_error_line(capsys, "notes.txt")


def test_a_field_stamped_90_s_late_is_refused(sim, tmp_path: Path, capsys):
    """The issue's case: mag.parquet's t + 90 s on the fms run (seed 1) smoothed to 23 deg of
    heading error under a 0.3 deg sigma. Its turning fits the gyro only 90 s earlier: refused."""
    run = write_run(sim("fms", 1).run, tmp_path / "R")
    mag = pd.read_parquet(run / "mag.parquet")
    mag["t"] = mag["t"] + 90.0
    mag.to_parquet(run / "mag.parquet")
    assert main(["--quiet", "smooth", str(run)]) == 2
    one_error_line(capsys, "mag.parquet", "time stamps disagree with the gyro", "+90 s earlier")


def test_the_field_time_check_catches_every_slow_fms_seed():
    """The fms profile turns slowly: with its field 90 s late the misfit as stamped is only 0.42-0.57
    against 0.26-0.28 at -90 s (a ratio of 0.46-0.62; the old rule, 0.5, passed half of the seeds).
    Every seed is refused late and passes as recorded."""
    from ahrsref.datasets.simulate import simulate
    from ahrsref.datasets.validate import check_mag_time
    from ahrsref.errors import InputError

    for seed in range(1, 11):
        run = simulate("fms", seed=seed).run
        assert run.mag is not None
        tm, m = run.mag["t"].to_numpy(), run.mag[["mx", "my", "mz"]].to_numpy()
        check_mag_time(run.t_s, run.omega_b_rad_s, tm, m, f"seed {seed}")
        with pytest.raises(InputError, match=r"\+90 s earlier"):
            check_mag_time(run.t_s, run.omega_b_rad_s, tm + 90.0, m, f"seed {seed}")


def test_the_field_time_check_passes_real_data(broad_dir: Path):
    """No false alarm on real logs: every BROAD trial and the field as recorded; the trials whose
    motion decides it are caught when their field is stamped 90 s late."""
    from ahrsref.datasets.broad import import_broad
    from ahrsref.datasets.validate import check_mag_time
    from ahrsref.errors import AhrsrefWarning, InputError

    files = sorted(broad_dir.glob("*.hdf5"))  # the fixture skips where ../shared/data is absent
    caught = 0
    for f in files:
        run = import_broad(f)
        assert run.mag is not None
        tm, m = run.mag["t"].to_numpy(), run.mag[["mx", "my", "mz"]].to_numpy()
        check_mag_time(run.t_s, run.omega_b_rad_s, tm, m, f.name)  # raises on a false alarm
        try:
            check_mag_time(run.t_s, run.omega_b_rad_s, tm + 90.0, m, f.name)
        except InputError:
            caught += 1
    assert caught >= 0.75 * len(files), caught  # measured: 12 of 14 development trials (07 and 32 undecided)
    run = import_broad(files[0])  # trial 01 with its field 0.3 s late fits best 0.5 s earlier: a latency
    assert run.mag is not None
    with pytest.warns(AhrsrefWarning, match="a magnetometer latency"):
        check_mag_time(run.t_s, run.omega_b_rad_s, run.mag["t"].to_numpy() + 0.3,
                       run.mag[["mx", "my", "mz"]].to_numpy(), files[0].name)


def test_an_empty_scored_cell_is_no_verdict(tmp_path: Path, capsys):
    """An empty [scored] cell leaves the row out of the mask (it counted as scored); a value other
    than 0/1 is refused."""
    t = np.arange(0.0, 20.0, 0.01)
    moving = np.zeros(t.size)
    moving[5] = np.nan
    csv = tmp_path / "log.csv"
    frame = pd.DataFrame({"t": t, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81,
                          "moving": moving})
    frame.to_csv(csv, index=False)
    (tmp_path / "map.toml").write_text('[time]\ncolumn = "t"\n[imu]\ngyro = ["gx", "gy", "gz"]\n'
                                       'accel = ["ax", "ay", "az"]\n[scored]\ncolumn = "moving"\n')
    assert main(["--quiet", "import", "csv", str(csv), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "R")]) == 0
    scored = read_run(tmp_path / "R").scored
    assert scored is not None and len(scored) == t.size - 1 and not scored["scored"].any()
    frame.loc[7, "moving"] = 2.0
    frame.to_csv(csv, index=False)
    capsys.readouterr()
    assert main(["import", "csv", str(csv), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "R2")]) == 2
    one_error_line(capsys, "[scored]", "row 7")


@pytest.mark.parametrize(("scale", "words"), [(1e6, "expected at most 300 m/s"), (-1.0, "negative in 100 %")])
def test_implausible_speed_aiding_is_refused(sim, tmp_path: Path, capsys, scale: float, words: str):
    run = write_run(sim("kinematic", 1, 60.0).run, tmp_path / "R")
    speed = pd.read_parquet(run / "aiding" / "speed.parquet")
    speed["speed_m_s"] = speed["speed_m_s"] * scale
    speed.to_parquet(run / "aiding" / "speed.parquet")
    assert main(["--quiet", "smooth", str(run)]) == 2
    one_error_line(capsys, "speed.parquet", words)


@pytest.mark.slow
def test_ctrl_c_to_a_tune_process_group_is_one_line(sim, tmp_path: Path):
    """Ctrl-C reaches every process of the group: the Dask workers (a real local cluster) start
    with SIGINT ignored, so the command answers alone: exit 130, one line, no worker traceback
    (68 stderr lines before)."""
    import signal
    import time

    runs = [str(write_run(sim("fms", s, 60.0).run, tmp_path / f"G{s}")) for s in (1, 2)]
    (tmp_path / "grid.toml").write_text('objective = "spec"\n[grid]\nsigma_mag_rad = [0.02, 0.05, 0.08, 0.1, 0.12, '
                                        '0.15, 0.2, 0.25]\ngyro_noise_rad_s_rthz = [0.001, 0.002, 0.003, 0.004]\n')
    proc = subprocess.Popen([EXE, "-q", "tune", *runs, "--grid", str(tmp_path / "grid.toml"), "--reference", "truth",
                             "--out", str(tmp_path / "T"), "--workers", "2"], stderr=subprocess.PIPE,
                            start_new_session=True,
                            # as an interactive shell starts it: a test run in the background inherits SIGINT
                            # ignored (POSIX, no job control), and the command would then not see Ctrl-C at all
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    log = tmp_path / "T" / "results.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (log.is_file() and log.stat().st_size):
        time.sleep(0.1)  # interrupt once the sweep is under way
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    text = err.decode()
    assert proc.returncode == 130, text
    assert "Traceback" not in text and text.strip().splitlines()[-1] == "ahrsref tune: interrupted", text


def test_a_file_size_limit_is_one_line_and_leaves_nothing(sim, tmp_path: Path):
    """RLIMIT_FSIZE (applies to root too): the recording outgrows it; rerun's writer stops, and the
    command says so in one line naming the destination, exit 2, no output folder, no temporary."""
    import resource

    run = write_run(sim("fms", 4, 60.0, ekf=True).run, tmp_path / "R")
    out = tmp_path / "o"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    r = subprocess.run([EXE, "-q", "score", str(run), "--estimate", "ekf", "--reference", "truth", "--out", str(out)],
                       capture_output=True, text=True, preexec_fn=limit, check=False)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "o/recording.rrd" in lines[0] and "file-size limit" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


# ---------------------------------------------------------------------------------- the cases one layer up


def dead_pid() -> int:
    """The id of a process that has exited (and been reaped): a writer killed with -9."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def orphan(path: Path, folder: bool = False) -> Path:
    """A temporary a killed writer left, an hour old (older than atomic.STALE_AGE_S)."""
    if folder:
        path.mkdir()
        (path / "part").write_bytes(b"half written")
    else:
        path.write_bytes(b"half written")
    old = time.time() - 3600.0
    os.utime(path, (old, old))
    return path


# ---------------------------------------------------------------------------------- 1. crashes


@pytest.mark.parametrize(("value", "words"), [
    (math.inf, ("nominal_speed_m_s", "m/s")),
    (1e300, ("nominal_speed_m_s",)),
    ("fast", ("nominal_speed_m_s",)),
    (-5.0, ("nominal_speed_m_s",)),
    (math.nan, ("nominal_speed_m_s",)),
], ids=["speed-Infinity", "speed-1e300", "speed-string", "speed-negative", "speed-NaN"])
def test_nominal_speed_without_speed_aiding(run_dir: Path, capsys, value, words):
    """The issue's runs had no aiding/speed, so the nominal speed was what reached GTSAM
    (Infinity: SIGSEGV, 1e300: an indeterminate system; the others silently ignored)."""
    shutil.rmtree(run_dir / "aiding")
    edit_meta(run_dir, nominal_speed_m_s=value)
    before = tree_digest(run_dir)
    assert main(["--quiet", "smooth", str(run_dir)]) == 2
    one_error_line(capsys.readouterr().err, "meta.json", *words)
    assert tree_digest(run_dir) == before


@pytest.mark.parametrize(("change", "words"), [
    ({"magnetic": "strong"}, ("magnetic",)),
    ({"magnetic__declination_deg": "east"}, ("magnetic.declination_deg",)),
    ({"magnetic__declination_deg": math.nan}, ("magnetic.declination_deg",)),
], ids=["magnetic-strong", "declination-east", "declination-NaN"])
def test_bad_meta_values_are_refused_by_replay(run_dir: Path, capsys, change, words):
    """The issue: these crashed smooth *and replay* (test_hostile.py covers info and smooth)."""
    edit_meta(run_dir, **change)
    before = tree_digest(run_dir)
    assert main(["--quiet", "replay", str(run_dir), "--name", "r2"]) == 2
    one_error_line(capsys.readouterr().err, "meta.json", *words)
    assert tree_digest(run_dir) == before


def test_a_deeply_nested_meta_json_through_smooth(run_dir: Path, capsys):
    (run_dir / "meta.json").write_text("[" * 100_000 + "]" * 100_000)
    before = tree_digest(run_dir)
    assert main(["--quiet", "smooth", str(run_dir)]) == 2
    one_error_line(capsys.readouterr().err, "meta.json")
    assert tree_digest(run_dir) == before


@pytest.mark.parametrize(("meta", "words"), [
    ('magnetic = "strong"', ("magnetic",)),
    ('[meta.magnetic]\ndeclination_deg = "east"', ("magnetic.declination_deg",)),
    ("[meta.magnetic]\ndeclination_deg = nan", ("magnetic.declination_deg",)),
    ("nominal_speed_m_s = inf", ("nominal_speed_m_s",)),
], ids=["map-meta-magnetic-strong", "map-meta-declination-east", "map-meta-declination-NaN", "map-meta-speed-inf"])
def test_import_map_meta_values_are_refused(tmp_path: Path, capsys, meta: str, words):
    """"The same values pass through import csv [meta]" (test_hostile.py has only a string speed)."""
    t = np.arange(0.0, 20.0, 0.01)
    csv = tmp_path / "log.csv"
    pd.DataFrame({"t": t, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81}).to_csv(csv, index=False)
    (tmp_path / "map.toml").write_text('[time]\ncolumn = "t"\n[imu]\ngyro = ["gx", "gy", "gz"]\n'
                                       f'accel = ["ax", "ay", "az"]\n[meta]\n{meta}\n')
    assert main(["--quiet", "import", "csv", str(csv), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "R")]) == 2
    one_error_line(capsys.readouterr().err, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "map.toml"]


@pytest.mark.parametrize(("text", "words"), [
    ("window_s = 1e-3", ("P.toml", "window_s", "[10, 86400] s")),
    ("max_iterations = 1e12", ("P.toml", "max_iterations", "[1, 10000]")),
    ("max_iterations = 2.7", ("P.toml", "max_iterations = 2.7", "whole number")),
], ids=["window_s-1e-3", "max_iterations-1e12", "max_iterations-2.7"])
def test_parameter_files_through_smooth(run_dir: Path, tmp_path: Path, capsys, text: str, words):
    """tests/test_config.py checks the loader's InputError; this is the command the issue ran."""
    (tmp_path / "P.toml").write_text(text + "\n")
    before = tree_digest(run_dir)
    assert main(["--quiet", "smooth", str(run_dir), "--params", str(tmp_path / "P.toml")]) == 2
    one_error_line(capsys.readouterr().err, *words)
    assert tree_digest(run_dir) == before


def test_sensor_file_sample_rate_through_simulate(tmp_path: Path, capsys):
    (tmp_path / "S.toml").write_text("sample_rate_hz = 1e-3\n")
    assert main(["--quiet", "simulate", "fms", "--sensor", str(tmp_path / "S.toml"), "--out", str(tmp_path / "S")]) == 2
    one_error_line(capsys.readouterr().err, "S.toml", "sample_rate_hz", "[10, 10000] Hz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S.toml"]


def test_smooth_on_a_read_only_run_folder(run_dir: Path):
    """chmod -R a-w on the run: one line naming the refused write, nothing changed. As root the
    permission bits bind only without CAP_DAC_OVERRIDE: the command runs with it dropped."""
    prefix: list[str] = []
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root and no setpriv to drop CAP_DAC_OVERRIDE")
        prefix = [setpriv, "--bounding-set", "-dac_override,-dac_read_search,-fowner"]
    before = tree_digest(run_dir)
    paths = [run_dir, *run_dir.rglob("*")]
    for p in paths:
        p.chmod(stat.S_IMODE(p.stat().st_mode) & ~0o222)
    try:
        r = subprocess.run([*prefix, EXE, "-q", "smooth", str(run_dir)], capture_output=True, text=True,
                           timeout=300, check=False)
    finally:
        for p in paths:
            p.chmod(stat.S_IMODE(p.stat().st_mode) | 0o200)
    assert r.returncode == 2, r.stderr
    line = one_error_line(r.stderr, "Permission denied", str(run_dir / "attitude" / "smoothed.parquet"))
    assert ".tmp" not in line, line  # the output asked for, not the hidden temporary
    assert tree_digest(run_dir) == before


# ---------------------------------------------------------------------------------- 2. damage


@pytest.mark.parametrize("name", ["EKF"], ids=["protected-EKF"])
def test_protected_names_in_any_case(run_dir: Path, capsys, name: str):
    """The issue's case exactly (test_hostile.py has TRUTH and Ekf)."""
    before = tree_digest(run_dir)
    assert main(["--quiet", "replay", str(run_dir), "--name", name]) == 2
    one_error_line(capsys.readouterr().err, "--name EKF")
    assert tree_digest(run_dir) == before


def test_write_run_killed_between_its_renames(sim, run_dir: Path, tmp_path: Path, monkeypatch):
    """A writer killed after moving the old run aside (``.R.old-PID``) and before the new one was
    in left no R: the next write to R puts the old one back first, then replaces it, and leaves
    nothing else. Replacing a run folder never renames it aside where the system swaps in one step."""
    from ahrsref import atomic

    dead = dead_pid()
    run_dir.rename(tmp_path / f".R.old-{dead}")
    orphan(tmp_path / f".R.{dead}.q1w2e3r4.tmp", folder=True)  # the new one, half built
    new = sim("fms", 2, 10.0).run
    write_run(new, tmp_path / "R")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]
    assert read_run(tmp_path / "R").meta["name"] == new.meta["name"] != sim("fms", 1, 30.0).run.meta["name"]
    if not (sys.platform.startswith("linux") and atomic.exchange(tmp_path / "R", tmp_path / "R")):
        return  # two renames remain where the system cannot swap
    moved: list[str] = []
    real = Path.rename

    def spy(self: Path, target):
        moved.append(self.name)
        return real(self, target)

    monkeypatch.setattr(Path, "rename", spy)
    write_run(sim("fms", 1, 30.0).run, tmp_path / "R")
    assert "R" not in moved, moved  # never a moment without R
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]


def test_score_killed_midway_leaves_the_earlier_folder_whole(sim, tmp_path: Path, capsys, monkeypatch):
    """One run's score folder is built aside and swapped in: a failure after metrics.json and
    the recording were written leaves the earlier folder byte for byte (no old and new mixed)."""
    import ahrsref.eval.evo as evo

    run = write_run(sim("fms", 4, 30.0, ekf=True).run, tmp_path / "R")
    out = tmp_path / "out"
    assert main(["--quiet", "score", str(run), "--estimate", "ekf", "--reference", "truth", "--out", str(out)]) == 0
    before = tree_digest(out)

    def full_disk(*_a, **_k):
        raise OSError(28, "No space left on device", str(out / "truth_vs_ekf.zip"))

    monkeypatch.setattr(evo, "write_evo_zip", full_disk)
    capsys.readouterr()
    assert main(["--quiet", "score", str(run), "--estimate", "truth", "--reference", "ekf", "--out", str(out)]) == 2
    one_error_line(capsys.readouterr().err, "No space left on device")
    assert tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R", "out"]  # no temporary left


ORPHANS = {  # id: (where, relative to the run's parent; a folder?; the command's arguments)
    "smoothed-tmp": ("R/attitude/.smoothed.parquet.{pid}.abcd1234.tmp", False, ["smooth", "{R}"]),
    "run-tmp": (".S.{pid}.abcd1234.tmp", True, ["simulate", "fms", "--duration", "5", "--out", "{S}"]),
    "run-old-copy": (".S.old-{pid}", True, ["simulate", "fms", "--duration", "5", "--out", "{S}"]),
    "calibration-plots-tmp": ("R/.calibration_plots.{pid}.abcd1234.tmp", True, ["calibrate", "{R}"]),
    "calibration-json-tmp": ("R/.calibration.json.{pid}.abcd1234.tmp", False, ["calibrate", "{R}"]),
    "score-out-tmp": (".OUT.{pid}.abcd1234.tmp", True,
                      ["score", "{R}", "--estimate", "truth", "--reference", "truth", "--out", "{OUT}"]),
}


@pytest.mark.parametrize("kind", list(ORPHANS))
def test_the_next_write_cleans_a_killed_writers_orphan(sim, tmp_path: Path, capsys, kind: str):
    """kill -9 left it; the next write to the same place removes it (and changes nothing else
    outside its own output)."""
    where, folder, argv = ORPHANS[kind]
    profile = "tumble" if argv[0] == "calibrate" else "fms"
    run = write_run(sim(profile, 2, 30.0).run, tmp_path / "R")
    if kind == "run-old-copy":  # the swap's old copy beside a complete new S: a full copy of the run
        shutil.copytree(run, tmp_path / "S")
    left = orphan(tmp_path / where.format(pid=dead_pid()), folder)
    keep = tmp_path / "mine.txt"
    keep.write_text("mine")
    assert main(["--quiet", *[a.format(R=run, S=tmp_path / "S", OUT=tmp_path / "OUT") for a in argv]]) == 0, \
        capsys.readouterr().err
    assert not left.exists(), sorted(p.name for p in left.parent.iterdir())
    assert keep.read_text() == "mine"
    assert not [p for p in tmp_path.rglob(".*")], sorted(str(p) for p in tmp_path.rglob(".*"))


def test_outputs_are_readable_by_others_under_umask_022(run_dir: Path, tmp_path: Path):
    """Run folders were created 0700 and TUM files 0600 (mkdtemp, mkstemp): a cluster worker
    running as another user could not read them."""
    old = os.umask(0o022)
    try:
        assert main(["--quiet", "simulate", "fms", "--duration", "5", "--out", str(tmp_path / "S")]) == 0
        assert main(["--quiet", "export", "tum", str(run_dir), "truth", "--out", str(tmp_path / "t.tum")]) == 0
    finally:
        os.umask(old)
    modes = {str(p.relative_to(tmp_path)): stat.S_IMODE(p.stat().st_mode)
             for p in [tmp_path / "S", *(tmp_path / "S").rglob("*"), tmp_path / "t.tum"]}
    want = {k: 0o755 if (tmp_path / k).is_dir() else 0o644 for k in modes}
    assert modes == want, {k: oct(v) for k, v in modes.items()}


# ---------------------------------------------------------------------------------- 3. wrong data


def _log(run_dir: Path) -> pd.DataFrame:
    imu = pd.read_parquet(run_dir / "imu.parquet")
    mag = pd.read_parquet(run_dir / "mag.parquet")
    return imu.merge(mag, on="t", how="left")


TIME_MAP = ('[time]\ncolumn = "t"\nunit = "{unit}"\n[imu]\ngyro = ["gx", "gy", "gz"]\naccel = ["ax", "ay", "az"]\n'
            '[mag]\ncolumns = ["mx", "my", "mz"]\n')


@pytest.mark.parametrize(("fmt", "column", "unit", "words"), [
    ("csv", "ms", "s", ("column 't' read in s", "0.1 Hz", "read in ms, 100 Hz", '[time] unit = "ms"')),
    ("csv", "ms", "ns", ("column 't' read in ns", "1e+08 Hz", "read in ms, 100 Hz", '[time] unit = "ms"')),
    ("csv", "ms", "ms", None),
    ("parquet", "datetime64[ns]", "s", None),
    ("parquet", "datetime64[ms]", "ns", None),
    ("parquet", "datetime64[us]", "ms", None),
    ("parquet", "timedelta64[ns]", "s", None),
], ids=["csv-ms-declared-s", "csv-ms-declared-ns", "csv-ms-declared-ms-valid", "datetime64ns-declared-s",
        "datetime64ms-declared-ns", "datetime64us-declared-ms", "timedelta64ns"])
def test_a_time_column_in_another_unit_than_declared(run_dir: Path, tmp_path: Path, capsys, fmt: str, column: str,
                                                     unit: str, words):
    """Numbers in another unit than declared: the median sample rate names the likely unit, the
    declared unit that fits imports. A datetime or duration column carries its own unit: it is
    converted by its dtype (a declared unit other than s is named as not applied)."""
    df = _log(run_dir)
    t_true = df["t"].to_numpy()
    if column == "ms":
        df["t"] = df["t"] * 1e3
    elif column.startswith("timedelta"):
        df["t"] = pd.to_timedelta(df["t"], unit="s").astype(column)
    else:
        df["t"] = pd.to_datetime(df["t"], unit="s").astype(column)
    src = tmp_path / f"log.{fmt}"
    df.to_csv(src, index=False) if fmt == "csv" else df.to_parquet(src, index=False)
    (tmp_path / "map.toml").write_text(TIME_MAP.format(unit=unit))
    code = main(["--quiet", "import", fmt, str(src), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "O")])
    err = capsys.readouterr().err
    if words is None:
        assert code == 0, err
        t = read_run(tmp_path / "O").t_s
        np.testing.assert_allclose(t - t[0], t_true - t_true[0], atol=1e-6)  # seconds, to the microsecond
        assert (f"[time] unit = '{unit}' not applied" in err) == (column != "ms" and unit != "s"), err
        return
    assert code == 2
    one_error_line(err, *words)
    assert not (tmp_path / "O").exists()


def test_the_declared_unit_is_judged_on_the_imus_rows(run_dir: Path, tmp_path: Path, capsys):
    """A long-format log: each 10 ms cycle writes an IMU row and, 5 and 10 us later, a field and a
    reference row. Over all rows the stamps are 5 us apart; over the IMU's, 10 ms: the declared us
    is right and imports."""
    imu = pd.read_parquet(run_dir / "imu.parquet")
    mag = pd.read_parquet(run_dir / "mag.parquet")
    truth = pd.read_parquet(run_dir / "attitude" / "truth.parquet")
    rows = pd.concat([imu.assign(t=imu["t"] * 1e6), mag.assign(t=mag["t"] * 1e6 + 5.0),
                      truth.assign(t=truth["t"] * 1e6 + 10.0)]).sort_values("t")
    rows.to_csv(tmp_path / "log.csv", index=False)
    (tmp_path / "map.toml").write_text(TIME_MAP.format(unit="us"))
    code = main(["--quiet", "import", "csv", str(tmp_path / "log.csv"), "--map", str(tmp_path / "map.toml"),
                 "--out", str(tmp_path / "O")])
    assert code == 0, capsys.readouterr().err
    run = read_run(tmp_path / "O")
    assert len(run.imu) == len(imu) and np.median(np.diff(run.t_s)) == pytest.approx(0.01)


def _tiny_broad(path: Path, n: int = 600) -> None:
    """A BROAD-layout trial at rest, level (ENU; y magnetic north), all datasets valid."""
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(3)
    dip = np.radians(65.0)
    with h5py.File(path, "w") as f:
        f["imu_gyr"] = rng.normal(0.0, 0.002, (n, 3))
        f["imu_acc"] = np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.02, (n, 3))
        f["imu_mag"] = 48.0 * np.array([0.0, np.cos(dip), -np.sin(dip)]) + rng.normal(0.0, 0.3, (n, 3))
        f["opt_quat"] = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        f["movement"] = np.arange(n) >= n // 3
        f["opt_pos"] = np.zeros((n, 3))
        f.attrs["sampling_rate"] = 285.714


def _broad_edit(path: Path, kind: str) -> None:
    import h5py

    with h5py.File(path, "a") as f:
        if kind == "sampling-rate-1e12":
            f.attrs["sampling_rate"] = 1e12
        elif kind == "opt-quat-x2":
            q = f["opt_quat"][()]
            del f["opt_quat"]
            f["opt_quat"] = 2.0 * q
        elif kind == "movement-yes-no":
            mv = f["movement"][()]
            del f["movement"]
            f["movement"] = np.where(mv, "yes", "no").astype("S3")


@pytest.mark.parametrize(("kind", "words"), [
    ("valid", None),
    ("sampling-rate-1e12", ("t.hdf5", "Hz")),
    ("opt-quat-x2", ("t.hdf5", "'opt_quat' row 0 has norm 2")),
    ("movement-yes-no", ("t.hdf5", "'movement' holds")),
])
def test_broad_values_through_import(tmp_path: Path, capsys, kind: str, words):
    """tests/datasets/test_broad.py checks import_broad's InputError; this is `ahrsref import broad`."""
    src = tmp_path / "t.hdf5"
    _tiny_broad(src)
    _broad_edit(src, kind)
    code = main(["--quiet", "import", "broad", str(src), "--out", str(tmp_path / "B")])
    err = capsys.readouterr().err
    if words is None:
        assert code == 0, err
        return
    assert code == 2
    one_error_line(err, *words)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.hdf5"]


@pytest.mark.slow
def test_tune_failed_points_and_resume(sim, tmp_path: Path, capsys):
    """Every point fails on G2 (its reference is lost after row 5: score inf). summary.json is
    strict JSON (no NaN literal), and --resume reads the failed rows back as inf: the scores,
    the best points and the parameter importance are as before."""
    runs = [write_run(sim("fms", s, 20.0).run, tmp_path / f"G{s}") for s in (2, 3)]
    truth = pd.read_parquet(runs[1] / "attitude" / "truth.parquet")
    truth.loc[5:, ["qw", "qx", "qy", "qz"]] = np.nan
    truth.to_parquet(runs[1] / "attitude" / "truth.parquet", index=False)
    (tmp_path / "grid.toml").write_text('objective = "spec"\n[grid]\nsigma_mag_rad = [0.02, 0.05]\n')
    argv = ["--quiet", "tune", *map(str, runs), "--grid", str(tmp_path / "grid.toml"), "--reference", "truth",
            "--out", str(tmp_path / "T"), "--workers", "1"]

    def strict(path: Path) -> dict:
        return json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in {path.name}"))

    assert main(argv) == 0, capsys.readouterr().err
    first = strict(tmp_path / "T" / "summary.json")
    scores = pd.read_csv(tmp_path / "T" / "results.csv")["score"].tolist()
    assert sum(math.isinf(s) for s in scores) == 2 and not any(math.isnan(s) for s in scores), scores
    assert all(math.isfinite(v) for v in first["importance"].values()), first["importance"]
    assert main([*argv, "--resume"]) == 0, capsys.readouterr().err
    again = strict(tmp_path / "T" / "summary.json")
    assert again["resumed"] == 4 and again["ran_now"] == 0
    drop = ("resumed", "ran_now")
    assert {k: v for k, v in again.items() if k not in drop} == {k: v for k, v in first.items() if k not in drop}
    assert pd.read_csv(tmp_path / "T" / "results.csv")["score"].tolist() == scores
