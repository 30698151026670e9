"""Scoring speed: 1 h of 100 Hz data (issue 14's "<= 1.5 s").

Run: python benchmarks/score_speed.py [--hours 1] [--repeat 3]. Simulates the
mission profile (not timed), then times `ahrsref.eval.score.score` on its
``ekf`` against ``truth`` in this process: without alignment, and with time,
mount and heading alignment; separately, writing every output (plots, report,
rerun recording, evo zip); and their sum. Then, end to end, the command
``ahrsref --quiet score RUN --estimate ekf --reference truth --align
time,mount,heading --out DIR`` in a fresh process on the run written as a
folder (process start to exit: Python's start and imports, reading the run,
scoring, every output). Each figure is the median of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from ahrsref.datasets.run import write_run
from ahrsref.eval.report import write_outputs
from ahrsref.eval.score import score
from ahrsref.pipelines import simulate_run
from ahrsref.progress import set_quiet


def _median_s(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    set_quiet(True)
    warnings.simplefilter("ignore")  # the simulated EKF's last sample lies past the truth's end: one warning
    run = simulate_run("mission", seed=1, duration_s=args.hours * 3600.0).run
    n = len(run.attitude["ekf"])
    print(f"{args.hours:g} h, {n} samples, median of {args.repeat}\n")
    print("| step | wall time |")
    print("|---|---|")
    aligned = {"time", "mount", "heading"}
    t_plain = _median_s(lambda: score(run, "ekf", "truth", set()), args.repeat)
    print(f"| score, no alignment | {t_plain:.2f} s |", flush=True)
    t_score = _median_s(lambda: score(run, "ekf", "truth", aligned), args.repeat)
    print(f"| score, --align time,mount,heading | {t_score:.2f} s |", flush=True)
    res = score(run, "ekf", "truth", aligned)
    with tempfile.TemporaryDirectory() as tmp:
        outs = iter(range(10**6))
        t_out = _median_s(lambda: write_outputs(res, Path(tmp) / f"out{next(outs)}"), args.repeat)
        print(f"| write outputs (plots, report, recording, zip) | {t_out:.2f} s |")
        print(f"| score with alignment + every output, in process | {t_score + t_out:.2f} s |", flush=True)
        write_run(run, Path(tmp) / "run")
        cmd = [sys.executable, "-m", "ahrsref.cli", "--quiet", "score", str(Path(tmp) / "run"), "--estimate", "ekf",
               "--reference", "truth", "--align", "time,mount,heading", "--out"]
        t_cli = _median_s(lambda: subprocess.run([*cmd, str(Path(tmp) / f"cli{next(outs)}")], check=True,
                                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                          args.repeat)
        print(f"| `ahrsref score ... --align time,mount,heading`, end to end (fresh process) | {t_cli:.2f} s |")


if __name__ == "__main__":
    main()
