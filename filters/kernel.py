"""The EKF's kernel (`ahrsref.filters.ekf` describes the filter), compiled with numba.

Its own module so that importing `ahrsref.filters.ekf` (its parameters, `ReplayResult`)
does not import numba (0.3 s): `replay` imports this on its first call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ahrsref.filters.ekf import MAG_REACQUIRE, _Constants


@njit(cache=True)
def _run(gyro: np.ndarray, f_b: np.ndarray, mag: np.ndarray, mag_ok: np.ndarray, dt: np.ndarray,
         speed: np.ndarray, speed_rate: np.ndarray, q0: np.ndarray, b0: np.ndarray,
         c: _Constants) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The filter loop (see the module docs): per sample, record the state, then
    the gravity update, the heading update, and the propagation over [t_k, t_k+1].

    The propagation's omega is the one before the gravity update, or after an
    accepted heading update (the bias each saw)."""
    n = gyro.shape[0]
    q_out, b_out, s_out = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3))
    q, b = q0.copy(), b0.copy()
    pm = np.zeros((6, 6))
    for i in range(3):
        pm[i, i] = c.initial_attitude_sigma_rad ** 2
        pm[i + 3, i + 3] = c.initial_bias_sigma_rad_s ** 2
    m3, m6, dx = np.zeros((3, 3)), np.zeros((6, 6)), np.zeros(6)  # work arrays: no allocation per sample
    r_nb, hm, sm, si, a, t1, t2 = m3, m3.copy(), m3.copy(), m3.copy(), m3.copy(), m3.copy(), m3.copy()
    pht, kg, kh, kk, a6, t6 = np.zeros((6, 3)), np.zeros((6, 3)), m6, m6.copy(), m6.copy(), m6.copy()
    rejected = 0
    for k in range(n):
        _record(k, q, b, pm, q_out, b_out, s_out)
        _rot(q, r_nb)
        wx, wy, wz = gyro[k, 0] - b[0], gyro[k, 1] - b[1], gyro[k, 2] - b[2]
        if c.accel_update_every > 0 and k % c.accel_update_every == 0:
            if _gravity_gain(pm, r_nb, f_b[k, 0], f_b[k, 1], f_b[k, 2], speed[k], speed_rate[k], wx, wy, wz, c,
                             hm, pht, sm, si, kg, dx, kh, kk):
                _correct(q, b, pm, r_nb, dx, kh, kk, a6, t6)
        if mag_ok[k] and c.mag_update_every > 0 and k % c.mag_update_every == 0:
            rejected, taken = _heading_gain(pm, r_nb, mag[k, 0], mag[k, 1], mag[k, 2], rejected, c, pht, dx, kh, kk)
            if taken:
                _correct(q, b, pm, r_nb, dx, kh, kk, a6, t6)
                wx, wy, wz = gyro[k, 0] - b[0], gyro[k, 1] - b[1], gyro[k, 2] - b[2]
        _propagate(q, b, pm, wx, wy, wz, dt[k], c, dx, a, t1, t2, si)
    return q_out, b_out, s_out


@njit(cache=True, inline="always")
def _record(k: int, q: np.ndarray, b: np.ndarray, pm: np.ndarray, q_out: np.ndarray, b_out: np.ndarray,
            s_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Row k of the outputs: q, b and the attitude error's 1-sigma sqrt(diag P_tt)."""
    q_out[k, 0], q_out[k, 1], q_out[k, 2], q_out[k, 3] = q[0], q[1], q[2], q[3]
    b_out[k, 0], b_out[k, 1], b_out[k, 2] = b[0], b[1], b[2]
    for i in range(3):
        s_out[k, i] = math.sqrt(max(pm[i, i], 0.0))


@njit(cache=True, inline="always")
def _accel_sigma(f_norm: float, rate: float, c: _Constants) -> float:  # pragma: no cover - compiled
    """The G-slave rule: sigma_accel, times gslave_factor while | |f| - g | or |omega| is above its threshold."""
    sig = c.sigma_accel_rad
    if c.gslave and (abs(f_norm - c.g_m_s2) > c.gslave_accel_m_s2 or rate > c.gslave_rate_rad_s):
        sig = sig * c.gslave_factor
    return sig


@njit(cache=True, inline="always")
def _gravity_gain(pm: np.ndarray, rr: np.ndarray, fx: float, fy: float, fz: float, u: float, du_dt: float,
                  wx: float, wy: float, wz: float, c: _Constants, hm: np.ndarray, pht: np.ndarray, sm: np.ndarray,
                  si: np.ndarray, kg: np.ndarray, dx: np.ndarray, kh: np.ndarray,
                  kk: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Gravity update: the unit specific force z (centripetal omega x (u, 0, 0) and
    du/dt removed) against h = -R^T e_down; H = [[h]x, 0], R = sigma^2 I (G-slave).
    Writes dx = K nu, kh = K H, kk = K R K^T; False when |f| ~ 0 (no update)."""
    if u != 0.0:  # omega x (u, 0, 0) = (0, wz u, -wy u), and du/dt along x
        fx = fx - du_dt
        fy = fy - wz * u
        fz = fz + wy * u
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if not fn > 1e-6:
        return False
    sig = _accel_sigma(fn, math.sqrt(wx * wx + wy * wy + wz * wz), c)
    hx, hy, hz = -rr[2, 0], -rr[2, 1], -rr[2, 2]  # predicted up in the body: R^T (0, 0, -1)
    nu0, nu1, nu2 = fx / fn - hx, fy / fn - hy, fz / fn - hz
    # H_theta = [h]x
    hm[0, 0], hm[0, 1], hm[0, 2] = 0.0, -hz, hy
    hm[1, 0], hm[1, 1], hm[1, 2] = hz, 0.0, -hx
    hm[2, 0], hm[2, 1], hm[2, 2] = -hy, hx, 0.0
    for r in range(6):  # P H^T
        for col in range(3):
            acc = 0.0
            for j in range(3):
                acc += pm[r, j] * hm[col, j]
            pht[r, col] = acc
    for r in range(3):  # S = H P H^T + sig^2 I
        for col in range(3):
            acc = 0.0
            for j in range(3):
                acc += hm[r, j] * pht[j, col]
            sm[r, col] = acc
        sm[r, r] += sig * sig
    _inv3(sm, si)
    for r in range(6):  # K = P H^T S^-1, dx = K nu
        for col in range(3):
            acc = 0.0
            for j in range(3):
                acc += pht[r, j] * si[j, col]
            kg[r, col] = acc
        dx[r] = kg[r, 0] * nu0 + kg[r, 1] * nu1 + kg[r, 2] * nu2
    s2 = sig * sig
    for r in range(6):  # K H and K R K^T
        for col in range(6):
            kh[r, col] = (kg[r, 0] * hm[0, col] + kg[r, 1] * hm[1, col] + kg[r, 2] * hm[2, col]) if col < 3 else 0.0
            kk[r, col] = s2 * (kg[r, 0] * kg[col, 0] + kg[r, 1] * kg[col, 1] + kg[r, 2] * kg[col, 2])
    return True


@njit(cache=True, inline="always")
def _heading_gain(pm: np.ndarray, rr: np.ndarray, mx: float, my: float, mz: float, rejected: int, c: _Constants,
                  pht: np.ndarray, dx: np.ndarray, kh: np.ndarray,
                  kk: np.ndarray) -> tuple[int, bool]:  # pragma: no cover - compiled
    """Heading update: the azimuth of R m_b from magnetic north, H = [e_z^T R, 0],
    R = sigma_mag^2; gated at mag_gate_sigmas unless MAG_REACQUIRE were in a row.
    Writes dx = K nu, kh = K H, kk = K R K^T; returns (innovations rejected in a
    row, whether this one is taken)."""
    m_n0 = rr[0, 0] * mx + rr[0, 1] * my + rr[0, 2] * mz
    m_n1 = rr[1, 0] * mx + rr[1, 1] * my + rr[1, 2] * mz
    if not m_n0 * m_n0 + m_n1 * m_n1 > 1e-6:
        return rejected, False
    cos_d, sin_d = c.cos_declination, c.sin_declination
    az = math.atan2(m_n1 * cos_d - m_n0 * sin_d, m_n0 * cos_d + m_n1 * sin_d)
    h0, h1, h2 = rr[2, 0], rr[2, 1], rr[2, 2]  # e_z^T R
    for r in range(6):
        pht[r, 0] = pm[r, 0] * h0 + pm[r, 1] * h1 + pm[r, 2] * h2
    s1 = h0 * pht[0, 0] + h1 * pht[1, 0] + h2 * pht[2, 0] + c.sigma_mag_rad * c.sigma_mag_rad
    # gated (a disturbance); but after MAG_REACQUIRE rejections in a row the
    # filter, not the field, is wrong (a collapsed sigma): take it again
    if not (az * az <= c.mag_gate_sigmas * c.mag_gate_sigmas * s1 or rejected >= MAG_REACQUIRE):
        return rejected + 1, False
    for r in range(6):
        dx[r] = -pht[r, 0] / s1 * az
    s2 = c.sigma_mag_rad * c.sigma_mag_rad
    for r in range(6):
        kr = pht[r, 0] / s1
        kh[r, 0], kh[r, 1], kh[r, 2] = kr * h0, kr * h1, kr * h2
        kh[r, 3], kh[r, 4], kh[r, 5] = 0.0, 0.0, 0.0
        for col in range(6):
            kk[r, col] = s2 * kr * pht[col, 0] / s1
    return 0, True


@njit(cache=True, inline="always")
def _correct(q: np.ndarray, b: np.ndarray, pm: np.ndarray, rr: np.ndarray, dx: np.ndarray, kh: np.ndarray,
             kk: np.ndarray, a6: np.ndarray, t6: np.ndarray) -> None:  # pragma: no cover - compiled
    """The end of an update: P in Joseph form from kh = K H and kk = K R K^T, dx
    injected into (q, b), rr = R_nb refreshed."""
    _joseph(pm, kh, kk, a6, t6)
    _inject(q, b, dx)
    _rot(q, rr)


@njit(cache=True, inline="always")
def _propagate(q: np.ndarray, b: np.ndarray, pm: np.ndarray, wx: float, wy: float, wz: float, h: float,
               c: _Constants, dx: np.ndarray, a: np.ndarray, t1: np.ndarray, t2: np.ndarray,
               si: np.ndarray) -> None:  # pragma: no cover - compiled
    """Propagation over h = dt: q <- q (x) Exp(omega h), P <- Phi P Phi^T + Q in
    blocks (dx, a, t1, t2, si: work arrays)."""
    # q <- q (x) Exp(omega h): the same rotation step as an error injection, bias untouched
    dx[0], dx[1], dx[2], dx[3], dx[4], dx[5] = wx * h, wy * h, wz * h, 0.0, 0.0, 0.0
    _inject(q, b, dx)
    # Phi = [[A, -h I], [0, I]], A = I - [omega]x h:
    # Ptt' = A Ptt A^T - h (A Ptb + Pbt A^T) + h^2 Pbb; Ptb' = A Ptb - h Pbb
    a[0, 0], a[0, 1], a[0, 2] = 1.0, wz * h, -wy * h
    a[1, 0], a[1, 1], a[1, 2] = -wz * h, 1.0, wx * h
    a[2, 0], a[2, 1], a[2, 2] = wy * h, -wx * h, 1.0
    for r in range(3):
        for col in range(3):
            acc = 0.0
            acc2 = 0.0
            for j in range(3):
                acc += a[r, j] * pm[j, col]  # A Ptt
                acc2 += a[r, j] * pm[j, col + 3]  # A Ptb
            t1[r, col] = acc
            t2[r, col] = acc2 - h * pm[r + 3, col + 3]  # new Ptb
    for r in range(3):
        for col in range(3):
            acc = 0.0
            for j in range(3):
                acc += t1[r, j] * a[col, j]  # A Ptt A^T
            # - h (A Ptb)_rc - h (Pbt A^T)_rc + h^2 Pbb_rc, with A Ptb = t2 + h Pbb
            apb_rc = t2[r, col] + h * pm[r + 3, col + 3]
            apb_cr = t2[col, r] + h * pm[col + 3, r + 3]
            si[r, col] = acc - h * (apb_rc + apb_cr) + h * h * pm[r + 3, col + 3]
    for r in range(3):
        for col in range(3):
            pm[r, col] = si[r, col]
            pm[r, col + 3] = t2[r, col]
            pm[col + 3, r] = t2[r, col]
    n_g2, k_b2 = c.gyro_noise_rad_s_rthz ** 2, c.gyro_bias_rw_rad_s_rts ** 2  # Q = diag(N_g^2 h I, K_b^2 h I)
    for i in range(3):
        pm[i, i] += n_g2 * h
        pm[i + 3, i + 3] += k_b2 * h


@njit(cache=True, inline="always")
def _joseph(pm: np.ndarray, kh: np.ndarray, kk: np.ndarray, a6: np.ndarray,
            t6: np.ndarray) -> None:  # pragma: no cover - compiled
    """pm <- (I - kh) pm (I - kh)^T + kk, symmetric (keeps P positive under tight sigmas)."""
    for r in range(6):
        for c in range(6):
            a6[r, c] = (1.0 if r == c else 0.0) - kh[r, c]
    for r in range(6):
        for c in range(6):
            acc = 0.0
            for j in range(6):
                acc += a6[r, j] * pm[j, c]
            t6[r, c] = acc
    for r in range(6):
        for c in range(r, 6):
            acc = 0.0
            for j in range(6):
                acc += t6[r, j] * a6[c, j]
            v = acc + 0.5 * (kk[r, c] + kk[c, r])
            pm[r, c] = v
            pm[c, r] = v


@njit(cache=True, inline="always")
def _rot(q: np.ndarray, rr: np.ndarray) -> None:  # pragma: no cover - compiled
    """R_nb of q into rr."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    rr[0, 0] = 1 - 2 * (y * y + z * z)
    rr[0, 1] = 2 * (x * y - w * z)
    rr[0, 2] = 2 * (x * z + w * y)
    rr[1, 0] = 2 * (x * y + w * z)
    rr[1, 1] = 1 - 2 * (x * x + z * z)
    rr[1, 2] = 2 * (y * z - w * x)
    rr[2, 0] = 2 * (x * z - w * y)
    rr[2, 1] = 2 * (y * z + w * x)
    rr[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True, inline="always")
def _inv3(m: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Inverse of a 3 x 3 matrix into out (cofactors)."""
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    inv = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = co0 * inv, (c * h - b * i) * inv, (b * f - c * e) * inv
    out[1, 0], out[1, 1], out[1, 2] = co1 * inv, (a * i - c * g) * inv, (c * d - a * f) * inv
    out[2, 0], out[2, 1], out[2, 2] = co2 * inv, (b * g - a * h) * inv, (a * e - b * d) * inv


@njit(cache=True, inline="always")
def _inject(q: np.ndarray, b: np.ndarray, dx: np.ndarray) -> None:  # pragma: no cover - compiled
    """q <- q (x) Exp(dtheta), b <- b + db, in place."""
    tx, ty, tz = dx[0], dx[1], dx[2]
    ang = math.sqrt(tx * tx + ty * ty + tz * tz)
    if ang > 1e-12:
        s = math.sin(0.5 * ang) / ang
        d0, d1, d2, d3 = math.cos(0.5 * ang), tx * s, ty * s, tz * s
    else:
        d0, d1, d2, d3 = 1.0, 0.5 * tx, 0.5 * ty, 0.5 * tz
    w, x, y, z = q[0], q[1], q[2], q[3]
    o0 = w * d0 - x * d1 - y * d2 - z * d3
    o1 = w * d1 + x * d0 + y * d3 - z * d2
    o2 = w * d2 - x * d3 + y * d0 + z * d1
    o3 = w * d3 + x * d2 - y * d1 + z * d0
    nq = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2 + o3 * o3)
    q[0], q[1], q[2], q[3] = o0 / nq, o1 / nq, o2 / nq, o3 / nq
    b[0] += dx[3]
    b[1] += dx[4]
    b[2] += dx[5]
