"""The smoother's result: per-sample attitude, sigma and bias, and how parts are joined.

Per-sample sigma: the marginal covariance of each keyframe's rotation (body
frame, GTSAM's right perturbation) mapped to roll, pitch and yaw through the
ZYX Euler Jacobian, interpolated linearly between keyframes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ahrsref.geometry import quat_from_rotvec, quat_multiply, quat_to_euler_zyx


@dataclass
class SmootherResult:
    """What the smoother estimated.

    Attributes:
        t_s: (N,) IMU sample times [s].
        q_nb_wxyz: (N, 4) smoothed attitude body -> NED.
        sigma_rpy_rad: (N, 3) 1-sigma of roll, pitch, yaw [rad].
        gyro_bias_rad_s: (N, 3) estimated gyro bias (piecewise constant per keyframe);
            with no Earth-rate model it holds the true bias plus the Earth rate in the body.
        gyro_bias_sigma_rad_s: (N, 3) 1-sigma of that bias (marginals, interpolated).
        keyframe_t_s: (K,) keyframe times [s].
        iterations: optimiser iterations; initial_error, final_error: graph errors.
        speed_source: where the centripetal correction's speed came from, or "none".
        hard_iron_ut, field_n_ut: (3,) residual hard iron (on top of any
            calibration) and nav-frame field [uT], graph states with
            ``mag_states`` (and/or refitted by ``hard_iron_rounds``); NaN when
            not estimated. hard_iron_sigma_ut: (3,) 1-sigma of that hard iron
            (marginals; NaN without ``mag_states``).
        gyro_matrix: (3, 3) gyro correction (I + E) fitted by ``gyro_scale_rounds``.
        lever_arm_m: (3,) lever arm fitted by ``lever_arm_rounds`` (zero when not fitted).
        For a run solved in parts, these four come from the longest part.
        model: the model that produced it (attitude or nav).
        gyro_noise_rad_s_rthz: the gyro density the graph used; and the white
            noise measured over the starting rest (NaN without one).
        bias0_source: where the first part's initial bias came from (calibration,
            rest, previous window, zero); mag_states: whether the hard iron and the
            field were graph states (the longest part's decision).
        sigma_marginal_rpy_rad: (N, 3) the graph's marginal sigma alone (scaled by the
            a-posteriori variance factor), before the run's evidence widened it
            (`ahrsref.smoother.uncertainty`); None when it was not widened.
        heading_reference: ``magnetic`` (the field's north, declination applied) or
            ``relative`` (no magnetometer: the gyro's heading from a free start,
            `ahrsref.smoother.heading`; sigma_yaw is the uncertainty relative to it).
    """

    t_s: np.ndarray
    q_nb_wxyz: np.ndarray
    sigma_rpy_rad: np.ndarray
    gyro_bias_rad_s: np.ndarray
    gyro_bias_sigma_rad_s: np.ndarray
    keyframe_t_s: np.ndarray
    iterations: int
    initial_error: float
    final_error: float
    speed_source: str
    hard_iron_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    field_n_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    hard_iron_sigma_ut: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    gyro_matrix: np.ndarray = field(default_factory=lambda: np.eye(3))
    lever_arm_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    model: str = "attitude"
    gyro_noise_rad_s_rthz: float = float("nan")
    gyro_noise_measured_rad_s_rthz: float = float("nan")
    bias0_source: str = "zero"
    mag_states: bool = False
    sigma_marginal_rpy_rad: np.ndarray | None = None
    heading_reference: str = "magnetic"

    def table(self) -> Any:
        """The ``attitude/smoothed`` table (with bias columns ``bias_gx..`` [rad/s])."""
        import pandas as pd

        q, s, b = self.q_nb_wxyz, self.sigma_rpy_rad, self.gyro_bias_rad_s
        return pd.DataFrame({
            "t": self.t_s, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
            "sigma_roll": s[:, 0], "sigma_pitch": s[:, 1], "sigma_yaw": s[:, 2],
            "bias_gx": b[:, 0], "bias_gy": b[:, 1], "bias_gz": b[:, 2],
        })


def euler_jacobian(q: np.ndarray) -> np.ndarray:
    """d(roll, pitch, yaw)/d(body-frame perturbation) (K, 3, 3), numerically."""
    eps = 1e-6
    base = quat_to_euler_zyx(q)[:, ::-1]
    jac = np.empty((q.shape[0], 3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        e = quat_to_euler_zyx(quat_multiply(q, quat_from_rotvec(d)))[:, ::-1]
        diff = e - base
        diff = (diff + np.pi) % (2 * np.pi) - np.pi
        jac[:, :, i] = diff / eps
    return jac


def rpy_sigma(q_kf: np.ndarray, cov_kf: np.ndarray) -> np.ndarray:
    """(K, 3) 1-sigma of roll, pitch, yaw [rad] from body-frame rotation covariances (K, 3, 3)."""
    jac = euler_jacobian(q_kf)
    cov_rpy = np.einsum("kij,kjl,kml->kim", jac, cov_kf, jac)
    out: np.ndarray = np.sqrt(np.maximum(np.diagonal(cov_rpy, axis1=1, axis2=2), 0.0))
    return out


def interp_columns(t: np.ndarray, t_kf: np.ndarray, values_kf: np.ndarray) -> np.ndarray:
    """(N, D): each column of ``values_kf`` (K, D) interpolated linearly to ``t``."""
    return np.column_stack([np.interp(t, t_kf, values_kf[:, i]) for i in range(values_kf.shape[1])])


def nan_result(t: np.ndarray) -> SmootherResult:
    nan3 = np.full((t.size, 3), np.nan)
    return SmootherResult(t_s=t, q_nb_wxyz=np.full((t.size, 4), np.nan), sigma_rpy_rad=nan3,
                          gyro_bias_rad_s=nan3, gyro_bias_sigma_rad_s=nan3, keyframe_t_s=np.zeros(0),
                          iterations=0, initial_error=0.0, final_error=0.0, speed_source="none")


#: Per-sample fields of `SmootherResult` (rows of the run), the rest are the run's.
PER_SAMPLE = ("t_s", "q_nb_wxyz", "sigma_rpy_rad", "gyro_bias_rad_s", "gyro_bias_sigma_rad_s",
              "sigma_marginal_rpy_rad")


def trim(res: SmootherResult, a: int, b: int) -> SmootherResult:
    """Rows a..b-1 of ``res`` (copies: the window's arrays can go), keyframes inside them."""
    rows: dict[str, Any] = {name: None if getattr(res, name) is None else getattr(res, name)[a:b].copy()
                            for name in PER_SAMPLE}
    kf = res.keyframe_t_s
    inside = kf[(kf >= res.t_s[a]) & (kf <= res.t_s[b - 1])] if b > a else kf[:0]
    return replace(res, keyframe_t_s=inside.copy(), **rows)


def join_info(pieces: list[SmootherResult], rows: list[int]) -> dict[str, Any]:
    """The run-level fields of pieces (``rows`` samples each) joined in order: sums of the
    iterations and errors, the first speed source found, the longest piece's fitted
    quantities, the first piece's starting bias and noise, relative if any piece is."""
    longest = pieces[int(np.argmax(rows))]
    return {
        "iterations": sum(r.iterations for r in pieces),
        "initial_error": sum(r.initial_error for r in pieces),
        "final_error": sum(r.final_error for r in pieces),
        "speed_source": next((r.speed_source for r in pieces if r.speed_source != "none"), "none"),
        "hard_iron_ut": longest.hard_iron_ut, "field_n_ut": longest.field_n_ut,
        "hard_iron_sigma_ut": longest.hard_iron_sigma_ut, "gyro_matrix": longest.gyro_matrix,
        "lever_arm_m": longest.lever_arm_m, "model": longest.model,
        "gyro_noise_rad_s_rthz": longest.gyro_noise_rad_s_rthz,
        "gyro_noise_measured_rad_s_rthz": pieces[0].gyro_noise_measured_rad_s_rthz,
        "bias0_source": pieces[0].bias0_source, "mag_states": longest.mag_states,
        "heading_reference": "relative" if any(r.heading_reference == "relative" for r in pieces) else "magnetic",
    }


def concat(pieces: list[SmootherResult], t: np.ndarray) -> SmootherResult:
    """Join pieces already trimmed to the rows they keep (`trim`), in order."""
    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(r, name) for r in pieces])

    out = SmootherResult(
        t_s=t, q_nb_wxyz=cat("q_nb_wxyz"), sigma_rpy_rad=cat("sigma_rpy_rad"),
        gyro_bias_rad_s=cat("gyro_bias_rad_s"), gyro_bias_sigma_rad_s=cat("gyro_bias_sigma_rad_s"),
        keyframe_t_s=cat("keyframe_t_s"), **join_info(pieces, [r.t_s.size for r in pieces]))
    if any(r.sigma_marginal_rpy_rad is not None for r in pieces):
        out.sigma_marginal_rpy_rad = np.concatenate([
            r.sigma_marginal_rpy_rad if r.sigma_marginal_rpy_rad is not None else r.sigma_rpy_rad for r in pieces])
    if out.q_nb_wxyz.shape[0] != t.size:  # pragma: no cover - a bug, not a user error
        raise AssertionError("stitched result does not cover the run")
    return out


@dataclass(frozen=True)
class SmootherSummary:
    """What a smoothed run reports when its per-sample table went to disk piece by piece.

    Attributes:
        samples: rows smoothed; duration_s: their span [s]; keyframes: keyframe count.
        median_sigma_rpy_rad: (3,) median roll, pitch, yaw sigma over the finite rows [rad].
        mean_gyro_bias_rad_s: (3,) mean gyro bias over the finite rows [rad/s].
        The rest: the run-level fields of `SmootherResult`, joined over the pieces (`join_info`).
    """

    samples: int
    duration_s: float
    keyframes: int
    median_sigma_rpy_rad: np.ndarray
    mean_gyro_bias_rad_s: np.ndarray
    iterations: int
    initial_error: float
    final_error: float
    speed_source: str
    hard_iron_ut: np.ndarray
    field_n_ut: np.ndarray
    hard_iron_sigma_ut: np.ndarray
    gyro_matrix: np.ndarray
    lever_arm_m: np.ndarray
    model: str
    gyro_noise_rad_s_rthz: float
    gyro_noise_measured_rad_s_rthz: float
    bias0_source: str
    mag_states: bool
    heading_reference: str

    @classmethod
    def of(cls, res: SmootherResult) -> SmootherSummary:
        """The summary of a whole result."""
        return cls.of_pieces([res], [int(res.t_s.size)], res.sigma_rpy_rad, np.nansum(res.gyro_bias_rad_s, axis=0),
                             np.sum(np.isfinite(res.gyro_bias_rad_s), axis=0))

    @classmethod
    def of_pieces(cls, pieces: list[SmootherResult], rows: list[int], sigma_rpy_rad: np.ndarray,
                  bias_sum: np.ndarray, bias_count: np.ndarray) -> SmootherSummary:
        """From pieces of ``rows`` rows each (their run-level fields and keyframes; their t_s
        may be just the first and last stamp), every row's sigma (N, 3), and the finite bias
        rows' sum and count per axis."""
        with warnings.catch_warnings():  # an all-NaN column (nothing smoothed) gives NaN, as intended
            warnings.simplefilter("ignore", RuntimeWarning)
            median = np.nanmedian(sigma_rpy_rad, axis=0)
            mean = np.where(bias_count > 0, bias_sum / np.maximum(bias_count, 1), np.nan)
        return cls(samples=int(sigma_rpy_rad.shape[0]), duration_s=float(pieces[-1].t_s[-1] - pieces[0].t_s[0]),
                   keyframes=sum(int(r.keyframe_t_s.size) for r in pieces), median_sigma_rpy_rad=median,
                   mean_gyro_bias_rad_s=mean, **join_info(pieces, rows))
