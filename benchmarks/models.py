"""Attitude model against navigation model on simulated vehicle runs (what `--model auto` chooses by).

Run: python benchmarks/models.py [--seed 21]. Mission (900 s), kinematic and
fms I with the true magnetometer calibration and a speed source; roll /
pitch / heading RMS error against the truth [deg] and wall time for each model.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from ahrsref.datasets.simulate import simulate
from ahrsref.geometry import quat_to_euler_zyx, wrap_angle_deg
from ahrsref.pipelines.simulate import true_calibration
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth

CASES = (("mission", 900.0, "I"), ("kinematic", None, "I"), ("fms", None, "I"))


def rms_deg(q_est: np.ndarray, q_true: np.ndarray) -> str:
    e = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q_est) - quat_to_euler_zyx(q_true)))
    roll, pitch, heading = (float(np.sqrt(np.mean(e[:, i] ** 2))) for i in (2, 1, 0))
    return f"{roll:.3f} / {pitch:.3f} / {heading:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=21)
    seed = ap.parse_args().seed
    set_quiet(True)
    print("| run | attitude: RMS roll / pitch / heading [deg] | time | nav: RMS roll / pitch / heading [deg] | time |")
    print("|---|---|---|---|---|")
    for profile, duration, condition in CASES:
        sim = simulate(profile, seed=seed, duration_s=duration, condition=condition)
        q_true = sim.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
        cells = []
        for model in ("attitude", "nav"):
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = smooth(sim.run, calibration=true_calibration(sim), model=model)
            cells += [rms_deg(res.q_nb_wxyz, q_true), f"{time.perf_counter() - t0:.1f} s"]
        name = f"{profile} {duration:g} s" if duration else profile + (f" {condition}" if profile == "fms" else "")
        print(f"| {name} | {' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
