"""Gyro bias from rest, accelerometer bias and scale from a multi-position static sequence.

Rest detector (`rest_mask`): a sample is at rest when, over the centred
``window_s`` (1 s), every gyro axis has a standard deviation below
``gyro_std_rad_s`` (0.005 rad/s = 0.29 deg/s), every accelerometer axis one
below ``accel_std_m_s2`` (0.05 m/s^2 = 5 mg) and the mean specific-force norm
is within ``gravity_dev_m_s2`` (0.3 m/s^2) of g; runs of rest shorter than
``min_span_s`` (2 s) are dropped. The simulated MEMS sensor's white noise is
0.0017 rad/s and 0.01 m/s^2 per 100 Hz sample, well inside; a move of a rate
table or a hand (tens of deg/s) is far outside. A rotation at a constant rate
about the vertical passes the test: do not calibrate on a turning table.

Gyro: the mean over all rest samples, with the standard error std / sqrt(N)
per axis (white noise). With no Earth-rate model it is the bias plus the
Earth rate seen in the rest positions, which is also what the smoother
estimates (up to 15 deg/h).

Accelerometer: each rest span is one position with mean specific force f_i.
The model ``f_i = (1 + s) * u_i + b`` with |u_i| = g (s and b per axis, the
scale error a fraction) is fitted by Gauss-Newton on
``|(f_i - b) / (1 + s)| - g``. Estimable when there are at least six
positions and every axis has seen gravity both ways (a position with that
axis above +g/2 and one below -g/2); otherwise the result says why not.
Sigmas come from the spans' own noise (std / sqrt(N)).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref.geometry import G0_M_S2
from ahrsref.timeseries import CALIBRATION_REST, rest_spans

__all__ = ["CALIBRATION_REST", "AccelCalibration", "GyroBias", "accel_calibration", "gyro_bias", "rest_spans"]

MIN_POSITIONS = 6


@dataclass
class GyroBias:
    """Gyro bias from rest: bias_rad_s (3,), its standard error (3,), the rest samples and spans."""

    bias_rad_s: np.ndarray
    sigma_rad_s: np.ndarray
    samples: int
    spans: int

    def to_json(self) -> dict[str, Any]:
        return {"bias_rad_s": self.bias_rad_s.tolist(), "sigma_rad_s": self.sigma_rad_s.tolist(),
                "rest_samples": self.samples, "rest_spans": self.spans}


def gyro_bias(gyro: np.ndarray, spans: list[tuple[int, int]]) -> GyroBias | None:
    """Mean gyro over the rest spans (None without rest)."""
    if not spans:
        return None
    x = np.concatenate([gyro[a:b] for a, b in spans])
    # standard error from the spread about each span's own mean (drift between spans is not noise)
    resid = np.concatenate([gyro[a:b] - gyro[a:b].mean(axis=0) for a, b in spans])
    return GyroBias(bias_rad_s=x.mean(axis=0), sigma_rad_s=resid.std(axis=0) / np.sqrt(x.shape[0]),
                    samples=int(x.shape[0]), spans=len(spans))


@dataclass
class AccelCalibration:
    """Accelerometer bias [m/s^2] and scale error (fraction), each (3,), with sigmas.

    ``estimable`` False: ``reason`` says why; the arrays are NaN.
    """

    estimable: bool
    bias_m_s2: np.ndarray
    scale_error: np.ndarray
    bias_sigma_m_s2: np.ndarray
    scale_sigma: np.ndarray
    positions: int
    residual_m_s2: float = float("nan")
    reason: str = ""
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        if not self.estimable:
            return {"estimable": False, "reason": self.reason, "positions": self.positions}
        return {"estimable": True, "bias_m_s2": self.bias_m_s2.tolist(), "scale_error": self.scale_error.tolist(),
                "bias_sigma_m_s2": self.bias_sigma_m_s2.tolist(), "scale_sigma": self.scale_sigma.tolist(),
                "positions": self.positions, "residual_m_s2": self.residual_m_s2}


def _not_estimable(reason: str, positions: int) -> AccelCalibration:
    nan = np.full(3, np.nan)
    return AccelCalibration(False, nan, nan, nan, nan, positions, reason=reason)


def accel_calibration(accel: np.ndarray, spans: list[tuple[int, int]], iterations: int = 30) -> AccelCalibration:
    """Bias and scale per axis from the rest spans as static positions."""
    n_pos = len(spans)
    if n_pos < MIN_POSITIONS:
        return _not_estimable(f"{n_pos} static positions, a six-position fit needs at least {MIN_POSITIONS}", n_pos)
    f = np.stack([accel[a:b].mean(axis=0) for a, b in spans])
    counts = np.array([b - a for a, b in spans], dtype=np.float64)
    noise = np.sqrt(np.mean(np.concatenate([(accel[a:b] - accel[a:b].mean(axis=0)) ** 2 for a, b in spans]),
                            axis=0).mean())
    # a quantised accelerometer can show no noise at all within a span: its step then bounds it
    noise = max(float(noise), 1e-4)
    half_g = 0.5 * G0_M_S2
    for axis, name in enumerate("xyz"):
        if not ((f[:, axis] > half_g).any() and (f[:, axis] < -half_g).any()):
            return _not_estimable(f"the {name} axis never saw gravity both ways (needs a position with it above "
                                  "+g/2 and one below -g/2)", n_pos)
    b = np.zeros(3)
    s = np.zeros(3)
    w = np.sqrt(counts) / noise  # whitening: sigma of a span mean = noise / sqrt(N)
    cov: np.ndarray = np.eye(6)
    r = np.zeros(n_pos)
    for _ in range(iterations):
        if not (np.isfinite(b).all() and np.isfinite(s).all()):
            break
        u = (f - b) / (1.0 + s)
        nu = np.linalg.norm(u, axis=1)
        r = nu - G0_M_S2
        g = u / nu[:, None]
        j_b = -g / (1.0 + s)
        j_s = -g * u / (1.0 + s)
        jac = np.hstack([j_b, j_s]) * w[:, None]
        jtj = jac.T @ jac
        step = np.linalg.lstsq(jtj, -jac.T @ (r * w), rcond=None)[0]
        b, s = b + step[:3], s + step[3:]
        cov = np.linalg.pinv(jtj)
        if np.abs(step).max() < 1e-12:
            break
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not (np.isfinite(b).all() and np.isfinite(s).all() and np.isfinite(sig).all() and np.abs(s).max() < 0.5):
        return _not_estimable("the six-position fit did not converge (the positions do not pin the model)", n_pos)
    return AccelCalibration(True, b, s, sig[:3], sig[3:], n_pos, residual_m_s2=float(np.sqrt(np.mean(r**2))))
