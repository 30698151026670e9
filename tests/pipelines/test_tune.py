"""EKF tuning sweeps: grid and random-search files, and one task of a loose filter scored."""

from __future__ import annotations

from pathlib import Path

import pytest

from ahrsref.errors import InputError
from ahrsref.pipelines.tune import _earlier_rows, build_tasks, failed_row, load_grid, run_task


def test_grid_file(grid_file, tmp_path: Path):
    g = load_grid(grid_file(tmp_path, 'reference = "truth"\n[fixed]\nuse_speed = false\n'
                                      "[grid]\nsigma_mag_rad = [0.02, 0.05]\ngslave_factor = [1.0, 10.0, 30.0]\n"))
    assert len(g.points) == 6 and all(p["use_speed"] is False for p in g.points) and g.reference == "truth"
    r = load_grid(grid_file(tmp_path, "[random]\npoints = 40\nseed = 3\n[random.ranges]\n"
                                      "sigma_accel_rad = [0.01, 0.2]\ngyro_noise_rad_s_rthz = {log = [1e-4, 1e-2]}\n"))
    vals = [p["gyro_noise_rad_s_rthz"] for p in r.points]
    assert len(r.points) == 40 and min(vals) >= 1e-4 and max(vals) <= 1e-2
    assert sum(v < 1e-3 for v in vals) > 10  # log-uniform: about half below the geometric middle
    for bad, match in (("[grid]\nnope = [1.0]\n", "unknown EKF parameter 'nope'"),
                       ("[grid]\nsigma_mag_rad = [-1.0]\n", "expected a positive number"),
                       ("[grid]\nsigma_mag_rad = 0.1\n", "expected a non-empty list"),
                       ("[random]\npoints = 5\n[random.ranges]\nsigma_mag_rad = [1.0, 0.5]\n", "low < high"),
                       ('objective = "best"\n[grid]\nsigma_mag_rad = [0.1]\n', "objective 'best'"),
                       ("[grid]\nsigma_mag_rad = [0.1]\n[random]\npoints = 2\n", "exactly one of")):
        with pytest.raises(InputError, match=match):
            load_grid(grid_file(tmp_path, bad))


def test_a_diverging_point_scores_inf(tune_runs, grid_file, tmp_path: Path):
    runs = tune_runs(tmp_path, n=1)
    grid = load_grid(grid_file(tmp_path, 'reference = "truth"\n[grid]\nsigma_accel_rad = [10.0]\n'
                                         "initial_attitude_sigma_rad = [4.0]\ngyro_noise_rad_s_rthz = [1.0]\n"))
    row = run_task(build_tasks(runs, grid, "truth")[0])
    assert row["score"] > 1.0  # a filter this loose misses the spec (or diverges: inf), and never wins


def test_any_exception_is_a_row_and_resume_keeps_failed_rows(tune_runs, grid_file, tmp_path: Path, monkeypatch):
    """Any exception in a task is a failed row (score inf, the one-line error); --resume keeps failed
    rows unless --retry-failed (KilledWorker and other gather errors: tests/cli/test_tune.py)."""
    import json
    import math

    import ahrsref.filters.ekf as ekf

    runs = tune_runs(tmp_path, n=1)
    grid = load_grid(grid_file(tmp_path, 'reference = "truth"\n[grid]\nsigma_mag_rad = [0.05, 0.1]\n'))
    tasks = build_tasks(runs, grid, "truth")

    def boom(*args, **kwargs):
        raise ZeroDivisionError("boom\nmore")

    monkeypatch.setattr(ekf, "replay", boom)
    row = run_task(tasks[0])
    assert row["score"] == math.inf and row["error"] == "ZeroDivisionError: boom" and row["sigma_mag_rad"] == 0.05
    lost = failed_row(tasks[1], "KilledWorker: gone")
    assert lost["error"] == "KilledWorker: gone" and math.isnan(lost["seconds"])
    log = tmp_path / "results.jsonl"
    log.write_text(json.dumps({**row, "score": None}) + "\n" + json.dumps({**lost, "score": 1.0, "error": ""}) + "\n")
    kept = _earlier_rows(log, tmp_path / "sweep.json", tmp_path, True, False, None)
    assert set(kept) == {tasks[0]["key"], tasks[1]["key"]}
    assert kept[tasks[0]["key"]]["score"] == math.inf  # JSON's null read back as the failed row's inf
    # the summary of rows with failed points is strict JSON (no NaN or Infinity literals), and the
    # same before and after a resume (inf both times: the parameter importance does not move)
    from ahrsref.pipelines.inputs import json_safe
    from ahrsref.pipelines.tune import summarise

    rows = [row, {**lost, "score": 1.0, "error": "", "samples": 10}]
    again = summarise(list(kept.values()), grid.names)
    first = summarise(rows, grid.names)
    json.loads(json.dumps(json_safe(first), allow_nan=False), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    def strict(summary: dict) -> str:
        return json.dumps(json_safe(summary), allow_nan=False, sort_keys=True)

    assert strict(again) == strict(first)
    retried = _earlier_rows(log, tmp_path / "sweep.json", tmp_path, True, True, None)
    assert set(retried) == {tasks[1]["key"]}


#: A task that kills its worker for point 0 (in a "__main__" namespace: Dask pickles it by value).
DIES = """
def dies(task):
    import os

    from ahrsref.pipelines.tune import run_task

    if task["point"] == 0:
        os._exit(1)
    return run_task(task)
"""


@pytest.mark.slow
def test_a_killed_worker_is_a_failed_row_and_retried_only_if_asked(tune_runs, grid_file, tmp_path: Path):
    """The sweep survives a KilledWorker: a row (score inf, the error); --resume keeps it, --resume
    --retry-failed runs it again."""
    import math

    import dask
    import distributed  # noqa: F401  (its config is loaded before the override, which then restores it)

    from ahrsref.pipelines.tune import sweep

    runs = tune_runs(tmp_path, n=1)
    tasks = build_tasks(runs, load_grid(grid_file(tmp_path, 'reference = "truth"\n[grid]\n'
                                                            "sigma_mag_rad = [0.05, 0.1]\n")), "truth")
    ns: dict = {"__name__": "__main__"}
    exec(DIES, ns)
    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        rows, ran = sweep(tasks, out, workers=1, task_fn=ns["dies"])
    assert ran == 2 and [r["point"] for r in sorted(rows, key=lambda r: r["point"])] == [0, 1]
    lost = next(r for r in rows if r["point"] == 0)
    assert lost["error"].startswith("KilledWorker") and lost["score"] == math.inf
    n_failed = sum(bool(r["error"]) for r in rows)  # point 1 too when it was queued on the dying worker
    assert sweep(tasks, out, workers=1, resume=True)[1] == 0  # the failed rows are kept
    rows, ran = sweep(tasks, out, workers=1, resume=True, retry_failed=True)
    assert ran == n_failed and all(not r["error"] for r in rows) and len(rows) == 2
