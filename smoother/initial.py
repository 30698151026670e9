"""Initial values of the attitude graph: the gyro pulled gently toward TRIAD.

At each keyframe, TRIAD of the window-averaged gravity and field gives an
absolute attitude; a keyframe-rate complementary filter (`complementary`)
follows the gyro and pulls toward it by ``init_gain`` of the difference (a
tenth of that beyond ``init_gate_deg``). TRIAD alone starts the robust heading
factors on disturbed fields (BROAD trial 32 then settled 90 deg off); the gyro
alone drifts over a long log and LM then needs ~80 iterations.

Without a field (``relative``) TRIAD takes the gyro's own north as its field
(`ahrsref.smoother.heading.gyro_level_attitudes`): the pull then corrects the
tilt only, the heading is the gyro's from heading 0 (or the handed-over one).
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np

from ahrsref.geometry import matrix_to_quat, quat_conjugate, quat_multiply, quat_to_matrix, triad
from ahrsref.smoother.heading import HeadingStart, gyro_level_attitudes
from ahrsref.smoother.integration import dead_reckoning
from ahrsref.smoother.keys import B, X
from ahrsref.smoother.params import SmootherParams
from ahrsref.smoother.windows import WindowAverages


def initial_rotations(omega: np.ndarray, dt: np.ndarray, kf: np.ndarray, bias0: np.ndarray, win: WindowAverages,
                      declination_rad: float, params: SmootherParams, relative: bool = False,
                      start: HeadingStart | None = None) -> np.ndarray:
    """(K, 3, 3) R_nb at the keyframes (see the module docs; ``start``: a handed-over relative heading)."""
    _, q_dr_kf = dead_reckoning(omega, dt, kf, bias0)
    steps = quat_multiply(quat_conjugate(q_dr_kf[:-1]), q_dr_kf[1:])
    if relative:
        q_triad = gyro_level_attitudes(-win.f_b, q_dr_kf, start)
    else:
        q_triad = matrix_to_quat(triad(-win.f_b, win.mag_b, declination_rad))
    out: np.ndarray = quat_to_matrix(complementary(q_triad, steps, params.init_gain,
                                                   math.radians(params.init_gate_deg)))
    return out


def attitude_values(r_init: np.ndarray, bias0: np.ndarray, n_nodes: int) -> Any:
    """``gtsam.Values`` with X(k) = r_init[k] and every bias state at ``bias0``."""
    values = gtsam.Values()
    for k in range(r_init.shape[0]):
        values.insert(X(k), gtsam.Rot3(r_init[k]))
    for i in range(n_nodes):
        values.insert(B(i), bias0)
    return values


def complementary(q_meas: np.ndarray, steps: np.ndarray, gain: float, gate_rad: float) -> np.ndarray:
    """A keyframe-rate complementary filter: the initial values of the graph.

    ``q_k+1 = q_k * steps[k]``, then pulled toward ``q_meas[k+1]`` by ``gain`` of
    the difference (by a tenth of that where the difference exceeds
    ``gate_rad``, so a magnet near the sensor cannot drag it far).
    """
    out = np.empty_like(q_meas)
    w, x, y, z = (float(v) for v in q_meas[0])
    out[0] = (w, x, y, z)
    meas = q_meas.tolist()
    for i, (bw, bx, by, bz) in enumerate(steps.tolist(), start=1):
        w, x, y, z = (w * bw - x * bx - y * by - z * bz, w * bx + x * bw + y * bz - z * by,
                      w * by - x * bz + y * bw + z * bx, w * bz + x * by - y * bx + z * bw)
        mw, mx, my, mz = meas[i]
        # e = q^-1 * q_meas
        ew = w * mw + x * mx + y * my + z * mz
        ex = w * mx - x * mw - y * mz + z * my
        ey = w * my + x * mz - y * mw - z * mx
        ez = w * mz - x * my + y * mx - z * mw
        if ew < 0.0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        s = math.sqrt(ex * ex + ey * ey + ez * ez)
        angle = 2.0 * math.atan2(s, ew)
        if s > 1e-12:
            g = gain if angle < gate_rad else 0.1 * gain
            half = 0.5 * g * angle
            k = math.sin(half) / s
            cw, cx, cy, cz = math.cos(half), ex * k, ey * k, ez * k
            w, x, y, z = (w * cw - x * cx - y * cy - z * cz, w * cx + x * cw + y * cz - z * cy,
                          w * cy - x * cz + y * cw + z * cx, w * cz + x * cy - y * cx + z * cw)
        inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
        out[i] = (w, x, y, z)
    return out
