"""6-axis runs: the magnetometer removed, roll and pitch against the 9-axis result.

Run: python benchmarks/six_axis.py [DATA_DIR]. For BROAD trials (the nav model,
as `--model auto` picks) and a simulated fms run (seed 3, the attitude model):
inclination and roll / pitch RMS differences between the 6-axis and the
9-axis smoothed attitude [deg], and for the simulated run the heading error
after its constant offset and the 3-sigma coverage of it by sigma_yaw.
"""

from __future__ import annotations

import argparse
import copy
import warnings
from pathlib import Path

import numpy as np

from ahrsref.datasets.broad import import_broad
from ahrsref.datasets.simulate import simulate
from ahrsref.geometry import quat_conjugate, quat_multiply, quat_to_euler_zyx, wrap_angle_deg
from ahrsref.pipelines.simulate import true_calibration
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth

TRIALS = ("01", "05", "07", "10", "14", "21")


def differences(q6: np.ndarray, q9: np.ndarray) -> tuple[float, float, float]:
    """(inclination, roll, pitch) RMS differences [deg]."""
    e = quat_multiply(q6, quat_conjugate(q9))
    e = np.where(e[:, :1] < 0, -e, e)
    incl = 2 * np.arccos(np.clip(np.sqrt(e[:, 0] ** 2 + e[:, 3] ** 2), 0.0, 1.0))
    d = wrap_angle_deg(np.degrees(quat_to_euler_zyx(q6) - quat_to_euler_zyx(q9)))
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return rms(np.degrees(incl)), rms(d[:, 2]), rms(d[:, 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data", nargs="?", default=str(Path(__file__).resolve().parents[1].parent / "shared/data/broad"))
    data = Path(ap.parse_args().data)
    set_quiet(True)
    warnings.simplefilter("ignore")
    print("| run | inclination RMS diff [deg] | roll / pitch RMS diff [deg] |")
    print("|---|---|---|")
    for src in sorted(data.glob("*.hdf5")):
        if src.stem[:2] not in TRIALS:
            continue
        run = import_broad(src)
        q9 = smooth(run).q_nb_wxyz
        six = copy.deepcopy(run)
        six.mag = None
        incl, roll, pitch = differences(smooth(six).q_nb_wxyz, q9)
        print(f"| BROAD {src.stem[:2]} | {incl:.4f} | {roll:.4f} / {pitch:.4f} |", flush=True)
    sim = simulate("fms", seed=3)
    cal = true_calibration(sim)
    q9 = smooth(sim.run, calibration=cal).q_nb_wxyz
    six = copy.deepcopy(sim.run)
    six.mag = None
    res = smooth(six, calibration=cal)
    incl, roll, pitch = differences(res.q_nb_wxyz, q9)
    print(f"| sim fms seed 3 | {incl:.4f} | {roll:.4f} / {pitch:.4f} |")
    q_true = sim.run.attitude["truth"][["qw", "qx", "qy", "qz"]].to_numpy()
    e_yaw = wrap_angle_deg(np.degrees(quat_to_euler_zyx(res.q_nb_wxyz)[:, 0] - quat_to_euler_zyx(q_true)[:, 0]))
    e_yaw = wrap_angle_deg(e_yaw - np.degrees(np.angle(np.mean(np.exp(1j * np.radians(e_yaw))))))
    s = np.degrees(res.sigma_rpy_rad[:, 2])
    print(f"\nsim fms, relative heading: error after its constant offset {np.sqrt(np.mean(e_yaw**2)):.3f} deg RMS; "
          f"sigma_yaw {s[0]:.3f} -> {s[-1]:.2f} deg; within 3 sigma {100 * np.mean(np.abs(e_yaw) <= 3 * s):.1f} %")


if __name__ == "__main__":
    main()
