"""Alignment, metrics, spec checks, reports, plots and rerun recordings (issue 5: not yet built).

Only this package's rendering modules may import matplotlib or rerun, lazily.
"""
