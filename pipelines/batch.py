"""Batches of one command over many run folders on Dask (``ahrsref batch``).

``ahrsref batch COMMAND RUN [RUN ...] --out DIR`` runs ``smooth``, ``calibrate``,
``score`` or ``replay`` on every run, one Dask task per run, and writes the fleet
summary ``DIR/summary.parquet`` and ``DIR/summary.csv`` (one row per run given, in
the order given; `COLUMNS`).

* **Where outputs go.** Each task writes its run's outputs on the worker, with the
  command's own atomic writers: ``smooth`` RUN/attitude/smoothed.parquet (and
  meta.json ``smoothed_heading``), ``calibrate`` RUN/calibration.json and
  RUN/calibration_plots/, ``replay`` RUN/attitude/replay.parquet, ``score``
  DIR/<run folder name>/ (metrics.json, report, plots, ...: score never writes into
  a run folder). The workers must see the run folders (and DIR for score) at the
  same paths as the client: a shared file system; paths are made absolute.
* **Keys.** A task's key hashes what its result depends on: the *content*
  (BLAKE2b) of the run's input files (meta.json less the keys commands write into
  it, `META_OUTPUT_KEYS`; imu, mag, aiding/*, scored; calibration.json for smooth
  and replay; the two attitude tables for score), the run folder's absolute path,
  the command and its options (parameters, model, estimate, reference, align) and
  the package version. Contents, not sizes and mtimes: a copied or touched file
  keeps its key, an edited one of the same size does not; the price is reading
  each input once on the client.
* **Skipping.** The rows of earlier invocations (DIR/summary.parquet, and
  DIR/batch.jsonl: the rows of an invocation that was interrupted) are read
  first. A run whose key has a row with status ``ok`` (or ``skipped``) and whose
  outputs are all present, as that task left them (``output_stamp``: their sizes
  and mtimes), is not submitted: its row is carried over with status
  ``skipped``. A second invocation with nothing changed submits nothing. Failed
  runs are run again, unless ``resume``: then only the runs without a row for
  their key (new, changed, or lost to an interruption) run, and failed rows are
  kept as they are.
* **Failures are rows, never an abort.** Any exception in a task gives status
  ``failed`` and ``error`` its one line (``type: message``); so does whatever
  getting a result raises (``KilledWorker`` when the workers it ran on died, e.g.
  a run over the workers' memory limit, ``CancelledError``, a lost connection).
  Each row is appended to DIR/batch.jsonl as it arrives (so an interruption loses
  no finished row); the summary files are written atomically at the end, and the
  journal then removed.
* **Workers.** Before submitting, every worker is asked its ahrsref version: one
  that cannot import ahrsref, or imports another version than the client's (the
  keys record the client's), is refused with one line.
* **Memory.** ``memory_limit`` (e.g. ``"2GB"``) is each local worker's limit; a
  worker over it is restarted by its nanny and, after Dask's allowed failures, the
  run is a ``KilledWorker`` row. With a scheduler the workers' own limit applies.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ahrsref.errors import InputError
from ahrsref.outputs import check_out
from ahrsref.pipelines.cluster import completed, one_line, open_client
from ahrsref.pipelines.inputs import json_safe

COMMANDS = ("smooth", "calibrate", "score", "replay")
#: meta.json keys that commands write (so they are not inputs of the key).
META_OUTPUT_KEYS = ("smoothed_heading",)
#: The summary's columns, in order (see the README's "Batch" section).
COLUMNS = ("run", "command", "status", "error", "key", "seconds", "duration_s", "samples", "model", "iterations",
           "heading", "sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg", "mag_coverage", "mag_residual_pct",
           "roll_rms_deg", "pitch_rms_deg", "heading_rms_deg", "total_rms_deg", "spec_pass", "warnings",
           "outputs", "output_stamp", "run_dir", "version")
JOURNAL = "batch.jsonl"
SUMMARY = ("summary.parquet", "summary.csv")
#: The attitude table ``replay`` writes.
REPLAY_NAME = "replay"


@dataclass(frozen=True)
class BatchOptions:
    """The command and its options; ``params`` a SmootherParams (smooth) or EkfParams (replay)."""

    command: str
    params: Any = None
    model: str = "auto"
    estimate: str | None = None
    reference: str | None = None
    align: tuple[str, ...] = ()

    def key_blob(self) -> dict[str, Any]:
        """What of the options goes into a task's key."""
        params = asdict(self.params) if self.params is not None else None
        return {"command": self.command, "params": params, "model": self.model if self.command == "smooth" else None,
                "estimate": self.estimate, "reference": self.reference, "align": sorted(self.align)}


def check_options(options: BatchOptions) -> None:
    """Refuse a command or options it does not take (InputError)."""
    if options.command not in COMMANDS:
        raise InputError(f"batch: command {options.command!r}, expected one of {', '.join(COMMANDS)}")
    if options.command == "score" and not (options.estimate and options.reference):
        raise InputError("batch score: give --estimate NAME and --reference NAME")
    if options.command != "score" and (options.estimate or options.reference or options.align):
        raise InputError(f"batch {options.command}: --estimate, --reference and --align are for score only")
    if options.params is not None and options.command not in ("smooth", "replay"):
        raise InputError(f"batch {options.command}: --params is for smooth and replay only")


def file_digest(path: Path) -> str:
    """BLAKE2b of a file's content ("absent" when there is none)."""
    if not path.is_file():
        return "absent"
    h = hashlib.blake2b(digest_size=20)
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def meta_digest(path: Path) -> str:
    """The digest of meta.json less `META_OUTPUT_KEYS` (its bytes when it is not a JSON object)."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return file_digest(path)
    if not isinstance(meta, dict):
        return file_digest(path)
    blob = json.dumps({k: v for k, v in meta.items() if k not in META_OUTPUT_KEYS}, sort_keys=True)
    return hashlib.blake2b(blob.encode(), digest_size=20).hexdigest()


def input_files(run_dir: Path, options: BatchOptions) -> list[Path]:
    """The run's files a task of ``options`` depends on (meta.json aside)."""
    files = [run_dir / "imu.parquet", run_dir / "mag.parquet", run_dir / "scored.parquet"]
    if (run_dir / "aiding").is_dir():
        files += sorted((run_dir / "aiding").glob("*.parquet"))
    if options.command in ("smooth", "replay"):
        files.append(run_dir / "calibration.json")
    if options.command == "score":
        files += [run_dir / "attitude" / f"{options.estimate}.parquet",
                  run_dir / "attitude" / f"{options.reference}.parquet"]
    return files


def task_key(run_dir: Path, options: BatchOptions) -> str:
    """The key of the task of ``options`` on ``run_dir`` (see the module docs)."""
    from ahrsref import __version__

    digests = {str(p.relative_to(run_dir)): file_digest(p) for p in input_files(run_dir, options)}
    digests["meta.json"] = meta_digest(run_dir / "meta.json")
    blob = json.dumps({"run": str(run_dir), "inputs": digests, "options": options.key_blob(),
                       "version": __version__}, sort_keys=True, default=str)
    return f"batch-{options.command}-" + hashlib.sha1(blob.encode()).hexdigest()[:24]


def expected_outputs(task: dict[str, Any]) -> list[Path]:
    """The files a task of this command leaves behind when it succeeded."""
    run_dir, command = Path(task["run_dir"]), task["command"]
    if command == "smooth":
        return [run_dir / "attitude" / "smoothed.parquet"]
    if command == "calibrate":
        return [run_dir / "calibration.json"]
    if command == "replay":
        return [run_dir / "attitude" / f"{REPLAY_NAME}.parquet"]
    return [Path(task["score_dir"]) / "metrics.json"]


def output_stamp(task: dict[str, Any]) -> str:
    """Size and mtime of each of the task's outputs ("" when one is missing): a skipped run's outputs
    must be the ones its row's task wrote, not another invocation's (other options) since."""
    parts = []
    for path in expected_outputs(task):
        try:
            st = path.stat()
        except OSError:
            return ""
        parts.append(f"{st.st_size}:{st.st_mtime_ns}")
    return ";".join(parts)


def base_row(task: dict[str, Any]) -> dict[str, Any]:
    """A row with every column, the task's own filled in."""
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update({"run": Path(task["run_dir"]).name, "command": task["command"], "key": task["key"],
                "run_dir": task["run_dir"], "version": task["version"], "error": "", "warnings": ""})
    return row


def failed_row(task: dict[str, Any], error: str, seconds: float = math.nan) -> dict[str, Any]:
    """The row of a task that failed (its one-line error)."""
    row = base_row(task)
    row.update({"status": "failed", "error": error, "seconds": seconds})
    return row


# ---------------------------------------------------------------------------
# on the worker: one run, one command, one row
# ---------------------------------------------------------------------------


def _span(t: Any) -> tuple[float, int]:
    import numpy as np

    t = np.asarray(t, dtype=float)
    return (float(t[-1] - t[0]) if t.size else 0.0), int(t.size)


def _smooth(task: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from ahrsref.pipelines.smooth import smooth_run

    done = smooth_run(task["run_dir"], None, task["options"].params, task["options"].model)
    res = done.result
    duration, samples = res.duration_s, res.samples
    sig = np.degrees(res.median_sigma_rpy_rad)
    return {"duration_s": duration, "samples": samples, "model": res.model, "iterations": int(res.iterations),
            "heading": res.heading_reference, "sigma_roll_deg": float(sig[0]), "sigma_pitch_deg": float(sig[1]),
            "sigma_yaw_deg": float(sig[2]), "outputs": str(done.path)}


def _imu_span(run_dir: str) -> tuple[float, int]:
    import pandas as pd

    return _span(pd.read_parquet(Path(run_dir) / "imu.parquet", columns=["t"])["t"].to_numpy())


def _calibrate(task: dict[str, Any]) -> dict[str, Any]:
    from ahrsref.pipelines.calibrate import calibrate_run

    done = calibrate_run(task["run_dir"])
    duration, samples = _imu_span(task["run_dir"])
    mag = done.calibration.mag
    return {"duration_s": duration, "samples": samples, "model": mag.fit, "mag_coverage": mag.coverage,
            "mag_residual_pct": float(mag.residual_pct), "outputs": str(done.json_path)}


def _replay(task: dict[str, Any]) -> dict[str, Any]:
    from ahrsref.pipelines.replay import replay_run

    done = replay_run(task["run_dir"], task["options"].params, None, REPLAY_NAME)
    duration, samples = _span(done.result.t_s)
    return {"duration_s": duration, "samples": samples, "model": "ekf", "outputs": str(done.path)}


def _score(task: dict[str, Any]) -> dict[str, Any]:
    from ahrsref.pipelines.score import score_runs

    opt: BatchOptions = task["options"]
    done = score_runs([task["run_dir"]], str(opt.estimate), str(opt.reference), task["score_dir"],
                      set(opt.align) or None)
    res = done.results[0]
    duration, _ = _span(res.t_s)
    out = {"duration_s": duration, "samples": res.samples, "spec_pass": bool(res.passed),
           "outputs": str(Path(task["score_dir"]) / "metrics.json")}
    for axis in ("roll", "pitch", "heading", "total"):
        rms = res.stats[axis]["rms"]
        out[f"{axis}_rms_deg"] = float(rms) if rms is not None else math.nan
    return out


RUNNERS = {"smooth": _smooth, "calibrate": _calibrate, "replay": _replay, "score": _score}


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Run one command on one run (on a worker): its summary row. Never raises: any exception in the
    task is a failed row with its one line; the run's warnings go into ``warnings``."""
    from ahrsref.errors import AhrsrefWarning
    from ahrsref.progress import is_quiet, set_quiet

    quiet = is_quiet()
    set_quiet(True)  # a worker's own bars (smooth's keyframes) would interleave on its stderr
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", AhrsrefWarning)
            figures = RUNNERS[task["command"]](task)
    except Exception as exc:
        return failed_row(task, one_line(exc), time.perf_counter() - t0)
    finally:
        set_quiet(quiet)
    row = base_row(task)
    row.update(figures)
    notes = [str(w.message).strip().splitlines()[0] for w in caught if issubclass(w.category, AhrsrefWarning)]
    row.update({"status": "ok", "seconds": time.perf_counter() - t0, "warnings": "; ".join(dict.fromkeys(notes)),
                "output_stamp": output_stamp(task)})
    return row


# ---------------------------------------------------------------------------
# on the client: tasks, what to skip, the cluster, the summary
# ---------------------------------------------------------------------------


def _check_out(runs: list[Path], out: Path, options: BatchOptions) -> None:
    check_out(out, "folder", runs=runs)
    if len(set(runs)) != len(runs):
        raise InputError("batch: a run is given twice")
    names = [r.name for r in runs]
    if options.command == "score" and len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        raise InputError(f"batch score: runs share the folder name {dup!r}; their outputs would collide under --out")


def build_tasks(runs: list[str | os.PathLike[str]], options: BatchOptions, out: Path) -> list[dict[str, Any]]:
    """One task per run (paths absolute), keyed by `task_key`; a run whose inputs cannot be read for
    its key gets the key ``unreadable`` and the error (it becomes a failed row, not a task)."""
    from ahrsref import __version__

    check_options(options)
    run_dirs = [Path(r).resolve() for r in runs]
    _check_out(run_dirs, out, options)
    tasks = []
    for rd in run_dirs:
        task: dict[str, Any] = {"run_dir": str(rd), "command": options.command, "options": options,
                                "version": __version__, "score_dir": str(out.resolve() / rd.name), "error": ""}
        try:
            task["key"] = task_key(rd, options)
        except OSError as exc:
            digest = hashlib.sha1(str(rd).encode()).hexdigest()[:24]
            task.update({"key": f"batch-{options.command}-unreadable-{digest}", "error": one_line(exc)})
        tasks.append(task)
    return tasks


def read_earlier(out: Path) -> dict[str, dict[str, Any]]:
    """Rows of earlier invocations by key: DIR/summary.parquet, then DIR/batch.jsonl over it (a line cut
    by an interruption is ignored; an unreadable summary counts as none)."""
    rows: dict[str, dict[str, Any]] = {}
    if (out / SUMMARY[0]).is_file():
        import pandas as pd

        try:
            df = pd.read_parquet(out / SUMMARY[0])
        except (OSError, ValueError):
            df = None
        if df is not None and "key" in df:
            for rec in df.to_dict("records"):
                rows[str(rec["key"])] = {str(k): v for k, v in rec.items()}
    if (out / JOURNAL).is_file():
        for line in (out / JOURNAL).read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(r, dict) and "key" in r and "status" in r:
                rows[str(r["key"])] = r
    return rows


def carried_row(task: dict[str, Any], earlier: dict[str, dict[str, Any]], resume: bool) -> dict[str, Any] | None:
    """The row a task gets without running: its earlier ok row (status ``skipped``) when its outputs are
    all there, its earlier failed row when ``resume``, the failure of an unreadable run; else None."""
    if task["error"]:
        return failed_row(task, task["error"])
    old = earlier.get(task["key"])
    if old is None:
        return None
    row = base_row(task)
    row.update({k: old.get(k) for k in COLUMNS if k in old})
    row.update({"run_dir": task["run_dir"], "key": task["key"]})
    stamp = output_stamp(task)
    if old.get("status") in ("ok", "skipped") and stamp and old.get("output_stamp") == stamp:
        row["status"] = "skipped"
        return row
    if resume and old.get("status") == "failed":
        return row
    return None


@dataclass
class BatchResult:
    """A finished batch: one row per run (in the order given), what was submitted now, the files."""

    rows: Any  # pandas DataFrame with `COLUMNS`
    submitted: int
    files: list[Path] = field(default_factory=list)

    def count(self, status: str) -> int:
        """How many rows have ``status`` (ok, skipped, failed)."""
        return int((self.rows["status"] == status).sum())


def _append(fh: Any, row: dict[str, Any]) -> None:
    fh.write(json.dumps(json_safe(row), default=str) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


def worker_version() -> str:
    """The ahrsref version a worker imports (run there by `check_workers`)."""
    from ahrsref import __version__

    return __version__


def check_workers(client: Any, version: str) -> None:
    """Refuse (InputError) workers that cannot import ahrsref or import another version than the client:
    the keys record the client's version, and a worker that cannot unpickle a task stalls the batch."""
    try:
        found = client.run(worker_version, on_error="return")
    except Exception as exc:  # the scheduler's own failure
        raise InputError(f"batch: cannot ask the workers their ahrsref version ({one_line(exc)})") from None
    for addr, got in sorted(found.items()):
        if isinstance(got, BaseException):
            raise InputError(f"batch: worker {addr} cannot run ahrsref ({one_line(got)}); install it there")
        if got != version:
            raise InputError(f"batch: worker {addr} runs ahrsref {got}, this client {version} (expected the same)")


def execute(tasks: list[dict[str, Any]], out: Path, scheduler: str | None = None, workers: int | None = None,
            memory_limit: str | None = None, task_fn: Any = run_one) -> dict[str, dict[str, Any]]:
    """Submit ``tasks`` (``task_fn`` on each) and return a row per key, each appended to the journal as
    it arrives. No exception of a task or of getting its result ends the loop."""
    from ahrsref.progress import progress

    rows: dict[str, dict[str, Any]] = {}
    if not tasks:
        return rows
    by_key = {t["key"]: t for t in tasks}
    command = tasks[0]["command"]
    with open_client(scheduler, workers, memory_limit) as client, (out / JOURNAL).open("a", encoding="utf-8") as fh:
        check_workers(client, tasks[0]["version"])
        futures = [client.submit(task_fn, t, key=t["key"], pure=False) for t in tasks]
        for fut, row, error in progress(completed(futures), f"batch {command}", total=len(futures), unit="run"):
            if error is not None or not isinstance(row, dict):
                row = failed_row(by_key[fut.key], error or f"TypeError: the task gave {type(row).__name__}")
            rows[fut.key] = row
            _append(fh, row)
    return rows


def write_batch_summary(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """DIR/summary.parquet and DIR/summary.csv (each replaced atomically), then the journal removed."""
    from ahrsref.atomic import staged_files

    df = summary_frame(rows)
    with staged_files(out) as tmp:
        df.to_parquet(tmp / SUMMARY[0], index=False)
        df.to_csv(tmp / SUMMARY[1], index=False)
    (out / JOURNAL).unlink(missing_ok=True)
    return [out / n for n in SUMMARY]


def summary_frame(rows: list[dict[str, Any]]) -> Any:
    """The rows as a DataFrame of `COLUMNS` (numbers as floats, text as text)."""
    import pandas as pd

    df = pd.DataFrame([{c: r.get(c) for c in COLUMNS} for r in rows], columns=list(COLUMNS))
    for c in ("seconds", "duration_s", "samples", "iterations", "sigma_roll_deg", "sigma_pitch_deg",
              "sigma_yaw_deg", "mag_residual_pct", "roll_rms_deg", "pitch_rms_deg", "heading_rms_deg",
              "total_rms_deg"):
        df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    for c in ("run", "command", "status", "error", "key", "model", "heading", "mag_coverage", "warnings",
              "outputs", "output_stamp", "run_dir", "version"):
        df[c] = df[c].astype(object).where(df[c].notna(), "").astype(str)
    df["spec_pass"] = df["spec_pass"].astype("boolean")
    return df


def batch(runs: list[str | os.PathLike[str]], options: BatchOptions, out: str | os.PathLike[str],
          scheduler: str | None = None, workers: int | None = None, memory_limit: str | None = None,
          resume: bool = False, task_fn: Any = run_one) -> BatchResult:
    """The whole ``ahrsref batch``: keys, skips, the tasks on Dask, the summary (see the module docs)."""
    from ahrsref.pipelines.cluster import check_memory_limit

    out_dir = Path(out)
    tasks = build_tasks(runs, options, out_dir)
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected at least 1")
    check_memory_limit(memory_limit)
    out_dir.mkdir(parents=True, exist_ok=True)
    earlier = read_earlier(out_dir)
    carried = {t["key"]: carried_row(t, earlier, resume) for t in tasks}
    todo = [t for t in tasks if carried[t["key"]] is None]
    ran = execute(todo, out_dir, scheduler, workers, memory_limit, task_fn)
    rows = [carried[t["key"]] or ran[t["key"]] for t in tasks]
    files = write_batch_summary(rows, out_dir)
    return BatchResult(rows=summary_frame(rows), submitted=len(todo), files=files)
