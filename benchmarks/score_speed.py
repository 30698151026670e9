"""Scoring speed: 1 h of 100 Hz data (issue 5's "under 1 s").

Run: python benchmarks/score_speed.py [--hours 1]. Simulates the mission
profile (not timed), then times `ahrsref.eval.score.score` on its ``ekf``
against ``truth``: without alignment, and with time, mount and heading
alignment; and, separately, writing every output (plots, report, rerun
recording, evo zip).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ahrsref.eval.report import write_outputs
from ahrsref.eval.score import score
from ahrsref.pipelines import simulate_run
from ahrsref.progress import set_quiet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--hours", type=float, default=1.0)
    hours = ap.parse_args().hours
    set_quiet(True)
    run = simulate_run("mission", seed=1, duration_s=hours * 3600.0).run
    n = len(run.attitude["ekf"])
    print(f"{hours:g} h, {n} samples\n")
    print("| step | wall time |")
    print("|---|---|")
    for label, what in (("score, no alignment", set()), ("score, --align time,mount,heading",
                                                         {"time", "mount", "heading"})):
        t0 = time.perf_counter()
        res = score(run, "ekf", "truth", what)
        print(f"| {label} | {time.perf_counter() - t0:.2f} s |", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_outputs(res, Path(tmp) / "out")
        print(f"| write outputs (plots, report, recording, zip) | {time.perf_counter() - t0:.2f} s |")


if __name__ == "__main__":
    main()
