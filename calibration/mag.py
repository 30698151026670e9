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
``spread = 3 lambda_min(cov(m)) / median(|m|)^2`` (about 1 for samples spread
evenly over the whole sphere: the variance along the thinnest direction of
the data, which needs no fitted centre, against the field's size) and the
share of 100 equal-area direction cells (Fibonacci sphere) that hold a
sample. Coverage is ``good`` when spread >= ``GOOD_SPREAD`` (0.15: the data
reach about +-35 deg from the plane of their widest spread at a 60 deg dip)
and at least ``GOOD_CELLS`` cells are hit (a few static orientations span the
sphere's volume but not its directions).

Gross spikes (a raw norm more than half the median norm away from it) are
dropped before fitting, with a note. Vehicle-like data (yaw 0-360, tilt +-10 deg)
has a spread near 0.01: a full fit can then reach 1 % residual with the hard
iron along the thin direction wrong by tens of uT.

Poor coverage: the fallback ``plane`` fits a sphere whose centre is free in
the plane of the data's two wide directions and fixed (at the prior, default
0) along the thin one; S = I. Its hard-iron sigma along that axis is the prior
sigma, so nothing downstream takes it as measured.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref.errors import AhrsrefWarning, InputError

#: Coverage ``spread`` at and above which the full sphere of fits is trusted.
GOOD_SPREAD = 0.15
#: Direction cells (of 100) good coverage needs as well.
GOOD_CELLS = 25
#: Largest soft-iron axis ratio taken as physical (beyond it a fit has diverged).
MAX_SOFT_RATIO = 3.0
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
    # against the field's own size (the raw norm: about F, or more with a large hard iron),
    # not the data's spread, so that noise on a short arc does not look like a sphere
    scale = float(np.median(np.linalg.norm(m, axis=1))) ** 2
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
        for i, (ri, ci) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            basis[i][ri, ci] = basis[i][ci, ri] = 1.0
    elif kind == "diag":
        basis = [np.diag(e) for e in np.eye(3)]
    else:  # sphere: M = I / F
        basis = [np.eye(3)]
    coef = np.array([np.sum(mat * e) / np.sum(e * e) for e in basis])
    stack = np.stack(basis)

    def residual(h: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mat = np.tensordot(coef, stack, axes=1)
        d = m - h
        y = d @ mat.T
        ny = np.linalg.norm(y, axis=1)
        u = y / ny[:, None]
        jac = np.hstack([-(u @ mat), np.column_stack([np.einsum("ni,ij,nj->n", u, e, d) for e in basis])])
        return ny - 1.0, jac

    lam = 1e-3
    r, jac = residual(h, coef)
    cost = float(r @ r)
    for _ in range(iterations):  # Levenberg-Marquardt: a singular or diverging step is damped
        jtj = jac.T @ jac
        try:
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -jac.T @ r)
        except np.linalg.LinAlgError:
            break
        r_new, jac_new = residual(h + step[:3], coef + step[3:])
        new = float(r_new @ r_new)
        if np.isfinite(new) and new <= cost:
            h, coef, r, jac, cost = h + step[:3], coef + step[3:], r_new, jac_new, new
            lam = max(lam / 10, 1e-9)
            if np.abs(step).max() < 1e-10:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    mat = np.tensordot(coef, stack, axes=1)
    jtj = jac.T @ jac
    cov_h = np.linalg.pinv(jtj)[:3, :3]
    return h, mat, cov_h


def _physical(h: np.ndarray, soft: np.ndarray, scale_ut: float) -> bool:
    """A fit that has not diverged: finite, S positive definite and within a factor
    MAX_SOFT_RATIO between its axes, |h| under five times the field's size."""
    if not (np.isfinite(h).all() and np.isfinite(soft).all()):
        return False
    w = np.linalg.eigvalsh(0.5 * (soft + soft.T))
    return bool(w.min() > 0 and w.max() / w.min() < MAX_SOFT_RATIO and np.linalg.norm(h) < 5.0 * scale_ut)


def _finish(m: np.ndarray, h: np.ndarray, mat: np.ndarray, cov_h: np.ndarray, fit: str) -> MagCalibration:
    det = float(np.linalg.det(mat))
    if not (np.isfinite(det) and det > 0 and _physical(h, mat / abs(det) ** (1 / 3), float(np.median(
            np.linalg.norm(m, axis=1))))):
        raise InputError(f"the {fit} fit did not converge to a physical calibration on these samples")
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


def fit_ellipsoid(m: np.ndarray, kind: str, source: str = "mag") -> MagCalibration:
    """One fit (sphere | diag | full) of raw samples (N, 3) [uT]."""
    with np.errstate(all="ignore"):
        try:
            if kind == "sphere":
                h, radius = _sphere_fit(m)
                h, mat, cov_h = _refine(m, h, np.eye(3) / radius, "sphere")
            else:
                h, mat = _algebraic(m, kind)
                h, mat, cov_h = _refine(m, h, mat, kind)
            return _finish(m, h, mat, cov_h, kind)
        except (InputError, np.linalg.LinAlgError, ValueError):
            raise InputError(f"{source}: the {kind} fit does not give a physical calibration on these samples "
                             "(too little rotation or too much noise)") from None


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
    cov_x = np.linalg.pinv(a.T @ a) * float(np.var(lhs - a @ x))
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
        step = np.linalg.lstsq(jtj, -jac.T @ r, rcond=None)[0]
        a, s2, f = a + step[:2], s2 + step[2:5], f + step[5]
        cov = np.linalg.pinv(jtj) * float(np.var(r))
        if not np.isfinite(step).all() or np.abs(step).max() < 1e-9:
            break
    s_mat = np.array([[s2[0], s2[2]], [s2[2], s2[1]]])
    det2 = float(np.linalg.det(s_mat))
    if not (np.isfinite(det2) and det2 > 0 and np.isfinite(a).all()):
        return start
    # with the field's vertical part nearly constant, only the shape of S2 is seen:
    # its scale is fixed at det 1 (the horizontal field keeps its size)
    s_mat = s_mat / math.sqrt(det2)
    h = prior_ut * axis + basis @ a
    soft = np.outer(axis, axis) + basis @ s_mat @ basis.T
    if not _physical(h, soft, float(np.median(np.linalg.norm(m, axis=1)))):
        return start
    cov_h = basis @ cov[:2, :2] @ basis.T + UNOBSERVED_SIGMA_UT**2 * np.outer(axis, axis)
    c = (m - h) @ soft.T
    return MagCalibration(hard_iron_ut=h, soft_iron=soft, field_norm_ut=float(np.linalg.norm(c, axis=1).mean()),
                          residual_pct=_norm_residual_pct(c), raw_residual_pct=_norm_residual_pct(m),
                          fit="plane", coverage="poor", spread=0.0, cells_pct=0.0,
                          hard_iron_sigma_ut=np.sqrt(np.diag(cov_h)), unobserved_axis=axis, samples=m.shape[0])


def _checked_samples(raw: np.ndarray, source: str) -> tuple[np.ndarray, list[str]]:
    """(N, 3) finite field samples with norm spikes dropped (a warning and a note say how many)."""
    m = np.asarray(raw, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3:
        raise InputError(f"{source}: expected (N, 3) field samples")
    if not np.isfinite(m).all():
        raise InputError(f"{source}: {int((~np.isfinite(m)).any(axis=1).sum())} samples are not finite "
                         "(expected numbers in uT)")
    if m.shape[0] < MIN_SAMPLES:
        raise InputError(f"{source}: {m.shape[0]} samples, a calibration needs at least {MIN_SAMPLES}")
    norms = np.linalg.norm(m, axis=1)
    med = float(np.median(norms))
    spikes = np.abs(norms - med) > 0.5 * med
    notes: list[str] = []
    if spikes.any():
        if spikes.mean() > 0.05:
            raise InputError(f"{source}: {int(spikes.sum())} of {m.shape[0]} samples have a norm more than half "
                             f"the median ({med:.1f} uT) away from it (expected a field of steady strength, in uT)")
        worst = int(np.argmax(np.abs(norms - med)))
        notes.append(f"{int(spikes.sum())} spike samples dropped (norm more than half the median {med:.1f} uT "
                     f"away from it; the worst, sample {worst}, has {norms[worst]:.1f} uT)")
        warnings.warn(f"{source}: {notes[-1]}", AhrsrefWarning, stacklevel=3)
        m = m[~spikes]
        if m.shape[0] < MIN_SAMPLES:
            raise InputError(f"{source}: {m.shape[0]} samples left, a calibration needs at least {MIN_SAMPLES}")
    return m, notes


def _poor_coverage_fit(m: np.ndarray, centred: np.ndarray, scale: float, thin: np.ndarray, spread: float,
                       cells: float, fit: str, source: str) -> tuple[MagCalibration, list[str]]:
    """The plane fallback (with its 2 x 2 soft iron after a full turn in the plane) and its notes."""
    in_plane = float(3.0 * np.linalg.eigvalsh(centred.T @ centred / m.shape[0])[1] / scale)
    what = "hard iron"
    with np.errstate(all="ignore"):
        if in_plane >= GOOD_SPREAD:  # a full turn in the plane: its 2 x 2 soft iron too
            cal = fit_plane_ellipse(m, thin)
            what = "hard and soft iron" if cal.soft_iron is not None and not np.allclose(
                cal.soft_iron, np.eye(3)) else "hard iron"
        else:
            cal = fit_plane(m, thin)
    if not np.isfinite(cal.hard_iron_ut).all():
        raise InputError(f"{source}: the field samples do not turn enough for any fit")
    why = f"spread {spread:.3f} < {GOOD_SPREAD}" if spread < GOOD_SPREAD else \
        f"{cells:.0f} of 100 direction cells < {GOOD_CELLS}"
    notes = [f"coverage poor ({why}): {what} fitted across the data's "
             f"plane only, hard iron fixed at 0 along {np.round(thin, 3).tolist()} "
             f"(sigma {UNOBSERVED_SIGMA_UT:g} uT there); the in-plane hard iron is an effective one that "
             "absorbs the soft iron's coupling of the field along that direction: right for heading near "
             "the attitudes of these data, not a physical hard iron"]
    if fit != "auto":
        notes.append(f"the {fit} fit asked for was not used: the data cannot support it")
    return cal, notes


def _auto_fit(m: np.ndarray, source: str) -> tuple[MagCalibration, list[str]]:
    """sphere, stepping up to diag and full only where each lowers the residual below `AUTO_GAIN` x."""
    notes: list[str] = []
    cal = fit_ellipsoid(m, "sphere", source)
    for kind in ("diag", "full"):
        try:
            cand = fit_ellipsoid(m, kind, source)
        except InputError:
            notes.append(f"the {kind} fit did not converge to a physical calibration: not used")
            continue
        if cand.residual_pct < AUTO_GAIN * cal.residual_pct:
            cal = cand
    notes.append(f"auto chose {cal.fit} (each step up must lower the residual below {AUTO_GAIN:g} x)")
    return cal, notes


def calibrate_mag(raw: np.ndarray, fit: str = "auto", source: str = "mag") -> MagCalibration:
    """Calibrate raw field samples (N, 3) [uT]; ``fit`` = auto | sphere | diag | full.

    Poor coverage always falls back to the ``plane`` fit (a note says so,
    including when another fit was asked for). Raises `InputError` for too
    few samples, non-finite samples or samples that barely turn.
    """
    if fit not in ("auto", *FITS):
        raise InputError(f"--fit {fit!r}: expected auto, sphere, diag or full")
    m, notes = _checked_samples(raw, source)
    with np.errstate(all="ignore"):
        spread, cells, thin = coverage(m)
    centred = m - m.mean(axis=0)
    widest = float(np.linalg.eigvalsh(centred.T @ centred / m.shape[0])[-1])
    scale = float(np.mean(np.sum(centred**2, axis=1)))
    if scale <= 0 or widest < (0.05 * np.linalg.norm(m.mean(axis=0))) ** 2:
        raise InputError(f"{source}: the field points the same way in every sample (spread "
                         f"{math.sqrt(max(widest, 0.0)):.2f} uT); rotate the sensor to calibrate")
    good = spread >= GOOD_SPREAD and cells >= GOOD_CELLS
    if not good:
        cal, more = _poor_coverage_fit(m, centred, scale, thin, spread, cells, fit, source)
    elif fit != "auto":
        cal, more = fit_ellipsoid(m, fit, source), [f"{fit} fit as asked"]
    else:
        cal, more = _auto_fit(m, source)
    cal.spread, cal.cells_pct, cal.notes = spread, cells, notes + more
    cal.raw_residual_pct = _norm_residual_pct(m)
    cal.coverage = "good" if good else "poor"
    return cal
