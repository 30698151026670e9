"""The demo (``ahrsref demo``): simulate -> calibrate -> smooth -> score -> report.

The seed paper's FMS run (condition I: heading +30 deg at 16 knots, 180 s)
is simulated with its EKF replayed (`simulate_run`) into ``OUT/run``; the
same sensor tumbled by hand first (its field sweeps the sphere, as a
magnetometer is calibrated before a mission; the FMS run alone turns only
30 deg) into ``OUT/calibration_run``, calibrated (`calibrate_run`, plots in
``OUT/report/calibration``); the calibration copied to the FMS run, which is
smoothed (`smooth_run`); the EKF scored against the smoothed reference with
the heading offset removed, and the report written to ``OUT/report`` with
the calibration and smoother sections at its end.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ahrsref.datasets.run import Run, read_run, write_run
from ahrsref.eval.report import check_out_dir, write_outputs
from ahrsref.eval.score import ScoreResult, score
from ahrsref.outputs import check_out
from ahrsref.pipelines.calibrate import CalibrateRunResult, calibrate_run
from ahrsref.pipelines.simulate import simulate_run
from ahrsref.pipelines.smooth import SmoothRunResult, smooth_run


@dataclass
class DemoResult:
    """Everything the demo made: the FMS run (read back), the calibration, the smoothing, the score."""

    run: Run
    run_dir: Path
    calibration_run_dir: Path
    calibration: CalibrateRunResult
    smoothed: SmoothRunResult
    score: ScoreResult
    report_dir: Path
    files: list[Path]


def demo_markdown(cal: CalibrateRunResult, smoothed: SmoothRunResult, report: Path) -> list[str]:
    """The report's sections on the calibration (tumbled run) and the smoothed reference (FMS run)."""
    m = cal.calibration.mag
    result = smoothed.result
    sig = np.degrees(result.median_sigma_rpy_rad)
    lines = ["", "## Magnetometer calibration (the tumbled calibration run)", "",
             f"- fit: {m.fit}, coverage {m.coverage} (spread {m.spread:.3f})",
             f"- hard iron [uT]: {np.round(m.hard_iron_ut, 2).tolist()} "
             f"+- {np.round(m.hard_iron_sigma_ut, 3).tolist()}",
             f"- soft iron: {np.round(m.soft_iron, 4).tolist()}",
             f"- field {m.field_norm_ut:.2f} uT; norm residual {m.raw_residual_pct:.2f} % raw, "
             f"{m.residual_pct:.2f} % calibrated", ""]
    lines += [f"![{p.stem}](calibration/{p.name})" for p in cal.plots]  # copied into the report
    lines += ["", "## The smoothed reference (the FMS run, calibration applied)", "",
              f"- model {result.model}, {result.keyframes} keyframes, {result.iterations} iterations",
              f"- median sigma roll / pitch / yaw: {sig[0]:.3f} / {sig[1]:.3f} / {sig[2]:.3f} deg"]
    return lines


def demo(out: str | os.PathLike[str], seed: int = 0) -> DemoResult:
    """Run the demo into ``out`` (see the module docs)."""
    out_dir = check_out(out, "folder")
    check_out_dir(out_dir / "report", [], folders=["calibration"])  # a report folder the user filled stays
    run_dir = write_run(simulate_run("fms", seed=seed, condition="I").run, out_dir / "run")
    run = read_run(run_dir)  # read back: the folder is valid by the contract
    cal_run = write_run(simulate_run("tumble", seed=seed + 1).run, out_dir / "calibration_run")
    report = out_dir / "report"
    cal = calibrate_run(cal_run, cal_run / "calibration.json", cal_run / "calibration_plots", "auto")
    shutil.copyfile(cal.json_path, run_dir / "calibration.json")
    smoothed = smooth_run(run_dir)
    scored = score(read_run(run_dir), "ekf", "smoothed", {"heading"})
    files = write_outputs(scored, report, extra_md=demo_markdown(cal, smoothed, report),
                          extra_files={f"calibration/{p.name}": p for p in cal.plots})
    return DemoResult(run=run, run_dir=run_dir, calibration_run_dir=cal_run, calibration=cal, smoothed=smoothed,
                      score=scored, report_dir=report, files=files)
