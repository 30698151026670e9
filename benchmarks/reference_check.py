"""The core claim, measured: is a real-time filter scored against the smoothed reference
scored as it would be against the true reference? (issue 11, item 4)

Run: python benchmarks/reference_check.py [--broad DIR] [--rasteiro DIR]
(defaults ../shared/data/broad and ../shared/data/rasteiro).

Filters, replayed from each run's raw samples: online VQF 9D (`vqf.VQF(ts).updateBatch`,
default parameters, sensor -> ENU converted to NED) and the project's EKF
(`ahrsref.filters.ekf.replay`, defaults). Each run is smoothed once
(`ahrsref.smoother.smooth`, defaults) and both filters are scored against it
and against the truth:

* BROAD development trials: BROAD's metric (common.broad_errors: total RMS over
  the ``movement`` samples, no alignment: the optical reference is pre-aligned,
  and the smoothed one is in the same sensor and magnetic frames);
* Rasteiro 150 mm/s runs (rasteiro.score_robot): at the robot's native samples,
  lag from the rate cross-correlation against the robot, a two-sided constant
  rotation fitted; against the smoothed reference the same samples (on the
  sensor clock), no lag, the same two-sided fit.

difference = RMS against smoothed - RMS against truth (> 0: the smoothed
reference overstates the filter's error). Beside it, the smoothed reference's
own view: its median 3 sigma (heading: sigma_yaw; inclination: hypot(sigma_roll,
sigma_pitch)) over the scored samples, and whether it certifies the spec by the
score report's rule (`ahrsref.eval.score`: 3 sigma_ref < limit / 3 on at least
95 % of the samples; roll/pitch limit 1 deg, heading 3 deg). An honest reference
says "no" for an axis whose RMS moves by more than 0.5 deg: where it says "yes" instead, the
heading or inclination difference is flagged "!".
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import broad_errors
from rasteiro import reference_arrays, score_robot
from rasteiro_io import DATA as RASTEIRO
from rasteiro_io import iter_runs

from ahrsref.datasets.broad import import_broad
from ahrsref.errors import InputError
from ahrsref.eval.score import CERTIFY_SHARE
from ahrsref.filters.ekf import replay
from ahrsref.geometry import attitude_enu_to_ned, quat_interp
from ahrsref.progress import set_quiet
from ahrsref.smoother import smooth

ROLL_PITCH_LIMIT_DEG, HEADING_LIMIT_DEG = 1.0, 3.0
FLAG_DEG = 0.5


def online_vqf(run) -> np.ndarray:
    import vqf

    gyr = np.ascontiguousarray(run.omega_b_rad_s)
    acc = np.ascontiguousarray(run.f_b_m_s2)
    ts = float(np.median(np.diff(run.t_s)))
    if run.mag is None:  # a 6-axis run: VQF's 6D attitude (relative heading, aligned when scoring)
        return attitude_enu_to_ned(vqf.VQF(ts).updateBatch(gyr, acc)["quat6D"])
    mag = np.ascontiguousarray(run.mag[["mx", "my", "mz"]].to_numpy())
    return attitude_enu_to_ned(vqf.VQF(ts).updateBatch(gyr, acc, mag)["quat9D"])


def filters(run) -> dict[str, np.ndarray | str]:
    """name -> NED attitude on the run's samples, or the refusal message."""
    out: dict[str, np.ndarray | str] = {}
    for name, fn in (("VQF", online_vqf), ("EKF", lambda r: replay(r).q_nb_wxyz)):
        try:
            out[name] = fn(run)
        except (InputError, ImportError) as exc:
            out[name] = f"{type(exc).__name__}: {exc}"
    return out


def sigma_view(sigma_rpy_rad: np.ndarray) -> tuple[float, float, bool, bool]:
    """(median 3 sigma heading, inclination [deg], certifies heading, certifies roll and pitch)."""
    s = np.degrees(sigma_rpy_rad)
    s_h, s_i = s[:, 2], np.hypot(s[:, 0], s[:, 1])
    cert_h = float(np.mean(3 * s_h < HEADING_LIMIT_DEG / 3)) >= CERTIFY_SHARE
    cert_rp = all(float(np.mean(3 * s[:, k] < ROLL_PITCH_LIMIT_DEG / 3)) >= CERTIFY_SHARE for k in (0, 1))
    return float(np.median(3 * s_h)), float(np.median(3 * s_i)), cert_h, cert_rp


HEAD = ("| run | filter | total vs truth | vs smoothed | difference (heading / incl.) | "
        "ref 3 sigma heading / incl. [deg] | certifies heading / roll-pitch |")


def row(name: str, filt: str, truth: tuple[float, float, float], smoothed: tuple[float, float, float],
        view: tuple[float, float, bool, bool]) -> str:
    """One table row; "!" marks an axis whose RMS moved by more than FLAG_DEG while the reference
    claims to certify it (heading: sigma_yaw; inclination: roll and pitch)."""
    d = [b - a for a, b in zip(truth, smoothed, strict=True)]
    yn = {True: "yes", False: "no"}
    flag_h = "!" if abs(d[1]) > FLAG_DEG and view[2] else ""
    flag_i = "!" if abs(d[2]) > FLAG_DEG and view[3] else ""
    return (f"| {name} | {filt} | {truth[0]:.2f} | {smoothed[0]:.2f} | {d[0]:+.2f} ({d[1]:+.2f}{flag_h} / "
            f"{d[2]:+.2f}{flag_i}) | {view[0]:.2f} / {view[1]:.2f} | {yn[view[2]]} / {yn[view[3]]} |")


def summary(label: str, diffs: dict[str, list[float]]) -> None:
    for filt, d in diffs.items():
        if d:
            a = np.asarray(d)
            print(f"{label} {filt}: {a.size} runs, mean |difference| {np.mean(np.abs(a)):.2f} deg, mean signed "
                  f"{np.mean(a):+.2f}, {int(np.sum(np.abs(a) > FLAG_DEG))} over {FLAG_DEG} deg")


def broad(data: Path) -> None:
    print("## BROAD development trials (total RMS [deg], BROAD metric, movement samples)\n")
    print(HEAD)
    print("|---" * 7 + "|")
    diffs: dict[str, list[float]] = {"VQF": [], "EKF": []}
    for src in sorted(data.glob("*.hdf5")):
        run = import_broad(src)
        res = smooth(run)
        q_ref = run.attitude["reference"][["qw", "qx", "qy", "qz"]].to_numpy()
        scored = run.scored["scored"].to_numpy()
        ok = scored & np.isfinite(q_ref).all(axis=1)
        view = sigma_view(res.sigma_rpy_rad[ok])
        for filt, q in filters(run).items():
            if isinstance(q, str):
                print(f"| {src.stem[:2]} | {filt} | refused: {q} | | | | |")
                continue
            truth = broad_errors(q, q_ref, scored)
            vs_s = broad_errors(q, res.q_nb_wxyz, ok)
            diffs[filt].append(vs_s[0] - truth[0])
            print(row(src.stem[:2], filt, truth, vs_s, view), flush=True)
    print()
    summary("BROAD", diffs)


def rasteiro(data: Path) -> None:
    print("\n## Rasteiro 150 mm/s (total RMS [deg] at the robot samples, two-sided rotation fitted)\n")
    print(HEAD)
    print("|---" * 7 + "|")
    diffs: dict[str, list[float]] = {"VQF": [], "EKF": []}
    for seq, unit, run in iter_runs(data):
        name = f"{seq} {unit}"
        try:
            res = smooth(run)
        except InputError as exc:
            print(f"| {name} | - | refused: {exc} | | | | |")
            continue
        t_ref, q_ref = reference_arrays(run)
        t = run.t_s
        for filt, q in filters(run).items():
            if isinstance(q, str):
                print(f"| {name} | {filt} | refused: {q} | | | | |")
                continue
            truth = score_robot(t, q, t_ref, q_ref)
            q_s = quat_interp(t, res.q_nb_wxyz, truth.t_ref)
            vs_s = score_robot(t, q, truth.t_ref, q_s, lag_s=0.0)
            sig = np.column_stack([np.interp(truth.t_ref, t, res.sigma_rpy_rad[:, i]) for i in range(3)])
            diffs[filt].append(vs_s.total_deg - truth.total_deg)
            print(row(name, filt, (truth.total_deg, truth.heading_deg, truth.incl_deg),
                      (vs_s.total_deg, vs_s.heading_deg, vs_s.incl_deg), sigma_view(sig)), flush=True)
    print()
    summary("Rasteiro", diffs)


def main() -> None:
    root = Path(__file__).resolve().parents[1].parent / "shared" / "data"
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--broad", default=str(root / "broad"))
    ap.add_argument("--rasteiro", default=str(RASTEIRO))
    args = ap.parse_args()
    set_quiet(True)
    print("Total RMS of a real-time filter against the true reference and against the smoothed one; "
          "'!' = that axis moved by more than 0.5 deg while the smoothed reference's sigma claims to certify it\n")
    if Path(args.broad).is_dir():
        broad(Path(args.broad))
    else:
        print(f"(no BROAD data at {args.broad})")
    if Path(args.rasteiro).is_dir():
        rasteiro(Path(args.rasteiro))
    else:
        print(f"(no Rasteiro data at {args.rasteiro})")


if __name__ == "__main__":
    main()
