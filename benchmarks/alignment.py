"""Alignment on simulated runs: a known time offset, mount and heading offset recovered.

Run: python benchmarks/alignment.py [--seed 3]. For each profile the truth is
delayed by 0.137 s, mounted by (1.5, -0.8, 2.0) deg (roll, pitch, yaw),
turned by 4 deg about the vertical and given 0.05 deg of white noise (the
construction of tests/eval's alignment test); `score --align
time,mount,heading` then estimates the three.
"""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np
import pandas as pd

from ahrsref.datasets.simulate import simulate
from ahrsref.eval.score import score
from ahrsref.geometry import quat_from_euler_zyx, quat_from_rotvec, quat_interp, quat_multiply
from ahrsref.progress import set_quiet

TAU_S, MOUNT_DEG, HEADING_DEG = 0.137, (1.5, -0.8, 2.0), 4.0
PROFILES = (("static", None), ("fms", None), ("mission", 600.0), ("kinematic", None))


def offset_estimate(t: np.ndarray, q: np.ndarray, noise_deg: float = 0.05, seed: int = 1) -> np.ndarray:
    """``q`` delayed by TAU_S, mounted by MOUNT_DEG, turned by HEADING_DEG, plus white noise."""
    qm = quat_from_euler_zyx(*(math.radians(a) for a in MOUNT_DEG[::-1]))
    rz = quat_from_euler_zyx(math.radians(HEADING_DEG), 0.0, 0.0)
    noise = quat_from_rotvec(np.random.default_rng(seed).normal(scale=math.radians(noise_deg), size=(t.size, 3)))
    return quat_multiply(quat_multiply(rz, quat_multiply(quat_interp(t, q, t - TAU_S), qm)), noise)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=3)
    seed = ap.parse_args().seed
    set_quiet(True)
    print("| profile | time offset [ms] | mount roll / pitch / yaw [deg] | heading offset [deg] |")
    print("|---|---|---|---|")
    for profile, duration in PROFILES:
        run = simulate(profile, seed=seed, duration_s=duration).run
        tr = run.attitude["truth"]
        t, q = tr["t"].to_numpy(), tr[["qw", "qx", "qy", "qz"]].to_numpy()
        est = offset_estimate(t, q)
        run.attitude["est"] = pd.DataFrame({"t": t, "qw": est[:, 0], "qx": est[:, 1], "qy": est[:, 2],
                                            "qz": est[:, 3]})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the delayed estimate starts with NaN rows
            a = score(run, "est", "truth", {"time", "mount", "heading"}).alignment
        m = " / ".join(f"{x:.4g}" for x in a.mount_rpy_deg)
        print(f"| {profile} | {1000 * a.time_offset_s:.2f} | {m} | {a.heading_offset_deg:.3f} |", flush=True)


if __name__ == "__main__":
    main()
