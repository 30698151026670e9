"""GTSAM factor-graph attitude smoother.

It reads a `Run`'s imu, mag, aiding, meta and a calibration (never an
attitude table) and returns the `smoothed` attitude with per-sample sigma.
Built so far: the attitude model (`ahrsref.smoother.attitude`).
"""

from ahrsref.smoother.attitude import SmootherResult, smooth_attitude
from ahrsref.smoother.params import SmootherParams, load_params

__all__ = ["SmootherParams", "SmootherResult", "load_params", "smooth_attitude"]
