"""DVL and position aiding against a disturbed magnetometer (issue 13's first "done when").

Run: python benchmarks/aiding.py [--seed 3] [--duration 3600] [--start 1500 --end 2100].
A simulated ``mission`` (DVL at 5 Hz, surface fixes every 10 min, depth; the
true magnetometer calibration), once as simulated and once with a 30 uT
body-frame bias added to the field from ``--start`` to ``--end``. For each:
the attitude model (magnetometer heading only) and the navigation model (DVL,
position fixes, depth, robust magnetometer factors). Printed: heading RMS over
the disturbed span and over the whole run [deg], roll / pitch RMS [deg], and
the median sigma_yaw over the span [deg], the share of samples within 3 sigma
per axis (roll, pitch, heading) over the span and over the whole run, and the
wall time. Also:
the navigation model without the DVL and the fixes (today's nav model on the
same run) for the "no worse than today" check.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from ahrsref.datasets.run import Run
from ahrsref.datasets.simulate import Simulation, simulate
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.pipelines.simulate import true_calibration
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth
from ahrsref.smoother.result import SmootherResult

BIAS_UT = np.array([30.0, 0.0, 0.0])


def disturbed(run: Run, start_s: float, end_s: float, bias_ut: np.ndarray = BIAS_UT) -> Run:
    """``run`` with ``bias_ut`` (body frame) added to its field over [start_s, end_s)."""
    assert run.mag is not None
    mag = run.mag.copy()
    span = ((mag["t"] >= start_s) & (mag["t"] < end_s)).to_numpy()
    mag.loc[span, ["mx", "my", "mz"]] += bias_ut
    return replace(run, mag=mag)


def without_aiding(run: Run, names: tuple[str, ...] = ("dvl", "position")) -> Run:
    """``run`` with the named aiding streams dropped."""
    return replace(run, aiding={k: v for k, v in run.aiding.items() if k not in names})


def errors_deg(res: SmootherResult, q_true: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, heading errors [deg]."""
    e = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz) - quat_to_euler_zyx(q_true)))
    return np.asarray(e[:, ::-1], dtype=np.float64)


def row(name: str, res: SmootherResult, q_true: np.ndarray, span: np.ndarray, seconds: float) -> str:
    e = errors_deg(res, q_true)
    ok = np.isfinite(e).all(axis=1) & np.isfinite(res.sigma_rpy_rad).all(axis=1)
    rms = np.sqrt(np.mean(e[ok] ** 2, axis=0))
    h_span = float(np.sqrt(np.mean(e[ok & span, 2] ** 2)))
    inside = np.abs(e) <= 3.0 * np.degrees(res.sigma_rpy_rad)
    cover = np.mean(inside[ok], axis=0)
    cover_span = np.mean(inside[ok & span], axis=0)
    sig_span = float(np.degrees(np.median(res.sigma_rpy_rad[ok & span, 2])))
    return (f"| {name} | {h_span:.3f} | {sig_span:.3f} | {' / '.join(f'{100 * c:.1f}' for c in cover_span)} % | "
            f"{rms[2]:.3f} | {rms[0]:.3f} / {rms[1]:.3f} | "
            f"{' / '.join(f'{100 * c:.1f}' for c in cover)} % | {seconds:.0f} s |")


def run_case(name: str, run: Run, sim: Simulation, model: str, span: np.ndarray) -> str:
    q_true = sim.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = smooth(run, calibration=true_calibration(sim), model=model)
    return row(name, res, q_true, span, time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--start", type=float, default=1500.0)
    ap.add_argument("--end", type=float, default=2100.0)
    args = ap.parse_args()
    set_quiet(True)
    sim = simulate("mission", seed=args.seed, duration_s=args.duration)
    t = sim.run.t_s
    span = (t >= args.start) & (t < args.end)
    print(f"mission {args.duration:g} s, seed {args.seed}; disturbance {BIAS_UT[0]:g} uT (body x) over "
          f"{args.start:g}-{args.end:g} s")
    print("| case | heading RMS, span [deg] | median sigma_yaw, span | within 3 sigma r / p / h, span | "
          "heading RMS, all | roll / pitch RMS | within 3 sigma r / p / h, all | time |")
    print("|---|---|---|---|---|---|---|---|")
    bad = disturbed(sim.run, args.start, args.end)
    cases = (("disturbed: attitude model (magnetometer only)", bad, "attitude"),
             ("disturbed: nav model, DVL + fixes + depth", bad, "nav"),
             ("disturbed: nav model without DVL and fixes", without_aiding(bad), "nav"),
             ("clean: attitude model", sim.run, "attitude"),
             ("clean: nav model, DVL + fixes + depth", sim.run, "nav"),
             ("clean: nav model without DVL and fixes (today)", without_aiding(sim.run), "nav"))
    for name, run, model in cases:
        print(run_case(name, run, sim, model, span), flush=True)


if __name__ == "__main__":
    main()
