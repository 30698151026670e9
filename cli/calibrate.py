"""``ahrsref calibrate RUN [--out FILE] [--fit KIND] [--plots DIR]``: the calibration JSON and plots."""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from ahrsref.cli.common import quiet_parent
from ahrsref.geometry import G0_M_S2


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("calibrate", parents=[quiet_parent()],
                              help="calibrate the magnetometer (hard/soft iron), gyro bias and accelerometer of a run")
    p.add_argument("run", help="run folder")
    p.add_argument("--out", default=None, help="calibration JSON to write (default RUN/calibration.json)")
    p.add_argument("--fit", choices=("auto", "sphere", "diag", "full"), default="auto",
                   help="magnetometer fit: sphere (hard iron only), diag, full, or auto (default)")
    p.add_argument("--plots", default=None, help="folder for the plots (default: OUT's folder/<stem>_plots)")
    p.set_defaults(func=run)


def _wmm_lines(result: Any) -> list[str]:
    w = result.wmm
    if w is not None and "field_uT" in w:
        dip = f", dip {w['dip_diff_deg']:+.2f} deg" if w.get("dip_diff_deg") is not None else ""
        return [f"calibrate: {w['model']}: field {w['field_uT']:.2f} uT, dip {w['dip_deg']:.2f} deg; "
                f"fitted minus model: field {w['field_diff_uT']:+.2f} uT{dip}"]
    if w is not None:
        return [f"calibrate: {w['model']}: {w['note']}"]
    return []


def _inertial_lines(result: Any) -> list[str]:
    lines = []
    if result.gyro is not None:
        b = np.degrees(result.gyro.bias_rad_s) * 3600
        bs = np.degrees(result.gyro.sigma_rad_s) * 3600
        lines.append(f"calibrate: gyro bias ({b[0]:.1f}, {b[1]:.1f}, {b[2]:.1f}) +- ({bs[0]:.1f}, {bs[1]:.1f}, "
                     f"{bs[2]:.1f}) deg/h from {result.gyro.spans} rest spans")
    a = result.accel
    if a.estimable:
        bm = a.bias_m_s2 / G0_M_S2 * 1e3
        lines.append(f"calibrate: accelerometer bias ({bm[0]:.2f}, {bm[1]:.2f}, {bm[2]:.2f}) mg, scale error "
                     f"({100 * a.scale_error[0]:.3f}, {100 * a.scale_error[1]:.3f}, {100 * a.scale_error[2]:.3f}) % "
                     f"from {a.positions} positions")
    return lines


def summary(done: Any) -> str:
    """The lines ``calibrate`` prints for a `CalibrateRunResult`."""
    result, out, plots = done.calibration, done.json_path, done.plots
    m = result.mag
    h, s = m.hard_iron_ut, m.hard_iron_sigma_ut
    lines = [f"calibrate: magnetometer {m.fit} fit, coverage {m.coverage} (spread {m.spread:.3f}, "
             f"{m.cells_pct:.0f} % of direction cells), {m.samples} samples",
             f"calibrate: hard iron ({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}) +- "
             f"({s[0]:.3f}, {s[1]:.3f}, {s[2]:.3f}) uT; field {m.field_norm_ut:.2f} uT; "
             f"norm residual {m.raw_residual_pct:.2f} % -> {m.residual_pct:.2f} %"]
    if np.isfinite(result.dip_deg):
        lines.append(f"calibrate: dip measured at rest {result.dip_deg:.2f} deg")
    lines += _wmm_lines(result)
    r, rs = result.smoother_residual_ut, result.smoother_residual_sigma_ut
    if np.isfinite(r).all():
        lines.append(f"calibrate: smoother's residual hard iron after the fit ({r[0]:.2f}, {r[1]:.2f}, {r[2]:.2f}) "
                     f"+- ({rs[0]:.2f}, {rs[1]:.2f}, {rs[2]:.2f}) uT")
    lines += _inertial_lines(result)
    lines += [f"calibrate: note: {note}" for note in result.notes]
    lines.append(f"calibrate: wrote {out} and {len(plots)} plots in {plots[0].parent if plots else '-'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ahrsref.pipelines.calibrate import calibrate_run

    done = calibrate_run(args.run, args.out, args.plots, args.fit)
    print(summary(done), file=sys.stderr)
    return 0
