"""GTSAM factor-graph attitude smoother (issue 3: not yet built).

It will read a `Run`'s imu, mag, aiding, meta and a calibration (never an
attitude table) and write the `smoothed` attitude with per-sample sigma.
"""
