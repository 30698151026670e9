"""The sigma a run's own evidence supports: local residual floors on top of the marginals.

The graph's marginal covariance treats every gravity and heading factor as an
independent measurement, so it shrinks as 1 / sqrt(factors): 0.2 deg of
heading after a minute at 10 Hz. Real errors are not independent: a field
distorted by nearby iron, a residual soft iron, a gyro scale error, a hand's
accelerations or an accelerometer misalignment bend the measurement for
seconds to minutes, and the solution follows them. On BROAD's development
trials the marginal 3-sigma band held 33 % of the heading errors and 41 % of
the inclination errors.

The evidence is in the run: after the solve, the field and the specific force
are averaged over their windows in the solved attitude and compared with what
the solution predicts (magnetic north rotated by the declination, and up):

    e_h(t) = azimuth of mean_window(R m_b) - declination      (heading residual)
    e_t(t) = angle between mean_window(R f_b) and up            (tilt residual)

Where the solution is right these are the measurements' own errors; where it
follows a slow disturbance they understate it. Their RMS over a centred window
of ``evidence_window_s`` is taken as an error the factors cannot average away
and added in quadrature to the marginal sigma:

    sigma_yaw^2   = marginal^2 + mean_W(e_h^2)
    sigma_roll^2  = marginal^2 + mean_W(e_t^2) / 2,   likewise pitch

(the tilt residual is split evenly between roll and pitch, so the
inclination sigma hypot(sigma_roll, sigma_pitch) gains mean_W(e_t^2)).

The marginal itself comes from noise models that are floors for real runs
(gyro density 6x its white noise, 3 deg per field direction): before the
terms are added it is scaled by the a-posteriori variance factor
2 E / (m - n), capped at 1 (`ahrsref.smoother.solve.variance_factor`), so that
on clean data it is the noise the residuals show (simulated heading: 0.18 deg
from the floors, 0.01 deg scaled).

Two errors leave no residual at all, so the terms above cannot see them:

    sigma_roll^2, sigma_pitch^2  +=  (b_a / g)^2                 (accelerometer bias)
    sigma_yaw^2                  +=  tan(dip)^2 (b_a / g)^2        (its coupling)

b_a is ``accel_bias_sigma_m_s2`` (per axis, 1 mg by default): the attitude
model has no accelerometer bias, so its gravity direction and tilt follow the
bias. The heading is fitted so that the field has no east component, and a
tilt error delta about magnetic north turns the field's vertical part into
an east part: heading error tan(dip) delta, with tan(dip) from the solved,
window-averaged field. On the simulator these are the largest errors (pooled
over 16 seeds: 1 sigma holds 64-84 % and 3 sigma 99-100 % per axis).

A magnetometer whose soft iron is not calibrated (no calibration soft_iron, or
one from a poor-coverage fit,
no meta ``magnetometer_calibrated``) bends the heading by a smooth function
of the heading itself, which the solution follows, so again no residual
shows it; sigma_yaw^2 gains ``uncalibrated_soft_iron``^2 (3 % per element: a
heading error of about that many radians RMS). On the simulator's
uncalibrated runs (soft iron within 6 % of identity) 3 sigma then holds
99-100 % of the headings.

The tilt residual e_t is *not* coupled into the heading: on BROAD's
translation trials it measures the hand's accelerations, not a tilt error,
and coupling it made heading 1 sigma hold 90 % of BROAD's samples (80 %
without).

A relative heading (no magnetometer) has no heading evidence at all; its
sigma_yaw gains ``relative_scale_sigma`` times the rotation about the
vertical since the start (a gyro scale-factor error of that size). The
specific force is the one the gravity factors used (speed and lever-arm terms
removed) and the field the calibrated one less the estimated hard iron; where
no field sample is near, the heading floor holds its last value.

Measured alternatives (BROAD development trials, Rasteiro 150 mm/s): weighting
the residuals by the factors' own robust kernels (Cauchy for the field, Huber
for gravity), so that a rejected measurement does not widen the sigma, made
the sigma sharper where the field is disturbed throughout (trial 32: median
heading sigma 5 deg instead of 55) but left BROAD trial 01, whose slow field
error the solution follows, at 71 % within 3 sigma; adding the field's
deviation from the run's norm and dip made it too wide (94 % of BROAD
headings within 1 sigma).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ahrsref.calibration.streams import SensorStreams
from ahrsref.errors import AhrsrefWarning
from ahrsref.geometry import G0_M_S2, quat_rotate
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.result import SmootherResult
from ahrsref.timeseries import window_mean


def _wrap(a: np.ndarray) -> np.ndarray:
    out: np.ndarray = (a + np.pi) % (2 * np.pi) - np.pi
    return out


def field_nav(t: np.ndarray, q_nb: np.ndarray, mag_b: np.ndarray, half_s: float) -> np.ndarray:
    """(N, 3) the field averaged over a centred window of half-width ``half_s`` in the solved attitude."""
    out: np.ndarray = window_mean(quat_rotate(q_nb, mag_b), t, t, half_s)
    return out


def heading_residual(m_n: np.ndarray, covered: np.ndarray, declination_rad: float) -> np.ndarray:
    """(N,) e_h [rad]: the window-averaged field's azimuth in the solved attitude (``m_n``, `field_nav`)
    less the declination (NaN where no field sample is near or the field is within 3 deg of vertical:
    its azimuth is then noise)."""
    e = _wrap(np.arctan2(m_n[:, 1], m_n[:, 0]) - declination_rad)
    return np.where(covered & _horizontal(m_n), e, np.nan)


def _horizontal(m_n: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.hypot(m_n[:, 0], m_n[:, 1]) > 0.05 * np.linalg.norm(m_n, axis=1)  # dip under 87 deg
    return out


def tan_dip(m_n: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """(N,) |tan(dip)| of the solved field ``m_n`` (`field_nav`): a tilt error delta about magnetic north
    turns into a heading error tan(dip) delta, since the heading is fitted so that the field has no
    east component. Where the field is not usable (see `heading_residual`), the run's median."""
    ok = covered & _horizontal(m_n)
    out = np.full(m_n.shape[0], 0.0)
    if ok.any():
        out = np.abs(m_n[:, 2]) / np.maximum(np.hypot(m_n[:, 0], m_n[:, 1]), 1e-12)
        out = np.where(ok, out, float(np.median(out[ok])))
    return out


def tilt_residual(t: np.ndarray, q_nb: np.ndarray, f_b: np.ndarray, half_s: float) -> np.ndarray:
    """(N,) e_t [rad]: the angle between the window-averaged specific force in the solved attitude and up."""
    f_n = window_mean(quat_rotate(q_nb, f_b), t, t, half_s)
    norm = np.linalg.norm(f_n, axis=1)
    out: np.ndarray = np.arccos(np.clip(-f_n[:, 2] / np.maximum(norm, 1e-12), -1.0, 1.0))
    return out


def windowed_rms(t: np.ndarray, e: np.ndarray, half_s: float) -> np.ndarray:
    """(N,) sqrt(mean of e^2 over [t - half, t + half]), NaN samples skipped (held where none is finite)."""
    ok = np.isfinite(e)
    if not ok.any():
        return np.zeros(t.size)
    e2 = np.where(ok, e, 0.0) ** 2
    num = window_mean(e2[:, None], t, t, half_s)[:, 0]
    den = window_mean(ok.astype(np.float64)[:, None], t, t, half_s)[:, 0]
    out = np.full(t.size, np.nan)
    has = den > 0
    out[has] = np.sqrt(num[has] / den[has])
    # hold the last value through windows with no field (forward, then backward at the start)
    idx = np.where(has, np.arange(t.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = out[idx]
    first = int(np.argmax(has))
    out[:first] = out[first]
    return out


def vertical_rotation(streams: SensorStreams, result: SmootherResult) -> np.ndarray:
    """(N,) the rotation about the nav vertical since the first sample [rad]: the integral of
    |(R_nb (omega - bias))_z| dt, which a gyro scale error turns into heading error."""
    rate_n = quat_rotate(result.q_nb_wxyz, streams.omega_b_rad_s - result.gyro_bias_rad_s)
    step = np.abs(rate_n[:, 2]) * streams.dt_s
    out: np.ndarray = np.concatenate([[0.0], np.cumsum(step[:-1])])
    return out


def widen_sigma(result: SmootherResult, streams: SensorStreams, f_b: np.ndarray, mag_b: np.ndarray | None,
                params: SmootherParams, soft_iron_known: bool = True) -> SmootherResult:
    """``result`` with its sigma widened by the run's residual floors (see the module docs);
    unchanged when ``evidence_window_s`` is 0."""
    if params.evidence_window_s <= 0:
        return result
    t, q = streams.t_s, result.q_nb_wxyz
    half = params.evidence_window_s / 2
    tilt = windowed_rms(t, tilt_residual(t, q, f_b, params.gravity_window_s / 2), half)
    bias_axis2 = (params.accel_bias_sigma_m_s2 / G0_M_S2) ** 2  # per axis, roll and pitch
    tilt_axis2 = 0.5 * tilt**2 + bias_axis2
    sig = result.sigma_rpy_rad.copy()
    sig[:, 0] = np.sqrt(sig[:, 0] ** 2 + tilt_axis2)
    sig[:, 1] = np.sqrt(sig[:, 1] ** 2 + tilt_axis2)
    if mag_b is not None:
        m_n = field_nav(t, q, mag_b, params.mag_window_s / 2)
        e_h = heading_residual(m_n, streams.mag_covered, streams.magnetic.declination_rad)
        if np.isfinite(e_h).any():
            coupled2 = tan_dip(m_n, streams.mag_covered) ** 2 * bias_axis2
            if not soft_iron_known:
                coupled2 = coupled2 + params.uncalibrated_soft_iron**2
            sig[:, 2] = np.sqrt(sig[:, 2] ** 2 + windowed_rms(t, e_h, half) ** 2 + coupled2)
        else:  # a field with no horizontal part (or none near): the heading has no reference at all
            warnings.warn(f"{streams.name}: the field has no horizontal component anywhere: the heading is "
                          "unknown (sigma_yaw 180 deg); remove mag.parquet for a relative heading",
                          AhrsrefWarning, stacklevel=4)
            sig[:, 2] = np.maximum(sig[:, 2], np.pi)
    elif params.relative_scale_sigma > 0:
        sig[:, 2] = np.hypot(sig[:, 2], params.relative_scale_sigma * vertical_rotation(streams, result))
    return dataclasses.replace(result, sigma_rpy_rad=sig, sigma_marginal_rpy_rad=result.sigma_rpy_rad)
