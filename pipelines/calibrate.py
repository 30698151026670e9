"""Calibrate a run folder (``ahrsref calibrate``): the fit, the smoother's check, the JSON and plots.

`ahrsref.calibration.calibrate` fits the magnetometer, gyro bias and
accelerometer; `calibrate_with_check` adds the smoother's own estimate of
the residual hard iron left after the fit: the attitude smoother with
magnetometer states on (``mag_states="on"``), the fit applied, over the first
`RESIDUAL_CHECK_S` of the run. A failure of that diagnostic is a note, not an
error. `calibrate_run` writes the calibration JSON and the three plots, both
built aside and moved in only when both exist.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ahrsref.atomic import atomic_file, atomic_folder
from ahrsref.calibration import CalibrationResult, MagCalibration, calibrate
from ahrsref.calibration.model import Calibration
from ahrsref.datasets.run import Run, read_run
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.outputs import check_out
from ahrsref.pipelines.inputs import json_safe
from ahrsref.smoother import SmootherParams, smooth_attitude

#: Seconds of the run the smoother's residual-hard-iron check uses (its cost stays small).
RESIDUAL_CHECK_S = 300.0
#: The files `calibrate` puts in its plots folder; a folder holding anything else is not replaced.
CALIBRATION_PLOTS = ("mag_horizontal.png", "mag_sphere.png", "mag_norm_hist.png")
#: Tilt within which a magnetometer sample counts as level for the horizontal-field plot [deg].
LEVEL_TILT_DEG = 5.0


@dataclass
class CalibrateRunResult:
    """The calibration, the JSON it was written to and the plots."""

    calibration: CalibrationResult
    json_path: Path
    plots: list[Path]


def smoother_residual(run: Run, mag: MagCalibration) -> tuple[np.ndarray, np.ndarray]:
    """The smoother's residual hard iron (3,) and its sigma (3,) [uT] over the first `RESIDUAL_CHECK_S`
    of ``run`` with ``mag`` applied."""
    t = run.t_s
    i1 = int(np.searchsorted(t, t[0] + RESIDUAL_CHECK_S))
    part = run.slice(0, max(i1, min(t.size, 20)))
    calibration = Calibration(hard_iron_ut=mag.hard_iron_ut, soft_iron=mag.soft_iron)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AhrsrefWarning)  # its warnings were given when the run was read
        res = smooth_attitude(part, SmootherParams(mag_states="on"), calibration)
    return res.hard_iron_ut, res.hard_iron_sigma_ut


def calibrate_with_check(run: Run, fit: str = "auto", source: str | None = None) -> CalibrationResult:
    """`ahrsref.calibration.calibrate` with the smoother's residual hard iron filled in."""
    result = calibrate(run, fit, source=source)
    try:
        resid, resid_sig = smoother_residual(run, result.mag)
    except (InputError, RuntimeError) as exc:  # a diagnostic: its failure does not stop the calibration
        note = f"smoother residual hard iron: not computed ({str(exc).strip().splitlines()[0]})"
        return replace(result, notes=[*result.notes, note])
    return replace(result, smoother_residual_ut=resid, smoother_residual_sigma_ut=resid_sig)


def level_mask(run: Run) -> np.ndarray:
    """(M,) bool: magnetometer samples taken within `LEVEL_TILT_DEG` of level (by the accelerometer,
    interpolated to the field's time stamps; z down or up)."""
    if run.mag is None:
        raise InputError(f"{run.name}: no magnetometer table")
    f = run.f_b_m_s2
    t_mag = run.mag["t"].to_numpy()
    f_m = np.column_stack([np.interp(t_mag, run.t_s, f[:, i]) for i in range(3)])
    cos_tilt = np.abs(f_m[:, 2]) / np.maximum(np.linalg.norm(f_m, axis=1), 1e-9)
    out: np.ndarray = cos_tilt > np.cos(np.radians(LEVEL_TILT_DEG))
    return out


def _inside(a: Path, b: Path) -> bool:
    return a == b or b in a.parents


def check_calibration_paths(run_dir: Path, out: Path, plots: Path) -> None:
    """Refuse output paths that would overwrite or delete what is not ours (InputError)."""
    run = run_dir.resolve()
    o, p = out.resolve(), plots.resolve()
    if out.suffix.lower() != ".json":
        raise InputError(f"--out {out}: expected a .json file path")
    if out.exists() and not out.is_file():
        raise InputError(f"--out {out}: exists and is not a file")
    if (o.parent == run and o.name == "meta.json") or _inside(o, run / "attitude") or _inside(o, run / "aiding"):
        raise InputError(f"--out {out}: would overwrite a table of the run (expected another name)")
    for parent in (out.parent, plots.parent):
        for a in (parent, *parent.parents):
            if a.exists() and not a.is_dir():
                raise InputError(f"{parent}: {a} is a file, expected a folder")
    if _inside(o, p):
        raise InputError(f"--out {out} is inside --plots {plots}: expected them apart")
    if p == run or _inside(run, p):
        raise InputError(f"--plots {plots}: the run folder or one holding it (expected a folder of its own)")
    if plots.exists():
        if not plots.is_dir():
            raise InputError(f"--plots {plots}: exists and is not a folder")
        other = sorted(f.name for f in plots.iterdir() if f.name not in CALIBRATION_PLOTS)
        if other:
            raise InputError(f"--plots {plots}: holds files calibrate did not write ({', '.join(other[:3])}); "
                             "expected a new folder or one of earlier calibration plots")
    # and what every command's outputs are checked for (another run's folder, permission, ...)
    check_out(out, "file", runs=[run_dir], any_run=True, suffix=".json")  # e.g. a tumble's, into the vehicle run
    check_out(plots, "folder", flag="--plots", runs=[run_dir], any_run=True)


def write_calibration(result: CalibrationResult, raw_ut: np.ndarray, out: Path, plots: Path,
                      level: np.ndarray | None = None) -> list[Path]:
    """The plots folder and the JSON, each built aside and moved in only when both were built."""
    from ahrsref.eval.plots import calibration_plots

    text = json.dumps(json_safe(result.to_json()), indent=2, allow_nan=False) + "\n"
    with atomic_folder(plots) as tmp_dir, atomic_file(out) as tmp_json:
        files = calibration_plots(raw_ut, result.mag, tmp_dir, level)
        tmp_json.write_text(text, encoding="utf-8")
    return [plots / f.name for f in files]


def calibrate_run(run_dir: str | os.PathLike[str], out: str | os.PathLike[str] | None = None,
                  plots: str | os.PathLike[str] | None = None, fit: str = "auto") -> CalibrateRunResult:
    """Calibrate ``run_dir``; the JSON goes to ``out`` (default RUN/calibration.json), the plots to
    ``plots`` (default OUT's folder/<stem>_plots)."""
    root = Path(run_dir)
    out_path = Path(out) if out else root / "calibration.json"
    plots_dir = Path(plots) if plots else out_path.parent / f"{out_path.stem}_plots"
    check_calibration_paths(root, out_path, plots_dir)
    run = read_run(root)
    result = calibrate_with_check(run, fit, source=str(root))
    assert run.mag is not None  # calibrate refuses a run without one
    files = write_calibration(result, run.mag[["mx", "my", "mz"]].to_numpy(), out_path, plots_dir,
                              level_mask(run))
    return CalibrateRunResult(calibration=result, json_path=out_path, plots=files)
