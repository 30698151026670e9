"""Score one attitude table against another on one or several run folders (``ahrsref score``).

One run: its outputs (metrics.json, details.json, report, plots, recording,
evo zip: `ahrsref.eval.report.write_outputs`) go into ``out``. Several: each
run's into ``out/<run folder name>``, and summary.csv / summary.md across
them into ``out``. Every run is read and scored before anything is written, and
``out`` is replaced as a whole: every run's outputs and the summary, or nothing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from ahrsref.atomic import atomic_folder
from ahrsref.datasets.run import read_run
from ahrsref.errors import InputError
from ahrsref.eval.report import check_out_dir, write_outputs, write_summary
from ahrsref.eval.score import ScoreResult, score
from ahrsref.outputs import check_out


@dataclass
class ScoreRunsResult:
    """One `ScoreResult` per run (in the order given) and the files written."""

    results: list[ScoreResult]
    files: list[Path]


def _output_dirs(runs: list[str], estimate: str, reference: str, out: Path) -> list[Path]:
    """Where each run's outputs go, after refusing collisions and output inside a run folder."""
    check_out(out, "folder", runs=runs)
    names = [Path(r).resolve().name for r in runs]
    if len(runs) > 1 and len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        which = ", ".join(r for r, n in zip(runs, names, strict=True) if n == dup)
        raise InputError(f"score: runs share the folder name {dup!r} ({which}); their outputs would collide "
                         "under --out")
    dirs = [out] if len(runs) == 1 else [out / n for n in names]
    for d in dirs:
        check_out_dir(d, [f"{estimate}_vs_{reference}.zip"])
    if len(runs) > 1:
        check_out_dir(out, ["summary.csv", "summary.md"], folders=names)
    return dirs


def score_runs(runs: list[str | os.PathLike[str]], estimate: str, reference: str, out: str | os.PathLike[str],
               align: set[str] | None = None, roll_pitch_limit_deg: float = 1.0,
               heading_limit_deg: float = 3.0) -> ScoreRunsResult:
    """Score ``estimate`` against ``reference`` on every run and write the outputs under ``out``."""
    run_dirs = [str(r) for r in runs]
    out_dir = Path(out)
    dirs = _output_dirs(run_dirs, estimate, reference, out_dir)
    loaded = [read_run(r) for r in run_dirs]  # every run is read and checked before anything is written
    results = [score(run, estimate, reference, align, roll_pitch_limit_deg, heading_limit_deg) for run in loaded]
    for res, r in zip(results, run_dirs, strict=True):
        res.details["folder"] = r
    if len(results) == 1:
        return ScoreRunsResult(results=results, files=write_outputs(results[0], dirs[0]))
    files: list[Path] = []
    with atomic_folder(out_dir) as tmp:  # several runs and their summary: all of them or none
        for d, res in zip(dirs, results, strict=True):
            inner = tmp / d.relative_to(out_dir)
            files += [d / f.relative_to(inner) for f in write_outputs(res, inner)]
        files += [out_dir / f.relative_to(tmp) for f in write_summary(results, tmp)]
    return ScoreRunsResult(results=results, files=files)
