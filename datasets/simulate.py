"""Simulated test profiles of the seed paper, with its MEMS sensor model.

Profiles (``PROFILES``):

``static``     rate-table positions held 30 s each (four headings level, then
               +-10 deg pitch and roll), 6 s smooth moves between them; 300 s.
``kinematic``  land vehicle: rest, repeated straight runs (0 -> 15 m/s in 8 s,
               cruise, brake), U-turns at 3 m/s, gentle road grade; 300 s.
``fms``        flight-motion-simulator run of the paper's Table 3: 16 knots
               (8.23 m/s), depth 50 m, 180 s; a heading step of +30 deg
               (condition I) or -30 deg (condition II) at 30 s, back at 110 s,
               with an autopilot-like (triple-pole, 0.25 rad/s) response and
               roll coupled to the turn rate.
``mission``    long mixed manoeuvres (turns, speed changes, dives and climbs)
               drawn from the seed; 3600 s; for scale tests.
``tumble``     calibration motion: 10 s at rest, a level 360 deg turn in 20 s
               (as on a rate table), then a smooth 3 s move after another to
               random attitudes (pitch +-70 deg, roll and yaw anywhere), so the
               field and gravity sweep the sphere of directions, and 10 s at
               rest; 120 s.
``sixpos``     six-position static sequence for the accelerometer: level,
               upside down, rolled +-90 deg, pitched +-80 deg (ZYX Euler
               cannot hold +-90 of pitch), 20 s holds, 5 s moves; 145 s.

Motion model: the vehicle moves along its body x axis at speed ``u`` (no
sideslip), so ``v_b = (u, 0, 0)`` and the specific force is

    f_b = du/dt e_x + omega_b x v_b - R_nb^T g_n

(the centripetal term ``omega_b x v_b`` is what an AHRS mistakes for tilt in a
turn). Attitude comes from smooth ZYX Euler profiles; body rates from the
Euler-rate kinematics. Time stamps ``t_k = k / fs``. Accelerometer and
magnetometer are instantaneous at ``t_k``; gyro sample ``k`` is the body rate
at the interval midpoint ``t_k + dt/2`` (what carries ``q(t_k)`` to
``q(t_k+1)`` to third order, as an integrating gyro's delta angle does). The
gyro also sees the Earth rate at the configured latitude; the accelerometer
leaves out the Coriolis term (``2 Omega x v`` < 0.15 mg at 16 knots).

Sensor model (`SensorModel`, defaults from the paper's Table 1 where it gives
a figure: gyro drift 100 deg/h, accelerometer bias 1 mg, 100 Hz):

    gyro_k  = (I + E) (omega_b(t_k + dt/2) + R_nb^T omega_ie_n) + b_g(t_k) + w_g,  w_g ~ N(0, N_g^2 fs)
    b_g     = b_g0 + random walk of density K_g,   b_g0 ~ N(0, sigma_bg^2) per axis
    accel_k = (1 + s_a) f_b(t_k) + b_a + w_a,     b_a ~ N(0, sigma_ba^2) per axis
    mag_k   = A @ (R_nb^T m_n) + h + w_m           (raw; calibrated = A^-1 @ (raw - h))

Also written: ``aiding/speed`` (10 Hz, speed + noise), ``aiding/depth`` (10 Hz,
fms and mission only), ``attitude/truth`` with the true gyro bias as extra
columns ``bias_gx, bias_gy, bias_gz`` [rad/s], and ``attitude/ekf``: the seed
paper's EKF (`ahrsref.filters.ekf`) replayed on the simulated data with its
default parameters and the true magnetometer calibration.

Deterministic for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run
from ahrsref.datasets.sensor_model import SensorModel, load_sensor_model
from ahrsref.errors import InputError
from ahrsref.geometry import (
    G0_M_S2,
    quat_from_euler_zyx,
    quat_to_matrix,
)
from ahrsref.progress import progress

__all__ = ["PROFILES", "SensorModel", "Simulation", "load_sensor_model", "simulate"]

PROFILES = ("static", "kinematic", "fms", "mission", "tumble", "sixpos")
DEFAULT_DURATION_S = {"static": 300.0, "kinematic": 300.0, "fms": 180.0, "mission": 3600.0,
                      "tumble": 120.0, "sixpos": 145.0}
#: 16 knots in m/s (the paper's FMS speed).
FMS_SPEED_M_S = 16 * 1852.0 / 3600.0

_DEG = math.pi / 180.0
_DEG_H = _DEG / 3600.0


# ---------------------------------------------------------------------------
# smooth scalar signals with analytic first and second derivatives
# ---------------------------------------------------------------------------


@dataclass
class Signal:
    """A scalar profile: constant + smooth steps + sines, with d/dt and d2/dt2.

    Steps are ``("smooth", t0, T, delta)`` (quintic smootherstep over T
    seconds, C2) or ``("lag3", t0, omega, delta)`` (the step response of three
    equal real poles at ``omega`` rad/s, C2: an autopilot-like response).
    """

    const: float = 0.0
    steps: list[tuple[str, float, float, float]] = field(default_factory=list)
    sines: list[tuple[float, float, float]] = field(default_factory=list)  # amp, hz, phase

    def smooth(self, t0: float, duration: float, delta: float) -> None:
        self.steps.append(("smooth", t0, duration, delta))

    def lag3(self, t0: float, omega: float, delta: float) -> None:
        self.steps.append(("lag3", t0, omega, delta))

    def sine(self, amp: float, hz: float, phase: float = 0.0) -> None:
        self.sines.append((amp, hz, phase))

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = np.full(t.shape, self.const)
        d1 = np.zeros(t.shape)
        d2 = np.zeros(t.shape)
        after = np.zeros(t.shape[0] + 1)
        for kind, t0, par, delta in self.steps:
            span = par if kind == "smooth" else 40.0 / par
            i0, i1 = np.searchsorted(t, [t0, t0 + span], side="right")
            after[i1] += delta
            if i1 <= i0:
                continue
            tau = t[i0:i1] - t0
            if kind == "smooth":
                x = tau / par
                s = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
                s1 = 30.0 * x**2 * (1.0 - x) ** 2 / par
                s2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / par**2
            else:
                x = par * tau
                e = np.exp(-x)
                s = 1.0 - e * (1.0 + x + 0.5 * x * x)
                s1 = par * 0.5 * x * x * e
                s2 = par * par * e * (x - 0.5 * x * x)
            v[i0:i1] += delta * s
            d1[i0:i1] += delta * s1
            d2[i0:i1] += delta * s2
        v += np.cumsum(after)[:-1]
        for amp, hz, ph in self.sines:
            w = 2.0 * math.pi * hz
            v += amp * np.sin(w * t + ph)
            d1 += amp * w * np.cos(w * t + ph)
            d2 -= amp * w * w * np.sin(w * t + ph)
        return v, d1, d2


@dataclass
class Profile:
    """Yaw, pitch, roll [rad] and forward speed [m/s] as signals of time.

    ``roll_per_turn`` couples roll to the turn: roll += atan(k u r / g) with
    ``r`` the yaw rate (k > 0 banks into the turn, k < 0 rolls outward).
    """

    name: str
    duration_s: float
    yaw: Signal
    pitch: Signal
    roll: Signal
    speed: Signal
    roll_per_turn: float = 0.0
    start_depth_m: float | None = None
    description: str = ""

    def euler(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(yaw, pitch, roll, their rates, speed, its rate) at ``t``."""
        psi, psi_d, psi_dd = self.yaw(t)
        theta, theta_d, _ = self.pitch(t)
        phi, phi_d, _ = self.roll(t)
        u, u_d, _ = self.speed(t)
        if self.roll_per_turn:
            k = self.roll_per_turn / G0_M_S2
            x = k * u * psi_d
            phi = phi + np.arctan(x)
            phi_d = phi_d + k * (u_d * psi_d + u * psi_dd) / (1.0 + x * x)
        return psi, theta, phi, psi_d, theta_d, phi_d, u, u_d


def body_rate(psi_d: np.ndarray, theta: np.ndarray, phi: np.ndarray,
              theta_d: np.ndarray, phi_d: np.ndarray) -> np.ndarray:
    """Body rates (N, 3) [rad/s] from ZYX Euler angles and their rates."""
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    return np.stack([
        phi_d - psi_d * sth,
        theta_d * cphi + psi_d * sphi * cth,
        -theta_d * sphi + psi_d * cphi * cth,
    ], axis=-1)


def _static(duration: float, rng: np.random.Generator) -> Profile:
    yaw, pitch, roll = Signal(rng.uniform(-math.pi, math.pi)), Signal(), Signal()
    positions = [(0, 0, 0), (90, 0, 0), (180, 0, 0), (270, 0, 0),
                 (270, 10, 0), (270, -10, 0), (270, 0, 10), (270, 0, -10)]
    hold, move = 30.0, 6.0
    t, prev, i = hold, positions[0], 1
    while t < duration:
        nxt = positions[i % len(positions)]
        if i % len(positions) == 0:
            nxt = (360, 0, 0)  # keep turning the same way round
        for sig, a, b in zip((yaw, pitch, roll), prev, nxt, strict=True):
            if b != a:
                sig.smooth(t, move, (b - a) * _DEG)
        prev = (nxt[0] % 360, nxt[1], nxt[2])
        t += move + hold
        i += 1
    return Profile("static", duration, yaw, pitch, roll, Signal(0.0),
                   description="rate-table static positions, 30 s holds, 6 s moves")


def _kinematic(duration: float, rng: np.random.Generator) -> Profile:
    yaw = Signal(rng.uniform(-math.pi, math.pi))
    pitch, roll, speed = Signal(), Signal(), Signal(0.0)
    pitch.sine(1.0 * _DEG, 1 / 60.0, rng.uniform(0, 2 * math.pi))
    pitch.sine(0.4 * _DEG, 1 / 23.0, rng.uniform(0, 2 * math.pi))
    roll.sine(0.3 * _DEG, 1 / 17.0, rng.uniform(0, 2 * math.pi))
    t, direction = 10.0, 1.0
    while t < duration:
        speed.smooth(t, 8.0, 15.0)             # accelerate 0 -> 15 m/s
        speed.smooth(t + 28.0, 5.0, -12.0)     # cruise 20 s, brake to 3 m/s
        yaw.smooth(t + 34.0, 12.0, direction * math.pi)  # U-turn at 3 m/s
        speed.smooth(t + 47.0, 8.0, 12.0)      # accelerate back to 15 m/s
        speed.smooth(t + 75.0, 6.0, -15.0)     # cruise 20 s, brake to rest
        t += 86.0
        direction = -direction
    return Profile("kinematic", duration, yaw, pitch, roll, speed, roll_per_turn=-0.12,
                   description="land vehicle: straight runs, braking, U-turns")


def _fms(duration: float, rng: np.random.Generator, condition: str) -> Profile:
    sign = 1.0 if condition == "I" else -1.0
    yaw = Signal(rng.uniform(-math.pi, math.pi))
    pitch, roll = Signal(), Signal()
    pitch.sine(0.3 * _DEG, 1 / 25.0, rng.uniform(0, 2 * math.pi))
    roll.sine(0.2 * _DEG, 1 / 15.0, rng.uniform(0, 2 * math.pi))
    for base in np.arange(0.0, duration, 180.0):
        yaw.lag3(base + 30.0, 0.25, sign * 30.0 * _DEG)
        yaw.lag3(base + 110.0, 0.25, -sign * 30.0 * _DEG)
    return Profile("fms", duration, yaw, pitch, roll, Signal(FMS_SPEED_M_S), roll_per_turn=1.0,
                   start_depth_m=50.0,
                   description=f"FMS condition {condition}: heading {sign * 30:+.0f} deg at 16 kn")


def _mission(duration: float, rng: np.random.Generator) -> Profile:
    yaw = Signal(rng.uniform(-math.pi, math.pi))
    pitch, roll, speed = Signal(), Signal(), Signal(1.5)
    roll.sine(0.3 * _DEG, 1 / 11.0, rng.uniform(0, 2 * math.pi))
    pitch.sine(0.3 * _DEG, 1 / 19.0, rng.uniform(0, 2 * math.pi))
    speed.smooth(5.0, 20.0, FMS_SPEED_M_S - 1.5)
    u, t, dive = FMS_SPEED_M_S, 40.0, 1.0
    while t < duration:
        kind = rng.choice(["turn", "turn", "speed", "depth"])
        if kind == "turn":
            yaw.lag3(t, rng.uniform(0.15, 0.3), rng.choice([-1, 1]) * rng.uniform(20, 150) * _DEG)
            t += rng.uniform(40, 120)
        elif kind == "speed":
            new = rng.uniform(1.5, FMS_SPEED_M_S)
            speed.smooth(t, 20.0, new - u)
            u = new
            t += rng.uniform(30, 90)
        else:
            hold, angle = rng.uniform(10, 40), dive * rng.uniform(5, 15) * _DEG
            pitch.smooth(t, 5.0, -angle)
            pitch.smooth(t + 5.0 + hold, 5.0, angle)
            dive = -dive
            t += hold + rng.uniform(20, 60)
    return Profile("mission", duration, yaw, pitch, roll, speed, roll_per_turn=1.0,
                   start_depth_m=20.0, description="mixed turns, speed changes, dives and climbs")


def _tumble(duration: float, rng: np.random.Generator) -> Profile:
    yaw, pitch, roll = Signal(rng.uniform(-math.pi, math.pi)), Signal(), Signal()
    rest, move, turn = 10.0, 3.0, 20.0
    yaw.smooth(rest, turn, 2 * math.pi)  # first a level turn, as on a rate table
    t, prev_p, prev_r = rest + turn, 0.0, 0.0
    while t + move <= duration - rest:
        nxt_p, nxt_r = rng.uniform(-70.0, 70.0), rng.uniform(-180.0, 180.0)
        yaw.smooth(t, move, rng.uniform(-180.0, 180.0) * _DEG)
        pitch.smooth(t, move, (nxt_p - prev_p) * _DEG)
        roll.smooth(t, move, (nxt_r - prev_r) * _DEG)
        prev_p, prev_r = nxt_p, nxt_r
        t += move
    return Profile("tumble", duration, yaw, pitch, roll, Signal(0.0),
                   description="hand-held tumble over the sphere (calibration motion), 10 s rest at each end")


def _sixpos(duration: float, rng: np.random.Generator) -> Profile:
    yaw, pitch, roll = Signal(rng.uniform(-math.pi, math.pi)), Signal(), Signal()
    positions = [(0, 0), (180, 0), (90, 0), (-90, 0), (0, 80), (0, -80)]  # (roll, pitch) [deg]
    hold, move = 20.0, 5.0
    t, prev = hold, positions[0]
    for nxt in positions[1:]:
        if t >= duration:
            break
        for sig, a, b in ((roll, prev[0], nxt[0]), (pitch, prev[1], nxt[1])):
            if b != a:
                sig.smooth(t, move, (b - a) * _DEG)
        prev = nxt
        t += move + hold
    return Profile("sixpos", duration, yaw, pitch, roll, Signal(0.0),
                   description="six-position static sequence, 20 s holds, 5 s moves")


def make_profile(name: str, duration_s: float | None, rng: np.random.Generator,
                 condition: str = "I") -> Profile:
    """The named profile (see the module docs) for ``duration_s`` seconds."""
    if name not in PROFILES:
        raise InputError(f"unknown profile {name!r} (expected one of {', '.join(PROFILES)})")
    duration = DEFAULT_DURATION_S[name] if duration_s is None else float(duration_s)
    if not math.isfinite(duration) or duration < 1.0:
        raise InputError(f"--duration {duration_s!r}: expected at least 1 s")
    if condition not in ("I", "II"):
        raise InputError(f"--condition {condition!r}: expected I (+30 deg) or II (-30 deg)")
    makers: dict[str, Callable[[], Profile]] = {
        "static": lambda: _static(duration, rng),
        "kinematic": lambda: _kinematic(duration, rng),
        "fms": lambda: _fms(duration, rng, condition),
        "mission": lambda: _mission(duration, rng),
        "tumble": lambda: _tumble(duration, rng),
        "sixpos": lambda: _sixpos(duration, rng),
    }
    return makers[name]()


# ---------------------------------------------------------------------------
# the simulation
# ---------------------------------------------------------------------------


@dataclass
class Simulation:
    """A simulated run and the truth behind its sensor errors.

    Attributes:
        run: the run (imu, mag, attitude truth and ekf, aiding, meta).
        omega_b_rad_s: (N, 3) noise-free body rate w.r.t. the nav frame at
            ``t_k + dt/2`` (no bias, no Earth rate).
        earth_rate_b_rad_s: (N, 3) Earth rate in the body frame at ``t_k + dt/2``.
        gyro_bias_rad_s: (N, 3) true gyro bias.
        accel_bias_m_s2: (3,) true accelerometer bias.
        f_b_m_s2: (N, 3) noise-free specific force at ``t_k``.
        v_n_m_s: (N, 3) velocity in NED at ``t_k``.
        sensor: the sensor model used.
    """

    run: Run
    omega_b_rad_s: np.ndarray
    earth_rate_b_rad_s: np.ndarray
    gyro_bias_rad_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    f_b_m_s2: np.ndarray
    v_n_m_s: np.ndarray
    sensor: SensorModel


_CHUNK = 100_000


def _ekf_error(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Slowly varying nav-frame error angles (N, 3) [rad]: yaw, pitch, roll."""
    out = np.zeros((t.size, 3))
    for axis, rms_deg in enumerate((1.5, 0.3, 0.3)):
        amps = rng.uniform(0.5, 1.0, 3)
        amps *= rms_deg / math.sqrt(0.5 * float(np.sum(amps**2)))
        for a, hz, ph in zip(amps, rng.uniform(1 / 400.0, 1 / 40.0, 3), rng.uniform(0, 2 * math.pi, 3),
                             strict=True):
            out[:, axis] += a * _DEG * np.sin(2 * math.pi * hz * t + ph)
    return out


def simulate(profile: str, seed: int = 0, duration_s: float | None = None,
             condition: str = "I", sensor: SensorModel | None = None, sample_ekf: bool = True) -> Simulation:
    """Simulate ``profile`` (one of `PROFILES`) with ``sensor`` and ``seed``; with
    ``sample_ekf`` the run's ``attitude/ekf`` is the EKF replayed on its data."""
    sensor = sensor or SensorModel()
    rng = np.random.default_rng(seed)
    prof = make_profile(profile, duration_s, rng, condition)
    fs = float(sensor.sample_rate_hz)
    dt = 1.0 / fs
    n = round(prof.duration_s * fs) + 1
    t_all = np.arange(n) * dt

    b_g0 = rng.normal(0.0, sensor.gyro_bias_rad_s, 3)
    b_a = rng.normal(0.0, sensor.accel_bias_m_s2, 3)
    a_soft = np.asarray(sensor.soft_iron_distortion, dtype=np.float64)
    gyro_scale = np.eye(3) + np.asarray(sensor.gyro_scale_misalignment, dtype=np.float64)
    h_hard = np.asarray(sensor.hard_iron_ut, dtype=np.float64)
    accel_scale = 1.0 + np.asarray(sensor.accel_scale_error, dtype=np.float64)
    m_n = sensor.field_n_ut()
    w_ie_n = sensor.earth_rate_n_rad_s()
    g_n = np.array([0.0, 0.0, G0_M_S2])
    sig_g = sensor.gyro_noise_rad_s_rthz * math.sqrt(fs)
    sig_a = sensor.accel_noise_m_s2_rthz * math.sqrt(fs)
    sig_m = sensor.mag_noise_ut_rthz * math.sqrt(fs)
    sig_rw = sensor.gyro_bias_rw_rad_s_rts * math.sqrt(dt)

    cols: dict[str, list[np.ndarray]] = {k: [] for k in
                                         ("q", "gyro", "acc", "mag", "omega", "wie", "bias", "f", "v")}
    bias_state = b_g0.copy()
    chunks = range(0, n, _CHUNK)
    for i0 in progress(chunks, f"simulate {profile}", total=len(chunks), unit="chunk"):
        t = t_all[i0:i0 + _CHUNK]
        psi, theta, phi, psi_d, theta_d, phi_d, u, u_d = prof.euler(t)
        q_nb = quat_from_euler_zyx(psi, theta, phi)
        r_nb = quat_to_matrix(q_nb)
        tm = t + 0.5 * dt
        psi_m, theta_m, phi_m, psi_dm, theta_dm, phi_dm, _, _ = prof.euler(tm)
        omega_m = body_rate(psi_dm, theta_m, phi_m, theta_dm, phi_dm)
        r_nb_m = quat_to_matrix(quat_from_euler_zyx(psi_m, theta_m, phi_m))
        wie_b = np.einsum("nji,j->ni", r_nb_m, w_ie_n)
        omega = body_rate(psi_d, theta, phi, theta_d, phi_d)
        v_b = np.zeros((t.size, 3))
        v_b[:, 0] = u
        f_b = np.cross(omega, v_b) - np.einsum("nji,j->ni", r_nb, g_n)
        f_b[:, 0] += u_d
        steps = rng.normal(0.0, sig_rw, (t.size, 3))
        steps[0] = 0.0 if i0 == 0 else steps[0]
        bias = bias_state + np.cumsum(steps, axis=0)
        bias_state = bias[-1]
        gyro = (omega_m + wie_b) @ gyro_scale.T + bias + rng.normal(0.0, sig_g, (t.size, 3))
        acc = f_b * accel_scale + b_a + rng.normal(0.0, sig_a, (t.size, 3))
        m_b = np.einsum("nji,j->ni", r_nb, m_n)
        mag = m_b @ a_soft.T + h_hard + rng.normal(0.0, sig_m, (t.size, 3))
        for k, a in (("q", q_nb), ("gyro", gyro), ("acc", acc), ("mag", mag), ("omega", omega_m),
                     ("wie", wie_b), ("bias", bias), ("f", f_b),
                     ("v", np.einsum("nij,nj->ni", r_nb, v_b))):
            cols[k].append(a)
    arr = {k: np.concatenate(v) for k, v in cols.items()}

    imu = pd.DataFrame({"t": t_all, "gx": arr["gyro"][:, 0], "gy": arr["gyro"][:, 1],
                        "gz": arr["gyro"][:, 2], "ax": arr["acc"][:, 0], "ay": arr["acc"][:, 1],
                        "az": arr["acc"][:, 2]})
    mag_df = pd.DataFrame({"t": t_all, "mx": arr["mag"][:, 0], "my": arr["mag"][:, 1],
                           "mz": arr["mag"][:, 2]})
    q = arr["q"]
    truth = pd.DataFrame({"t": t_all, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                          "bias_gx": arr["bias"][:, 0], "bias_gy": arr["bias"][:, 1],
                          "bias_gz": arr["bias"][:, 2]})
    # the draws of the old degraded-truth placeholder are kept, so a seed gives the
    # same aiding noise as before the EKF replay replaced it
    _ekf_error(t_all, rng)

    step = max(1, round(fs / sensor.aiding_rate_hz))
    ia = np.arange(0, n, step)
    speed_true = np.linalg.norm(arr["v"], axis=1)
    aiding = {"speed": pd.DataFrame({
        "t": t_all[ia],
        "speed_m_s": np.maximum(speed_true[ia] + rng.normal(0.0, sensor.speed_noise_m_s, ia.size), 0.0),
    })}
    if prof.start_depth_m is not None:
        v_down = arr["v"][:, 2]
        depth = prof.start_depth_m + np.concatenate(
            [[0.0], np.cumsum(0.5 * (v_down[1:] + v_down[:-1]) * dt)])
        aiding["depth"] = pd.DataFrame({
            "t": t_all[ia], "depth_m": depth[ia] + rng.normal(0.0, sensor.depth_noise_m, ia.size)})

    sensor_dict: dict[str, Any] = asdict(sensor)
    meta: dict[str, Any] = {
        "schema": 1,
        "name": f"sim-{profile}{'-' + condition if profile == 'fms' else ''}-seed{seed}",
        "nav_frame": "NED",
        "body_frame": "FRD",
        "sample_rate_hz": fs,
        "nominal_speed_m_s": float(np.median(speed_true)),
        "magnetic": {"declination_deg": sensor.declination_deg, "dip_deg": sensor.dip_deg,
                     "field_uT": sensor.field_ut},
        "source": {"format": "simulate", "profile": profile, "seed": seed,
                   "duration_s": prof.duration_s, "description": prof.description,
                   **({"condition": condition} if profile == "fms" else {})},
        "simulation": {
            "sensor": sensor_dict,
            "gyro_bias0_rad_s": b_g0.tolist(),
            "accel_bias_m_s2": b_a.tolist(),
            "hard_iron_uT": h_hard.tolist(),
            "soft_iron": np.linalg.inv(a_soft).tolist(),
            "ekf": "ahrsref.filters.ekf replayed on these data with its default parameters and the "
                   "true magnetometer calibration (the onboard filter is taken as calibrated)",
        },
    }
    run = Run(imu=imu, meta=meta, mag=mag_df, attitude={"truth": truth}, aiding=aiding)
    if sample_ekf:
        from ahrsref.filters.ekf import replay

        truth_cal = meta["simulation"]
        cal = {"mag": {"hard_iron_uT": truth_cal["hard_iron_uT"], "soft_iron": truth_cal["soft_iron"]}}
        run.attitude["ekf"] = replay(run, calibration=cal).table()
    return Simulation(run=run, omega_b_rad_s=arr["omega"], earth_rate_b_rad_s=arr["wie"],
                      gyro_bias_rad_s=arr["bias"], accel_bias_m_s2=b_a, f_b_m_s2=arr["f"],
                      v_n_m_s=arr["v"], sensor=sensor)
