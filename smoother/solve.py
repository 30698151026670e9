"""Solving a graph: Levenberg-Marquardt set up once, a Python-driven Gauss-Newton
for graphs with Python factors, and marginal covariances with a fallback.

Every GTSAM failure here becomes a `SolverError` naming the run and the time
span of the part (no GTSAM traceback reaches a user).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

from ahrsref.errors import AhrsrefError


class SolverError(AhrsrefError):
    """GTSAM could not solve a part of a run (the message names the run and its time span)."""


def chain_ordering(keys: Any, node: np.ndarray, leaf: int = 16) -> Any:
    """Nested-dissection elimination ordering of a smoother's time chain.

    ``keys``: the graph's keys (a ``KeySet`` or iterable); ``node`` (K,): the bias
    state of each keyframe. Each keyframe k is a position holding X(k) (and V(k));
    a bias state B(j) sits at the last keyframe of its span, where its walk factor
    and the next span's first gyro/IMU factor meet; every other key (the hard iron,
    the field: they touch the whole window) is eliminated last. The positions are
    bisected recursively at the bias border nearest the middle: each half is
    eliminated before the separator that splits them, so cliques stay small, the
    Bayes tree is about log2(K / ``leaf``) levels deep (COLAMD's tree of a long
    chain is as deep as the chain and overflows the stack near 120k variables:
    GTSAM_NOTES pitfall 6), and it costs ~20 ms where METIS took 0.12 s on a
    31-min window (LM on that window: 0.86 -> 0.68 s, the same solution to 1e-11).
    """
    k = np.fromiter(iter(keys), dtype=np.uint64)
    kind = (k >> np.uint64(56)).astype(np.uint8)
    index = (k & np.uint64((1 << 56) - 1)).astype(np.int64)
    n_kf = node.size
    border = np.r_[np.flatnonzero(np.diff(node)), n_kf - 1]  # last keyframe of each bias span
    pos = np.full(k.size, -1, dtype=np.int64)
    chain = (kind == ord("x")) | (kind == ord("v"))
    pos[chain] = index[chain]
    bias = kind == ord("b")
    pos[bias] = border[np.clip(index[bias], 0, border.size - 1)]
    pos[(pos < 0) | (pos >= n_kf)] = -1
    rank = np.empty(n_kf, dtype=np.int64)
    order: list[int] = []
    borders = border.tolist()

    def split(lo: int, hi: int) -> None:
        if hi - lo <= leaf:
            order.extend(range(lo, hi))
            return
        mid = (lo + hi) // 2
        j = bisect.bisect_left(borders, mid)
        near = [borders[i] for i in (j - 1, j) if 0 <= i < len(borders) and lo < borders[i] < hi - 1]
        s = min(near, key=lambda b: abs(b - mid)) if near else mid
        split(lo, s)
        split(s + 1, hi)
        order.append(s)

    split(0, n_kf)
    rank[np.asarray(order, dtype=np.int64)] = np.arange(n_kf)
    key_rank = np.where(pos >= 0, rank[np.maximum(pos, 0)], n_kf)  # the rest last
    out = gtsam.Ordering()
    for i in np.lexsort((kind, key_rank)):
        out.push_back(int(k[i]))
    return out


def lm_params(max_iterations: int, relative_error_tol: float, ordering: Any = None) -> Any:
    """``LevenbergMarquardtParams``: the given elimination ``ordering`` (`chain_ordering`),
    else METIS (COLAMD overflows the stack near 120k variables: GTSAM_NOTES pitfall 6)."""
    lm = gtsam.LevenbergMarquardtParams()
    if ordering is not None:
        lm.setOrdering(ordering)
    else:
        lm.setOrderingType("METIS")
    lm.setMaxIterations(max_iterations)
    lm.setRelativeErrorTol(relative_error_tol)
    return lm


def optimize_lm(graph: Any, values: Any, lm: Any, where: str) -> tuple[Any, int]:
    """(values, iterations) of LM from ``values``; ``where`` names the part in errors."""
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
        out = opt.optimize()
    except RuntimeError as exc:
        raise SolverError(f"{where}: the optimiser failed ({first_line(exc)})") from None
    return out, int(opt.iterations())


#: Tangent dimension of each variable by its key's letter: the attitude model's
#: (rotations, biases, hard iron: 3; the field: 2) and the navigation model's.
ATTITUDE_DIMS = {"x": 3, "b": 3, "h": 3, "f": 2}
NAV_DIMS = {"x": 6, "v": 3, "b": 6}


def _damp(lin: Any, values: Any, dims: dict[str, int]) -> None:
    """Unit priors on every variable's step (dimension by its key's letter: ``dims``)."""
    for key in values.keys():
        n = dims.get(chr(gtsam.Symbol(key).chr()), 2)
        lin.add(gtsam.JacobianFactor(key, np.eye(n), np.zeros(n), gtsam.noiseModel.Isotropic.Sigma(n, 1.0)))


def gauss_newton(graph: Any, values: Any, max_iterations: int, relative_error_tol: float,
                 dims: dict[str, int] | None = None, node: np.ndarray | None = None) -> tuple[Any, int]:
    """Minimise ``graph`` from ``values`` by Gauss-Newton (`chain_ordering` with the
    keyframes' bias ``node``, else METIS ordering), halving
    a step that raises the error; stop when an iteration lowers it by less than
    ``relative_error_tol`` of itself. Returns (values, iterations).

    Python ``CustomFactor`` callbacks cost far less here than inside GTSAM's
    optimisers, which copy the Values for each call (GTSAM_NOTES pitfall 5).
    """
    ordering = (gtsam.Ordering.MetisNonlinearFactorGraph(graph) if node is None
                else chain_ordering(graph.keys(), node))
    err = float(graph.error(values))
    its = 0
    while its < max_iterations:
        its += 1
        lin = graph.linearize(values)
        try:
            delta = lin.optimize(ordering)
        except RuntimeError:  # indeterminate (a direction only robust-down-weighted factors touch): damp it
            _damp(lin, values, ATTITUDE_DIMS if dims is None else dims)
            try:
                delta = lin.optimize(ordering)
            except RuntimeError:
                break
        for _ in range(8):
            trial = values.retract(delta)
            new = float(graph.error(trial))
            if new <= err:
                break
            delta.scaleInPlace(0.5)
        else:
            break  # no step lowers the error: at the minimum to rounding
        values, old, err = trial, err, new
        if old - err <= relative_error_tol * old:
            break
    return values, its


class RobustMarginals:
    """``gtsam.Marginals`` that fall back to graphs with very weak priors.

    GTSAM's Cholesky calls a system indeterminate when, inside a clique, the
    last diagonal entry of R is 2^18 times smaller than the one before it; it
    raises at construction, or only when one key's marginal is asked for. The
    navigation model without position aiding meets this: its horizontal
    position drifts freely (a sigma of tens of metres at the end of a window)
    while each IMU factor ties consecutive positions to 1e-4 m, so whether it
    raises depends on where the window ends (fms, windows of 8990-9005
    samples: 7 of 9 raised). ``regularisers`` are tried in order: each adds
    priors far weaker than the data (``weak(graph)``) to a copy of the graph,
    and the marginals are rebuilt there. Measured on those windows: priors of
    10 m on the positions changed the rotation sigma by at most 0.1 % and
    solved 7 of 9; 1 m solved all, at most 2.8 % from 10 m. A key whose own
    marginal raises is first asked jointly with its neighbour (key - 1 or + 1),
    which passes through another clique; then the next regulariser is tried.
    """

    def __init__(self, graph: Any, values: Any, regularisers: list[Callable[[Any], None]], where: str,
                 regularised: bool = False) -> None:
        self.graph, self.values, self.where = graph, values, where
        self.pending = list(regularisers)
        if regularised:  # the caller knows the plain graph is (nearly always) indeterminate: skip that try
            self._regularise()
            return
        try:
            self.marg = gtsam.Marginals(graph, values)
        except RuntimeError:
            self._regularise()

    def _regularise(self) -> None:
        while self.pending:
            regularised = gtsam.NonlinearFactorGraph(self.graph)
            self.pending.pop(0)(regularised)
            try:
                self.marg = gtsam.Marginals(regularised, self.values)
                return
            except RuntimeError as exc:
                last = exc
                if not self.pending:
                    raise SolverError(f"{self.where}: the covariance is indeterminate even with weak priors "
                                      f"({first_line(last)})") from None
        raise SolverError(f"{self.where}: the covariance is indeterminate even with weak priors")

    def marginalCovariance(self, key: int) -> np.ndarray:
        """The marginal covariance of ``key`` (see the class docs for the fallbacks)."""
        while True:
            try:
                out: np.ndarray = self.marg.marginalCovariance(key)
                return out
            except RuntimeError as exc:
                error = exc
            symbol = gtsam.Symbol(key)
            neighbour = key - 1 if symbol.index() > 0 else key + 1
            if self.values.exists(neighbour):
                try:
                    joint: np.ndarray = self.marg.jointMarginalCovariance([key, neighbour]).at(key, key)
                    return joint
                except RuntimeError:
                    pass
            if not self.pending:
                raise error
            self._regularise()


def marginals(graph: Any, values: Any, weak_priors: Callable[[Any], None] | list[Callable[[Any], None]],
              where: str = "smoother", regularised: bool = False) -> Any:
    """`RobustMarginals` of ``graph`` at ``values`` (one regulariser, or a list tried in order;
    ``regularised``: the first of them from the start)."""
    return RobustMarginals(graph, values, weak_priors if isinstance(weak_priors, list) else [weak_priors], where,
                           regularised)


def variance_factor(graph: Any, values: Any, error: float) -> float:
    """The a-posteriori variance factor 2 E / (m - n), capped at 1: E the graph error at the
    solution, m the residual rows, n the state dimension.

    The noise models are floors set for real runs (gyro density 6x its white noise, a field
    direction sigma of 3 deg): on clean data the residuals are far inside them and the
    marginals overstate the white-noise part of the error (simulated heading: 0.18 deg
    claimed, 0.01 deg from the noise). Scaling the marginal covariance by this factor
    makes it the noise the run's residuals show; it never widens (the run's systematic
    errors are `ahrsref.smoother.uncertainty`'s evidence terms, added after). Not applied to a
    relative heading: no measurement's residual sees its gyro-integrated error (the
    relative sigma was 91 % instead of 100 % within 3 sigma on a mis-scaled tumble)."""
    m = sum(f.dim() for f in map(graph.at, range(graph.size())) if f is not None)
    n = values.dim()
    if m <= n or not math.isfinite(error):
        return 1.0
    return min(1.0, 2.0 * error / (m - n))


def first_line(exc: BaseException) -> str:
    """The first non-empty line of ``exc``'s message (GTSAM's start with a newline), or its type."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else type(exc).__name__


def _covariance(marg: Any, key: int) -> np.ndarray:
    """``marg.marginalCovariance(key)``; GTSAM's indeterminate-system error (a variable nothing
    constrains, e.g. a velocity on a run of a few dozen samples) as a `SolverError`."""
    try:
        out: np.ndarray = marg.marginalCovariance(key)
    except RuntimeError as exc:
        raise SolverError(f"the covariance of {gtsam.DefaultKeyFormatter(key)} is indeterminate "
                          f"({first_line(exc)})") from None
    return out


def marginal_blocks(marg: Any, keys: list[int], lo: int, hi: int, desc: str) -> np.ndarray:
    """(len(keys), hi - lo, hi - lo): the [lo:hi, lo:hi] block of each key's marginal covariance."""
    from ahrsref.progress import progress

    out = np.empty((len(keys), hi - lo, hi - lo))
    for i, key in enumerate(progress(keys, desc, total=len(keys), unit="kf")):
        out[i] = _covariance(marg, key)[lo:hi, lo:hi]
    return out


def keyframe_covariances(marg: Any, keys: list[int], lo: int, hi: int, desc: str, stride: int = 1) -> np.ndarray:
    """`marginal_blocks` of the keyframe states ``keys`` (in time order), asked at every
    ``stride``-th one and the last, and linearly interpolated (by keyframe) between: a convex
    combination of covariances is one."""
    n = len(keys)
    if stride <= 1 or n <= 2:
        return marginal_blocks(marg, keys, lo, hi, desc)
    at = np.unique(np.r_[np.arange(0, n, stride), n - 1])
    asked = marginal_blocks(marg, [keys[i] for i in at.tolist()], lo, hi, desc)
    j = np.clip(np.searchsorted(at, np.arange(n), side="right") - 1, 0, at.size - 2)
    w = ((np.arange(n) - at[j]) / (at[j + 1] - at[j]))[:, None, None]
    out: np.ndarray = (1.0 - w) * asked[j] + w * asked[j + 1]
    return out


def marginal_sigmas(marg: Any, keys: list[int], lo: int, hi: int) -> np.ndarray:
    """(len(keys), hi - lo): 1-sigma of the [lo:hi] entries of each key's marginal."""
    return np.stack([np.sqrt(np.maximum(np.diag(_covariance(marg, k))[lo:hi], 0.0)) for k in keys])
