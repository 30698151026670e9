"""Alignment, metrics, spec checks, reports, plots and rerun recordings.

Built so far: the calibration plots (`ahrsref.eval.plots`). Only this
package's rendering modules may import matplotlib or rerun, lazily.
"""
