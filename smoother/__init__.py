"""GTSAM factor-graph attitude smoother.

It reads a `Run`'s imu, mag, aiding, meta and a calibration (never an
attitude table) and returns the `smoothed` attitude with per-sample sigma.
Models: attitude (`ahrsref.smoother.attitude`) and navigation
(`ahrsref.smoother.nav`, a second stage on top of it); `smooth(..., model=)`
picks by the run (`choose_model`).
"""

from ahrsref.smoother.attitude import SmootherResult, smooth_attitude
from ahrsref.smoother.nav import choose_model, smooth, smooth_nav
from ahrsref.smoother.params import SmootherParams, load_params

__all__ = ["SmootherParams", "SmootherResult", "choose_model", "load_params", "smooth", "smooth_attitude",
           "smooth_nav"]
