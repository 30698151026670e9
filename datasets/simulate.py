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
fms and mission only), for fms and mission ``aiding/dvl`` and ``aiding/position``
(below), ``attitude/truth`` with the true gyro bias as extra
columns ``bias_gx, bias_gy, bias_gz`` [rad/s]. Sensor data only: the seed
paper's EKF replayed on them (``attitude/ekf``) is added by
`ahrsref.pipelines.simulate_run`.

DVL (``aiding/dvl``, ``meta.dvl``): bottom-track velocity in the DVL's own frame
at ``dvl_rate_hz``,

    v_dvl = R_bd^T (R_nb^T v_n + omega_b x r) + w_d,   w_d ~ N(0, dvl_noise^2) per axis

with R_bd (DVL -> body, ``meta.dvl.rotation_wxyz``) from ``dvl_mount_ypr_deg`` and
the lever arm r (``meta.dvl.lever_arm_m``, body frame); bottom-lock losses
(``valid`` false, velocities 0) arrive at ``dvl_dropouts_per_h`` and last 5-60 s.
Position fixes (``aiding/position``: t, north_m, east_m, sigma_m;
``meta.position_source`` = ``gnss``): every ``position_interval_s`` from t = 0,
the integrated NED position (origin at the start) plus N(0, position_sigma^2)
per axis.

Random streams (`Streams`): one generator per source (profile, gyro and
accelerometer turn-on bias, gyro noise, accelerometer noise, magnetometer
noise, bias walk, aiding noise, DVL, position fixes), spawned from ``np.random.SeedSequence(seed)``.
Deterministic for a seed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from ahrsref.datasets.run import Run
from ahrsref.datasets.sensor_model import SensorModel, load_sensor_model
from ahrsref.errors import InputError
from ahrsref.geometry import (
    G0_M_S2,
    matrix_to_quat,
    quat_from_euler_zyx,
    quat_to_matrix,
)
from ahrsref.progress import progress

__all__ = ["PROFILES", "SensorModel", "Simulation", "Streams", "load_sensor_model", "simulate"]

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


#: Peak memory of `simulate` per sample [bytes] (see `check_fits`): `ahrsref simulate mission`
#: peaked at 476 MB for 1 h (360k samples) and 330 MB for 10 min (/usr/bin/time -v), about
#: 490 bytes a sample above a 300 MB base.
SIM_BYTES_PER_SAMPLE = 500


def physical_memory_bytes() -> int | None:
    """This machine's physical memory [bytes] (None where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def check_fits(profile: str, duration_s: float, rate_hz: float) -> None:
    """Refuse up front a simulation that would not fit in this machine's memory (InputError)."""
    total = physical_memory_bytes()
    if total is None or not math.isfinite(duration_s) or not math.isfinite(rate_hz):
        return
    n = duration_s * rate_hz
    if n * SIM_BYTES_PER_SAMPLE > 0.8 * total:
        most = 0.8 * total / SIM_BYTES_PER_SAMPLE / rate_hz
        raise InputError(f"simulate {profile}: --duration {duration_s:g} s is {n:.3g} samples at {rate_hz:g} Hz, "
                         f"about {n * SIM_BYTES_PER_SAMPLE / 1e9:.3g} GB of memory; this machine has "
                         f"{total / 1e9:.3g} GB (expected at most about {most:.3g} s)")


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
        run: the run (imu, mag, attitude truth, aiding, meta).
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


class Streams(NamedTuple):
    """One random generator per physical source, all spawned from ``SeedSequence(seed)``.

    Each source draws from its own stream, so changing how one is drawn (a
    longer run, another chunk size, a new noise term) leaves the others as
    they were for the same seed.
    """

    profile: np.random.Generator
    bias: np.random.Generator        # gyro turn-on bias b_g0, then accelerometer bias b_a
    gyro_noise: np.random.Generator
    accel_noise: np.random.Generator
    mag_noise: np.random.Generator
    bias_walk: np.random.Generator
    aiding: np.random.Generator      # speed, then depth noise
    dvl: np.random.Generator         # DVL noise, then its dropouts
    position: np.random.Generator    # position-fix noise

    @classmethod
    def from_seed(cls, seed: int) -> Streams:
        children = np.random.SeedSequence(seed).spawn(len(cls._fields))
        return cls(*(np.random.default_rng(c) for c in children))


@dataclass(frozen=True)
class _Errors:
    """The sensor's error terms for one simulation (see the module docs' sensor model)."""

    b_g0: np.ndarray        # (3,) gyro turn-on bias [rad/s]
    b_a: np.ndarray         # (3,) accelerometer bias [m/s^2]
    gyro_matrix: np.ndarray  # (3, 3) I + E
    accel_scale: np.ndarray  # (3,) 1 + s_a
    soft: np.ndarray        # (3, 3) A
    hard_ut: np.ndarray     # (3,) h [uT]
    m_n_ut: np.ndarray      # (3,) field in NED [uT]
    w_ie_n: np.ndarray      # (3,) Earth rate in NED [rad/s]
    sig_g: float            # white noise std per sample [rad/s]
    sig_a: float            # [m/s^2]
    sig_m: float            # [uT]
    sig_rw: float           # bias-walk step std per sample [rad/s]

    @classmethod
    def draw(cls, sensor: SensorModel, rng: np.random.Generator) -> _Errors:
        fs = float(sensor.sample_rate_hz)
        return cls(b_g0=rng.normal(0.0, sensor.gyro_bias_rad_s, 3), b_a=rng.normal(0.0, sensor.accel_bias_m_s2, 3),
                   gyro_matrix=np.eye(3) + np.asarray(sensor.gyro_scale_misalignment, dtype=np.float64),
                   accel_scale=1.0 + np.asarray(sensor.accel_scale_error, dtype=np.float64),
                   soft=np.asarray(sensor.soft_iron_distortion, dtype=np.float64),
                   hard_ut=np.asarray(sensor.hard_iron_ut, dtype=np.float64), m_n_ut=sensor.field_n_ut(),
                   w_ie_n=sensor.earth_rate_n_rad_s(), sig_g=sensor.gyro_noise_rad_s_rthz * math.sqrt(fs),
                   sig_a=sensor.accel_noise_m_s2_rthz * math.sqrt(fs), sig_m=sensor.mag_noise_ut_rthz * math.sqrt(fs),
                   sig_rw=sensor.gyro_bias_rw_rad_s_rts * math.sqrt(1.0 / fs))


def _truth_chunk(prof: Profile, t: np.ndarray, dt: float, w_ie_n: np.ndarray) -> dict[str, np.ndarray]:
    """Noise-free motion at ``t``: q_nb, R_nb, body rate and Earth rate at the midpoints, f_b, v_n."""
    g_n = np.array([0.0, 0.0, G0_M_S2])
    psi, theta, phi, psi_d, theta_d, phi_d, u, u_d = prof.euler(t)
    q_nb = quat_from_euler_zyx(psi, theta, phi)
    r_nb = quat_to_matrix(q_nb)
    psi_m, theta_m, phi_m, psi_dm, theta_dm, phi_dm, _, _ = prof.euler(t + 0.5 * dt)
    omega_m = body_rate(psi_dm, theta_m, phi_m, theta_dm, phi_dm)
    r_nb_m = quat_to_matrix(quat_from_euler_zyx(psi_m, theta_m, phi_m))
    omega = body_rate(psi_d, theta, phi, theta_d, phi_d)
    v_b = np.zeros((t.size, 3))
    v_b[:, 0] = u
    f_b = np.cross(omega, v_b) - np.einsum("nji,j->ni", r_nb, g_n)
    f_b[:, 0] += u_d
    return {"q": q_nb, "r_nb": r_nb, "omega": omega_m, "wie": np.einsum("nji,j->ni", r_nb_m, w_ie_n),
            "f": f_b, "v": np.einsum("nij,nj->ni", r_nb, v_b)}


def _simulate_samples(prof: Profile, n: int, dt: float, err: _Errors, rng: Streams,
                      label: str) -> dict[str, np.ndarray]:
    """Truth and sensor samples (see the module docs' sensor model), built in chunks of `_CHUNK`."""
    t_all = np.arange(n) * dt
    keys = ("q", "gyro", "acc", "mag", "omega", "wie", "bias", "f", "v")
    cols: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    bias_state = err.b_g0.copy()
    chunks = range(0, n, _CHUNK)
    for i0 in progress(chunks, label, total=len(chunks), unit="chunk"):
        t = t_all[i0:i0 + _CHUNK]
        tr = _truth_chunk(prof, t, dt, err.w_ie_n)
        steps = rng.bias_walk.normal(0.0, err.sig_rw, (t.size, 3))
        steps[0] = 0.0 if i0 == 0 else steps[0]
        bias = bias_state + np.cumsum(steps, axis=0)
        bias_state = bias[-1]
        tr["bias"] = bias
        tr["gyro"] = ((tr["omega"] + tr["wie"]) @ err.gyro_matrix.T + bias
                      + rng.gyro_noise.normal(0.0, err.sig_g, (t.size, 3)))
        tr["acc"] = tr["f"] * err.accel_scale + err.b_a + rng.accel_noise.normal(0.0, err.sig_a, (t.size, 3))
        m_b = np.einsum("nji,j->ni", tr["r_nb"], err.m_n_ut)
        tr["mag"] = m_b @ err.soft.T + err.hard_ut + rng.mag_noise.normal(0.0, err.sig_m, (t.size, 3))
        for k in keys:
            cols[k].append(tr[k])
    arr = {k: np.concatenate(v) for k, v in cols.items()}
    arr["t"] = t_all
    return arr


def _aiding(prof: Profile, arr: dict[str, np.ndarray], sensor: SensorModel, dt: float,
            rng: np.random.Generator) -> dict[str, pd.DataFrame]:
    """``speed`` (and ``depth`` for profiles with a start depth) at the aiding rate, with noise."""
    t_all = arr["t"]
    step = max(1, round(float(sensor.sample_rate_hz) / sensor.aiding_rate_hz))
    ia = np.arange(0, t_all.size, step)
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
    return aiding


def _integrated_position(arr: dict[str, np.ndarray], dt: float) -> np.ndarray:
    """NED position (N, 3) [m] from the start, the velocity integrated by the trapezoid rule."""
    v = arr["v"]
    return np.vstack([np.zeros(3), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])


def dvl_rotation(sensor: SensorModel) -> np.ndarray:
    """R_bd (3, 3): DVL -> body, from ``dvl_mount_ypr_deg``."""
    yaw, pitch, roll = (float(a) * _DEG for a in sensor.dvl_mount_ypr_deg)
    return np.asarray(quat_to_matrix(quat_from_euler_zyx(yaw, pitch, roll)), dtype=np.float64)


def _dropouts(t: np.ndarray, per_h: float, rng: np.random.Generator) -> np.ndarray:
    """``valid`` mask over ``t``: bottom-lock losses (Poisson arrivals, 5-60 s each) false."""
    duration = float(t[-1] - t[0]) if t.size else 0.0
    valid = np.ones(t.size, dtype=bool)
    n = int(rng.poisson(per_h * duration / 3600.0))
    for t0, span in zip(rng.uniform(t[0], t[-1], n) if n else [], rng.uniform(5.0, 60.0, n), strict=True):
        valid &= ~((t >= t0) & (t < t0 + span))
    return valid


def _dvl_aiding(arr: dict[str, np.ndarray], sensor: SensorModel,
                rng: np.random.Generator) -> tuple[pd.DataFrame, dict[str, Any]]:
    """``aiding/dvl`` (see the module docs) and ``meta.dvl``."""
    step = max(1, round(float(sensor.sample_rate_hz) / sensor.dvl_rate_hz))
    ia = np.arange(0, arr["t"].size, step)
    r_bd = dvl_rotation(sensor)
    lever = np.asarray(sensor.dvl_lever_arm_m, dtype=np.float64)
    r_nb = quat_to_matrix(arr["q"][ia])
    v_b = np.einsum("nji,nj->ni", r_nb, arr["v"][ia]) + np.cross(arr["omega"][ia], lever)
    v_d = v_b @ r_bd + rng.normal(0.0, sensor.dvl_noise_m_s, (ia.size, 3))  # rows: R_bd^T v_b
    t = arr["t"][ia]
    valid = _dropouts(t, sensor.dvl_dropouts_per_h, rng)
    v_d[~valid] = 0.0
    df = pd.DataFrame({"t": t, "vx": v_d[:, 0], "vy": v_d[:, 1], "vz": v_d[:, 2], "valid": valid})
    meta = {"rotation_wxyz": matrix_to_quat(r_bd).tolist(), "lever_arm_m": lever.tolist()}
    return df, meta


def _position_fixes(arr: dict[str, np.ndarray], sensor: SensorModel, dt: float,
                    rng: np.random.Generator) -> pd.DataFrame:
    """``aiding/position``: north, east every ``position_interval_s`` with noise, and their sigma."""
    t_all = arr["t"]
    step = max(1, round(sensor.position_interval_s / dt))
    ia = np.arange(0, t_all.size, step)
    p = _integrated_position(arr, dt)[ia, :2] + rng.normal(0.0, sensor.position_sigma_m, (ia.size, 2))
    return pd.DataFrame({"t": t_all[ia], "north_m": p[:, 0], "east_m": p[:, 1],
                         "sigma_m": np.full(ia.size, float(sensor.position_sigma_m))})


def _meta(profile: str, seed: int, condition: str, prof: Profile, sensor: SensorModel, err: _Errors,
          nominal_speed_m_s: float) -> dict[str, Any]:
    sensor_dict: dict[str, Any] = asdict(sensor)
    return {
        "schema": 1,
        "name": f"sim-{profile}{'-' + condition if profile == 'fms' else ''}-seed{seed}",
        "nav_frame": "NED",
        "body_frame": "FRD",
        "sample_rate_hz": float(sensor.sample_rate_hz),
        "nominal_speed_m_s": nominal_speed_m_s,
        "magnetic": {"declination_deg": sensor.declination_deg, "dip_deg": sensor.dip_deg,
                     "field_uT": sensor.field_ut},
        "source": {"format": "simulate", "profile": profile, "seed": seed,
                   "duration_s": prof.duration_s, "description": prof.description,
                   **({"condition": condition} if profile == "fms" else {})},
        "simulation": {
            "sensor": sensor_dict,
            "gyro_bias0_rad_s": err.b_g0.tolist(),
            "accel_bias_m_s2": err.b_a.tolist(),
            "hard_iron_uT": err.hard_ut.tolist(),
            "soft_iron": np.linalg.inv(err.soft).tolist(),
        },
    }


def simulate(profile: str, seed: int = 0, duration_s: float | None = None,
             condition: str = "I", sensor: SensorModel | None = None) -> Simulation:
    """Simulate ``profile`` (one of `PROFILES`) with ``sensor`` and ``seed``: sensor data,
    aiding and ``attitude/truth`` (the EKF replay is `ahrsref.pipelines.simulate_run`'s)."""
    sensor = sensor or SensorModel()
    if duration_s is not None:
        check_fits(profile, float(duration_s), float(sensor.sample_rate_hz))
    rng = Streams.from_seed(seed)
    prof = make_profile(profile, duration_s, rng.profile, condition)
    err = _Errors.draw(sensor, rng.bias)
    dt = 1.0 / float(sensor.sample_rate_hz)
    n = round(prof.duration_s * float(sensor.sample_rate_hz)) + 1
    arr = _simulate_samples(prof, n, dt, err, rng, f"simulate {profile}")
    t_all = arr["t"]
    imu = pd.DataFrame({"t": t_all, "gx": arr["gyro"][:, 0], "gy": arr["gyro"][:, 1],
                        "gz": arr["gyro"][:, 2], "ax": arr["acc"][:, 0], "ay": arr["acc"][:, 1],
                        "az": arr["acc"][:, 2]})
    mag_df = pd.DataFrame({"t": t_all, "mx": arr["mag"][:, 0], "my": arr["mag"][:, 1],
                           "mz": arr["mag"][:, 2]})
    q = arr["q"]
    truth = pd.DataFrame({"t": t_all, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                          "bias_gx": arr["bias"][:, 0], "bias_gy": arr["bias"][:, 1],
                          "bias_gz": arr["bias"][:, 2]})
    aiding = _aiding(prof, arr, sensor, dt, rng.aiding)
    meta = _meta(profile, seed, condition, prof, sensor, err, float(np.median(np.linalg.norm(arr["v"], axis=1))))
    if profile in ("fms", "mission"):
        aiding["dvl"], meta["dvl"] = _dvl_aiding(arr, sensor, rng.dvl)
        aiding["position"] = _position_fixes(arr, sensor, dt, rng.position)
        meta["position_source"] = "gnss"
    run = Run(imu=imu, meta=meta, mag=mag_df, attitude={"truth": truth}, aiding=aiding)
    return Simulation(run=run, omega_b_rad_s=arr["omega"], earth_rate_b_rad_s=arr["wie"],
                      gyro_bias_rad_s=arr["bias"], accel_bias_m_s2=err.b_a, f_b_m_s2=arr["f"],
                      v_n_m_s=arr["v"], sensor=sensor)
