"""Quaternions, rotations, Euler angles and frame conversions.

Conventions (see ../shared/DESIGN.md):

* A quaternion is stored scalar first, ``(qw, qx, qy, qz)``, Hamilton product,
  and an attitude quaternion ``q_nb_wxyz`` rotates body-frame vectors into the
  navigation frame: ``v_n = q_nb * v_b * q_nb^-1`` (``R_nb @ v_b``).
* Euler angles are ZYX: ``R_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, in radians.
* The navigation frame is NED, the body frame FRD, unless a name says otherwise.

Every function is vectorised: quaternions are ``(..., 4)`` arrays, vectors
``(..., 3)``, matrices ``(..., 3, 3)``; a single quaternion ``(4,)`` works too.
Only numpy is imported.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Standard gravity [m/s^2] (the value BIPM and the g unit use).
G0_M_S2 = 9.80665

#: Earth rotation rate [rad/s] (WGS-84).
EARTH_RATE_RAD_S = 7.292115e-5


def _as_float(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


# ---------------------------------------------------------------------------
# quaternion algebra
# ---------------------------------------------------------------------------


def quat_normalize(q_wxyz: ArrayLike) -> FloatArray:
    """Unit quaternion(s) with a non-negative scalar part.

    The sign is canonicalised (``qw >= 0``) so that equal rotations compare
    equal; rows that are all NaN stay NaN.
    """
    q = _as_float(q_wxyz)
    s = 1.0 / np.sqrt(_dot(q, q))
    s = np.where(q[..., 0] < 0.0, -s, s)  # one scale per row: the sign and the norm together
    out: FloatArray = q * s[..., None]
    return out


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot product over the last axis (einsum: no (N, k) temporary)."""
    out: FloatArray = np.einsum("...i,...i->...", a, b)
    return out


def quat_multiply(p_wxyz: ArrayLike, q_wxyz: ArrayLike) -> FloatArray:
    """Hamilton product ``p * q`` (apply ``q`` first, then ``p``)."""
    # the components as contiguous rows (a column of an (N, 4) array is strided, and
    # each of the 16 products below would walk it)
    pw, px, py, pz = np.ascontiguousarray(np.moveaxis(_as_float(p_wxyz), -1, 0))
    qw, qx, qy, qz = np.ascontiguousarray(np.moveaxis(_as_float(q_wxyz), -1, 0))
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q_wxyz: ArrayLike) -> FloatArray:
    """Conjugate, the inverse of a unit quaternion."""
    q = _as_float(q_wxyz).copy()
    q[..., 1:] *= -1.0
    return q


def quat_rotate(q_nb_wxyz: ArrayLike, v_b: ArrayLike) -> FloatArray:
    """Rotate body vectors into the nav frame: ``v_n = R_nb @ v_b``."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q_nb_wxyz), _as_float(v_b))


def quat_to_matrix(q_wxyz: ArrayLike) -> FloatArray:
    """Rotation matrix ``R`` of a unit quaternion (``R @ v`` rotates ``v``)."""
    q = quat_normalize(q_wxyz)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r: ArrayLike) -> FloatArray:
    """Unit quaternion (``qw >= 0``) of rotation matrices (Shepperd's method)."""
    m = _as_float(r)
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((m.shape[0], 4))
    # the four candidates of Shepperd's method (each is finite where it is chosen)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0
        c0 = np.stack(
            [0.25 * s, (m[:, 2, 1] - m[:, 1, 2]) / s, (m[:, 0, 2] - m[:, 2, 0]) / s,
             (m[:, 1, 0] - m[:, 0, 1]) / s], axis=1)
        s1 = np.sqrt(np.maximum(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 0.0)) * 2.0
        c1 = np.stack(
            [(m[:, 2, 1] - m[:, 1, 2]) / s1, 0.25 * s1, (m[:, 0, 1] + m[:, 1, 0]) / s1,
             (m[:, 0, 2] + m[:, 2, 0]) / s1], axis=1)
        s2 = np.sqrt(np.maximum(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 0.0)) * 2.0
        c2 = np.stack(
            [(m[:, 0, 2] - m[:, 2, 0]) / s2, (m[:, 0, 1] + m[:, 1, 0]) / s2, 0.25 * s2,
             (m[:, 1, 2] + m[:, 2, 1]) / s2], axis=1)
        s3 = np.sqrt(np.maximum(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], 0.0)) * 2.0
        c3 = np.stack(
            [(m[:, 1, 0] - m[:, 0, 1]) / s3, (m[:, 0, 2] + m[:, 2, 0]) / s3,
             (m[:, 1, 2] + m[:, 2, 1]) / s3, 0.25 * s3], axis=1)
    for k, cand in enumerate((c0, c1, c2, c3)):
        sel = choice == k
        q[sel] = cand[sel]
    return quat_normalize(q.reshape((*batch, 4)))


def quat_from_rotvec(rotvec: ArrayLike) -> FloatArray:
    """Exponential map: rotation vector [rad] (axis * angle) to quaternion."""
    v = _as_float(rotvec)
    angle = np.sqrt(_dot(v, v))
    half = 0.5 * angle
    # sin(half)/angle, with its Taylor series near zero
    small = angle < 1e-8
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / angle)
    out = np.empty((*v.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    np.multiply(v, k[..., None], out=out[..., 1:])
    return out


def quat_to_rotvec(q_wxyz: ArrayLike) -> FloatArray:
    """Logarithm map: quaternion to rotation vector [rad], angle in [0, pi]."""
    q = quat_normalize(q_wxyz)
    w = np.clip(q[..., 0], -1.0, 1.0)
    v = q[..., 1:]
    s = np.sqrt(_dot(v, v))
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(small, 2.0 / np.where(w == 0, 1.0, w), angle / s)
    out: FloatArray = v * k[..., None]
    return out


def quat_angle(q_wxyz: ArrayLike) -> FloatArray:
    """Rotation angle [rad] in [0, pi] of each quaternion."""
    q = _as_float(q_wxyz)
    w = np.abs(q[..., 0]) / np.sqrt(_dot(q, q))
    return 2.0 * np.arccos(np.clip(w, -1.0, 1.0))


def quat_slerp(q0_wxyz: ArrayLike, q1_wxyz: ArrayLike, frac: ArrayLike) -> FloatArray:
    """Spherical linear interpolation from ``q0`` (frac 0) to ``q1`` (frac 1).

    Takes the short way round; ``frac`` broadcasts against the leading axes.
    """
    q0 = quat_normalize(q0_wxyz)
    q1 = quat_normalize(q1_wxyz)
    f = _as_float(frac)
    # q0 (q0^-1 q1)^f = w0 q0 + w1 q1 on the 4-sphere, theta the angle between the
    # two 4-vectors (q1's sign flipped for the short way): w0 = sin((1-f) theta) / sin(theta),
    # w1 = sin(f theta) / sin(theta), written with sinc so theta -> 0 stays exact
    q1 = np.where((_dot(q0, q1) < 0.0)[..., None], -q1, q1)
    a, b = q1 - q0, q1 + q0
    x = (2.0 / np.pi) * np.arctan2(np.sqrt(_dot(a, a)), np.sqrt(_dot(b, b)))  # theta / pi
    s = np.sinc(x)
    w0 = (1.0 - f) * np.sinc((1.0 - f) * x) / s
    w1 = f * np.sinc(f * x) / s
    return quat_normalize(q0 * w0[..., None] + q1 * w1[..., None])


def quat_interp(t_s: ArrayLike, q_wxyz: ArrayLike, t_new_s: ArrayLike) -> FloatArray:
    """Slerp a quaternion series ``q(t)`` (``t`` increasing) at times ``t_new``.

    Times outside ``[t[0], t[-1]]`` give NaN; NaN samples poison their intervals.
    """
    t = _as_float(t_s)
    q = _as_float(q_wxyz)
    tn = _as_float(t_new_s)
    idx = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, len(t) - 2)
    span = t[idx + 1] - t[idx]
    frac = (tn - t[idx]) / span
    out = quat_slerp(q[idx], q[idx + 1], frac)
    out[(tn < t[0]) | (tn > t[-1])] = np.nan
    return out


# ---------------------------------------------------------------------------
# Euler angles (ZYX: yaw, pitch, roll)
# ---------------------------------------------------------------------------


def quat_from_euler_zyx(yaw_rad: ArrayLike, pitch_rad: ArrayLike, roll_rad: ArrayLike) -> FloatArray:
    """Quaternion of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    y = 0.5 * _as_float(yaw_rad)
    p = 0.5 * _as_float(pitch_rad)
    r = 0.5 * _as_float(roll_rad)
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return quat_normalize(q)


def quat_to_euler_zyx(q_wxyz: ArrayLike) -> FloatArray:
    """ZYX Euler angles ``(..., 3)`` = (yaw, pitch, roll) [rad].

    Yaw and roll in (-pi, pi], pitch in [-pi/2, pi/2].
    """
    q = quat_normalize(q_wxyz)
    w, x, y, z = np.moveaxis(q, -1, 0)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return np.stack([yaw, pitch, roll], axis=-1)


def wrap_angle_rad(a: ArrayLike) -> FloatArray:
    """Wrap angles to (-pi, pi]."""
    x = _as_float(a)
    w = np.mod(x + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def wrap_angle_deg(a: ArrayLike) -> FloatArray:
    """Wrap angles to (-180, 180]."""
    return np.degrees(wrap_angle_rad(np.radians(_as_float(a))))


# ---------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------

#: Rotation taking ENU coordinates to NED ones (and back: it is its own inverse).
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: The same as a quaternion (180 deg about (1, 1, 0) / sqrt 2).
Q_NED_ENU_WXYZ = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
#: Rotation taking FLU body coordinates to FRD ones (180 deg about x).
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])
Q_FRD_FLU_WXYZ = np.array([0.0, 1.0, 0.0, 0.0])


def enu_to_ned(v_enu: ArrayLike) -> FloatArray:
    """Vectors from ENU to NED coordinates (swap x, y; negate z)."""
    v = _as_float(v_enu)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: ArrayLike) -> FloatArray:
    """Vectors from NED to ENU coordinates (the same permutation)."""
    return enu_to_ned(v_ned)


def flu_to_frd(v_flu: ArrayLike) -> FloatArray:
    """Body vectors from FLU to FRD coordinates (negate y and z)."""
    v = _as_float(v_flu).copy()
    v[..., 1:] *= -1.0
    return v


def frd_to_flu(v_frd: ArrayLike) -> FloatArray:
    """Body vectors from FRD to FLU coordinates."""
    return flu_to_frd(v_frd)


def attitude_enu_to_ned(q_enu_b_wxyz: ArrayLike) -> FloatArray:
    """Attitude body->ENU to body->NED: ``q_ned_b = q_ned_enu * q_enu_b``."""
    return quat_normalize(quat_multiply(Q_NED_ENU_WXYZ, _as_float(q_enu_b_wxyz)))


def attitude_ned_to_enu(q_ned_b_wxyz: ArrayLike) -> FloatArray:
    """Attitude body->NED to body->ENU."""
    return quat_normalize(quat_multiply(Q_NED_ENU_WXYZ, _as_float(q_ned_b_wxyz)))


def attitude_flu_to_frd(q_n_flu_wxyz: ArrayLike) -> FloatArray:
    """Attitude of an FLU body to that of the FRD body: ``q_n_frd = q_n_flu * q_flu_frd``."""
    return quat_normalize(quat_multiply(_as_float(q_n_flu_wxyz), Q_FRD_FLU_WXYZ))


def attitude_frd_to_flu(q_n_frd_wxyz: ArrayLike) -> FloatArray:
    """Attitude of an FRD body to that of the FLU body."""
    return attitude_flu_to_frd(q_n_frd_wxyz)


def integrate_body_rate(q0_nb_wxyz: ArrayLike, omega_b_rad_s: ArrayLike, dt_s: ArrayLike) -> FloatArray:
    """Integrate body rates: ``q_{k+1} = q_k * exp(omega_k * dt_k)``.

    ``omega_b_rad_s`` (N, 3) and ``dt_s`` (N,) or scalar; returns (N + 1, 4)
    starting with ``q0``. Sequential (a running product), so meant for tests
    and short spans, not hot paths.
    """
    omega = _as_float(omega_b_rad_s)
    dt = np.broadcast_to(_as_float(dt_s), omega.shape[:1])
    dq = quat_from_rotvec(omega * dt[:, None])
    out = np.empty((omega.shape[0] + 1, 4))
    out[0] = quat_normalize(q0_nb_wxyz)
    q = out[0]
    for k in range(omega.shape[0]):
        q = quat_multiply(q, dq[k])
        out[k + 1] = q
    return quat_normalize(out)


def skew(v: ArrayLike) -> FloatArray:
    """Cross-product matrix [v]x (..., 3, 3) of vectors (..., 3): ``skew(a) @ b == a x b``."""
    a = _as_float(v)
    out = np.zeros((*a.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -a[..., 2], a[..., 1], -a[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = a[..., 2], -a[..., 1], a[..., 0]
    return out


def triad(down_b: ArrayLike, mag_b: ArrayLike, declination_rad: float) -> FloatArray:
    """R_nb (..., 3, 3) from body-frame down directions and fields (..., 3) (TRIAD).

    Down is exact; the field fixes heading only (its horizontal part points to
    magnetic north, rotated by ``declination_rad``, east of true north
    positive). A field along down gives no heading: any horizontal axis then.
    """
    d0 = _as_float(down_b)
    m = _as_float(mag_b)
    single = d0.ndim == 1
    d = np.atleast_2d(d0) / np.linalg.norm(np.atleast_2d(d0), axis=-1, keepdims=True)
    e = np.cross(d, np.atleast_2d(m))
    bad = np.linalg.norm(e, axis=-1) < 1e-9
    if bad.any():
        alt = np.where(np.abs(d[bad, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        e[bad] = np.cross(d[bad], alt)
    e = e / np.linalg.norm(e, axis=-1, keepdims=True)
    n = np.cross(e, d)
    # rows: the magnetic nav axes in body coordinates, so this maps v_b to v_n
    r_nb_magnetic = np.stack([n, e, d], axis=-2)
    c, s = math.cos(declination_rad), math.sin(declination_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = np.einsum("ij,...jk->...ik", rz, r_nb_magnetic)
    return out[0] if single else out


def quat_running_product(steps_wxyz: ArrayLike) -> FloatArray:
    """(K + 1, 4): identity, s0, s0 * s1, ... of steps (K, 4) (Hamilton, renormalised).

    A prefix scan (Hillis-Steele): at level L each entry takes the product of the
    2^L steps before it, so log2(K) vectorised products replace K sequential ones
    (18,600 steps: 15 ms instead of 80 ms); the sign is the product's own (not
    canonicalised), as the sequential product's is.
    """
    steps = _as_float(steps_wxyz)
    out = np.empty((steps.shape[0] + 1, 4))
    out[0] = (1.0, 0.0, 0.0, 0.0)
    acc = steps.copy()
    shift = 1
    while shift < acc.shape[0]:
        acc[shift:] = quat_multiply(acc[:-shift], acc[shift:])
        acc /= np.sqrt(_dot(acc, acc))[:, None]
        shift *= 2
    if acc.shape[0]:
        acc /= np.sqrt(_dot(acc, acc))[:, None]
    out[1:] = acc
    return out
