"""Alignment, metrics, spec checks, reports, plots, rerun recordings and evo zips.

Numbers: `align` (time offset, mounting, heading offset), `metrics` (errors
and their statistics), `score` (`score_tracks` / `score` -> `ScoreResult`).
Rendering: `report` (metrics.json, details.json, report.md/.html),
`plots` (matplotlib figures), `recording` (rerun), `evo` (evo result zips).
Only the rendering modules import matplotlib or rerun, and lazily, inside
the functions that draw.
"""
