"""The smoother on the Rasteiro robot-arm runs (150 mm/s), scored against the robot.

Run: python benchmarks/rasteiro.py [DATA_DIR] (default ../shared/data/rasteiro).
Every .mat file is its own robot run (SOURCE.md); the raw units are converted
by `rasteiro_io.load_run` (MPU9150 and the two RM3100 units with their field,
SENTRAL 6-axis without one) and smoothed with `ahrsref.smoother.smooth` at its
defaults (no calibration). A run the smoother refuses prints "refused: ...".

Scoring (ANCHORS.md, "Rasteiro"), on the robot's native samples (~14.3 Hz):

1. lag: the estimate's time offset from the cross-correlation of the two
   angular-rate magnitudes (`ahrsref.eval.align.time_offset`);
2. the estimate slerped to the robot's times (shifted by the lag);
3. a two-sided constant rotation fitted, q_est ~ A * q_ref * B: A (nav side)
   takes the arbitrary base heading and the base's tilt off the vertical
   (~1.6 deg), B (body side) the sensor's mounting on the tool; B starts from
   the body-rate Kabsch fit, then A and B by alternating chordal means;
4. BROAD's errors (common.error_angles) of q_est against A q_ref B: total /
   heading / inclination RMS [deg] over every robot sample inside the run.

Peers on the same samples and clock: offlineVQF 9D (6D for SENTRAL) from the
`vqf` package, default parameters; its sensor -> ENU output is converted to
NED. Coverage (common.coverage): the smoothed sigma slerped/interpolated to the
robot samples against the errors after alignment.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import Coverage, coverage, error_angles, print_coverage
from rasteiro_io import DATA, RAW_UNITS, iter_runs

from ahrsref.errors import InputError
from ahrsref.eval import align as al
from ahrsref.geometry import (
    attitude_enu_to_ned,
    matrix_to_quat,
    quat_conjugate,
    quat_interp,
    quat_multiply,
    quat_normalize,
)
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth


def _mean_quat(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of unit quaternions (K, 4) (sign-blind)."""
    m = q.T @ q
    _, v = np.linalg.eigh(m)
    out = v[:, -1]
    return out if out[0] >= 0 else -out


@dataclass
class Score:
    """Errors of an estimate against the robot, after alignment."""

    lag_s: float
    total_deg: float
    heading_deg: float
    incl_deg: float
    q_est: np.ndarray      # (K, 4) the estimate at the robot samples
    q_ref: np.ndarray      # (K, 4) the aligned robot attitude A q_ref B
    t_ref: np.ndarray      # (K,) the robot times (estimate's clock: + lag)
    nav_rot: np.ndarray    # A (4,): nav-side rotation fitted
    mount: np.ndarray      # B (4,): body-side rotation fitted

    def cell(self) -> str:
        return f"{self.total_deg:.2f} / {self.heading_deg:.2f} / {self.incl_deg:.2f}"


def two_sided_fit(q_e: np.ndarray, q_r: np.ndarray, t: np.ndarray,
                  iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) quaternions with q_e ~ A q_r B (A nav side, B body side)."""
    w_e, w_r = al.body_rates(t, q_e, al.RATE_BASELINE_S), al.body_rates(t, q_r, al.RATE_BASELINE_S)
    m = al.mount_from_rates(w_e, w_r)
    b = np.array([1.0, 0, 0, 0]) if m is None else matrix_to_quat(m)
    a = np.array([1.0, 0, 0, 0])
    for _ in range(iterations):
        a = _mean_quat(quat_multiply(q_e, quat_conjugate(quat_multiply(q_r, b))))
        b_new = _mean_quat(quat_multiply(quat_conjugate(quat_multiply(a, q_r)), q_e))
        if np.abs(np.abs(np.dot(b_new, b)) - 1.0) < 1e-14:
            b = b_new
            break
        b = b_new
    return a, b


def score_robot(t_est: np.ndarray, q_est: np.ndarray, t_ref: np.ndarray, q_ref: np.ndarray,
                lag_s: float | None = None) -> Score:
    """Score ``q_est`` (body -> NED at ``t_est``) against the robot (see the module docs).
    ``lag_s`` given: use it instead of estimating it."""
    if lag_s is None:
        lag_s = al.time_offset(t_est, q_est, t_ref, q_ref)
    te = t_ref + lag_s
    q_e = quat_interp(t_est, q_est, te)
    ok = np.isfinite(q_e).all(axis=1)
    q_e, q_r, te = q_e[ok], q_ref[ok], te[ok]
    a, b = two_sided_fit(q_e, q_r, te)
    q_al = quat_normalize(quat_multiply(a, quat_multiply(q_r, b)))
    total, heading, incl = error_angles(q_e, q_al)
    rms = [float(np.degrees(np.sqrt(np.mean(x**2)))) for x in (total, heading, incl)]
    return Score(lag_s, rms[0], rms[1], rms[2], q_e, q_al, te, a, b)


def offline_vqf(run) -> np.ndarray | None:
    """offlineVQF body -> NED on the run's samples (9D with a field, else 6D); None without vqf."""
    try:
        import vqf
    except ImportError:
        return None
    gyr = np.ascontiguousarray(run.omega_b_rad_s)
    acc = np.ascontiguousarray(run.f_b_m_s2)
    ts = float(np.median(np.diff(run.t_s)))
    if run.mag is None:
        return attitude_enu_to_ned(vqf.offlineVQF(gyr, acc, None, ts)["quat6D"])
    mag = np.ascontiguousarray(run.mag[["mx", "my", "mz"]].to_numpy())
    return attitude_enu_to_ned(vqf.offlineVQF(gyr, acc, mag, ts)["quat9D"])


def reference_arrays(run) -> tuple[np.ndarray, np.ndarray]:
    ref = run.attitude["reference"]
    return ref["t"].to_numpy(), ref[["qw", "qx", "qy", "qz"]].to_numpy()


def smoothed_coverage(res, sc: Score, t_est: np.ndarray) -> Coverage:
    """The smoothed sigma at the scored robot samples against the aligned errors."""
    sig = np.column_stack([np.interp(sc.t_ref, t_est, res.sigma_rpy_rad[:, i]) for i in range(3)])
    return coverage(sc.q_est, sig, sc.q_ref, np.ones(sc.t_ref.size, dtype=bool))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("data", nargs="?", default=str(DATA))
    args = ap.parse_args()
    data = Path(args.data)
    set_quiet(True)
    rows: dict[str, list[tuple[float, float]]] = {u: [] for u in RAW_UNITS}
    refused: dict[str, list[float]] = {u: [] for u in RAW_UNITS}
    cover: list[tuple[str, Coverage]] = []
    print("Total / heading / inclination RMSE [deg] against the robot's samples (lag, two-sided rotation fitted)")
    print()
    print("| path | unit | ahrsref | offlineVQF | lag ahrsref / oVQF [s] | ahrsref time |")
    print("|---|---|---|---|---|---|")
    for seq, unit, run in iter_runs(data):
        t_ref, q_ref = reference_arrays(run)
        vq = offline_vqf(run)
        s_v = score_robot(run.t_s, vq, t_ref, q_ref) if vq is not None else None
        t0 = time.perf_counter()
        try:
            res = smooth(run)
        except InputError as exc:
            lag_v = f"{s_v.lag_s:.3f}" if s_v else "n/a"
            print(f"| {seq} | {unit} | refused: {exc} | {s_v.cell() if s_v else 'n/a'} | - / {lag_v} | |",
                  flush=True)
            if s_v is not None:
                refused[unit].append(s_v.total_deg)
            continue
        elapsed = time.perf_counter() - t0
        s_a = score_robot(run.t_s, res.q_nb_wxyz, t_ref, q_ref)
        cover.append((f"{seq} {unit}", smoothed_coverage(res, s_a, run.t_s)))
        if s_v is not None:
            rows[unit].append((s_a.total_deg, s_v.total_deg))
        print(f"| {seq} | {unit} | {s_a.cell()} | {s_v.cell() if s_v else 'n/a'} | {s_a.lag_s:.3f} / "
              f"{s_v.lag_s if s_v else float('nan'):.3f} | {elapsed:.1f} s |", flush=True)
    print()
    print("Per unit: mean total RMSE, ahrsref / offlineVQF")
    print()
    print("| unit | runs | ahrsref | offlineVQF | ratio |")
    print("|---|---|---|---|---|")
    for unit, r in rows.items():
        if r:
            m = np.mean(r, axis=0)
            print(f"| {unit} | {len(r)} | {m[0]:.2f} | {m[1]:.2f} | {m[0] / m[1]:.2f} |")
        elif refused[unit]:
            print(f"| {unit} | 0 (refused) | n/a | {np.mean(refused[unit]):.2f} | n/a |")
        else:
            print(f"| {unit} | 0 | n/a | n/a | n/a |")
    if cover:
        print_coverage("The smoothed sigma against the error [deg] (robot samples, after alignment)", "run", cover)


if __name__ == "__main__":
    main()
