"""The replayed EKF (issue 6's measurements).

Run: python benchmarks/ekf.py. Prints:

1. samples/s of `ahrsref.filters.ekf.replay` on 1 h of 100 Hz data (one core,
   after numba's compile; the compile time is printed too);
2. the EKF against truth on simulated static, kinematic and fms runs (true
   magnetometer calibration, default parameters), after a 30 s convergence
   span: roll / pitch / heading RMS and max, and the spec check;
3. G-slave on vs off in the fms turns (the samples where the yaw rate exceeds
   1 deg/s), with and without the speed correction: the tilt error.
4. a 100-point sweep over 3 fms runs of 180 s on the local cluster: wall time.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ahrsref.datasets.run import write_run
from ahrsref.datasets.simulate import simulate
from ahrsref.filters.ekf import EkfParams, replay
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.progress import set_quiet


def _cal(run):  # type: ignore[no-untyped-def]
    s = run.meta["simulation"]
    return {"mag": {"hard_iron_uT": s["hard_iron_uT"], "soft_iron": s["soft_iron"]}}


def _err(run, q):  # type: ignore[no-untyped-def]
    qt = run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    return wrap_angle_deg(np.degrees(quat_to_euler_zyx(q) - quat_to_euler_zyx(qt)))[:, ::-1]


def main() -> None:
    set_quiet(True)
    run = simulate("mission", seed=1, duration_s=3600.0).run
    t0 = time.perf_counter()
    replay(simulate("fms", seed=1, duration_s=5.0).run)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    replay(run, calibration=_cal(run))
    el = time.perf_counter() - t0
    print(f"replay of 1 h (360001 samples): {el:.2f} s, {360001 / el / 1e3:.0f}k samples/s "
          f"(first call, with compile or cache load: {compile_s:.2f} s)\n")

    print("| profile | RMS roll / pitch / heading [deg] | max [deg] | spec (1 / 1 / 3 deg, max) |")
    print("|---|---|---|---|")
    for prof, cond in (("static", "I"), ("kinematic", "I"), ("fms", "I"), ("fms", "II")):
        r = simulate(prof, seed=21, condition=cond).run
        e = _err(r, replay(r, calibration=_cal(r)).q_nb_wxyz)[r.t_s > r.t_s[0] + 30.0]
        rms, mx = np.sqrt(np.mean(e**2, axis=0)), np.abs(e).max(axis=0)
        ok = mx[0] < 1 and mx[1] < 1 and mx[2] < 3
        name = f"fms {cond}" if prof == "fms" else prof
        print(f"| {name} | {rms[0]:.3f} / {rms[1]:.3f} / {rms[2]:.3f} | {mx[0]:.2f} / {mx[1]:.2f} / {mx[2]:.2f} "
              f"| {'pass' if ok else 'FAIL'} |")

    print("\n| fms | speed correction | G-slave | roll RMS / max in turns [deg] | pitch RMS / max in turns [deg] |")
    print("|---|---|---|---|---|")
    for cond in ("I", "II"):
        r = simulate("fms", seed=21, condition=cond).run
        from ahrsref.eval.align import body_rates

        qt = r.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
        turn = np.abs(np.degrees(body_rates(r.t_s, qt)[:, 2])) > 1.0
        for use_speed in (False, True):
            for gs in (False, True):
                p = dataclasses.replace(EkfParams(), gslave=gs, use_speed=use_speed)
                e = _err(r, replay(r, p, _cal(r)).q_nb_wxyz)[turn]
                print(f"| {cond} | {'on' if use_speed else 'off'} | {'on' if gs else 'off'} | "
                      f"{np.sqrt(np.mean(e[:, 0] ** 2)):.3f} / {np.abs(e[:, 0]).max():.2f} | "
                      f"{np.sqrt(np.mean(e[:, 1] ** 2)):.3f} / {np.abs(e[:, 1]).max():.2f} |", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        runs = []
        for i in range(3):
            r = simulate("fms", seed=40 + i, condition="I" if i % 2 == 0 else "II").run
            d = write_run(r, Path(tmp) / f"r{i}")
            (d / "calibration.json").write_text(json.dumps(_cal(r)))
            runs.append(str(d))
        (Path(tmp) / "g.toml").write_text(
            'reference = "truth"\n[grid]\nsigma_mag_rad = [0.01, 0.02, 0.05, 0.1, 0.2]\n'
            "sigma_accel_rad = [0.01, 0.02, 0.05, 0.1, 0.2]\ngslave_factor = [1.0, 3.0, 10.0, 30.0]\n")
        exe = str(Path(sys.executable).with_name("ahrsref"))
        t0 = time.perf_counter()
        subprocess.run([exe, "--quiet", "tune", *runs, "--grid", str(Path(tmp) / "g.toml"), "--out",
                        str(Path(tmp) / "out")], check=True, capture_output=True)
        print(f"\n100-point sweep over 3 fms runs of 180 s (300 tasks), local cluster: "
              f"{time.perf_counter() - t0:.1f} s wall, end to end")


if __name__ == "__main__":
    main()
