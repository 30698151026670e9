"""ahrsref's own factors: analytic Jacobians against numerical derivatives,
and the GTSAM CustomFactor wrappers against the NumPy residuals."""

from __future__ import annotations

import numpy as np
import pytest

from ahrsref.geometry import quat_from_rotvec, quat_to_matrix
from ahrsref.smoother import factors


def _exp(w: np.ndarray) -> np.ndarray:
    return quat_to_matrix(quat_from_rotvec(w))


def _numerical(fun, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(x.size):
        d = np.zeros(x.size)
        d[i] = eps
        cols.append((fun(x + d) - fun(x - d)) / (2 * eps))
    return np.column_stack(cols)


def _case(seed: int):
    rng = np.random.default_rng(seed)
    r = _exp(rng.normal(size=3))
    h = rng.normal(scale=10.0, size=3)
    f = np.array([20.0, 45.0]) + rng.normal(size=2)
    m = rng.normal(scale=30.0, size=3)
    a = _exp(rng.normal(scale=0.05, size=3))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    north = np.array([np.cos(0.1), np.sin(0.1), 0.0])
    return r, h, f, m, a, d, north


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_heading_jacobians(seed: int):
    r, h, f, m, a, d, north = _case(seed)
    _, j_r, j_h, j_f = factors.heading_error(r, h, f, m, a, d, north)
    # Rot3 is perturbed on the right: R Exp(delta)
    num_r = _numerical(lambda w: factors.heading_error(r @ _exp(w), h, f, m, a, d, north)[0], np.zeros(3))
    num_h = _numerical(lambda x: factors.heading_error(r, x, f, m, a, d, north)[0], h)
    num_f = _numerical(lambda x: factors.heading_error(r, h, x, m, a, d, north)[0], f)
    np.testing.assert_allclose(j_r, num_r, atol=1e-6)
    np.testing.assert_allclose(j_h, num_h, atol=1e-6)
    np.testing.assert_allclose(j_f, num_f, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_vertical_jacobians(seed: int):
    _, h, f, m, a, d, _ = _case(seed)
    _, j_h, j_f = factors.vertical_error(h, f, m, a, d)
    np.testing.assert_allclose(j_h, _numerical(lambda x: factors.vertical_error(x, f, m, a, d)[0], h), atol=1e-6)
    np.testing.assert_allclose(j_f, _numerical(lambda x: factors.vertical_error(h, x, m, a, d)[0], f), atol=1e-6)


def test_residuals_vanish_at_the_truth():
    """A field made by the model itself gives zero residual."""
    r, h, _, _, a, _, north = _case(5)
    bh, bd = 18.0, 47.0
    field_b = r.T @ (bh * north + np.array([0.0, 0.0, bd]))
    d = r.T @ np.array([0.0, 0.0, 1.0])
    m = field_b + a @ h
    e, *_ = factors.heading_error(r, h, np.array([bh, bd]), m, a, d, north)
    v, *_ = factors.vertical_error(h, np.array([bh, bd]), m, a, d)
    assert np.abs(e).max() < 1e-9 and abs(v[0]) < 1e-9


def test_custom_factors_match_numpy():
    """The GTSAM wrappers return the same residual and Jacobians (via linearize)."""
    import gtsam
    from gtsam.symbol_shorthand import F, H, X

    r, h, f, m, a, d, north = _case(7)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Rot3(r))
    values.insert(H(0), h)
    values.insert(F(0), f)
    unit3 = gtsam.noiseModel.Unit.Create(3)
    fac = factors.heading_factor(X(0), H(0), F(0), m, a, d, north, unit3)
    e, j_r, j_h, j_f = factors.heading_error(r, h, f, m, a, d, north)
    np.testing.assert_allclose(fac.unwhitenedError(values), e, atol=1e-9)
    jac = fac.linearize(values).jacobian()[0]
    np.testing.assert_allclose(jac, np.hstack([j_r, j_h, j_f]), atol=1e-9)
    vfac = factors.vertical_factor(H(0), F(0), m, a, d, gtsam.noiseModel.Unit.Create(1))
    ev, jv_h, jv_f = factors.vertical_error(h, f, m, a, d)
    np.testing.assert_allclose(vfac.unwhitenedError(values), ev, atol=1e-9)
    np.testing.assert_allclose(vfac.linearize(values).jacobian()[0], np.hstack([jv_h, jv_f]), atol=1e-9)
