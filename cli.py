"""The ``ahrsref`` command: parse, validate, call, render, exit code.

Exit codes: 0 success; 2 bad input or arguments (one line on stderr naming the
file, column or value and what is expected); 1 an internal error (traceback).
A command that fails leaves no partial output behind.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from ahrsref.errors import AhrsrefError, AhrsrefWarning, InputError


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    if issubclass(category, AhrsrefWarning):
        print(f"warning: {message}", file=sys.stderr)
    else:  # a library's own warning: keep it short too
        print(f"warning: {category.__name__}: {message}", file=sys.stderr)


def _summary(run: Any, where: Path) -> str:
    parts = [f"{where}: {run.name}, {run.duration_s:.1f} s, {len(run.imu)} IMU samples at "
             f"{run.sample_rate_hz:.4g} Hz, body frame {run.meta.get('body_frame')}"]
    tables = ["imu"] + (["mag"] if run.mag is not None else [])
    tables += [f"attitude/{k}" for k in run.attitude] + [f"aiding/{k}" for k in run.aiding]
    tables += ["scored"] if run.scored is not None else []
    parts.append("  tables: " + ", ".join(tables))
    return "\n".join(parts)


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------


def cmd_simulate(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import write_run
    from ahrsref.datasets.simulate import load_sensor_model, simulate

    sensor = None if args.sensor is None else load_sensor_model(args.sensor)
    sim = simulate(args.profile, seed=args.seed, duration_s=args.duration, condition=args.condition,
                   sensor=sensor)
    out = write_run(sim.run, args.out)
    print(_summary(sim.run, out))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import write_run

    if args.format == "broad":
        from ahrsref.datasets.broad import import_broad

        if args.map is not None:
            raise InputError("--map is not used with the broad format (its layout is fixed)")
        run = import_broad(args.src)
    else:
        from ahrsref.datasets.tabular import import_table

        if args.map is None:
            raise InputError(f"import {args.format} needs --map MAP.toml (see the README's map format)")
        run = import_table(args.src, args.map, args.format)
    out = write_run(run, args.out)
    print(_summary(run, out))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_attitude, read_meta
    from ahrsref.datasets.tum import write_tum

    read_meta(args.run)
    df = read_attitude(args.run, args.name)
    n = write_tum(df, args.out)
    print(f"{args.out}: {n} poses of attitude/{args.name} (TUM, positions zero)")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_run

    run = read_run(args.run)
    print(_summary(run, Path(args.run)))
    return 0


def _smooth_run(run_dir: Path, calibration: str | None, params_file: str | None,
                model: str = "auto") -> tuple[Any, Path, str]:
    from ahrsref.calibration.model import load_calibration
    from ahrsref.datasets.run import read_run, write_attitude
    from ahrsref.smoother import load_params, smooth

    run = read_run(run_dir)
    params = load_params(params_file)
    cal_path = Path(calibration) if calibration else run_dir / "calibration.json"
    cal = load_calibration(cal_path) if (calibration or cal_path.is_file()) else None
    result = smooth(run, params, cal, model=model)
    out = write_attitude(run_dir, "smoothed", result.table())
    return result, out, str(cal_path) if cal is not None else "none"


def _smooth_summary(result: Any, out: Path, cal: str) -> str:
    import numpy as np

    bias_deg_h = np.degrees(np.nanmean(result.gyro_bias_rad_s, axis=0)) * 3600
    sig = np.degrees(np.nanmedian(result.sigma_rpy_rad, axis=0))
    return (f"smooth: {result.model} model, {result.keyframe_t_s.size} keyframes, {result.iterations} iterations, "
            "graph error "
            f"{result.initial_error:.4g} -> {result.final_error:.4g}\n"
            f"smooth: mean gyro bias ({bias_deg_h[0]:.1f}, {bias_deg_h[1]:.1f}, {bias_deg_h[2]:.1f}) deg/h; "
            f"median sigma roll/pitch/yaw {sig[0]:.3f} / {sig[1]:.3f} / {sig[2]:.3f} deg; "
            f"speed: {result.speed_source}; calibration: {cal}\n"
            f"smooth: gyro density used {result.gyro_noise_rad_s_rthz:.3g} rad/s/sqrt(Hz) (white noise at the "
            f"starting rest: {result.gyro_noise_measured_rad_s_rthz:.3g})\n"
            + _mag_line(result) + f"smooth: wrote {out}")


def _mag_line(result: Any) -> str:
    import numpy as np

    h, s, f = result.hard_iron_ut, result.hard_iron_sigma_ut, result.field_n_ut
    if not np.isfinite(h).all():
        return ""
    sig = f" +- ({s[0]:.1f}, {s[1]:.1f}, {s[2]:.1f})" if np.isfinite(s).all() else ""
    dip = np.degrees(np.arctan2(f[2], np.hypot(f[0], f[1])))
    return (f"smooth: residual hard iron ({h[0]:.1f}, {h[1]:.1f}, {h[2]:.1f}){sig} uT; field "
            f"{np.linalg.norm(f):.1f} uT, dip {dip:.1f} deg\n")


def cmd_smooth(args: argparse.Namespace) -> int:
    result, out, cal = _smooth_run(Path(args.run), args.calibration, args.params, args.model)
    print(_smooth_summary(result, out, cal), file=sys.stderr)
    return 0


#: Attitude tables that replay never overwrites: data, or another command's output.
PROTECTED_TABLES = ("truth", "reference", "smoothed", "ekf")

#: The files `calibrate` puts in its plots folder; a folder holding anything else is not replaced.
CALIBRATION_PLOTS = ("mag_horizontal.png", "mag_sphere.png", "mag_norm_hist.png")


def _check_calibration_paths(run_dir: Path, out: Path, plots: Path) -> None:
    """Refuse output paths that would overwrite or delete what is not ours (exit 2)."""
    def inside(a: Path, b: Path) -> bool:
        return a == b or b in a.parents

    run = run_dir.resolve()
    o, p = out.resolve(), plots.resolve()
    if out.suffix.lower() != ".json":
        raise InputError(f"--out {out}: expected a .json file path")
    if out.exists() and not out.is_file():
        raise InputError(f"--out {out}: exists and is not a file")
    if (o.parent == run and o.name == "meta.json") or inside(o, run / "attitude") or inside(o, run / "aiding"):
        raise InputError(f"--out {out}: would overwrite a table of the run (expected another name)")
    for parent in (out.parent, plots.parent):
        for a in (parent, *parent.parents):
            if a.exists() and not a.is_dir():
                raise InputError(f"{parent}: {a} is a file, expected a folder")
    if inside(o, p):
        raise InputError(f"--out {out} is inside --plots {plots}: expected them apart")
    if p == run or inside(run, p):
        raise InputError(f"--plots {plots}: the run folder or one holding it (expected a folder of its own)")
    if plots.exists():
        if not plots.is_dir():
            raise InputError(f"--plots {plots}: exists and is not a folder")
        other = sorted(f.name for f in plots.iterdir() if f.name not in CALIBRATION_PLOTS)
        if other:
            raise InputError(f"--plots {plots}: holds files calibrate did not write ({', '.join(other[:3])}); "
                             "expected a new folder or one of earlier calibration plots")


def _write_calibration(result: Any, raw_ut: Any, out: Path, plots: Path, level: Any = None) -> list[Path]:
    """The plots and the JSON, each built aside first and moved in only when both exist."""
    import json
    import os
    import shutil
    import tempfile

    from ahrsref.eval.plots import calibration_plots

    plots.parent.mkdir(parents=True, exist_ok=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{plots.name}.", dir=plots.parent))
    tmp_dir.chmod(0o755)
    tmp_json = ""
    try:
        files = calibration_plots(raw_ut, result.mag, tmp_dir, level)
        fd, tmp_json = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_json_safe(result.to_json()), fh, indent=2, allow_nan=False)
            fh.write("\n")
        os.chmod(tmp_json, 0o644)
        if plots.exists():
            for f in plots.iterdir():  # only earlier calibration plots (checked before)
                f.unlink()
            plots.rmdir()
        tmp_dir.rename(plots)
        os.replace(tmp_json, out)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        if tmp_json:
            Path(tmp_json).unlink(missing_ok=True)
        raise
    return [plots / f.name for f in files]


def _json_safe(obj: Any) -> Any:
    """NaN and infinities as null (JSON has neither)."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _level_mask(run: Any) -> Any:
    """Magnetometer samples taken within 5 deg of level (by the accelerometer; z up or down)."""
    import numpy as np

    assert run.mag is not None
    f = run.f_b_m_s2
    t_mag = run.mag["t"].to_numpy()
    f_m = np.column_stack([np.interp(t_mag, run.t_s, f[:, i]) for i in range(3)])
    cos_tilt = np.abs(f_m[:, 2]) / np.maximum(np.linalg.norm(f_m, axis=1), 1e-9)  # z down or up
    return cos_tilt > np.cos(np.radians(5.0))


def _calibration_summary(result: Any, out: Path, plots: list[Path]) -> str:
    import numpy as np

    m = result.mag
    h, s = m.hard_iron_ut, m.hard_iron_sigma_ut
    lines = [f"calibrate: magnetometer {m.fit} fit, coverage {m.coverage} (spread {m.spread:.3f}, "
             f"{m.cells_pct:.0f} % of direction cells), {m.samples} samples",
             f"calibrate: hard iron ({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}) +- "
             f"({s[0]:.3f}, {s[1]:.3f}, {s[2]:.3f}) uT; field {m.field_norm_ut:.2f} uT; "
             f"norm residual {m.raw_residual_pct:.2f} % -> {m.residual_pct:.2f} %"]
    if np.isfinite(result.dip_deg):
        lines.append(f"calibrate: dip measured at rest {result.dip_deg:.2f} deg")
    if result.wmm is not None and "field_uT" in result.wmm:
        w = result.wmm
        dip = f", dip {w['dip_diff_deg']:+.2f} deg" if w.get("dip_diff_deg") is not None else ""
        lines.append(f"calibrate: {w['model']}: field {w['field_uT']:.2f} uT, dip {w['dip_deg']:.2f} deg; "
                     f"fitted minus model: field {w['field_diff_uT']:+.2f} uT{dip}")
    elif result.wmm is not None:
        lines.append(f"calibrate: {result.wmm['model']}: {result.wmm['note']}")
    r, rs = result.smoother_residual_ut, result.smoother_residual_sigma_ut
    if np.isfinite(r).all():
        lines.append(f"calibrate: smoother's residual hard iron after the fit ({r[0]:.2f}, {r[1]:.2f}, {r[2]:.2f}) "
                     f"+- ({rs[0]:.2f}, {rs[1]:.2f}, {rs[2]:.2f}) uT")
    if result.gyro is not None:
        b = np.degrees(result.gyro.bias_rad_s) * 3600
        bs = np.degrees(result.gyro.sigma_rad_s) * 3600
        lines.append(f"calibrate: gyro bias ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) +- ({bs[0]:.1f}, {bs[1]:.1f}, "
                     f"{bs[2]:.1f}) deg/h from {result.gyro.spans} rest spans")
    a = result.accel
    if a.estimable:
        bm = a.bias_m_s2 / 9.80665 * 1e3
        lines.append(f"calibrate: accelerometer bias ({bm[0]:.2f}, {bm[1]:.2f}, {bm[2]:.2f}) mg, scale error "
                     f"({100 * a.scale_error[0]:.3f}, {100 * a.scale_error[1]:.3f}, {100 * a.scale_error[2]:.3f}) % "
                     f"from {a.positions} positions")
    for note in result.notes:
        lines.append(f"calibrate: note: {note}")
    lines.append(f"calibrate: wrote {out} and {len(plots)} plots in {plots[0].parent if plots else '-'}")
    return "\n".join(lines)


def _calibrate_run(run_dir: Path, out: Path | None, plots: Path | None, fit: str) -> tuple[Any, Path, list[Path]]:
    from ahrsref.calibration import calibrate
    from ahrsref.datasets.run import read_run

    out = out or run_dir / "calibration.json"
    plots = plots or out.parent / f"{out.stem}_plots"
    _check_calibration_paths(run_dir, out, plots)
    run = read_run(run_dir)
    result = calibrate(run, fit, source=str(run_dir))
    assert run.mag is not None  # calibrate refuses a run without one
    files = _write_calibration(result, run.mag[["mx", "my", "mz"]].to_numpy(), out, plots, _level_mask(run))
    return result, out, files


def cmd_calibrate(args: argparse.Namespace) -> int:
    result, out, files = _calibrate_run(Path(args.run), Path(args.out) if args.out else None,
                                        Path(args.plots) if args.plots else None, args.fit)
    print(_calibration_summary(result, out, files), file=sys.stderr)
    return 0


def _parse_spec(text: str) -> tuple[float, float]:
    """``roll_pitch=1,heading=3`` -> (1.0, 3.0)."""
    import math

    out = {"roll_pitch": 1.0, "heading": 3.0}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, _, val = part.partition("=")
        key = key.strip()
        if key not in out:
            raise InputError(f"--spec {text!r}: unknown limit {key!r} (expected roll_pitch=DEG,heading=DEG)")
        try:
            value = float(val)
        except ValueError:
            raise InputError(f"--spec {text!r}: {key} = {val!r}, expected a number of degrees") from None
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"--spec {text!r}: {key} = {val!r}, expected a positive number of degrees")
        out[key] = value
    return out["roll_pitch"], out["heading"]


def _parse_align(text: str | None) -> set[str]:
    what = {p.strip() for p in (text or "").split(",") if p.strip()}
    bad = what - {"time", "mount", "heading"}
    if bad:
        raise InputError(f"--align {text!r}: unknown {', '.join(sorted(bad))} (expected any of time,mount,heading)")
    return what


def _score_runs(runs: list[str], estimate: str, reference: str, align: str | None, spec: str,
                out: Path) -> tuple[list[Any], list[Path]]:
    from ahrsref.datasets.run import read_run
    from ahrsref.eval.report import check_out_dir, write_outputs, write_summary
    from ahrsref.eval.score import score

    what = _parse_align(align)
    rp, hd = _parse_spec(spec)
    o = out.resolve()
    for r in runs:
        rd = Path(r).resolve()
        if o == rd or rd in o.parents:
            raise InputError(f"--out {out}: inside the run folder {r} (expected a folder of its own)")
    names = [Path(r).resolve().name for r in runs]
    if len(runs) > 1 and len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        which = ", ".join(r for r, n in zip(runs, names, strict=True) if n == dup)
        raise InputError(f"score: runs share the folder name {dup!r} ({which}); their outputs would collide "
                         "under --out")
    dirs = [out] if len(runs) == 1 else [out / n for n in names]
    zips = [f"{estimate}_vs_{reference}.zip"]
    for d in dirs:
        check_out_dir(d, zips)
    if len(runs) > 1:
        check_out_dir(out, ["summary.csv", "summary.md"])
    loaded = [read_run(r) for r in runs]  # every run is read and checked before anything is written
    results = [score(run, estimate, reference, what, rp, hd) for run in loaded]
    for res, r in zip(results, runs, strict=True):
        res.details["folder"] = str(r)
    files = []
    for d, res in zip(dirs, results, strict=True):
        files += write_outputs(res, d)
    if len(results) == 1:
        return results, files
    return results, files + write_summary(results, out)


def cmd_score(args: argparse.Namespace) -> int:
    from ahrsref.eval.report import summary_text, text_table

    out = Path(args.out)
    results, _ = _score_runs(args.runs, args.estimate, args.reference, args.align, args.spec, out)
    for res in results:
        print(text_table(res))
    if len(results) > 1:
        print(summary_text(results))
    print(f"score: wrote {out}", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    import numpy as np

    from ahrsref.calibration.model import load_calibration
    from ahrsref.datasets.run import check_name, read_run, write_attitude
    from ahrsref.filters.ekf import load_params, replay

    run_dir = Path(args.run)
    name = check_name(args.name, "attitude")
    if name in PROTECTED_TABLES:
        raise InputError(f"--name {name}: the run's own {name} table (expected another name, e.g. replay)")
    params = load_params(args.params)
    run = read_run(run_dir)
    cal_path = Path(args.calibration) if args.calibration else run_dir / "calibration.json"
    cal = load_calibration(cal_path) if (args.calibration or cal_path.is_file()) else None
    res = replay(run, params, cal)
    out = write_attitude(run_dir, name, res.table())
    b = np.degrees(res.gyro_bias_rad_s[-1]) * 3600
    print(f"replay: EKF over {res.t_s.size} samples; final gyro bias ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) deg/h; "
          f"calibration: {cal_path if cal is not None else 'none'}\nreplay: wrote {out}", file=sys.stderr)
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    import json

    import pandas as pd

    from ahrsref.calibration.model import load_calibration
    from ahrsref.datasets.run import read_attitude, read_run
    from ahrsref.eval.plots import tune_plot
    from ahrsref.filters.tune import build_tasks, load_grid, summarise, sweep

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: expected at least 1")
    grid = load_grid(args.grid)
    reference = args.reference or grid.reference or "smoothed"
    out = Path(args.out)
    for a in (out, *out.parents):
        if a.exists() and not a.is_dir():
            raise InputError(f"--out {out}: {a} is a file, expected a folder")
    o = out.resolve()
    for r in args.runs:  # every run, its calibration and its reference checked before any work is sent out
        rd = Path(r).resolve()
        if o == rd or rd in o.parents:
            raise InputError(f"--out {out}: inside the run folder {r} (expected a folder of its own)")
        run = read_run(Path(r))
        if run.mag is None:
            raise InputError(f"{r}/mag.parquet: not found (the EKF needs a magnetometer for its heading)")
        read_attitude(Path(r), reference)
        if (Path(r) / "calibration.json").is_file():
            load_calibration(Path(r) / "calibration.json")
    tasks = build_tasks(args.runs, grid, reference)
    print(f"tune: {len(tasks)} tasks ({len(grid.points)} points x {len(args.runs)} runs)", file=sys.stderr)
    rows, ran = sweep(tasks, out, scheduler=args.scheduler, resume=args.resume, workers=args.workers,
                      fingerprint=grid.fingerprint(args.runs, reference))
    if len(rows) != len(tasks):
        raise AhrsrefError(f"tune: {len(tasks) - len(rows)} of {len(tasks)} tasks gave no result")
    df = pd.DataFrame(rows).sort_values(["run_dir", "point"]).reset_index(drop=True)
    failed = df[df["error"].fillna("").astype(str) != ""] if "error" in df else df.iloc[:0]
    if len(failed):
        print(f"tune: {len(failed)} of {len(df)} tasks failed (score inf); the first: {failed['error'].iloc[0]}",
              file=sys.stderr)
    df.to_parquet(out / "results.parquet", index=False)
    df.to_csv(out / "results.csv", index=False)
    summary = summarise(rows, grid.names)
    summary.update({"reference": reference, "objective": grid.objective, "ran_now": ran,
                    "resumed": len(tasks) - ran})
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n", encoding="utf-8")
    ranked = list(summary["importance"]) or grid.names
    tune_plot(df, ranked, out / "score_vs_params.png")
    bm, bw = summary["best_mean"], summary["best_worst_case"]
    lines = ["# ahrsref tune", "",
             f"{summary['tasks']} tasks: {summary['points']} points x {summary['runs']} runs, against "
             f"`{reference}`; objective `{grid.objective}` (lower is better).", "",
             f"- best mean score {bm['mean_score']:.4f} (worst run {bm['worst_score']:.4f}): {bm['params']}",
             f"- best worst case {bw['worst_score']:.4f} (mean {bw['mean_score']:.4f}): {bw['params']}",
             f"- parameter importance (std of the mean score over its values): {summary['importance']}", "",
             "![score](score_vs_params.png)", "",
             "Rows: `results.parquet` / `results.csv` (one per run and point: parameters, metrics, score)."]
    (out / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"tune: {len(tasks)} tasks ({ran} run now, {len(tasks) - ran} from earlier results)")
    print(f"tune: best mean score {bm['mean_score']:.4f} at {bm['params']}")
    print(f"tune: best worst case {bw['worst_score']:.4f} at {bw['params']}")
    print(f"tune: wrote {out}", file=sys.stderr)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ahrsref.datasets.run import read_run, write_run
    from ahrsref.datasets.simulate import simulate

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder (expected a folder for the demo output)")
    import shutil

    sim = simulate("fms", seed=args.seed, condition="I")
    run_dir = write_run(sim.run, out / "run")
    run = read_run(run_dir)  # read back: the folder is valid by the contract
    print(_summary(run, run_dir))
    print("demo: simulated the paper's FMS run (condition I: heading +30 deg at 16 knots, 180 s).")
    # the same sensor tumbled by hand first (its field sweeps the sphere), as a
    # magnetometer is calibrated before a mission; the FMS run alone turns only 30 deg
    cal_run = write_run(simulate("tumble", seed=args.seed + 1).run, out / "calibration_run")
    report = out / "report"
    cal, cal_json, plots = _calibrate_run(cal_run, cal_run / "calibration.json", report / "calibration", "auto")
    print(_calibration_summary(cal, cal_json, plots))
    shutil.copyfile(cal_json, run_dir / "calibration.json")
    result, smoothed, cal_used = _smooth_run(run_dir, None, None)
    print(_smooth_summary(result, smoothed, cal_used))
    from ahrsref.eval.report import text_table, write_outputs
    from ahrsref.eval.score import score

    scored = score(read_run(run_dir), "ekf", "smoothed", {"heading"})
    write_outputs(scored, report, extra_md=_demo_calibration_md(cal, result, plots, report))
    print(text_table(scored))
    print(f"demo: wrote {report} (report.md, report.html, metrics.json, plots, recording.rrd, evo zip); "
          "the EKF is the seed paper's filter replayed on the simulated data (ahrsref replay).")
    return 0


def _demo_calibration_md(cal: Any, result: Any, plots: list[Path], report: Path) -> list[str]:
    import numpy as np

    m = cal.mag
    sig = np.degrees(np.nanmedian(result.sigma_rpy_rad, axis=0))
    lines = ["", "## Magnetometer calibration (the tumbled calibration run)", "",
             f"- fit: {m.fit}, coverage {m.coverage} (spread {m.spread:.3f})",
             f"- hard iron [uT]: {np.round(m.hard_iron_ut, 2).tolist()} "
             f"+- {np.round(m.hard_iron_sigma_ut, 3).tolist()}",
             f"- soft iron: {np.round(m.soft_iron, 4).tolist()}",
             f"- field {m.field_norm_ut:.2f} uT; norm residual {m.raw_residual_pct:.2f} % raw, "
             f"{m.residual_pct:.2f} % calibrated", ""]
    lines += [f"![{p.stem}]({p.relative_to(report).as_posix()})" for p in plots]
    lines += ["", "## The smoothed reference (the FMS run, calibration applied)", "",
              f"- model {result.model}, {result.keyframe_t_s.size} keyframes, {result.iterations} iterations",
              f"- median sigma roll / pitch / yaw: {sig[0]:.3f} / {sig[1]:.3f} / {sig[2]:.3f} deg"]
    return lines


# ---------------------------------------------------------------------------
# parser and entry point
# ---------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return value


def build_parser() -> argparse.ArgumentParser:
    from ahrsref import __version__
    from ahrsref.datasets.simulate import PROFILES

    # --quiet works before or after the command; SUPPRESS keeps a subcommand's
    # default from overwriting a --quiet given before it
    common = _Parser(add_help=False)
    common.add_argument("--quiet", "-q", action="store_true", default=argparse.SUPPRESS, help="no progress bars")
    parser = _Parser(prog="ahrsref",
                     description="Offline reference attitude for MEMS AHRS runs, and scoring against it.")
    parser.add_argument("--quiet", "-q", action="store_true", default=False, help="no progress bars")
    parser.add_argument("--version", action="version", version=f"ahrsref {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", parents=[common], help="simulate a test profile of the seed paper")
    p.add_argument("profile", choices=PROFILES, metavar="PROFILE", help=" | ".join(PROFILES))
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--duration", type=_positive_float, default=None,
                   help="seconds (default: static 300, kinematic 300, fms 180, mission 3600)")
    p.add_argument("--condition", choices=("I", "II"), default="I",
                   help="fms only: I = heading +30 deg, II = -30 deg (default I)")
    p.add_argument("--sensor", default=None,
                   help="TOML file overriding SensorModel fields (noise, biases, field_ut, dip_deg, ...)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("import", parents=[common], help="import a log into a run folder")
    p.add_argument("format", choices=("broad", "csv", "parquet"), metavar="FORMAT",
                   help="broad | csv | parquet")
    p.add_argument("src", help="file to import")
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--map", default=None, help="column map (TOML) for csv and parquet")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser("export", parents=[common], help="export an attitude table")
    p.add_argument("format", choices=("tum",), metavar="FORMAT", help="tum")
    p.add_argument("run", help="run folder")
    p.add_argument("name", help="attitude table name (e.g. ekf, reference, truth)")
    p.add_argument("--out", required=True, help="file to write")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("smooth", parents=[common],
                       help="smooth a run into attitude/smoothed (GTSAM attitude model)")
    p.add_argument("run", help="run folder")
    p.add_argument("--calibration", default=None,
                   help="calibration JSON (default RUN/calibration.json when it exists)")
    p.add_argument("--params", default=None, help="smoother parameters (TOML; fields of SmootherParams)")
    p.add_argument("--model", choices=("attitude", "nav", "auto"), default="auto",
                   help="attitude, nav (preintegrated accelerometer too), or auto: nav unless the run has a "
                        "forward speed (default auto)")
    p.set_defaults(func=cmd_smooth)

    p = sub.add_parser("calibrate", parents=[common],
                       help="calibrate the magnetometer (hard/soft iron), gyro bias and accelerometer of a run")
    p.add_argument("run", help="run folder")
    p.add_argument("--out", default=None, help="calibration JSON to write (default RUN/calibration.json)")
    p.add_argument("--fit", choices=("auto", "sphere", "diag", "full"), default="auto",
                   help="magnetometer fit: sphere (hard iron only), diag, full, or auto (default)")
    p.add_argument("--plots", default=None, help="folder for the plots (default: OUT's folder/<stem>_plots)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("replay", parents=[common], help="replay the seed paper's EKF on a run's raw data")
    p.add_argument("run", help="run folder")
    p.add_argument("--params", default=None, help="EKF parameters (TOML; fields of EkfParams)")
    p.add_argument("--name", default="replay", help="attitude table to write (default replay)")
    p.add_argument("--calibration", default=None,
                   help="calibration JSON (default RUN/calibration.json when it exists)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("score", parents=[common], help="score an attitude table against a reference")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folder(s); several give a summary table too")
    p.add_argument("--estimate", required=True, help="attitude table to score (e.g. ekf)")
    p.add_argument("--reference", required=True, help="attitude table to score against (e.g. smoothed, reference)")
    p.add_argument("--align", default=None, help="estimate and remove: any of time,mount,heading (default none)")
    p.add_argument("--spec", default="roll_pitch=1,heading=3", help="limits in deg (default roll_pitch=1,heading=3)")
    p.add_argument("--out", required=True, help="folder for metrics.json, the report, plots, recording and zip")
    p.set_defaults(func=cmd_score)

    p = sub.add_parser("tune", parents=[common], help="sweep EKF parameters over runs on Dask")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run folder(s)")
    p.add_argument("--grid", required=True, help="grid file (TOML; see the README)")
    p.add_argument("--reference", default=None, help="attitude table to score against (default: the grid's, "
                                                     "else smoothed)")
    p.add_argument("--out", required=True, help="folder for results.parquet/csv, summary.json and the report")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://HOST:PORT) or scheduler file; "
                                                     "default: a local cluster")
    p.add_argument("--workers", type=int, default=None, help="local cluster size (default: the CPU count)")
    p.add_argument("--resume", action="store_true", help="go on with the results already in --out")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("info", parents=[common], help="check a run folder and summarise it")
    p.add_argument("run", help="run folder")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("demo", parents=[common],
                       help="simulate -> calibrate -> smooth -> score -> report on a built-in simulated FMS run")
    p.add_argument("--out", required=True, help="folder for DIR/run, DIR/calibration_run and DIR/report")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ahrsref.progress import set_quiet

    set_quiet(bool(getattr(args, "quiet", False)))
    with warnings.catch_warnings():
        warnings.simplefilter("always", AhrsrefWarning)
        warnings.showwarning = _show_warning
        try:
            code: int = args.func(args)
        except AhrsrefError as exc:
            print(f"ahrsref {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"ahrsref {args.command}: interrupted", file=sys.stderr)
            return 130
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
