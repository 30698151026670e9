"""Tuning sweeps of the EKF over runs, scored against a reference, on Dask.

A task is one (run, parameter point): replay the EKF with those parameters
(`ahrsref.filters.ekf.replay`, with the run's calibration.json when it has
one) and score its arrays against the run's ``reference`` table
(`ahrsref.eval.score.score_tracks`; nothing is added to the run). Tasks are pure: the same task gives the same
row, so a task lost with a worker is simply run again, and a finished task is
never run twice on ``--resume``.

Failures are rows, never the end of the sweep: a task whose filter or run
fails (any exception in the task), and a task whose result cannot be had
(``KilledWorker`` when the workers it ran on died, e.g. over their memory
limit; a cancelled future; any exception from gathering it), ends as a row
with ``score`` inf and ``error`` the one-line ``type: message``. ``--resume``
keeps those failed rows as they are (a failure of the same inputs would be
the same) and runs only the tasks without a row; ``--resume --retry-failed``
runs the failed ones again too.

Grid file (TOML)::

    reference = "smoothed"      # optional; --reference overrides it
    objective = "spec"          # "spec" (default) or "total_rms"

    [fixed]                     # optional: the same for every point
    use_speed = false

    [grid]                      # lists: their cartesian product
    sigma_mag_rad = [0.02, 0.05, 0.1]
    gslave_factor = [1.0, 10.0, 30.0]

    [random]                    # or (instead of [grid]) a random search
    points = 50
    seed = 1
    [random.ranges]             # [low, high] uniform, or {log = [low, high]}
    sigma_accel_rad = [0.01, 0.2]
    gyro_noise_rad_s_rthz = {log = [1e-4, 1e-2]}

Objective (the ``score`` column, lower is better): ``spec`` is the worst of
roll RMS / roll-pitch limit, pitch RMS / roll-pitch limit and heading RMS /
heading limit, so a score under 1 meets the spec on RMS; ``total_rms`` is
the RMS of the total attitude error in degrees.

`tune` (= `prepare_tune` + `run_tune`) is the whole ``ahrsref tune``: checks
before any work is sent out, the sweep, and the final files (results.parquet,
results.csv, summary.json, score_vs_params.png, report.md), all moved in
together once built.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ahrsref.config import read_toml
from ahrsref.errors import InputError
from ahrsref.filters.ekf import EkfParams, check_params
from ahrsref.outputs import check_out
from ahrsref.pipelines.cluster import one_line
from ahrsref.pipelines.inputs import json_safe, run_calibration

OBJECTIVES = ("spec", "total_rms")
#: Most points one grid or random search may have, and most tasks (points x runs) a sweep takes.
MAX_POINTS = 100_000
MAX_TASKS = 100_000


def _no_overlap(src: Path, fixed: dict[str, Any], names: list[str]) -> None:
    both = sorted(set(fixed) & set(names))
    if both:
        raise InputError(f"{src}: {both[0]} is both in [fixed] and swept (expected one place)")


@dataclass
class Grid:
    """The points of a sweep and how they are scored."""

    points: list[dict[str, Any]]
    names: list[str]
    reference: str | None
    objective: str

    def fingerprint(self, runs: list[str], reference: str) -> str:
        """What a resumed sweep must share with the first one."""
        blob = json.dumps({"points": self.points, "objective": self.objective, "reference": reference,
                           "runs": sorted(str(Path(r).resolve()) for r in runs)}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()


def _grid_points(src: Path, spec: dict[str, Any], fixed: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """The cartesian product of ``[grid]`` (with ``[fixed]``) and the swept names."""
    points: list[dict[str, Any]] = []
    grid = spec["grid"]
    if not isinstance(grid, dict) or not grid:
        raise InputError(f"{src}: [grid] must list values for at least one parameter")
    names = list(grid)
    for name in names:
        if not isinstance(grid[name], list) or not grid[name]:
            raise InputError(f"{src}: grid.{name} = {grid[name]!r}, expected a non-empty list of values")
    n_points = math.prod(len(grid[n]) for n in names)
    if n_points > MAX_POINTS:
        raise InputError(f"{src}: the grid has {n_points} points, at most {MAX_POINTS} are taken")
    _no_overlap(src, fixed, names)
    for combo in itertools.product(*(grid[n] for n in names)):
        points.append({**fixed, **dict(zip(names, combo, strict=True))})
    seen = {json.dumps(p_, sort_keys=True) for p_ in points}
    if len(seen) != len(points):
        raise InputError(f"{src}: the grid repeats a value (two points would be the same)")
    return points, names


def _random_points(src: Path, spec: dict[str, Any],
                   fixed: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """``[random]``: points drawn uniformly (or log-uniformly) in ``[random.ranges]``, with ``[fixed]``."""
    points: list[dict[str, Any]] = []
    rnd = spec["random"]
    if not isinstance(rnd, dict):
        raise InputError(f"{src}: [random] must be a table with points, seed and [random.ranges]")
    extra = set(rnd) - {"points", "seed", "ranges"}
    if extra:
        raise InputError(f"{src}: unknown key random.{sorted(extra)[0]} (expected points, seed, ranges)")
    n_pts, seed, ranges = rnd.get("points"), rnd.get("seed", 0), rnd.get("ranges")
    if not isinstance(n_pts, int) or isinstance(n_pts, bool) or not 1 <= n_pts <= MAX_POINTS:
        raise InputError(f"{src}: random.points = {n_pts!r}, expected a whole number from 1 to {MAX_POINTS}")
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise InputError(f"{src}: random.seed = {seed!r}, expected a whole number")
    if not isinstance(ranges, dict) or not ranges:
        raise InputError(f"{src}: [random.ranges] must give [low, high] for at least one parameter")
    defaults = EkfParams()
    for name in ranges:
        d = getattr(defaults, name, None)
        if d is None:
            check_params({name: 1.0}, str(src))  # names the unknown parameter
        if isinstance(d, bool | int):
            raise InputError(f"{src}: random.ranges.{name}: a whole-number or true/false parameter cannot be "
                             "drawn at random (put it in [grid] or [fixed])")
    _no_overlap(src, fixed, list(ranges))
    rng = np.random.default_rng(seed)
    names = list(ranges)
    draws: dict[str, np.ndarray] = {}
    for name, rg in ranges.items():
        log = isinstance(rg, dict) and list(rg) == ["log"]
        lo_hi = rg["log"] if log else rg
        if not (isinstance(lo_hi, list) and len(lo_hi) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in lo_hi)
                and lo_hi[0] < lo_hi[1] and (not log or lo_hi[0] > 0)):
            raise InputError(f"{src}: random.ranges.{name} = {rg!r}, expected [low, high] with low < high "
                             "(or {log = [low, high]} with 0 < low)")
        lo, hi = float(lo_hi[0]), float(lo_hi[1])
        for end in (lo, hi):  # both ends within the parameter's physical range
            check_params({name: end}, f"{src}: random.ranges.{name}")
        u = rng.uniform(0.0, 1.0, n_pts)
        draws[name] = np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo)
    for i in range(n_pts):
        points.append({**fixed, **{n: float(draws[n][i]) for n in names}})
    return points, names


def load_grid(path: str | os.PathLike[str]) -> Grid:
    """Read and check a grid file (see the module docs)."""
    src = Path(path)
    spec = read_toml(src, "grid")
    known = {"reference", "objective", "fixed", "grid", "random"}
    for key in spec:
        if key not in known:
            raise InputError(f"{src}: unknown key {key!r} (expected {', '.join(sorted(known))})")
    objective = spec.get("objective", "spec")
    if objective not in OBJECTIVES:
        raise InputError(f"{src}: objective {objective!r}, expected one of {', '.join(OBJECTIVES)}")
    reference = spec.get("reference")
    if reference is not None and not isinstance(reference, str):
        raise InputError(f"{src}: reference {reference!r}, expected an attitude table name")
    fixed = spec.get("fixed", {})
    if not isinstance(fixed, dict):
        raise InputError(f"{src}: [fixed] must be a table of parameter = value")
    if ("grid" in spec) == ("random" in spec):
        raise InputError(f"{src}: give exactly one of [grid] or [random]")
    points, names = _grid_points(src, spec, fixed) if "grid" in spec else _random_points(src, spec, fixed)
    for pt in points:
        check_params(pt, str(src))  # every point is a valid EkfParams
    return Grid(points=points, names=names, reference=reference, objective=objective)


def task_key(run_dir: str, params: dict[str, Any], reference: str, objective: str) -> str:
    """A stable key of a task (its inputs, the run's calibration.json included), for Dask and for resuming."""
    cal = Path(run_dir) / "calibration.json"
    cal_hash = hashlib.sha1(cal.read_bytes()).hexdigest() if cal.is_file() else ""
    blob = json.dumps({"run": str(Path(run_dir).resolve()), "params": params, "reference": reference,
                       "objective": objective, "calibration": cal_hash}, sort_keys=True)
    return "tune-" + hashlib.sha1(blob.encode()).hexdigest()[:20]


def objective_value(stats: dict[str, Any], objective: str, roll_pitch_limit: float = 1.0,
                    heading_limit: float = 3.0) -> float:
    if objective == "total_rms":
        return float(stats["total"]["rms"])
    return float(max(stats["roll"]["rms"] / roll_pitch_limit, stats["pitch"]["rms"] / roll_pitch_limit,
                     stats["heading"]["rms"] / heading_limit))


def _task_row(task: dict[str, Any]) -> dict[str, Any]:
    run_dir = Path(task["run"])
    row: dict[str, Any] = {"key": task["key"], "run": run_dir.name, "run_dir": str(run_dir),
                           "point": task["point"]}
    row.update(task["params"])  # a column per parameter, named as the parameter (DESIGN.md)
    return row


def failed_row(task: dict[str, Any], error: Exception | str, seconds: float = math.nan) -> dict[str, Any]:
    """The row of a task that gave no score: the filter's own error (its message), any other exception
    in the task, or the cluster's (``KilledWorker: ...`` when its workers died): score inf."""
    row = _task_row(task)
    row.update({"samples": 0, "spec_pass": False, "score": math.inf, "error": str(error), "seconds": seconds})
    return row


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Replay and score one (run, point): the row of the results table."""
    import warnings

    from ahrsref.datasets.run import read_run
    from ahrsref.errors import AhrsrefError, AhrsrefWarning
    from ahrsref.eval.score import Track, score_tracks, track
    from ahrsref.filters.ekf import replay

    t0 = time.perf_counter()
    row = _task_row(task)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", AhrsrefWarning)  # the parent checked the runs already
            run = read_run(Path(task["run"]))
            cal, _ = run_calibration(task["run"])
            res = replay(run, check_params(task["params"], "grid"), cal)
            sc = score_tracks(run, Track.from_table("replay", res.table()), track(run, task["reference"]))
    except Exception as exc:  # a point (or run) that fails is a result, not the end of the sweep
        return failed_row(task, exc if isinstance(exc, AhrsrefError) else one_line(exc), time.perf_counter() - t0)
    for axis, st in sc.stats.items():
        for stat in ("rms", "max_abs", "mean"):
            row[f"{axis}_{stat}"] = st[stat]
    row["samples"] = sc.samples
    row["spec_pass"] = sc.passed
    # a point that left samples unscored (diverged, NaN) cannot win
    row["score"] = objective_value(sc.stats, task["objective"]) if sc.samples >= 0.99 * len(sc.t_s) else math.inf
    row["error"] = ""
    row["seconds"] = time.perf_counter() - t0
    return row


def build_tasks(runs: list[str], grid: Grid, reference: str) -> list[dict[str, Any]]:
    """One task per (run, point); run paths made absolute (workers may start elsewhere)."""
    resolved = [str(Path(r).resolve()) for r in runs]
    if len(set(resolved)) != len(resolved):
        raise InputError("tune: a run is given twice")
    if len(resolved) * len(grid.points) > MAX_TASKS:
        raise InputError(f"tune: {len(resolved)} runs x {len(grid.points)} points = "
                         f"{len(resolved) * len(grid.points)} tasks, at most {MAX_TASKS} are taken")
    tasks = []
    for run_dir in resolved:
        for i, pt in enumerate(grid.points):
            tasks.append({"run": str(run_dir), "point": i, "params": pt, "reference": reference,
                          "objective": grid.objective, "key": task_key(str(run_dir), pt, reference, grid.objective)})
    return tasks


def read_done(path: Path) -> dict[str, dict[str, Any]]:
    """Rows already in ``results.jsonl`` by key (a last line cut by an interruption is ignored)."""
    done: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return done
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and {"key", "run_dir", "point", "score"} <= set(row):
            if row["score"] is None:  # JSON has no inf: a failed row's score was written as null
                row["score"] = math.inf
            done[row["key"]] = row
    return done


def _earlier_rows(log: Path, stamp: Path, out_dir: Path, resume: bool, retry_failed: bool,
                  fingerprint: str | None) -> dict[str, dict[str, Any]]:
    """The rows a sweep goes on with: none without ``resume``; else those of ``results.jsonl``, less the
    failed ones (``error`` set) when ``retry_failed``."""
    if log.exists() and not resume:
        raise InputError(f"{out_dir}: holds results of a sweep (results.jsonl); give --resume to go on with it, "
                         "or another --out")
    if resume and stamp.is_file() and fingerprint and \
            json.loads(stamp.read_text(encoding="utf-8")).get("fingerprint") != fingerprint:
        raise InputError(f"{out_dir}: its results are of another sweep (other runs, grid, reference or "
                         "objective); resume only the same sweep, or give another --out")
    done = read_done(log) if resume else {}
    if retry_failed:
        done = {k: r for k, r in done.items() if not r.get("error")}
    return done


def sweep(tasks: list[dict[str, Any]], out_dir: Path, scheduler: str | None = None, resume: bool = False,
          workers: int | None = None, on_row: Any = None, fingerprint: str | None = None,
          retry_failed: bool = False, task_fn: Any = None) -> tuple[list[dict[str, Any]], int]:
    """Run ``tasks`` on Dask, appending each row to ``out_dir/results.jsonl`` as it arrives. Returns
    (all rows, how many tasks ran now). Every task ends as a row: one whose result cannot be had (its
    workers died: ``KilledWorker``, cancelled, or any other exception) is a failed row (score inf, the
    one-line error), never the end of the sweep. ``resume`` keeps the rows there (failed ones too, unless
    ``retry_failed``) and runs only the others. ``task_fn``: what runs a task (default `run_task`)."""
    from ahrsref.pipelines.cluster import completed, open_client
    from ahrsref.progress import progress

    log, stamp = out_dir / "results.jsonl", out_dir / "sweep.json"
    done = _earlier_rows(log, stamp, out_dir, resume, retry_failed, fingerprint)
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected at least 1")
    todo = [t for t in tasks if t["key"] not in done]
    with open_client(scheduler, workers) as client:
        out_dir.mkdir(parents=True, exist_ok=True)
        if fingerprint:
            stamp.write_text(json.dumps({"fingerprint": fingerprint}) + "\n", encoding="utf-8")
        if resume and log.exists():  # keep the valid rows only: a line cut by an interruption goes
            log.write_text("".join(json.dumps(json_safe(r), allow_nan=False) + "\n" for r in done.values()),
                           encoding="utf-8")
        by_key = {t["key"]: t for t in todo}
        futures = [client.submit(task_fn or run_task, t, key=t["key"], pure=True, retries=3) for t in todo]
        with log.open("a", encoding="utf-8") as fh:
            for fut, row, error in progress(completed(futures), "tune", total=len(futures), unit="task"):
                if error is not None:
                    row = failed_row(by_key[fut.key], error)
                if row["key"] in done:
                    continue
                done[row["key"]] = row
                fh.write(json.dumps(json_safe(row), allow_nan=False) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
                if on_row is not None:
                    on_row(row)
    keys = [t["key"] for t in tasks]
    return [done[k] for k in keys if k in done], len(todo)


def summarise(rows: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """The best point over all runs by mean score and by worst-case score."""
    import pandas as pd

    df = pd.DataFrame(rows)
    per_point = df.groupby("point")["score"].agg(["mean", "max", "count"]).reset_index()
    def best(col: str) -> Any:
        vals = per_point[col].to_numpy(dtype=float)
        vals = np.where(np.isfinite(vals), vals, np.inf)  # NaN (or failed) never wins
        return per_point.iloc[int(np.argmin(vals))]

    best_mean = best("mean")
    best_worst = best("max")

    def params_of(point: int) -> dict[str, Any]:
        r = df[df["point"] == point].iloc[0]
        return {n: json_safe(r[n]) for n in names if n in r}

    importance = {}
    for n in names:
        col = n
        if col in df and df[col].nunique() > 1:
            finite = df["score"].where(np.isfinite(df["score"].to_numpy(dtype=float)))  # failed points (inf) out
            importance[n] = float(finite.groupby(df[col]).mean().std())
    return {"tasks": len(df), "points": int(per_point.shape[0]), "runs": int(df["run_dir"].nunique()),
            "best_mean": {"point": int(best_mean["point"]), "mean_score": float(best_mean["mean"]),
                          "worst_score": float(best_mean["max"]), "params": params_of(int(best_mean["point"]))},
            "best_worst_case": {"point": int(best_worst["point"]), "mean_score": float(best_worst["mean"]),
                                "worst_score": float(best_worst["max"]),
                                "params": params_of(int(best_worst["point"]))},
            "importance": dict(sorted(importance.items(), key=lambda kv: -kv[1]))}


# ---------------------------------------------------------------------------
# the whole sweep: checks before any work is sent out, the sweep, the final files
# ---------------------------------------------------------------------------


@dataclass
class TunePlan:
    """A checked sweep, ready to run: its grid, reference, tasks and output folder."""

    grid: Grid
    reference: str
    runs: list[str]
    tasks: list[dict[str, Any]]
    out: Path


@dataclass
class TuneResult:
    """A finished sweep: one row per task (sorted by run and point), the summary and the files."""

    plan: TunePlan
    rows: Any  # pandas DataFrame
    summary: dict[str, Any]
    ran: int
    files: list[Path]

    @property
    def failed(self) -> Any:
        """The rows of tasks whose filter failed (score inf, ``error`` set)."""
        df = self.rows
        return df[df["error"].fillna("").astype(str) != ""] if "error" in df else df.iloc[:0]


def _check_runs(runs: list[str], reference: str, out: Path) -> None:
    """Every run, its calibration and its reference are checked before any work is sent out."""
    from ahrsref.datasets.run import read_attitude, read_run

    check_out(out, "folder", runs=runs)
    for r in runs:
        run = read_run(Path(r))
        if run.mag is None:
            raise InputError(f"{r}/mag.parquet: not found (the EKF needs a magnetometer for its heading)")
        read_attitude(Path(r), reference)
        run_calibration(r)


def prepare_tune(runs: list[str | os.PathLike[str]], grid_path: str | os.PathLike[str],
                 out: str | os.PathLike[str], reference: str | None = None) -> TunePlan:
    """Read the grid, check every run (readable, with a field, the reference and a valid calibration),
    build the tasks. ``reference``: the table to score against (default the grid's, else ``smoothed``)."""
    grid = load_grid(grid_path)
    ref = reference or grid.reference or "smoothed"
    run_dirs = [str(r) for r in runs]
    out_dir = Path(out)
    _check_runs(run_dirs, ref, out_dir)
    tasks = build_tasks(run_dirs, grid, ref)
    return TunePlan(grid=grid, reference=ref, runs=run_dirs, tasks=tasks, out=out_dir)


def tune_report_md(summary: dict[str, Any], reference: str, objective: str) -> str:
    """The sweep's report.md."""
    bm, bw = summary["best_mean"], summary["best_worst_case"]
    lines = ["# ahrsref tune", "",
             f"{summary['tasks']} tasks: {summary['points']} points x {summary['runs']} runs, against "
             f"`{reference}`; objective `{objective}` (lower is better).", "",
             f"- best mean score {bm['mean_score']:.4f} (worst run {bm['worst_score']:.4f}): {bm['params']}",
             f"- best worst case {bw['worst_score']:.4f} (mean {bw['mean_score']:.4f}): {bw['params']}",
             f"- parameter importance (std of the mean score over its values): {summary['importance']}", "",
             "![score](score_vs_params.png)", "",
             "Rows: `results.parquet` / `results.csv` (one per run and point: parameters, metrics, score)."]
    return "\n".join(lines) + "\n"


def write_tune_outputs(df: Any, summary: dict[str, Any], plan: TunePlan) -> list[Path]:
    """results.parquet / .csv, summary.json, score_vs_params.png and report.md, built aside and moved
    into the output folder together (each file replaced atomically)."""
    from ahrsref.atomic import staged_files
    from ahrsref.eval.plots import tune_plot

    names = ("results.parquet", "results.csv", "summary.json", "score_vs_params.png", "report.md")
    with staged_files(plan.out) as tmp:
        df.to_parquet(tmp / names[0], index=False)
        df.to_csv(tmp / names[1], index=False)
        (tmp / names[2]).write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n", encoding="utf-8")
        tune_plot(df, list(summary["importance"]) or plan.grid.names, tmp / names[3])
        (tmp / names[4]).write_text(tune_report_md(summary, plan.reference, plan.grid.objective), encoding="utf-8")
    return [plan.out / n for n in names]


def run_tune(plan: TunePlan, scheduler: str | None = None, workers: int | None = None,
             resume: bool = False, retry_failed: bool = False) -> TuneResult:
    """Run a prepared sweep on Dask (`sweep`) and write its final files."""
    import pandas as pd

    from ahrsref.errors import AhrsrefError

    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected at least 1")
    tasks = plan.tasks
    rows, ran = sweep(tasks, plan.out, scheduler=scheduler, resume=resume, workers=workers,
                      fingerprint=plan.grid.fingerprint(plan.runs, plan.reference), retry_failed=retry_failed)
    if len(rows) != len(tasks):
        raise AhrsrefError(f"tune: {len(tasks) - len(rows)} of {len(tasks)} tasks gave no result")
    df = pd.DataFrame(rows).sort_values(["run_dir", "point"]).reset_index(drop=True)
    summary = summarise(rows, plan.grid.names)
    summary.update({"reference": plan.reference, "objective": plan.grid.objective, "ran_now": ran,
                    "resumed": len(tasks) - ran})
    files = write_tune_outputs(df, summary, plan)
    return TuneResult(plan=plan, rows=df, summary=summary, ran=ran, files=files)


def tune(runs: list[str | os.PathLike[str]], grid_path: str | os.PathLike[str], out: str | os.PathLike[str],
         reference: str | None = None, scheduler: str | None = None, workers: int | None = None,
         resume: bool = False, retry_failed: bool = False) -> TuneResult:
    """`prepare_tune` then `run_tune`: the whole sweep."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected at least 1")
    return run_tune(prepare_tune(runs, grid_path, out, reference), scheduler, workers, resume, retry_failed)
