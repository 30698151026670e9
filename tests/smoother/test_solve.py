"""The elimination ordering and the strided keyframe covariances (smoother/solve.py)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from ahrsref.smoother.keys import FIELD, HARD_IRON, B, X
from ahrsref.smoother.solve import chain_ordering, keyframe_covariances, lm_params, optimize_lm


def _chain(n_kf: int, per_node: int, seed: int) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, np.ndarray]:
    """A rotation chain with bias states (as the attitude model's), noisy starts, and a global state."""
    rng = np.random.default_rng(seed)
    node = np.arange(n_kf) // per_node
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    truth = [gtsam.Rot3.Expmap(rng.normal(scale=0.5, size=3)) for _ in range(n_kf)]
    unit = gtsam.noiseModel.Isotropic.Sigma(3, 0.01)
    for k in range(n_kf):
        graph.add(gtsam.PriorFactorRot3(X(k), truth[k], gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
        values.insert(X(k), truth[k].compose(gtsam.Rot3.Expmap(rng.normal(scale=0.05, size=3))))
        if k:  # consecutive rotations tied, through the bias state of the interval
            graph.add(gtsam.BetweenFactorRot3(X(k - 1), X(k), truth[k - 1].between(truth[k]), unit))
            graph.add(gtsam.BetweenFactorVector(B(int(node[k - 1])), HARD_IRON, np.zeros(3), unit))
    for i in range(int(node[-1]) + 1):
        graph.add(gtsam.PriorFactorVector(B(i), np.zeros(3), unit))
        values.insert(B(i), rng.normal(scale=0.01, size=3))
    graph.add(gtsam.PriorFactorVector(HARD_IRON, np.zeros(3), unit))
    values.insert(HARD_IRON, np.zeros(3))
    return graph, values, node


def _keys(ordering: gtsam.Ordering) -> list[int]:
    return [ordering.at(i) for i in range(ordering.size())]


@pytest.mark.parametrize(("n_kf", "per_node", "leaf"), [(1, 1, 16), (7, 3, 16), (500, 10, 16), (333, 7, 2)])
def test_chain_ordering_is_a_permutation_with_the_window_states_last(n_kf: int, per_node: int, leaf: int) -> None:
    graph, _, node = _chain(n_kf, per_node, seed=n_kf)
    keys = _keys(chain_ordering(graph.keys(), node, leaf=leaf))
    assert sorted(keys) == sorted(graph.keys())
    assert keys[-1] == HARD_IRON  # touches every bias state: eliminated last


def test_chain_ordering_bisects_at_bias_borders() -> None:
    """Above the leaves, each separator is a keyframe where a bias span ends, with its bias state."""
    node = np.arange(1000) // 10
    keys = _keys(chain_ordering([X(k) for k in range(1000)] + [B(i) for i in range(100)], node))
    # the last chain position eliminated is the root separator: the border nearest the middle
    assert set(keys[-2:]) == {X(499), B(49)}


def test_lm_with_chain_ordering_reaches_metis_solution() -> None:
    graph, values, node = _chain(800, 10, seed=3)
    metis, _ = optimize_lm(graph, values, lm_params(50, 1e-9), "test")
    chain, _ = optimize_lm(graph, values, lm_params(50, 1e-9, chain_ordering(graph.keys(), node)), "test")
    assert graph.error(chain) == pytest.approx(graph.error(metis), rel=1e-9)
    worst = max(np.degrees(np.abs(gtsam.Rot3.Logmap(metis.atRot3(X(k)).between(chain.atRot3(X(k))))).max())
                for k in range(800))
    assert worst < 1e-6  # deg


class _Linear:
    """A stand-in for gtsam.Marginals whose covariance of X(k) is linear in k (interpolation is exact)."""

    def __init__(self) -> None:
        self.asked: list[int] = []

    def marginalCovariance(self, key: int) -> np.ndarray:
        self.asked.append(key)
        k = gtsam.Symbol(key).index()
        return np.diag([1.0 + k, 2.0 + 0.5 * k, 3.0]) + 0.1 * k


@pytest.mark.parametrize(("n", "stride"), [(1, 2), (2, 2), (10, 1), (10, 2), (11, 3), (50, 4)])
def test_keyframe_covariances_interpolate_between_asked_keyframes(n: int, stride: int) -> None:
    keys = [X(k) for k in range(n)]
    full = keyframe_covariances(_Linear(), keys, 0, 3, "t", 1)
    marg = _Linear()
    strided = keyframe_covariances(marg, keys, 0, 3, "t", stride)
    np.testing.assert_allclose(strided, full, rtol=1e-12)
    assert X(n - 1) in marg.asked and X(0) in marg.asked
    assert len(marg.asked) <= -(-n // stride) + 1


def test_keyframe_covariances_of_a_field_state_and_the_real_marginals() -> None:
    """On a GTSAM chain the strided sigma stays within 1 % of the one asked at every keyframe."""
    graph, values, _ = _chain(300, 10, seed=9)
    graph.add(gtsam.PriorFactorVector(FIELD, np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 1.0)))
    values.insert(FIELD, np.zeros(2))
    marg = gtsam.Marginals(graph, values)
    keys = [X(k) for k in range(300)]
    full, strided = (keyframe_covariances(marg, keys, 0, 3, "t", s) for s in (1, 2))
    s_full, s_str = (np.sqrt(np.diagonal(c, axis1=1, axis2=2)) for c in (full, strided))
    assert np.max(np.abs(s_str - s_full) / s_full) < 0.01
