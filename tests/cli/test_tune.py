"""`ahrsref tune`: a sweep that finds a known parameter, and Dask: a real scheduler and worker
on 127.0.0.1, a worker killed mid-sweep, resume, failures as rows, bad sweeps refused (the
grid files and one task: tests/pipelines/test_tune.py)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ahrsref.cli import main

EXE = str(Path(sys.executable).with_name("ahrsref"))


@pytest.mark.slow
def test_sweep_finds_the_declination(tune_runs, grid_file, tmp_path: Path, capsys):
    """The synthetic case makes declination 7 deg best: the sweep finds 7.5 (grid step 2.5)."""
    runs = tune_runs(tmp_path)
    grid = grid_file(tmp_path, 'reference = "truth"\n[grid]\ndeclination_deg = [0.0, 2.5, 5.0, 7.5, 10.0]\n')
    assert main(["--quiet", "tune", *runs, "--grid", str(grid), "--out", str(tmp_path / "out"),
                 "--workers", "2"]) == 0
    df = pd.read_parquet(tmp_path / "out" / "results.parquet")
    assert len(df) == 10 and df["key"].is_unique  # one row per task
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["best_mean"]["params"]["declination_deg"] == 7.5
    assert (tmp_path / "out" / "score_vs_params.png").stat().st_size > 5000
    assert "best mean score" in capsys.readouterr().out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _wait_for(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.is_file() else 0


@pytest.mark.slow
def test_real_scheduler_and_worker_lost_mid_sweep(tune_runs, grid_file, tmp_path: Path):
    """A sweep through --scheduler on a real scheduler and worker; the worker is
    killed mid-sweep, a new one joins, and every task ends with exactly one row."""
    runs = tune_runs(tmp_path, n=2)
    grid = grid_file(tmp_path, 'reference = "truth"\n[grid]\ndeclination_deg = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]\n'
                               "sigma_mag_rad = [0.02, 0.05]\n")  # 12 points x 2 runs = 24 tasks
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                    tmp_path / "scheduler.log")]
    worker_args = ["worker", addr, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                   "--local-directory", str(tmp_path / "dask-worker")]
    tune = None
    try:
        procs.append(_start(worker_args, tmp_path / "worker1.log"))
        out = tmp_path / "out"
        tune = subprocess.Popen([EXE, "--quiet", "tune", *runs, "--grid", str(grid), "--out", str(out),
                                 "--scheduler", addr], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for(lambda: _lines(out / "results.jsonl") >= 3, 120, "the first results")
        before = _lines(out / "results.jsonl")
        _stop(procs[1])  # the worker dies mid-sweep
        assert before < 24, "the sweep finished before the worker could be killed"
        procs.append(_start(worker_args, tmp_path / "worker2.log"))
        stdout, stderr = tune.communicate(timeout=300)
        assert tune.returncode == 0, stderr
        rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        keys = [r["key"] for r in rows]
        assert len(keys) == 24 and len(set(keys)) == 24  # nothing lost, nothing twice
        df = pd.read_csv(out / "results.csv")
        assert len(df) == 24 and df["key"].is_unique
        assert "24 tasks (24 run now" in stdout
    finally:
        if tune is not None and tune.poll() is None:
            tune.kill()
        for p in procs:
            _stop(p)


@pytest.mark.slow
def test_resume_skips_finished_tasks(tune_runs, grid_file, tmp_path: Path, capsys):
    runs = tune_runs(tmp_path, n=1)
    grid = grid_file(tmp_path, 'reference = "truth"\n[grid]\ndeclination_deg = [0.0, 5.0, 7.5, 10.0]\n')
    out = tmp_path / "out"
    args = ["--quiet", "tune", *runs, "--grid", str(grid), "--out", str(out), "--workers", "1"]
    assert main(args) == 0
    full = pd.read_csv(out / "results.csv")
    log = out / "results.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:2]) + "\n" + lines[2][:20])  # two rows kept, a third cut mid-line
    capsys.readouterr()
    assert main(args) == 2  # results there: refused without --resume
    assert "give --resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0
    assert "4 tasks (2 run now, 2 from earlier results)" in capsys.readouterr().out
    again = pd.read_csv(out / "results.csv")
    pd.testing.assert_frame_equal(full.drop(columns=["seconds"]), again.drop(columns=["seconds"]))


@pytest.mark.slow
def test_failures_are_rows_and_bad_sweeps_refused(tune_runs, grid_file, tmp_path: Path, capsys):
    """Fixes from review: a point that fails is a row (score inf), not the end of
    the sweep; a run given twice, another sweep's results, a dead scheduler and
    a bad --workers are refused with one line."""
    runs = tune_runs(tmp_path, n=1)
    out = tmp_path / "out"
    grid = grid_file(tmp_path, 'reference = "truth"\n[grid]\ndeclination_deg = [0.0, 7.5]\n')
    (Path(runs[0]) / "attitude" / "truth.parquet").rename(Path(runs[0]) / "attitude" / "truth2.parquet")
    bad = grid_file(tmp_path, 'reference = "truth2"\n[grid]\ndeclination_deg = [0.0, 7.5]\n', "bad.toml")
    assert main(["--quiet", "tune", runs[0], "--grid", str(bad), "--out", str(out), "--workers", "1"]) == 0
    df = pd.read_csv(out / "results.csv")
    assert len(df) == 2 and df["score"].notna().all()
    for args, match in (([runs[0], runs[0], "--grid", str(bad)], "a run is given twice"),
                        ([runs[0], "--grid", str(grid), "--resume"], "no attitude table 'truth'"),
                        ([runs[0], "--grid", str(bad), "--workers", "0"], "--workers 0: expected at least 1")):
        capsys.readouterr()
        assert main(["--quiet", "tune", *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert match in err[-1], err
    other = grid_file(tmp_path, 'reference = "truth2"\n[grid]\ndeclination_deg = [0.0, 5.0]\n', "other.toml")
    capsys.readouterr()
    assert main(["--quiet", "tune", runs[0], "--grid", str(other), "--out", str(out), "--resume"]) == 2
    assert "results are of another sweep" in capsys.readouterr().err
    capsys.readouterr()
    assert main(["--quiet", "tune", runs[0], "--grid", str(bad), "--out", str(tmp_path / "o2"),
                 "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "cannot reach a Dask scheduler" in err[-1]
    assert not (tmp_path / "o2" / "results.jsonl").exists()
