"""DVL and position-fix factors of the navigation model (`ahrsref.smoother.nav`).

DVL (``aiding/dvl``: t, vx, vy, vz [m/s] in the DVL's frame, optional ``valid``;
``meta.dvl``: ``rotation_wxyz`` R_bd, DVL -> body, and ``lever_arm_m`` r in the
body frame [m]). A bottom-track velocity is the seafloor-relative velocity of
the DVL head, in its frame:

    z = R_bd^T (R_nb^T v_n + omega_b x r)              [m/s]

`dvl_error` is that residual ``e = R_bd^T (R_nb^T v_n + omega_b x r) - z`` with
its Jacobians in GTSAM's conventions (``Pose3`` perturbed on the right,
rotation first: R Exp(d_theta), p + R d_p; the velocity additively):

    de/d_theta = R_bd^T [R_nb^T v_n]_x,   de/d_p = 0,   de/dv_n = R_bd^T R_nb^T

omega_b is the bias-corrected gyro rate at the keyframe (known, not a
variable). `dvl_factor` wraps it in a ``CustomFactor`` on (X(k), V(k)) with a
Huber kernel, sigma ``nav_dvl_sigma_m_s`` per axis; `dvl_samples` places one
every 1 / ``nav_dvl_rate_hz`` s at keyframes bracketed by two valid samples at
most 1.5 ping intervals apart (linear interpolation to the keyframe time).
Because the residual involves R_nb, the DVL makes heading observable: the
velocity it measures in the body frame must agree with the nav-frame velocity
the accelerometer integrates and the position fixes pin.

Position (``aiding/position``: t, north_m, east_m [, down_m], sigma_m, or
lat_deg, lon_deg with sigma_m): ``PoseTranslationPrior3D`` on X(k) at the
keyframe nearest the fix, sigma (s, s, s) with ``down_m``, else (s, s, 1e4)
(north and east only: depth has its own factor), under a Cauchy kernel of
``nav_position_cauchy_k`` so that an outlier fix is outvoted. Geodetic fixes
become north/east about the first fix (a local tangent plane on WGS-84,
metres of latitude and longitude at that latitude; fine over tens of km).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from ahrsref.datasets.run import Run
from ahrsref.errors import InputError
from ahrsref.geometry import quat_to_matrix
from ahrsref.smoother.keys import V, X
from ahrsref.smoother.params import SmootherParams

__all__ = ["DvlSamples", "PositionFixes", "dvl_error", "dvl_factor", "dvl_samples", "position_fixes"]

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3
#: sigma [m] of the down axis of a horizontal-only fix (free: depth has its own factor).
_FREE_M = 1e4


def dvl_error(r_nb: np.ndarray, v_n: np.ndarray, r_bd: np.ndarray, lever_b: np.ndarray, omega_b: np.ndarray,
              z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residual (3,) [m/s], its Jacobians wrt the Pose3 (3, 6) and the velocity (3, 3)."""
    return dvl_residual(r_nb, v_n, np.ascontiguousarray(r_bd.T), _cross(omega_b, lever_b), z)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def dvl_residual(r_nb: np.ndarray, v_n: np.ndarray, r_db: np.ndarray, arm_b: np.ndarray,
                 z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`dvl_error` with the factor's constants done once: ``r_db`` = R_bd^T, ``arm_b`` = omega x r.
    Plain 3-vector arithmetic: it runs per factor per iteration (np.cross cost 40 us a call)."""
    v_b = r_nb.T @ v_n
    e = r_db @ (v_b + arm_b) - z
    x, y, w = v_b
    skew_v = np.array([[0.0, -w, y], [w, 0.0, -x], [-y, x, 0.0]])
    h_pose = np.zeros((3, 6))
    h_pose[:, :3] = r_db @ skew_v
    return e, h_pose, r_db @ r_nb.T


def dvl_factor(key_x: int, key_v: int, z: np.ndarray, r_bd: np.ndarray, lever_b: np.ndarray,
               omega_b: np.ndarray, model: Any) -> Any:
    """``CustomFactor`` on (Pose3 X(k), velocity V(k)) for one DVL velocity ``z`` [m/s]."""
    z, r_bd, lever_b, omega_b = (np.array(a, dtype=np.float64) for a in (z, r_bd, lever_b, omega_b))
    r_db, arm_b = np.ascontiguousarray(r_bd.T), _cross(omega_b, lever_b)

    def error(this: Any, values: Any, jacobians: Any) -> np.ndarray:
        keys = this.keys()
        e, h_pose, h_v = dvl_residual(values.atPose3(keys[0]).rotation().matrix(), values.atVector(keys[1]),
                                      r_db, arm_b, z)
        if jacobians is not None:  # assigned item by item, exact shapes (GTSAM_NOTES pitfall 4)
            jacobians[0] = h_pose
            jacobians[1] = h_v
        return e

    return gtsam.CustomFactor(model, [key_x, key_v], error)


@dataclass(frozen=True)
class DvlSamples:
    """DVL velocities interpolated to keyframes: ``k`` (M,) keyframe indices, ``z`` (M, 3) [m/s]
    in the DVL frame, R_bd (3, 3) DVL -> body and the lever arm (3,) [m, body]."""

    k: np.ndarray
    z: np.ndarray
    r_bd: np.ndarray
    lever_b: np.ndarray

    def body_velocity(self, omega_b: np.ndarray) -> np.ndarray:
        """(M, 3) body-frame velocity of the vehicle's origin [m/s] for rates ``omega_b`` (M, 3)."""
        return np.asarray(self.z @ self.r_bd.T - np.cross(omega_b, self.lever_b), dtype=np.float64)


def _dvl_mount(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(R_bd, lever arm) from meta.dvl (identity and zero where absent)."""
    meta = run.meta.get("dvl") or {}
    if not isinstance(meta, dict):
        raise InputError(f"{run.name}: meta.dvl {meta!r} is not an object (expected rotation_wxyz, lever_arm_m)")
    q = np.asarray(meta.get("rotation_wxyz", [1.0, 0.0, 0.0, 0.0]), dtype=np.float64)
    lever = np.asarray(meta.get("lever_arm_m", [0.0, 0.0, 0.0]), dtype=np.float64)
    if q.shape != (4,) or lever.shape != (3,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-6:
        raise InputError(f"{run.name}: meta.dvl: rotation_wxyz needs 4 numbers (a quaternion), lever_arm_m 3")
    return np.asarray(quat_to_matrix(q / np.linalg.norm(q)), dtype=np.float64), lever


def dvl_samples(run: Run, t_kf: np.ndarray, params: SmootherParams) -> DvlSamples | None:
    """Valid DVL velocities at keyframes, every 1 / ``nav_dvl_rate_hz`` s (None without aiding/dvl)."""
    if "dvl" not in run.aiding or len(run.aiding["dvl"]) < 2:
        return None
    df = run.aiding["dvl"]
    if "valid" in df.columns:
        df = df[df["valid"].to_numpy(dtype=bool)]
    t = df["t"].to_numpy(dtype=np.float64)
    if t.size < 2:
        return None
    vel = df[["vx", "vy", "vz"]].to_numpy(dtype=np.float64)
    ping = float(np.median(np.diff(run.aiding["dvl"]["t"].to_numpy(dtype=np.float64))))
    every = max(1, round(params.keyframe_rate_hz / params.nav_dvl_rate_hz))
    k = np.arange(0, t_kf.size, every)
    i = np.clip(np.searchsorted(t, t_kf[k]), 1, t.size - 1)
    ok = (t[i - 1] <= t_kf[k]) & (t[i] >= t_kf[k]) & (t[i] - t[i - 1] <= 1.5 * ping + 1e-9)
    k, i = k[ok], i[ok]
    w = ((t_kf[k] - t[i - 1]) / np.maximum(t[i] - t[i - 1], 1e-12))[:, None]
    r_bd, lever = _dvl_mount(run)
    return DvlSamples(k=k, z=(1.0 - w) * vel[i - 1] + w * vel[i], r_bd=r_bd, lever_b=lever)


def add_dvl_factors(graph: Any, dvl: DvlSamples, omega_b: np.ndarray, params: SmootherParams) -> None:
    """One `dvl_factor` per sample; ``omega_b`` (M, 3) the bias-corrected rates at its keyframes."""
    kernel = gtsam.noiseModel.mEstimator.Huber.Create(params.nav_dvl_huber_k)
    model = gtsam.noiseModel.Robust.Create(kernel, gtsam.noiseModel.Isotropic.Sigma(3, params.nav_dvl_sigma_m_s))
    for j, k in enumerate(dvl.k.tolist()):
        graph.add(dvl_factor(X(k), V(k), dvl.z[j], dvl.r_bd, dvl.lever_b, omega_b[j], model))


@dataclass(frozen=True)
class PositionFixes:
    """Fixes at keyframes: ``k`` (M,), ``p_n`` (M, 3) [m] NED (down 0 where not given),
    ``sigma`` (M, 3) [m] (down `_FREE_M` where not given)."""

    k: np.ndarray
    p_n: np.ndarray
    sigma: np.ndarray


def local_north_east(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(M, 2) north, east [m] of geodetic fixes about the first (WGS-84 radii at its latitude)."""
    lat0 = math.radians(float(lat_deg[0]))
    s2 = 1.0 - _WGS84_E2 * math.sin(lat0) ** 2
    r_m = _WGS84_A * (1.0 - _WGS84_E2) / s2**1.5
    r_n = _WGS84_A / math.sqrt(s2)
    d_lon = (np.asarray(lon_deg, dtype=np.float64) - float(lon_deg[0]) + 180.0) % 360.0 - 180.0
    return np.stack([np.radians(np.asarray(lat_deg, dtype=np.float64) - float(lat_deg[0])) * r_m,
                     np.radians(d_lon) * r_n * math.cos(lat0)], axis=1)


def position_fixes(run: Run, t_kf: np.ndarray) -> PositionFixes | None:
    """aiding/position fixes inside the keyframe span, at their nearest keyframes (None without any)."""
    if "position" not in run.aiding or len(run.aiding["position"]) == 0:
        return None
    df = run.aiding["position"]
    if "north_m" in df.columns:
        ne = df[["north_m", "east_m"]].to_numpy(dtype=np.float64)
    else:
        ne = local_north_east(df["lat_deg"].to_numpy(), df["lon_deg"].to_numpy())
    t = df["t"].to_numpy(dtype=np.float64)
    dt_kf = float(np.median(np.diff(t_kf))) if t_kf.size > 1 else 1.0
    inside = (t >= t_kf[0] - 0.5 * dt_kf) & (t <= t_kf[-1] + 0.5 * dt_kf)
    if not inside.any():
        return None
    sig = df["sigma_m"].to_numpy(dtype=np.float64)[inside]
    down = df["down_m"].to_numpy(dtype=np.float64)[inside] if "down_m" in df.columns else None
    p_n = np.column_stack([ne[inside], np.zeros(sig.size) if down is None else down])
    sigma = np.column_stack([sig, sig, np.full(sig.size, _FREE_M) if down is None else sig])
    k = np.clip(np.searchsorted(t_kf, t[inside] - 0.5 * dt_kf), 0, t_kf.size - 1)
    return PositionFixes(k=k, p_n=p_n, sigma=np.maximum(sigma, 1e-3))


def add_position_factors(graph: Any, fixes: PositionFixes, params: SmootherParams) -> None:
    """``PoseTranslationPrior3D`` per fix, Cauchy kernel (an outlier fix is outvoted)."""
    kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(params.nav_position_cauchy_k)
    for j, k in enumerate(fixes.k.tolist()):
        model = gtsam.noiseModel.Robust.Create(kernel, gtsam.noiseModel.Diagonal.Sigmas(fixes.sigma[j]))
        graph.add(gtsam.PoseTranslationPrior3D(X(k), fixes.p_n[j], model))
