"""Shared by the real-data benchmarks: the BROAD error metric and the sigma's coverage.

Errors (BROAD's definition): q_err = q_est * conj(q_ref) in the nav frame;
total = 2 acos|w|, heading = 2 atan(z / w) (signed: the rotation about the
vertical), inclination = 2 acos sqrt(w^2 + z^2) (the remaining tilt).
Coverage: the share of samples whose |heading error| is within k sigma_yaw
and whose inclination error is within k hypot(sigma_roll, sigma_pitch)
(inclination is unsigned, so its 1-sigma share of a Gaussian tilt would be
39 %, its 3-sigma share 98.9 %: Rayleigh, for equal roll and pitch sigmas).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahrsref.geometry import quat_conjugate, quat_multiply


def error_angles(q_est: np.ndarray, q_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(total, signed heading, inclination) [rad] per sample."""
    e = quat_multiply(q_est, quat_conjugate(q_ref))
    e = np.where(e[:, :1] < 0, -e, e)
    w, z = e[:, 0], e[:, 3]
    total = 2 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2 * np.arctan2(z, w)
    incl = 2 * np.arccos(np.clip(np.sqrt(w**2 + z**2), 0.0, 1.0))
    return total, heading, incl


def broad_errors(q_est: np.ndarray, q_ref: np.ndarray, scored: np.ndarray) -> tuple[float, float, float]:
    """(total, heading, inclination) RMSE [deg] over the scored samples with a finite reference."""
    ok = scored & np.isfinite(q_ref).all(axis=1) & np.isfinite(q_est).all(axis=1)
    total, heading, incl = error_angles(q_est[ok], q_ref[ok])
    rmse = [float(np.degrees(np.sqrt(np.mean(x**2)))) for x in (total, heading, incl)]
    return rmse[0], rmse[1], rmse[2]


@dataclass
class Coverage:
    """Per-run coverage figures (fractions) and sizes [deg]."""

    n: int
    heading_rms_deg: float
    heading_sigma_median_deg: float
    heading_1: float
    heading_3: float
    incl_rms_deg: float
    incl_sigma_median_deg: float
    incl_1: float
    incl_3: float

    def row(self) -> str:
        return (f"{self.heading_rms_deg:.2f} | {self.heading_sigma_median_deg:.2f} | "
                f"{100 * self.heading_1:.0f} / {100 * self.heading_3:.0f} % | {self.incl_rms_deg:.2f} | "
                f"{self.incl_sigma_median_deg:.2f} | {100 * self.incl_1:.0f} / {100 * self.incl_3:.0f} %")


HEADER = ("heading RMS | median sigma_yaw | heading in 1 / 3 sigma | inclination RMS | median incl. sigma | "
          "inclination in 1 / 3 sigma")


def coverage(q_est: np.ndarray, sigma_rpy_rad: np.ndarray, q_ref: np.ndarray, scored: np.ndarray) -> Coverage:
    """How often the error falls inside 1 and 3 sigma (see the module docs)."""
    ok = scored & np.isfinite(q_ref).all(axis=1) & np.isfinite(q_est).all(axis=1)
    _, heading, incl = error_angles(q_est[ok], q_ref[ok])
    s = sigma_rpy_rad[ok]
    s_h, s_i = s[:, 2], np.hypot(s[:, 0], s[:, 1])
    return Coverage(
        n=int(ok.sum()), heading_rms_deg=float(np.degrees(np.sqrt(np.mean(heading**2)))),
        heading_sigma_median_deg=float(np.degrees(np.median(s_h))),
        heading_1=float(np.mean(np.abs(heading) <= s_h)), heading_3=float(np.mean(np.abs(heading) <= 3 * s_h)),
        incl_rms_deg=float(np.degrees(np.sqrt(np.mean(incl**2)))),
        incl_sigma_median_deg=float(np.degrees(np.median(s_i))),
        incl_1=float(np.mean(incl <= s_i)), incl_3=float(np.mean(incl <= 3 * s_i)))


def pooled(rows: list[Coverage]) -> str:
    """The sample-weighted pooled shares and the worst run's 3-sigma shares."""
    n = np.array([r.n for r in rows], dtype=float)
    w = n / n.sum()
    h1, h3 = float(np.sum(w * [r.heading_1 for r in rows])), float(np.sum(w * [r.heading_3 for r in rows]))
    i1, i3 = float(np.sum(w * [r.incl_1 for r in rows])), float(np.sum(w * [r.incl_3 for r in rows]))
    return (f"pooled: heading {100 * h1:.0f} % in 1 sigma, {100 * h3:.0f} % in 3 sigma (worst run "
            f"{100 * min(r.heading_3 for r in rows):.0f} %); inclination {100 * i1:.0f} % in 1 sigma, "
            f"{100 * i3:.0f} % in 3 sigma (worst run {100 * min(r.incl_3 for r in rows):.0f} %)")


def print_coverage(title: str, first_column: str, cover: list[tuple[str, Coverage]]) -> None:
    """The coverage table of `coverage` rows and the pooled line, as markdown on stdout."""
    print(f"\n{title}\n")
    print(f"| {first_column} | {HEADER} |")
    print("|---" * 7 + "|")
    for name, c in cover:
        print(f"| {name} | {c.row()} |")
    print("\n" + pooled([c for _, c in cover]))
