"""Parameters of the attitude smoother: one frozen dataclass, readable from TOML.

Each field is declared once (`ahrsref.config.param`): its default, unit, range
and meaning live there, and README.md's smoother table is rendered from them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import ClassVar, Literal

from ahrsref.config import check_fields, load_toml_dataclass, param

_RATE_RAD_S = "rad/s"
_WINDOW = (0.1, 600.0)  # [s]: a window holds at least a few samples and at most ten minutes of motion
_ROUNDS = (0, 20)  # refit rounds: 0 (off) to 20 (each costs a full solve)


@dataclass(frozen=True)
class SmootherParams:
    """Noise model and structure of the attitude and navigation factor graphs.

    Keyframes at ``keyframe_rate_hz`` carry the rotation; the gyro bias is one
    state per ``bias_interval_s`` with a random walk between states. Gravity
    factors use the specific force averaged over a centred window (in the
    gyro-propagated frame) with a Huber kernel and a sigma that grows with the
    window's | |f| - g |, mean |omega| and spread; heading factors use the
    horizontal field averaged the same way with a Cauchy kernel. Optional
    refit rounds (gyro matrix, lever arm, hard iron, windows) each refit from a
    solution and solve again. Long parts are solved in overlapping windows.
    The ``nav_*`` fields are the navigation model's (`ahrsref.smoother.nav`).
    Every field's unit, range and default: its declaration below (and the
    README's table).
    """

    KIND: ClassVar[str] = "smoother parameter"

    keyframe_rate_hz: float = param(
        10.0, unit="Hz", lo=1.0, hi=1000.0,
        doc="rotation keyframes per second (the GTSAM notes measured no gain from 100 Hz at 10x the cost); "
            "above the sample rate every sample is a keyframe")
    gyro_noise_rad_s_rthz: float = param(
        1e-3, unit="rad/s/sqrt(Hz)", lo=1e-7, hi=1.0,
        doc="gyro noise density N of the AHRSFactor's preintegration covariance (N^2): a floor that also "
            "carries the gyro's unmodelled errors; the white noise measured over a starting rest replaces it "
            "when larger (BROAD: 6x its white noise did best)")
    gyro_scale_error: float = param(
        0.0, unit="-", lo=0.0, hi=0.5,
        doc="gyro scale-factor and misalignment error as a fraction of the rate (1-sigma), modelled as extra "
            "white noise of density k |omega| sqrt(dt) over each keyframe interval dt; 0: none")
    bias_rw_rad_s_rts: float = param(
        1e-4, unit="rad/s/sqrt(s)", lo=1e-10, hi=0.1,
        doc="gyro-bias random walk K: between bias states dt apart the bias may move sigma = K sqrt(dt)")
    bias_interval_s: float = param(
        1.0, unit="s", lo=0.01, hi=3600.0,
        doc="time between gyro-bias states; keyframes in between share one (the bias of this sensor class "
            "moves far slower)")
    bias_prior_rad_s: float = param(
        0.01, unit=_RATE_RAD_S, lo=1e-7, hi=10.0,
        doc="sigma of the prior on the first bias (0.01: 2000 deg/h, weak)")
    gravity_window_s: float = param(
        3.0, unit="s", lo=_WINDOW[0], hi=_WINDOW[1],
        doc="length of the centred window over which the specific force is averaged in the "
            "(gyro-propagated) nav frame")
    gravity_sigma_rad: float = param(
        0.005, unit="rad", lo=1e-5, hi=1.0,
        doc="sigma of the averaged gravity direction at rest")
    gravity_sigma_per_m_s2: float = param(
        0.002, unit="rad/(m/s^2)", lo=0.0, hi=10.0,
        doc="sigma added per m/s^2 of | |f_avg| - g |")
    gravity_sigma_per_rad_s: float = param(
        0.001, unit="rad/(rad/s)", lo=0.0, hi=10.0,
        doc="sigma added per rad/s of mean |omega| in the window (the offline G-slave)")
    gravity_sigma_per_spread: float = param(
        0.0, unit="rad/(m/s^2)", lo=0.0, hi=10.0,
        doc="sigma added per m/s^2 of RMS spread of the nav-frame specific force inside the window: a window "
            "of hand or vehicle accelerations averages worse")
    refined_gravity_window_s: float = param(
        8.0, unit="s", lo=_WINDOW[0], hi=_WINDOW[1],
        doc="the gravity window once a solution exists (`window_rounds`), averaged in its attitude instead "
            "of the raw gyro's")
    refined_mag_window_s: float = param(
        2.0, unit="s", lo=_WINDOW[0], hi=_WINDOW[1],
        doc="the magnetometer window once a solution exists (`window_rounds`)")
    gravity_huber_k: float = param(
        3.0, unit="sigma", lo=0.1, hi=100.0,
        doc="Huber threshold of the gravity factors")
    mag_window_s: float = param(
        2.0, unit="s", lo=_WINDOW[0], hi=_WINDOW[1],
        doc="window of the magnetometer average")
    mag_sigma_rad: float = param(
        0.05, unit="rad", lo=1e-4, hi=10.0,
        doc="sigma of the horizontal field direction")
    mag_cauchy_k: float = param(
        1.0, unit="sigma", lo=0.1, hi=100.0,
        doc="Cauchy threshold of the magnetometer factors")
    gyro_scale_rounds: int = param(
        0, unit="rounds", lo=_ROUNDS[0], hi=_ROUNDS[1],
        doc="how many times the gyro scale/misalignment matrix is re-fitted from a solution and the graph "
            "solved again (0: never; on BROAD the errors it fits are below 1 %, 2.4 % at most on trial 21, "
            "and refitting did not lower the error)")
    gyro_scale_baseline_s: float = param(
        10.0, unit="s", lo=1.0, hi=3600.0,
        doc="the span over which the solution's rotation is compared with the gyro's to fit that matrix")
    lever_arm_rounds: int = param(
        0, unit="rounds", lo=_ROUNDS[0], hi=_ROUNDS[1],
        doc="how many times a lever arm r (the accelerometer's offset from the centre the body rotates "
            "about) is fitted to the solved attitude and its acceleration omega x (omega x r) + alpha x r "
            "removed from the specific force before solving again")
    lever_arm_prior_m: float = param(
        0.5, unit="m", lo=1e-4, hi=100.0,
        doc="sigma of the zero-mean prior on the lever arm r")
    hard_iron_rounds: int = param(
        0, unit="rounds", lo=_ROUNDS[0], hi=_ROUNDS[1],
        doc="how many times a residual hard iron (and the field in the nav frame) is fitted to the solved "
            "attitudes and removed from the magnetometer before solving again")
    hard_iron_prior_ut: float = param(
        1.0, unit="uT", lo=1e-3, hi=1000.0,
        doc="sigma of the zero-mean prior on the residual hard iron of a calibrated magnetometer (a loose "
            "one lets a run with little rotation push it astray)")
    mag_states: Literal["auto", "on", "off"] = param(
        "auto", unit="-",
        doc="on: the hard iron (body, uT) and the field (horizontal and down components, so the dip) are "
            "graph variables, with ahrsref's own factors (smoother/factors.py); off: the field is taken as "
            "calibrated and only its horizontal direction is used; auto: on unless the magnetometer is "
            "calibrated (a calibration with mag.hard_iron_uT whose coverage is not poor, or meta.json "
            "magnetometer_calibrated: true). Measured: on uncalibrated simulated runs (hard iron [12, -7, 4] "
            "uT, soft iron known) on takes the heading RMS from 9-25 deg to 0.04-0.06 deg "
            "(benchmarks/sim.py --calibration soft); on BROAD, whose field is "
            "calibrated, a free residual hard iron made the mean total worse (1.53 -> 2.03 deg at a 1 uT "
            "prior, 5.09 at 20 uT): where the motion cannot separate it from heading, it trades against "
            "the heading")
    mag_state_rate_hz: float = param(
        1.0, unit="Hz", lo=0.01, hi=1000.0,
        doc="how often those (Python) magnetometer factors are placed; their sigma is scaled by "
            "sqrt(keyframe rate / this) so they carry the information of one factor a keyframe")
    mag_vertical_sigma_ut: float = param(
        1.0, unit="uT", lo=1e-3, hi=1000.0,
        doc="sigma of the field's down component against the accelerometer's down (Huber)")
    hard_iron_prior_uncalibrated_ut: float = param(
        20.0, unit="uT", lo=1e-3, hi=1000.0,
        doc="sigma of the zero-mean hard-iron prior of an uncalibrated magnetometer; with a calibration, "
            "`hard_iron_prior_ut` holds the residual")
    window_rounds: int = param(
        0, unit="rounds", lo=_ROUNDS[0], hi=_ROUNDS[1],
        doc="how many times the gravity and field windows are re-averaged in the solved attitude (instead "
            "of the raw gyro's dead reckoning) and the graph solved again")
    use_speed: bool = param(
        True, unit="-",
        doc="remove the centripetal term omega x v_b from the specific force when the run has aiding/speed "
            "or meta.nominal_speed_m_s")
    rest_window_s: float = param(
        0.5, unit="s", lo=0.05, hi=60.0,
        doc="initial-rest detector: the windows whose per-axis gyro and accelerometer standard deviations "
            "are tested (the gyro's mean over that rest is the bias the graph starts from, and its prior "
            "mean, unless a calibration gives one)")
    rest_gyro_std_rad_s: float = param(
        0.01, unit=_RATE_RAD_S, lo=1e-6, hi=1.0,
        doc="initial-rest detector: per-axis gyro standard deviation below this in every window")
    rest_accel_std_m_s2: float = param(
        0.2, unit="m/s^2", lo=1e-5, hi=10.0,
        doc="initial-rest detector: per-axis accelerometer standard deviation below this in every window")
    rest_min_s: float = param(
        1.0, unit="s", lo=0.1, hi=600.0,
        doc="initial-rest detector: the shortest rest")
    init_gain: float = param(
        0.003, unit="-", lo=0.0, hi=1.0,
        doc="the keyframe-rate complementary filter that gives the initial values pulls each keyframe "
            "toward the TRIAD of its gravity and field averages by this fraction of the difference (0.05 cut "
            "LM iterations on 1 h from 87 to 22 but cost BROAD 0.06 deg; 0.003: 27)")
    init_gate_deg: float = param(
        30.0, unit="deg", lo=0.0, hi=180.0,
        doc="beyond this difference that filter pulls by a tenth of `init_gain`")
    gap_split_s: float = param(
        1.0, unit="s", lo=0.01, hi=3600.0,
        doc="a time-stamp gap longer than this splits the run into parts smoothed on their own (no factor "
            "is built across missing data)")
    window_s: float = param(
        1860.0, unit="s", lo=10.0, hi=86400.0,
        doc="a part longer than this is solved in windows of this length overlapping by "
            "`window_overlap_s`, stitched at the overlaps' middles: memory stays bounded and cost linear in "
            "the length, and with a field the windows are independent, solved on all cores at once (an hour "
            "is two windows: 3.4 s instead of 5.6 s in-process on 2 cores, the attitude within 0.003 deg of "
            "one solve; at least 10 s: a window must hold many keyframes)")
    nav_window_s: float = param(
        3600.0, unit="s", lo=10.0, hi=86400.0,
        doc="`window_s` of the navigation model. 1 h mission, 30 uT on the field over 1500-2100 s, two 31 min "
            "windows meeting inside the disturbance: with DVL and fixes the heading RMS there was 0.52 deg "
            "instead of 0.29 (the aided heading, from the DVL track between fixes, is weakly held near a "
            "window's ends), and without them the second window's roll erred by 0.2-0.3 deg to its end "
            "instead of 0.03 (a window that starts in a disturbed field); one 1 h window has neither")
    window_overlap_s: float = param(
        120.0, unit="s", lo=0.0, hi=3600.0,
        doc="overlap of those windows (used up to a quarter of the window)")
    rest_rate_rad_s: float = param(
        0.05, unit=_RATE_RAD_S, lo=1e-4, hi=10.0,
        doc="the navigation model's per-keyframe rest test also wants the bias-corrected rate below this "
            "over the window")
    rest_gravity_dev_m_s2: float = param(
        0.3, unit="m/s^2", lo=1e-3, hi=10.0,
        doc="the navigation model's per-keyframe rest test also wants | |f| - g | below this over the window")
    nav_accel_noise_m_s2_rthz: float = param(
        0.02, unit="m/s^2/sqrt(Hz)", lo=1e-6, hi=10.0,
        doc="accelerometer density in the navigation model's ImuFactor (BROAD: 0.01-0.05 alike, 0.2 let "
            "tilt absorb anything; the white noise is ~0.003)")
    nav_integration_sigma_m_s: float = param(
        1e-4, unit="m/s", lo=1e-9, hi=10.0,
        doc="ImuFactor integration noise")
    nav_gyro_bias_rw_rad_s_rts: float = param(
        1e-5, unit="rad/s/sqrt(s)", lo=1e-10, hi=0.1,
        doc="gyro-bias random walk of the navigation model (BROAD heading 1.42 deg; 1.53 at 1e-4)")
    vibration_window_s: float = param(
        0.02, unit="s", lo=1e-3, hi=10.0,
        doc="sustained vibration (smoother/vibration.py): the specific force less its centred mean over this "
            "window is the vibration (content above about 1 / window)")
    vibration_bias_per_m2_s4: float = param(
        3e-4, unit="rad/s/(m/s^2)^2", lo=0.0, hi=1.0,
        doc="the navigation model's gyro bias may step by this (1-sigma) per (m/s^2)^2 of change of the "
            "vibration power between bias states (vibration rectification); 0: off. BROAD trial 26 (a "
            "vibrating phone, power 10-14 (m/s^2)^2, at most 0.4 elsewhere): total RMS 1.76 deg off, 1.55 at "
            "1e-4, 1.51 at 3e-4, 1.53 at 1e-3, 1.67 at 3e-3; at 3e-4 the other 13 moved by 0.01 at most")
    nav_accel_bias_rw_m_s2_rts: float = param(
        1e-3, unit="m/s^2/sqrt(s)", lo=1e-9, hi=1.0,
        doc="accelerometer-bias random walk of the navigation model")
    nav_accel_bias_prior_m_s2: float = param(
        0.1, unit="m/s^2", lo=1e-6, hi=10.0,
        doc="sigma of the accelerometer-bias prior")
    nav_zupt_sigma_m_s: float = param(
        0.01, unit="m/s", lo=1e-5, hi=10.0,
        doc="velocity sigma at detected rest")
    nav_bounded_position_m: float = param(
        0.5, unit="m", lo=1e-3, hi=1e4,
        doc="the bounded-motion prior: position near the start within this sigma (at every 10 Hz keyframe "
            "it, or any velocity prior, over-constrained hand motion on BROAD)")
    nav_bounded_rate_hz: float = param(
        1.0, unit="Hz", lo=0.01, hi=1000.0,
        doc="how often the bounded-motion prior is applied")
    nav_speed_sigma_m_s: float = param(
        0.05, unit="m/s", lo=1e-4, hi=100.0,
        doc="a vehicle's body-frame velocity in the navigation model (runs with a forward-speed source): "
            "sigma of the speed ahead from the source")
    nav_lateral_sigma_m_s: float = param(
        0.1, unit="m/s", lo=1e-4, hi=100.0,
        doc="sigma of the zero sideways velocity (sideslip is not zero on a real vehicle)")
    nav_vertical_sigma_m_s: float = param(
        0.05, unit="m/s", lo=1e-4, hi=100.0,
        doc="sigma of the zero down velocity (heave is not zero on a real vehicle)")
    nav_depth_sigma_m: float = param(
        0.1, unit="m", lo=1e-4, hi=1000.0,
        doc="sigma of aiding/depth as the NED z")
    nav_aiding_rate_hz: float = param(
        1.0, unit="Hz", lo=0.01, hi=1000.0,
        doc="how often the body-velocity and depth factors are placed")
    nav_dvl_sigma_m_s: float = param(
        0.02, unit="m/s", lo=1e-5, hi=100.0,
        doc="sigma per axis of the DVL velocity factor (smoother/aiding.py; the simulated DVL's white noise is "
            "0.01 m/s at 5 Hz)")
    nav_dvl_rate_hz: float = param(
        2.0, unit="Hz", lo=0.01, hi=1000.0,
        doc="how often a DVL factor is placed (at keyframes bracketed by valid pings)")
    nav_dvl_huber_k: float = param(
        3.0, unit="sigma", lo=0.1, hi=100.0,
        doc="Huber threshold of the DVL factors")
    nav_aided_mag_tukey_k: float = param(
        4.685, unit="sigma", lo=0.1, hi=100.0,
        doc="with DVL or position aiding, the navigation model's magnetometer factors take a Tukey kernel of "
            "this threshold instead of the Cauchy (a disturbed field is then outvoted, not averaged in)")
    nav_aided_mag_gate_sigma: float = param(
        0.5, unit="sigma", lo=0.01, hi=1000.0,
        doc="with DVL and fixes, a magnetometer factor more than this many mag_sigma_rad off the solution "
            "without the magnetometer is left out (a disturbed field). Simulated 1 h mission, 30 uT for "
            "10 min, heading RMS over it, seeds 3 / 7: 0.45 / 2.64 deg at 3, 0.29 / 0.22 at 0.5 (1.4 deg; "
            "that solution erred by 0.15-0.25 deg)")
    nav_position_cauchy_k: float = param(
        3.0, unit="sigma", lo=0.1, hi=100.0,
        doc="Cauchy threshold of the position-fix factors (a fix 100 m off is outvoted)")
    rest_speed_m_s: float = param(
        0.05, unit="m/s", lo=0.0, hi=10.0,
        doc="with a speed source, zero-velocity updates only where the speed is below this")
    nav_weak_position_m: float = param(
        10.0, unit="m", lo=1e-3, hi=1e6,
        doc="when the navigation model's covariance is numerically indeterminate (an unaided horizontal "
            "position over a long run: the position chain's condition number grows with its length "
            "squared), the sigma of the per-keyframe position priors the fallback adds (900 s of simulated "
            "mission needed it; on 300 s, where both work, the attitude sigma moved by under 0.02 %); when "
            "that is not enough either, a tenth of it (`ahrsref.smoother.solve.RobustMarginals`)")
    nav_gravity_sigma_rad: float = param(
        0.01, unit="rad", lo=1e-5, hi=10.0,
        doc="sigma of the navigation model's weak gravity factors (without them BROAD inclination was "
            "0.559 deg, with them 0.517)")
    nav_relative_error_tol: float = param(
        1e-5, unit="-", lo=1e-12, hi=1.0,
        doc="LM stopping tolerance of the navigation solve (it converges in 3-5 iterations)")
    sigma_keyframe_stride: int = param(
        2, unit="keyframes", lo=1, hi=10,
        doc="the marginal covariance is asked of GTSAM at every this-many-th keyframe (and the last) and "
            "interpolated linearly between: half the queries, which were a fifth of the solve; on a "
            "simulated 31-min window the sigma moved by at most 0.2 % (roll, pitch) and 0.007 % (yaw) "
            "at 2; 1: every keyframe")
    max_iterations: int = param(
        100, unit="iterations", lo=1, hi=10000,
        doc="Levenberg-Marquardt iteration limit")
    relative_error_tol: float = param(
        1e-3, unit="-", lo=1e-12, hi=1.0,
        doc="stop when an iteration lowers the graph error by less than this fraction (GTSAM's own 1e-5 "
            "took 4x the iterations, and the slow tail, robust kernels re-weighting, made BROAD worse: mean "
            "total 1.55 deg at 1e-3, 1.61 at 1e-4)")
    evidence_window_s: float = param(
        30.0, unit="s", lo=1.0, hi=3600.0, zero_ok=True,
        doc="the run's own evidence widens the sigma (smoother/uncertainty.py): the RMS, over a centred "
            "window of this length, of the heading and tilt residuals (the window-averaged field and specific "
            "force against the solution) is added in quadrature to the marginal sigma, as an error the "
            "graph's independent factors cannot average away; 0: marginals only")
    accel_bias_sigma_m_s2: float = param(
        0.0098, unit="m/s^2", lo=0.0, hi=1.0,
        doc="per-axis sigma of the accelerometer bias left after calibration: the attitude model has no "
            "accelerometer bias, so its tilt errs by b / g where the residuals cannot show it; the sigma "
            "carries it per axis, and its coupling into the magnetic heading (tan(dip) times the tilt "
            "about north) (1 mg: the seed paper's Table 1 for this class of AHRS); 0: not added")
    uncalibrated_soft_iron: float = param(
        0.03, unit="-", lo=0.0, hi=0.5,
        doc="per-element 1-sigma of the soft iron of a magnetometer with no soft-iron calibration, or one "
            "from a poor-coverage fit (axis gain mismatch and cross-axis coupling of MEMS magnetometers, a few "
            "%): a smooth function of heading that the solution follows, so no residual shows it; its "
            "heading error, RMS about this many radians, is added to sigma_yaw; 0: not added")
    relative_scale_sigma: float = param(
        0.005, unit="-", lo=0.0, hi=0.1,
        doc="a relative heading (no magnetometer) has no evidence of the gyro's scale-factor error: its "
            "sigma_yaw also grows by this fraction (1-sigma) of the rotation about the vertical since the "
            "start (0.5 %: MEMS gyro datasheets of this class give 0.3-1 %); 0: not added")

    def __post_init__(self) -> None:
        check_fields(self)


def load_params(path: str | os.PathLike[str] | None) -> SmootherParams:
    """Defaults, with the fields a TOML file gives replaced (checked)."""
    if path is None:
        return SmootherParams()
    return load_toml_dataclass(SmootherParams, path, "params")
