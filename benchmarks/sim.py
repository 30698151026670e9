"""Smoother accuracy on simulated profiles vs truth (issue 3's sim benchmark, attitude model).

Run: python benchmarks/sim.py [--seed N] [--calibration true|soft|none]. By
default the magnetometer is calibrated with the simulator's true hard and soft
iron; ``soft`` gives only the soft iron and ``none`` nothing, so that the
graph's own hard-iron states (``mag_states`` auto) have to find it.
Prints a Markdown table: roll / pitch / heading RMS and max error, 3-sigma
and 1-sigma coverage, gyro-bias error (vs bias + Earth rate) in deg/h, smoothing time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ahrsref.datasets.simulate import simulate
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.progress import set_quiet
from ahrsref.smoother import load_params, smooth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--calibration", choices=("true", "soft", "none"), default="true")
    ap.add_argument("--params", help="smoother parameters (TOML), as `ahrsref smooth --params`")
    args = ap.parse_args()
    seed = args.seed
    set_quiet(True)
    print(f"calibration: {args.calibration}\n")
    print("| profile | RMS roll / pitch / heading [deg] | max [deg] | 3-sigma coverage | 1-sigma coverage "
          "| bias err [deg/h] | hard iron est - true [uT] | time |")
    print("|---|---|---|---|---|---|---|---|")
    for prof, cond in (("fms", "I"), ("fms", "II"), ("static", "I"), ("kinematic", "I")):
        sim = simulate(prof, seed=seed, condition=cond)
        run = sim.run
        truth_cal = run.meta["simulation"]
        cal: dict | None = {"mag": {"hard_iron_uT": truth_cal["hard_iron_uT"], "soft_iron": truth_cal["soft_iron"]}}
        if args.calibration == "soft":
            cal = {"mag": {"soft_iron": truth_cal["soft_iron"]}}
        elif args.calibration == "none":
            cal = None
        t0 = time.perf_counter()
        # model auto: attitude (the runs have aiding/speed)
        res = smooth(run, load_params(args.params), calibration=cal)
        elapsed = time.perf_counter() - t0
        q_true = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
        err = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz) - quat_to_euler_zyx(q_true)))[:, ::-1]
        rms = np.sqrt(np.mean(err**2, axis=0))
        mx = np.abs(err).max(axis=0)
        cov = 100 * np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad), axis=0)
        cov1 = 100 * np.mean(np.abs(err) <= np.degrees(res.sigma_rpy_rad), axis=0)
        b_err = res.gyro_bias_rad_s - sim.gyro_bias_rad_s - sim.earth_rate_b_rad_s
        b_rms = np.degrees(np.sqrt(np.mean(np.sum(b_err**2, axis=1)))) * 3600
        name = f"{prof} {cond}" if prof == "fms" else prof
        h_true = np.asarray(truth_cal["hard_iron_uT"])
        if args.calibration == "soft":  # the residual is then S @ h
            h_true = np.asarray(truth_cal["soft_iron"]) @ h_true
        h_err = res.hard_iron_ut - h_true if args.calibration != "true" else res.hard_iron_ut
        h_cell = "n/a" if not np.isfinite(h_err).all() else (
            f"{h_err[0]:+.2f}, {h_err[1]:+.2f}, {h_err[2]:+.2f} (sigma {res.hard_iron_sigma_ut[0]:.2f}, "
            f"{res.hard_iron_sigma_ut[1]:.2f}, {res.hard_iron_sigma_ut[2]:.2f})")
        print(f"| {name} | {rms[0]:.3f} / {rms[1]:.3f} / {rms[2]:.3f} | {mx[0]:.2f} / {mx[1]:.2f} / {mx[2]:.2f} "
              f"| {cov[0]:.0f} / {cov[1]:.0f} / {cov[2]:.0f} % | {cov1[0]:.0f} / {cov1[1]:.0f} / {cov1[2]:.0f} % "
              f"| {b_rms:.1f} | {h_cell} | {elapsed:.1f} s |")


if __name__ == "__main__":
    main()
