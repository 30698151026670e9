"""Magnetometer hard- and soft-iron calibration: ellipsoid fits with a coverage check.

Model (DESIGN.md): ``calibrated = S @ (raw - h)`` with S symmetric positive
definite, and the calibrated field has constant norm F. The fits:

* ``sphere``: S = I (hard iron only), F free: linear least squares on
  ``|m|^2 = 2 h.m + (F^2 - |h|^2)``.
* ``diag``: S diagonal; ``full``: S symmetric. An algebraic fit of the quadric
  ``m^T A m + b.m + c = 0`` (A diagonal or symmetric) as the right singular
  vector of the design matrix with the smallest singular value (total least
  squares under ``|v| = 1``), which gives the centre ``h = -A^-1 b / 2`` and
  ``S ~ sqrtm(A)``; then Gauss-Newton on the geometric residual
  ``|S (m - h)| - 1``, since the algebraic fit is biased by noise and weights
  far samples more. Li and Griffiths (2004) constrain the algebraic fit to be
  an ellipsoid (4J - I^2 > 0); here a fit that is not one (A not definite) is
  rejected instead, and that only happens on data the coverage check already
  calls poor, where the fallback below is used.
* S is scaled to det(S) = 1 (it reshapes the field without changing the
  volume), so F is the mean calibrated norm in the sensor's own units.

Quality: ``residual_pct = 100 std(|c|) / mean(|c|)`` of the calibrated norms.

Coverage: how much of the sphere of field directions the data spans,
``spread = 3 lambda_min(cov(m)) / F^2`` (1 for samples spread evenly over the
whole sphere; the variance along the thinnest direction of the data, which
needs no fitted centre) and the fraction of 100 equal-area direction cells
(Fibonacci sphere) that hold a sample. Coverage is ``good`` when spread >=
``GOOD_SPREAD`` (0.15: the data reach about +-35 deg from the plane of their
widest spread at a 60 deg dip). Vehicle-like data (yaw 0-360, tilt +-10 deg)
has a spread near 0.01: a full fit can then reach 1 % residual with the hard
iron along the thin direction wrong by tens of uT.

Poor coverage: the fallback ``plane`` fits a sphere whose centre is free in
the plane of the data's two wide directions and fixed (at the prior, default
0) along the thin one; S = I. Its hard-iron sigma along that axis is the prior
sigma, so nothing downstream takes it as measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref.errors import InputError

#: Coverage ``spread`` at and above which the full sphere of fits is trusted.
GOOD_SPREAD = 0.15
#: Below this spread the samples barely turn at all: no fit is possible.
MIN_SPREAD = 1e-3
#: Fewest samples a fit takes.
MIN_SAMPLES = 50
#: ``auto`` takes the next more general fit only if it lowers the residual below
#: this fraction of the simpler one's (a soft iron within +-8 % lowers it
#: several times; noise alone by a few percent).
AUTO_GAIN = 0.7
#: Sigma [uT] reported for the hard iron along the direction the data cannot see.
UNOBSERVED_SIGMA_UT = 50.0
FITS = ("sphere", "diag", "full")


@dataclass
class MagCalibration:
    """A magnetometer fit.

    Attributes:
        hard_iron_ut: (3,) h [uT]; soft_iron: (3, 3) S, symmetric, det 1.
        field_norm_ut: mean norm of the calibrated field [uT].
        residual_pct: 100 std / mean of the calibrated norms; raw_residual_pct the same
            for the raw samples about their own mean norm.
        fit: sphere | diag | full | plane (the poor-coverage fallback).
        coverage: good | poor; spread: the coverage measure (1: the whole
            sphere); cells_pct: share of 100 direction cells with a sample.
        hard_iron_sigma_ut: (3,) 1-sigma of h from the fit's covariance (the
            prior's along an unobserved direction).
        unobserved_axis: the unit direction along which h was fixed (plane fit), else None.
        samples: how many samples were fitted.
        notes: what was decided and why, one line each.
    """

    hard_iron_ut: np.ndarray
    soft_iron: np.ndarray
    field_norm_ut: float
    residual_pct: float
    raw_residual_pct: float
    fit: str
    coverage: str
    spread: float
    cells_pct: float
    hard_iron_sigma_ut: np.ndarray
    unobserved_axis: np.ndarray | None = None
    samples: int = 0
    notes: list[str] = field(default_factory=list)

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """Calibrated field (N, 3) from raw samples (N, 3)."""
        return (np.asarray(raw, dtype=np.float64) - self.hard_iron_ut) @ self.soft_iron.T

    def to_json(self) -> dict[str, Any]:
        """The ``mag`` block of the calibration JSON (DESIGN.md keys first)."""
        out: dict[str, Any] = {
            "hard_iron_uT": self.hard_iron_ut.tolist(),
            "soft_iron": self.soft_iron.tolist(),
            "field_norm_uT": self.field_norm_ut,
            "residual_pct": self.residual_pct,
            "coverage": self.coverage,
            "fit": self.fit,
            "hard_iron_sigma_uT": self.hard_iron_sigma_ut.tolist(),
            "raw_residual_pct": self.raw_residual_pct,
            "coverage_spread": self.spread,
            "coverage_cells_pct": self.cells_pct,
            "samples": self.samples,
            "notes": list(self.notes),
        }
        if self.unobserved_axis is not None:
            out["hard_iron_unobserved_axis"] = self.unobserved_axis.tolist()
        return out


def _norm_residual_pct(c: np.ndarray) -> float:
    n = np.linalg.norm(c, axis=1)
    return float(100.0 * n.std() / n.mean())


def coverage(m: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(spread, cells_pct, thinnest direction) of raw samples (N, 3)."""
    centred = m - m.mean(axis=0)
    cov = centred.T @ centred / m.shape[0]
    w, v = np.linalg.eigh(cov)
    scale = float(np.mean(np.linalg.norm(centred, axis=1) ** 2))  # ~F^2 for a full sphere
    spread = float(3.0 * w[0] / scale) if scale > 0 else 0.0
    # direction cells about a sphere fit's centre
    h, _ = _sphere_fit(m)
    u = m - h
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    k = np.arange(100) + 0.5
    z = 1.0 - 2.0 * k / 100
    phi = math.pi * (1.0 + math.sqrt(5.0)) * k
    cells = np.column_stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z])
    hit = np.unique(np.argmax(u @ cells.T, axis=1))
    return spread, float(hit.size), v[:, 0]


def _sphere_fit(m: np.ndarray) -> tuple[np.ndarray, float]:
    a = np.column_stack([2.0 * m, np.ones(m.shape[0])])
    x, *_ = np.linalg.lstsq(a, np.sum(m * m, axis=1), rcond=None)
    h = x[:3]
    return h, float(math.sqrt(max(x[3] + h @ h, 1e-12)))


def _sym(p: np.ndarray) -> np.ndarray:
    return np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])


def _algebraic(m: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(h, M) with |M (m - h)| ~ 1 from the quadric fit; M symmetric (diag for ``diag``)."""
    x, y, z = m.T
    cols = [x * x, y * y, z * z]
    if kind == "full":
        cols += [2 * x * y, 2 * x * z, 2 * y * z]
    cols += [x, y, z, np.ones_like(x)]
    d = np.column_stack(cols)
    scale = np.linalg.norm(d, axis=0)
    _, _, vt = np.linalg.svd(d / scale, full_matrices=False)
    v = vt[-1] / scale
    if kind == "full":
        a = _sym(np.r_[v[:3], v[3:6]])
        b, c = v[6:9], v[9]
    else:
        a = np.diag(v[:3])
        b, c = v[3:6], v[6]
    w = np.linalg.eigvalsh(a)
    if w.max() < 0:
        a, b, c, w = -a, -b, -c, -w
    if w.min() <= 0:
        raise InputError("not an ellipsoid")
    h = -0.5 * np.linalg.solve(a, b)
    k = float(h @ a @ h - c)
    if k <= 0:
        raise InputError("not an ellipsoid")
    wa, va = np.linalg.eigh(a / k)
    return h, (va * np.sqrt(wa)) @ va.T


def _refine(m: np.ndarray, h: np.ndarray, mat: np.ndarray, kind: str,
            iterations: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton on r = |M (m - h)| - 1; returns (h, M, covariance of h [per unit noise])."""
    if kind == "full":
        basis = [np.zeros((3, 3)) for _ in range(6)]
        for i, (r, c) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            basis[i][r, c] = basis[i][c, r] = 1.0
    elif kind == "diag":
        basis = [np.diag(e) for e in np.eye(3)]
    else:  # sphere: M = I / F
        basis = [np.eye(3)]
    coef = np.array([np.sum(mat * e) / np.sum(e * e) for e in basis])
    cov_h = np.eye(3)
    for _ in range(iterations):
        mat = sum(c * e for c, e in zip(coef, basis, strict=True))
        d = m - h
        y = d @ mat.T
        ny = np.linalg.norm(y, axis=1)
        u = y / ny[:, None]
        r = ny - 1.0
        j_h = -(u @ mat)
        j_m = np.column_stack([np.einsum("ni,ij,nj->n", u, e, d) for e in basis])
        jac = np.hstack([j_h, j_m])
        jtj = jac.T @ jac
        step = np.linalg.solve(jtj, -jac.T @ r)
        h = h + step[:3]
        coef = coef + step[3:]
        cov_h = np.linalg.inv(jtj)[:3, :3]
        if np.abs(step).max() < 1e-10:
            break
    mat = sum(c * e for c, e in zip(coef, basis, strict=True))
    return h, mat, cov_h


def _finish(m: np.ndarray, h: np.ndarray, mat: np.ndarray, cov_h: np.ndarray, fit: str) -> MagCalibration:
    det = float(np.linalg.det(mat))
    soft = mat / det ** (1.0 / 3.0)
    c = (m - h) @ soft.T
    norms = np.linalg.norm(c, axis=1)
    f = float(norms.mean())
    # cov_h is per unit residual variance of |M(m-h)| - 1; the residuals scale it
    r_var = float(np.var(norms / f))
    sig = np.sqrt(np.maximum(np.diag(cov_h) * r_var, 0.0))
    return MagCalibration(hard_iron_ut=h, soft_iron=soft, field_norm_ut=f, residual_pct=_norm_residual_pct(c),
                          raw_residual_pct=_norm_residual_pct(m), fit=fit, coverage="good",
                          spread=0.0, cells_pct=0.0, hard_iron_sigma_ut=sig, samples=m.shape[0])


def fit_ellipsoid(m: np.ndarray, kind: str) -> MagCalibration:
    """One fit (sphere | diag | full) of raw samples (N, 3) [uT]."""
    if kind == "sphere":
        h, radius = _sphere_fit(m)
        h, mat, cov_h = _refine(m, h, np.eye(3) / radius, "sphere")
    else:
        try:
            h, mat = _algebraic(m, kind)
        except (InputError, np.linalg.LinAlgError):
            raise InputError(f"the {kind} fit is not an ellipsoid on these samples (too little rotation)") from None
        h, mat, cov_h = _refine(m, h, mat, kind)
    return _finish(m, h, mat, cov_h, kind)


def fit_plane(m: np.ndarray, axis: np.ndarray, prior_ut: float = 0.0) -> MagCalibration:
    """Sphere with the centre fixed at ``prior_ut`` along ``axis`` (unit), free across it."""
    axis = axis / np.linalg.norm(axis)
    basis = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]  # the plane's two directions
    # |m - h|^2 = F^2 with h = prior axis + B alpha:
    # |m|^2 - 2 prior (axis.m) = 2 alpha.(B^T m) + (F^2 - prior^2 - |alpha|^2)
    lhs = np.sum(m * m, axis=1) - 2.0 * prior_ut * (m @ axis)
    a = np.column_stack([2.0 * (m @ basis), np.ones(m.shape[0])])
    x, *_ = np.linalg.lstsq(a, lhs, rcond=None)
    h = prior_ut * axis + basis @ x[:2]
    c = m - h
    norms = np.linalg.norm(c, axis=1)
    # covariance of alpha from the linear fit, mapped to the body axes; the prior's along the axis
    cov_x = np.linalg.inv(a.T @ a) * float(np.var(lhs - a @ x))
    cov_h = basis @ cov_x[:2, :2] @ basis.T + UNOBSERVED_SIGMA_UT**2 * np.outer(axis, axis)
    return MagCalibration(hard_iron_ut=h, soft_iron=np.eye(3), field_norm_ut=float(norms.mean()),
                          residual_pct=_norm_residual_pct(c), raw_residual_pct=_norm_residual_pct(m), fit="plane",
                          coverage="poor", spread=0.0, cells_pct=0.0,
                          hard_iron_sigma_ut=np.sqrt(np.diag(cov_h)), unobserved_axis=axis, samples=m.shape[0])


def fit_plane_ellipse(m: np.ndarray, axis: np.ndarray, prior_ut: float = 0.0,
                      iterations: int = 30) -> MagCalibration:
    """As `fit_plane`, with a 2 x 2 soft iron across ``axis`` as well: the model
    ``|S2 (p - a)|^2 + (q - prior)^2 = F^2`` with p the field in the plane's
    coordinates and q along ``axis`` (Gauss-Newton from the circle)."""
    axis = axis / np.linalg.norm(axis)
    start = fit_plane(m, axis, prior_ut)
    basis = np.linalg.svd(np.eye(3) - np.outer(axis, axis))[0][:, :2]
    p = m @ basis
    q = m @ axis - prior_ut
    a = basis.T @ start.hard_iron_ut
    s2 = np.array([1.0, 1.0, 0.0])  # S2 = [[s0, s2], [s2, s1]]
    f = start.field_norm_ut
    cov = np.eye(6)
    for _ in range(iterations):
        s_mat = np.array([[s2[0], s2[2]], [s2[2], s2[1]]])
        d = p - a
        y = d @ s_mat.T
        n = np.sqrt(np.sum(y * y, axis=1) + q * q)
        r = n - f
        g = y / n[:, None]  # d n / d y
        j_a = -(g @ s_mat)
        j_s = np.column_stack([g[:, 0] * d[:, 0], g[:, 1] * d[:, 1], g[:, 0] * d[:, 1] + g[:, 1] * d[:, 0]])
        jac = np.hstack([j_a, j_s, -np.ones((m.shape[0], 1))])
        jtj = jac.T @ jac
        step = np.linalg.solve(jtj, -jac.T @ r)
        a, s2, f = a + step[:2], s2 + step[2:5], f + step[5]
        cov = np.linalg.inv(jtj) * float(np.var(r))
        if np.abs(step).max() < 1e-9:
            break
    h = prior_ut * axis + basis @ a
    soft = np.outer(axis, axis) + basis @ np.array([[s2[0], s2[2]], [s2[2], s2[1]]]) @ basis.T
    cov_h = basis @ cov[:2, :2] @ basis.T + UNOBSERVED_SIGMA_UT**2 * np.outer(axis, axis)
    c = (m - h) @ soft.T
    return MagCalibration(hard_iron_ut=h, soft_iron=soft, field_norm_ut=float(np.linalg.norm(c, axis=1).mean()),
                          residual_pct=_norm_residual_pct(c), raw_residual_pct=_norm_residual_pct(m),
                          fit="plane", coverage="poor", spread=0.0, cells_pct=0.0,
                          hard_iron_sigma_ut=np.sqrt(np.diag(cov_h)), unobserved_axis=axis, samples=m.shape[0])


def calibrate_mag(raw: np.ndarray, fit: str = "auto", source: str = "mag") -> MagCalibration:
    """Calibrate raw field samples (N, 3) [uT]; ``fit`` = auto | sphere | diag | full.

    Poor coverage always falls back to the ``plane`` fit (a note says so,
    including when another fit was asked for). Raises `InputError` for too
    few samples, non-finite samples or samples that barely turn.
    """
    if fit not in ("auto", *FITS):
        raise InputError(f"--fit {fit!r}: expected auto, sphere, diag or full")
    m = np.asarray(raw, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3:
        raise InputError(f"{source}: expected (N, 3) field samples")
    if not np.isfinite(m).all():
        raise InputError(f"{source}: {int((~np.isfinite(m)).any(axis=1).sum())} samples are not finite "
                         "(expected numbers in uT)")
    if m.shape[0] < MIN_SAMPLES:
        raise InputError(f"{source}: {m.shape[0]} samples, a calibration needs at least {MIN_SAMPLES}")
    spread, cells, thin = coverage(m)
    centred = m - m.mean(axis=0)
    widest = float(np.linalg.eigvalsh(centred.T @ centred / m.shape[0])[-1])
    scale = float(np.mean(np.sum(centred**2, axis=1)))
    if scale <= 0 or widest < (0.05 * np.linalg.norm(m.mean(axis=0))) ** 2:
        raise InputError(f"{source}: the field points the same way in every sample (spread "
                         f"{math.sqrt(max(widest, 0.0)):.2f} uT); rotate the sensor to calibrate")
    notes: list[str] = []
    if spread < GOOD_SPREAD:
        in_plane = float(3.0 * np.linalg.eigvalsh(centred.T @ centred / m.shape[0])[1] / scale)
        what = "hard iron"
        if in_plane >= GOOD_SPREAD:  # a full turn in the plane: its 2 x 2 soft iron too
            cal = fit_plane_ellipse(m, thin)
            what = "hard and soft iron"
        else:
            cal = fit_plane(m, thin)
        notes.append(f"coverage poor (spread {spread:.3f} < {GOOD_SPREAD}): {what} fitted across the data's "
                     f"plane only, hard iron fixed at 0 along {np.round(thin, 3).tolist()} "
                     f"(sigma {UNOBSERVED_SIGMA_UT:g} uT there); the in-plane hard iron is an effective one that "
                     "absorbs the soft iron's coupling of the field along that direction: right for heading near "
                     "the attitudes of these data, not a physical hard iron")
        if fit != "auto":
            notes.append(f"the {fit} fit asked for was not used: the data cannot support it")
    elif fit != "auto":
        cal = fit_ellipsoid(m, fit)
        notes.append(f"{fit} fit as asked")
    else:
        cal = fit_ellipsoid(m, "sphere")
        for kind in ("diag", "full"):
            try:
                cand = fit_ellipsoid(m, kind)
            except InputError:
                continue
            if cand.residual_pct < AUTO_GAIN * cal.residual_pct:
                cal = cand
        notes.append(f"auto chose {cal.fit} (each step up must lower the residual below {AUTO_GAIN:g} x)")
    cal.spread, cal.cells_pct, cal.notes = spread, cells, notes
    cal.raw_residual_pct = _norm_residual_pct(m)
    cal.coverage = "good" if spread >= GOOD_SPREAD else "poor"
    return cal
