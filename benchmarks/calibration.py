"""Calibration on simulated data (issue 4's measurements).

Run: python benchmarks/calibration.py [--seed N]. Prints three tables:

1. magnetometer fits: full-sphere (``tumble``) and vehicle-like (``static``,
   ``mission`` 600 s, ``fms``) runs with the simulator's hard iron
   [12, -7, 4] uT and soft iron (within +-6 % of identity): fit, coverage,
   hard-iron error and sigma, norm residual;
2. the six-position accelerometer fit (scale errors 0.3 / -0.2 / 0.4 %) and
   the gyro bias from rest against the truth over the rest samples;
3. heading of the smoothed reference on the fms runs (conditions I and II)
   with each magnetometer calibration: none (graph states off), none (the
   graph's own hard-iron states, the default), the fms run's own (poor
   coverage: the plane fallback), a tumble of the same sensor, and the truth.
"""

from __future__ import annotations

import argparse

import numpy as np

from ahrsref.calibration import calibrate, calibrate_mag
from ahrsref.calibration.inertial import rest_spans
from ahrsref.datasets.simulate import SensorModel, simulate
from ahrsref.geometry import G0_M_S2, quat_to_euler_zyx, wrap_angle_deg
from ahrsref.progress import set_quiet
from ahrsref.smoother import SmootherParams, smooth_attitude


def _vec(v: np.ndarray, fmt: str = "+.2f") -> str:
    return ", ".join(f"{x:{fmt}}" for x in v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=21)
    seed = ap.parse_args().seed
    set_quiet(True)

    print("| run | fit | coverage (spread) | hard iron - true [uT] | sigma [uT] | residual raw -> cal |")
    print("|---|---|---|---|---|---|")
    for prof, kw in (("tumble", {}), ("static", {}), ("mission", {"duration_s": 600.0}), ("fms", {})):
        run = simulate(prof, seed=seed, **kw).run
        h_true = np.asarray(run.meta["simulation"]["hard_iron_uT"])
        cal = calibrate_mag(run.mag[["mx", "my", "mz"]].to_numpy())
        print(f"| {prof} | {cal.fit} | {cal.coverage} ({cal.spread:.3f}) | {_vec(cal.hard_iron_ut - h_true)} "
              f"| {_vec(cal.hard_iron_sigma_ut, '.3f')} | {cal.raw_residual_pct:.1f} -> {cal.residual_pct:.2f} % |")

    print()
    sensor = SensorModel(accel_scale_error=(0.003, -0.002, 0.004))
    print("| six-position seed | accel bias error [mg] | scale error [%] | gyro bias error / sigma |")
    print("|---|---|---|---|")
    for s in (seed, seed + 1, seed + 2):
        sim = simulate("sixpos", seed=s, sensor=sensor)
        res = calibrate(sim.run)
        a, g = res.accel, res.gyro
        assert g is not None
        b_err = (a.bias_m_s2 - np.asarray(sim.run.meta["simulation"]["accel_bias_m_s2"])) / (1e-3 * G0_M_S2)
        s_err = 100 * (a.scale_error - np.asarray(sensor.accel_scale_error))
        spans = rest_spans(sim.run.t_s, sim.run.imu[["gx", "gy", "gz"]].to_numpy(), sim.run.f_b_m_s2)
        idx = np.concatenate([np.arange(i0, i1) for i0, i1 in spans])
        truth = (sim.gyro_bias_rad_s + sim.earth_rate_b_rad_s)[idx].mean(axis=0)
        z = (g.bias_rad_s - truth) / g.sigma_rad_s
        print(f"| {s} | {_vec(b_err, '+.3f')} | {_vec(s_err, '+.4f')} | {_vec(z)} |")

    print()
    print("| fms | magnetometer calibration | heading RMS / max [deg] | 3-sigma coverage (heading) |")
    print("|---|---|---|---|")
    tumble_cal = calibrate(simulate("tumble", seed=seed + 100).run)
    for cond in ("I", "II"):
        run = simulate("fms", seed=seed, condition=cond).run
        truth = run.meta["simulation"]
        own = calibrate(run)
        cases = (
            ("none, graph states off", None, "off"),
            ("none, graph hard-iron states (default)", None, "auto"),
            (f"the fms run's own ({own.mag.fit}, coverage {own.mag.coverage})", own.mag, "auto"),
            ("a tumble of the same sensor (full, good)", tumble_cal.mag, "auto"),
            ("truth", "truth", "auto"),
        )
        q_true = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
        for label, mag_cal, states in cases:
            if mag_cal is None:
                cal = None
            elif mag_cal == "truth":
                cal = {"mag": {"hard_iron_uT": truth["hard_iron_uT"], "soft_iron": truth["soft_iron"]}}
            else:
                cal = {"mag": {"hard_iron_uT": mag_cal.hard_iron_ut.tolist(), "soft_iron": mag_cal.soft_iron.tolist(),
                               "coverage": mag_cal.coverage}}
            res = smooth_attitude(run, SmootherParams(mag_states=states), cal)
            err = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz)[:, 0] - quat_to_euler_zyx(q_true)[:, 0]))
            cov = 100 * np.mean(np.abs(err) <= 3 * np.degrees(res.sigma_rpy_rad[:, 2]))
            print(f"| {cond} | {label} | {np.sqrt(np.mean(err**2)):.3f} / {np.abs(err).max():.2f} | {cov:.0f} % |",
                  flush=True)


if __name__ == "__main__":
    main()
