"""Parameters of the attitude smoother: one frozen dataclass, readable from TOML."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from ahrsref.config import read_toml
from ahrsref.errors import InputError


@dataclass(frozen=True)
class SmootherParams:
    """Noise model and structure of the attitude factor graph.

    Attributes:
        keyframe_rate_hz: rotation keyframes per second. Default 10 (the
            GTSAM notes measured no gain from 100 Hz at 10x the cost).
        gyro_noise_rad_s_rthz: gyro noise density [rad/s/sqrt(Hz)] of the
            AHRSFactor's preintegration covariance (N^2): a floor that also
            carries the gyro's unmodelled errors; the white noise measured over a
            starting rest replaces it when larger. Default 1e-3 (BROAD: 6x its
            white noise did best).
        gyro_scale_error: gyro scale-factor and misalignment error as a fraction of
            the rate (1-sigma), modelled as extra white noise of density
            k |omega| sqrt(dt) over each keyframe interval dt. Default 0.01 (1 %).
        bias_rw_rad_s_rts: gyro-bias random walk [rad/s/sqrt(s)]: between
            keyframes dt apart the bias may move sigma = K sqrt(dt). Default 1e-4.
        bias_interval_s: time between gyro-bias states [s]; keyframes in between
            share one. Default 1 (the bias of this sensor class moves far slower).
        bias_prior_rad_s: sigma of the prior on the first bias [rad/s]. Default
            0.01 (2000 deg/h: weak).
        gravity_window_s: length of the centred window over which the specific
            force is averaged in the (gyro-propagated) nav frame [s]. Default 2.
        gravity_sigma_rad: sigma of the averaged gravity direction at rest
            [rad]. Default 0.01.
        gravity_sigma_per_m_s2: sigma added per m/s^2 of | |f_avg| - g | [rad per
            m/s^2]. Default 0.05.
        gravity_sigma_per_rad_s: sigma added per rad/s of mean |omega| in the
            window [rad per rad/s] (the offline G-slave). Default 0.02.
        gravity_sigma_per_spread: sigma added per m/s^2 of RMS spread of the
            nav-frame specific force inside the window [rad per m/s^2]: a window
            of hand or vehicle accelerations averages worse. Default 0.
        refined_gravity_window_s, refined_mag_window_s: the windows [s] used
            once a solution exists (``window_rounds``), averaged in its attitude
            instead of the raw gyro's. Defaults 8 and 2.
        gravity_huber_k: Huber threshold of the gravity factors [sigmas]. Default 1.345.
        mag_window_s: window of the magnetometer average [s]. Default 2.
        mag_sigma_rad: sigma of the horizontal field direction [rad]. Default 0.05.
        mag_cauchy_k: Cauchy threshold of the magnetometer factors [sigmas]. Default 1.
        gyro_scale_rounds: how many times the gyro scale/misalignment matrix is
            re-fitted from a solution and the graph solved again (0: never).
            Default 0: on BROAD the errors it fits are below 1 % (2.4 % at
            most, trial 21) and refitting did not lower the error.
        gyro_scale_baseline_s: the span [s] over which the solution's rotation
            is compared with the gyro's to fit that matrix. Default 10.
        lever_arm_rounds: how many times a lever arm r (the accelerometer's offset
            from the centre the body rotates about) is fitted to the solved
            attitude and its acceleration omega x (omega x r) + alpha x r removed
            from the specific force before solving again. Default 1.
        lever_arm_prior_m: sigma of the zero-mean prior on r [m]. Default 0.5.
        hard_iron_rounds: how many times a residual hard iron (and the field in
            the nav frame) is fitted to the solved attitudes and removed from the
            magnetometer before solving again. Default 1.
        hard_iron_prior_ut: sigma of the zero-mean prior on that hard iron [uT].
            Default 1 (a loose one lets a run with little rotation push it astray).
        mag_states: ``on``: the hard iron (body, uT) and the field (horizontal
            and down components, so the dip) are graph variables, with
            ahrsref's own factors (smoother/factors.py); ``off``: the field is
            taken as calibrated and only its horizontal direction is used;
            ``auto`` (default): ``on`` unless the magnetometer is calibrated (a
            calibration with ``mag.hard_iron_uT`` whose ``coverage`` is not
            ``poor``, or meta.json ``magnetometer_calibrated: true``). Measured: on uncalibrated
            simulated runs (hard iron [12, -7, 4] uT) ``on`` takes the heading
            RMS from 13-27 deg to 0.04-0.22 deg; on BROAD, whose field is
            calibrated, a free residual hard iron made the mean total worse
            (1.53 -> 2.03 deg at a 1 uT prior, 5.09 at 20 uT): where the motion
            cannot separate it from heading, it trades against the heading.
        mag_state_rate_hz: how often [Hz] those (Python) magnetometer factors
            are placed; their sigma is scaled by sqrt(keyframe rate / this) so
            they carry the information of one factor a keyframe. Default 1.
        mag_vertical_sigma_ut: sigma of the field's down component against
            the accelerometer's down [uT] (Huber). Default 1.
        hard_iron_prior_uncalibrated_ut: sigma of the zero-mean hard-iron prior
            of an uncalibrated magnetometer [uT]; with a calibration,
            ``hard_iron_prior_ut`` holds the residual. Default 20.
        window_rounds: how many times the gravity and field windows are
            re-averaged in the solved attitude (instead of the raw gyro's dead
            reckoning) and the graph solved again. Default 1.
        use_speed: remove the centripetal term omega x v_b from the specific
            force when the run has aiding/speed or meta.nominal_speed_m_s.
            Default True.
        rest_window_s, rest_gyro_std_rad_s, rest_accel_std_m_s2, rest_min_s: the
            initial-rest detector: windows of 0.5 s whose per-axis gyro and
            accelerometer standard deviations stay below 0.01 rad/s and
            0.2 m/s^2, for at least 1 s. The gyro's mean over that rest is the
            bias the graph starts from (and its prior mean) unless a calibration
            gives one. Defaults 0.5, 0.01, 0.2, 1.0.
        init_gain, init_gate_deg: the keyframe-rate complementary filter that
            gives the initial values: each keyframe is pulled toward the TRIAD of
            its gravity and field averages by ``init_gain`` of the difference, a
            tenth of that beyond ``init_gate_deg``. Defaults 0.003 and 30 (0.05 cut
            LM iterations on 1 h from 87 to 22 but cost BROAD 0.06 deg; 0.003: 27).
        gap_split_s: a time-stamp gap longer than this [s] splits the run into
            parts smoothed on their own (no factor is built across missing
            data). Default 1.
        window_s, window_overlap_s: a part longer than ``window_s`` [s] is
            solved in windows of that length overlapping by
            ``window_overlap_s``, stitched at the overlaps' middles: memory stays
            bounded and cost linear in the length. Defaults 3600 and 120.
        rest_rate_rad_s, rest_gravity_dev_m_s2: the navigation model's per-keyframe
            rest test also wants the bias-corrected rate below 0.05 rad/s and
            | |f| - g | below 0.3 m/s^2 over the window. Defaults 0.05, 0.3.
        nav_accel_noise_m_s2_rthz: accelerometer density in the navigation
            model's ImuFactor [m/s^2/sqrt(Hz)]. Default 0.02 (BROAD: 0.01-0.05
            alike, 0.2 let tilt absorb anything; the white noise is ~0.003).
        nav_integration_sigma_m_s: ImuFactor integration noise [m/s]. Default 1e-4.
        nav_gyro_bias_rw_rad_s_rts, nav_accel_bias_rw_m_s2_rts: bias random walks
            of the navigation model. Defaults 1e-5 (BROAD heading 1.42 deg; 1.53
            at 1e-4) and 1e-3.
        nav_accel_bias_prior_m_s2: sigma of the accelerometer-bias prior. Default 0.1.
        nav_zupt_sigma_m_s: velocity sigma at detected rest [m/s]. Default 0.01.
        nav_bounded_position_m, nav_bounded_rate_hz: the bounded-motion prior:
            position near the start within this sigma [m], applied this often
            [Hz]. Defaults 0.5 m at 1 Hz (at every 10 Hz keyframe it, or any
            velocity prior, over-constrained hand motion on BROAD).
        nav_speed_sigma_m_s, nav_lateral_sigma_m_s, nav_vertical_sigma_m_s: a
            vehicle's body-frame velocity in the navigation model (runs with a
            forward-speed source): speed ahead from the source, zero sideways
            and down, with these sigmas [m/s] (sideslip and heave are not zero
            on a real vehicle). Defaults 0.05, 0.1, 0.05.
        nav_depth_sigma_m: sigma of aiding/depth as the NED z [m]. Default 0.1.
        nav_aiding_rate_hz: how often [Hz] the body-velocity and depth factors
            are placed. Default 1.
        rest_speed_m_s: with a speed source, zero-velocity updates only where the
            speed is below this [m/s]. Default 0.05.
        nav_weak_position_m: when the navigation model's covariance is
            numerically indeterminate (an unaided horizontal position over a long
            run: the position chain's condition number grows with its length
            squared), the sigma [m] of the per-keyframe position priors the
            fallback adds. Default 10 (900 s of simulated mission needed it; on
            300 s, where both work, the attitude sigma moved by under 0.02 %).
        nav_gravity_sigma_rad: sigma of the navigation model's weak gravity
            factors [rad]. Default 0.01 (without them BROAD inclination was
            0.559 deg, with them 0.517).
        nav_relative_error_tol: LM stopping tolerance of the navigation solve.
            Default 1e-5 (it converges in 3-5 iterations).
        max_iterations: Levenberg-Marquardt iteration limit. Default 100.
        relative_error_tol: stop when an iteration lowers the graph error by
            less than this fraction. Default 1e-3: GTSAM's own 1e-5 took 4x the
            iterations, and the slow tail (robust kernels re-weighting) made
            BROAD worse (mean total 1.55 deg at 1e-3, 1.61 at 1e-4).
    """

    keyframe_rate_hz: float = 10.0
    gyro_noise_rad_s_rthz: float = 1e-3
    gyro_scale_error: float = 0.0
    bias_rw_rad_s_rts: float = 1e-4
    bias_interval_s: float = 1.0
    bias_prior_rad_s: float = 0.01
    gravity_window_s: float = 3.0
    gravity_sigma_rad: float = 0.005
    gravity_sigma_per_m_s2: float = 0.002
    gravity_sigma_per_rad_s: float = 0.001
    gravity_sigma_per_spread: float = 0.0
    refined_gravity_window_s: float = 8.0
    refined_mag_window_s: float = 2.0
    gravity_huber_k: float = 3.0
    mag_window_s: float = 2.0
    mag_sigma_rad: float = 0.05
    mag_cauchy_k: float = 1.0
    gyro_scale_rounds: int = 0
    gyro_scale_baseline_s: float = 10.0
    lever_arm_rounds: int = 0
    lever_arm_prior_m: float = 0.5
    hard_iron_rounds: int = 0
    hard_iron_prior_ut: float = 1.0
    mag_states: str = "auto"
    mag_state_rate_hz: float = 1.0
    mag_vertical_sigma_ut: float = 1.0
    hard_iron_prior_uncalibrated_ut: float = 20.0
    window_rounds: int = 0
    use_speed: bool = True
    rest_window_s: float = 0.5
    rest_gyro_std_rad_s: float = 0.01
    rest_accel_std_m_s2: float = 0.2
    rest_min_s: float = 1.0
    init_gain: float = 0.003
    init_gate_deg: float = 30.0
    gap_split_s: float = 1.0
    window_s: float = 3600.0
    window_overlap_s: float = 120.0
    rest_rate_rad_s: float = 0.05
    rest_gravity_dev_m_s2: float = 0.3
    nav_accel_noise_m_s2_rthz: float = 0.02
    nav_integration_sigma_m_s: float = 1e-4
    nav_gyro_bias_rw_rad_s_rts: float = 1e-5
    nav_accel_bias_rw_m_s2_rts: float = 1e-3
    nav_accel_bias_prior_m_s2: float = 0.1
    nav_zupt_sigma_m_s: float = 0.01
    nav_bounded_position_m: float = 0.5
    nav_bounded_rate_hz: float = 1.0
    nav_speed_sigma_m_s: float = 0.05
    nav_lateral_sigma_m_s: float = 0.1
    nav_vertical_sigma_m_s: float = 0.05
    nav_depth_sigma_m: float = 0.1
    nav_aiding_rate_hz: float = 1.0
    rest_speed_m_s: float = 0.05
    nav_weak_position_m: float = 10.0
    nav_gravity_sigma_rad: float = 0.01
    nav_relative_error_tol: float = 1e-5
    max_iterations: int = 100
    relative_error_tol: float = 1e-3


#: Fields that take one of a few words.
CHOICES = {"mag_states": ("auto", "on", "off")}

#: Fields for which 0 is meaningful (a count of rounds, a gain or term switched off).
ZERO_ALLOWED = frozenset({
    "gyro_scale_error", "gravity_sigma_per_m_s2", "gravity_sigma_per_rad_s", "gravity_sigma_per_spread",
    "gyro_scale_rounds", "lever_arm_rounds", "hard_iron_rounds", "window_rounds", "init_gain",
})


def load_params(path: str | os.PathLike[str] | None) -> SmootherParams:
    """Defaults, with the fields a TOML file gives replaced (checked)."""
    if path is None:
        return SmootherParams()
    src = Path(path)
    spec = read_toml(src, "params")
    known = {f.name for f in dataclasses.fields(SmootherParams)}
    values: dict[str, float | int | bool | str] = {}
    for key, val in spec.items():
        if key not in known:
            raise InputError(f"{src}: unknown smoother parameter {key!r} (known: {', '.join(sorted(known))})")
        default = getattr(SmootherParams(), key)
        if key in CHOICES:
            if val not in CHOICES[key]:
                raise InputError(f"{src}: {key} = {val!r}, expected one of {', '.join(CHOICES[key])}")
        elif isinstance(default, bool):
            if not isinstance(val, bool):
                raise InputError(f"{src}: {key} = {val!r}, expected true or false")
        elif isinstance(val, bool) or not isinstance(val, int | float) or not math.isfinite(val):
            raise InputError(f"{src}: {key} = {val!r}, expected a number")
        elif val < 0 or (val == 0 and key not in ZERO_ALLOWED):
            raise InputError(f"{src}: {key} = {val!r}, expected a "
                             f"{'number >= 0' if key in ZERO_ALLOWED else 'positive number'}")
        values[key] = int(val) if isinstance(default, int) and not isinstance(default, bool) else val
    return dataclasses.replace(SmootherParams(), **values)  # type: ignore[arg-type]
