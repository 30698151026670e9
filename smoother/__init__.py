"""GTSAM factor-graph attitude smoother.

It reads a `Run`'s imu, mag, aiding, meta and a calibration (never an
attitude table) and returns the `smoothed` attitude with per-sample sigma.
Models: attitude (`ahrsref.smoother.attitude`) and navigation
(`ahrsref.smoother.nav`, a second stage on top of it); `smooth(..., model=)`
picks by the run (`choose_model`). The stages live in their own modules:
setup, windows, graph (factor families), initial, rounds, solve, result, parts.
"""

from ahrsref.smoother.attitude import smooth_attitude
from ahrsref.smoother.nav import choose_model, smooth, smooth_nav, smooth_stream
from ahrsref.smoother.params import SmootherParams, load_params
from ahrsref.smoother.result import SmootherResult, SmootherSummary
from ahrsref.smoother.solve import SolverError

__all__ = ["SmootherParams", "SmootherResult", "SmootherSummary", "SolverError", "choose_model", "load_params",
           "smooth", "smooth_attitude", "smooth_nav", "smooth_stream"]
