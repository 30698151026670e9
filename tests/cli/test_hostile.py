"""Hostile and careless input (issue 15): every case ends in exit 0 or 2 with one line naming the
problem, never a traceback or a signal, and nothing outside the requested output changes.

The reproductions start from a short simulated fms run, as the issue's did; each case changes a
copy. `test_fuzz.py` generates such inputs at random.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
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


def one_error_line(capsys, *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if not line.startswith("warning:")]
    assert len(errors) == 1, err
    assert "Traceback" not in errors[0] and ": error: " in errors[0], errors[0]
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


def test_a_field_in_milliseconds_against_an_imu_in_seconds(run_dir: Path, capsys):
    mag = pd.read_parquet(run_dir / "mag.parquet")
    mag["t"] = mag["t"] * 1e3
    mag.to_parquet(run_dir / "mag.parquet")
    assert main(["--quiet", "smooth", str(run_dir)]) == 2
    one_error_line(capsys, "mag.parquet", "if t is in ms")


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
    assert np.degrees(np.abs(imu[["gx", "gy", "gz"]].to_numpy())).max() < 40.0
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


@pytest.mark.parametrize("profile", ["static", "kinematic", "fms"])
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


def test_the_field_time_check_passes_real_data(broad_dir: Path):
    """No false alarm on real logs: every BROAD trial and the field as recorded; the trials whose
    motion decides it are caught when their field is stamped 90 s late."""
    from ahrsref.datasets.broad import import_broad
    from ahrsref.datasets.validate import check_mag_time
    from ahrsref.errors import InputError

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
