"""What a part (or window) of a run is solved with, decided once before any graph is built.

`prepare_part` reads the prepared streams and the parameters and fixes:

* keyframes: every ``round(fs / keyframe_rate_hz)`` samples, the last sample
  always one (a trailing interval shorter than half a step joins the one
  before: a few-sample factor is so stiff against the rest that Cholesky
  fails on it, BROAD trial 30, 4 samples); bias states one per
  ``bias_interval_s`` (`bias_nodes`);
* the initial gyro bias and where it came from: the gyro's mean over the rest
  the part starts with (unless a calibration gives the bias), else the
  previous window's, else the calibration's, else zero; with a relative
  heading handed over the previous window's comes first (the part's evidence
  so far, as one solve of the whole part would have it: a later window's
  start is no second start), and the starting rest must also hold the
  vertical rate constant (`steady_rest`: its mean becomes a tight prior, and
  the std-only detector passes a slow turn);
* the gyro density the graph uses: the parameter, raised to the white noise
  measured over that starting rest when larger (the parameter also carries
  the gyro's other errors: BROAD wanted 6x its white noise); never lowered;
* the magnetometer-state decision (``mag_states``) and the hard-iron prior;
* the accelerometer sign check against meta.json's dip.

Without a magnetometer (``streams.mag_b_ut`` None) the part has a relative
heading (`ahrsref.smoother.heading`): no magnetometer states, no sign check
(it needs a field), and ``heading_start`` is the heading handed over from the
previous window (None: a free heading, fixed at 0 at the first keyframe).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ahrsref.calibration.model import Calibration
from ahrsref.calibration.streams import SensorStreams
from ahrsref.datasets.validate import check_gyro_consistency
from ahrsref.errors import InputError
from ahrsref.smoother.heading import HeadingStart, bias_prior_sigma
from ahrsref.smoother.params import SmootherParams
from ahrsref.timeseries import RestThresholds, leading_rest, rest_noise_density


@dataclass(frozen=True)
class PartSetup:
    """One part's fixed structure (see the module docs).

    Attributes:
        streams: the part's sensor streams (the field already calibrated).
        kf: (K,) keyframe sample indices; t_kf: (K,) their times [s].
        node: (K,) the bias state each keyframe's interval uses; n_nodes; t_node: (n_nodes,) [s].
        bias0_rad_s: (3,) initial gyro bias; bias0_source: calibration | rest | previous window | zero.
        n_rest: samples of the starting rest (0: none).
        gyro_noise_rad_s_rthz: density used; gyro_noise_measured_rad_s_rthz: measured at rest (NaN: none).
        mag_states: hard iron and field as graph states; hard_iron_prior_ut: their prior's sigma [uT].
        dip_measured_deg: the field's dip below the accelerometer's horizontal [deg] (NaN: no field).
        heading_start: the relative heading handed over from the previous window (None: none).
        soft_iron_known: the field's soft iron is calibrated (`soft_iron_known`); otherwise the
            sigma carries ``uncalibrated_soft_iron``.
        bias0_sigma_rad_s: sigma of the first bias state's prior (``bias_prior_rad_s``; with a relative
            heading `ahrsref.smoother.heading.bias_prior_sigma`).
    """

    streams: SensorStreams
    kf: np.ndarray
    t_kf: np.ndarray
    node: np.ndarray
    n_nodes: int
    t_node: np.ndarray
    bias0_rad_s: np.ndarray
    bias0_source: str
    n_rest: int
    gyro_noise_rad_s_rthz: float
    gyro_noise_measured_rad_s_rthz: float
    mag_states: bool
    hard_iron_prior_ut: float
    dip_measured_deg: float
    heading_start: HeadingStart | None = None
    soft_iron_known: bool = True
    bias0_sigma_rad_s: float = float("nan")

    @property
    def relative_heading(self) -> bool:
        """No magnetometer: the heading is the gyro's, relative to the first keyframe's."""
        return self.streams.mag_b_ut is None


def keyframes(n: int, fs_hz: float, rate_hz: float) -> np.ndarray:
    """(K,) keyframe sample indices (see the module docs)."""
    step = max(1, round(fs_hz / rate_hz))
    kf = np.arange(0, n, step)
    if kf[-1] != n - 1:
        if n - 1 - kf[-1] < step / 2 and kf.size > 1:
            kf[-1] = n - 1
        else:
            kf = np.append(kf, n - 1)
    return kf


def bias_nodes(t_kf: np.ndarray, interval_s: float) -> tuple[np.ndarray, int, np.ndarray]:
    """(node of each keyframe (K,), number of bias states, time of each state's first keyframe)."""
    node = np.floor((t_kf - t_kf[0]) / interval_s).astype(np.int64)
    node = np.concatenate([[0], np.cumsum(np.diff(node) > 0)])
    n_nodes = int(node[-1]) + 1
    return node, n_nodes, t_kf[np.searchsorted(node, np.arange(n_nodes))]


def check_accelerometer_sign(streams: SensorStreams) -> float:
    """The measured dip [deg]; refuses a run whose accelerometer sign looks flipped.

    The gravity factor cannot tell f from -f and neither can the gyro (both
    obey the same kinematics); the field can: with down = -f / |f| the dip is
    asin(m . down / |m|), and a flipped accelerometer flips its sign. Checked
    against meta.json ``magnetic.dip_deg`` when the run has it.
    """
    assert streams.mag_b_ut is not None
    f_b = streams.f_b_m_s2
    down = -f_b / np.linalg.norm(f_b, axis=1, keepdims=True)
    m = streams.mag_b_ut / np.linalg.norm(streams.mag_b_ut, axis=1, keepdims=True)
    dip = float(np.degrees(np.arcsin(np.clip(np.median(np.sum(m * down, axis=1)), -1.0, 1.0))))
    expected = streams.magnetic.dip_deg
    if expected is not None and abs(expected) > 10.0 and abs(dip) > 10.0 and dip * expected < 0:
        raise InputError(
            f"{streams.name}: the accelerometer looks sign-flipped: the field dips {dip:+.0f} deg below the "
            f"accelerometer's horizontal, meta.json magnetic.dip_deg says {expected:+.0f} deg; the "
            "accelerometer must read the specific force (+9.81 m/s^2 along up at rest)")
    return dip


def start_rest(params: SmootherParams) -> RestThresholds:
    """The smoother's starting-rest thresholds (``rest_*`` parameters)."""
    return RestThresholds(window_s=params.rest_window_s, gyro_std_rad_s=params.rest_gyro_std_rad_s,
                          accel_std_m_s2=params.rest_accel_std_m_s2, min_span_s=params.rest_min_s)


def _initial_bias(streams: SensorStreams, n_rest: int, bias_start: np.ndarray | None,
                  heading_handed_over: bool) -> tuple[np.ndarray, str]:
    cal_bias = streams.calibration.gyro_bias_rad_s
    if heading_handed_over and bias_start is not None:
        return bias_start, "previous window"  # the part's evidence so far, not a second start
    if n_rest and cal_bias is None:
        return streams.omega_b_rad_s[:n_rest].mean(axis=0), "rest"  # the bias the gyro shows at rest
    if bias_start is not None:
        return bias_start, "previous window"
    if cal_bias is not None:
        return np.asarray(cal_bias, dtype=np.float64), "calibration"
    return np.zeros(3), "zero"


#: A relative heading's starting rest ends where its vertical gyro angle strays from a constant rate by
#: more than this many times the noise's largest expected excursion (density sqrt(T) / 2).
STEADY_REST_K = 4.0


def steady_rest(streams: SensorStreams, n_rest: int, window_s: float, density_rad_s_rthz: float,
                min_s: float) -> int:
    """Samples of the starting rest whose vertical rate is constant (0: none); see `prepare_part`.

    The std-only detector passes any slow motion, a slow turn too (fms: 30 deg at up to
    1.9 deg/s, every 0.5 s window steady). At rest the vertical angle integrated from the
    gyro, theta(t) = int_0^t (omega . d) dt, less its straight line from 0 to the span's end
    T is white noise's Brownian bridge, within density sqrt(T) / 2 (1 sigma at its middle).
    The span is grown window by window; the first one beyond `STEADY_REST_K` times that
    is cut where the excursion peaks (where the turn began: the CUSUM change point).
    """
    fs = streams.sample_rate_hz
    w = max(2, round(window_s * fs))
    m = n_rest // w
    if m < 2:
        return 0
    down_b = -streams.f_b_m_s2[:n_rest].mean(axis=0)
    down_b /= np.linalg.norm(down_b)
    rate = streams.omega_b_rad_s[: m * w] @ down_b
    theta = np.concatenate([[0.0], np.cumsum(rate.reshape(m, w).sum(axis=1) / fs)])  # [rad] at window ends
    n = m * w
    for j in range(2, m + 1):
        dev = np.abs(theta[: j + 1] - theta[j] * np.arange(j + 1) / j)
        if dev.max() > STEADY_REST_K * density_rad_s_rthz * np.sqrt(j * w / fs) / 2:
            n = int(np.argmax(dev)) * w
            break
    return n if n >= min_s * fs else 0


def use_mag_states(params: SmootherParams, streams: SensorStreams, meta_calibrated: bool) -> bool:
    """``mag_states``: on, off, or auto = on unless the magnetometer is calibrated
    (a calibration hard iron whose coverage is not poor, or meta ``magnetometer_calibrated``)."""
    if params.mag_states != "auto":
        return params.mag_states == "on"
    return not streams.calibration.mag_calibrated and not meta_calibrated


def soft_iron_known(calibration: Calibration, meta_calibrated: bool) -> bool:
    """A calibration soft iron from a fit whose coverage is not poor, or meta ``magnetometer_calibrated``.

    A poor-coverage fit (the plane fallback of a run that stays near level) sees only the in-plane
    shape of the soft iron, with det 1: on simulated fms runs its soft iron left 2.4-2.9 deg of
    heading error, which a sigma without the uncalibrated term put at 0.22 deg (0 % within 3 sigma).
    """
    return meta_calibrated or (calibration.soft_iron is not None and calibration.coverage != "poor")


def _gyro_density(streams: SensorStreams, n_rest: int, params: SmootherParams) -> tuple[float, float]:
    """(white noise measured over the first ``n_rest`` samples (NaN: no rest), the density used)."""
    if not n_rest:
        return float("nan"), params.gyro_noise_rad_s_rthz
    measured = rest_noise_density(streams.omega_b_rad_s[:n_rest], streams.sample_rate_hz)
    return measured, max(params.gyro_noise_rad_s_rthz, measured)


def prepare_part(streams: SensorStreams, params: SmootherParams, bias_start: np.ndarray | None,
                 meta_calibrated: bool, heading_start: HeadingStart | None = None) -> PartSetup:
    """The part's `PartSetup` (see the module docs)."""
    has_field = streams.mag_b_ut is not None
    check_gyro_consistency(streams.t_s, streams.omega_b_rad_s, streams.f_b_m_s2, streams.name)
    dip = check_accelerometer_sign(streams) if has_field else float("nan")
    t, fs = streams.t_s, streams.sample_rate_hz
    n_rest = leading_rest(t, streams.omega_b_rad_s, streams.f_b_m_s2, start_rest(params))
    measured, noise = _gyro_density(streams, n_rest, params)
    if not has_field and n_rest:  # its mean becomes a tight prior: only a steady vertical rate is rest
        n_rest = steady_rest(streams, n_rest, params.rest_window_s, noise, params.rest_min_s)
        measured, noise = _gyro_density(streams, n_rest, params)
    start = heading_start if not has_field else None
    bias0, source = _initial_bias(streams, n_rest, bias_start, start is not None)
    kf = keyframes(t.size, fs, params.keyframe_rate_hz)
    t_kf = t[kf]
    node, n_nodes, t_node = bias_nodes(t_kf, params.bias_interval_s)
    calibrated = streams.calibration.mag_calibrated
    sigma_b0 = params.bias_prior_rad_s if has_field else bias_prior_sigma(
        params.bias_prior_rad_s, source, float(t[n_rest - 1] - t[0]) if n_rest else 0.0, noise, start)
    return PartSetup(
        streams=streams, kf=kf, t_kf=t_kf, node=node, n_nodes=n_nodes, t_node=t_node, bias0_rad_s=bias0,
        bias0_source=source, n_rest=n_rest, gyro_noise_rad_s_rthz=noise, gyro_noise_measured_rad_s_rthz=measured,
        mag_states=has_field and use_mag_states(params, streams, meta_calibrated),
        hard_iron_prior_ut=params.hard_iron_prior_ut if calibrated else params.hard_iron_prior_uncalibrated_ut,
        dip_measured_deg=dip, heading_start=start, bias0_sigma_rad_s=sigma_b0,
        soft_iron_known=soft_iron_known(streams.calibration, meta_calibrated))
