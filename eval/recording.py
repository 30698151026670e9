"""The rerun recording of a score: written with ``send_columns`` (whole columns,
not a call per row) to a ``.rrd`` file, without a viewer.

Entities (timeline ``time``, seconds from the run's start):

* ``world``: ``ViewCoordinates.RIGHT_HAND_Z_DOWN`` (static), so the 3-D view
  has NED's down as down;
* ``world/estimate`` and ``world/reference``: ``Transform3D`` rotations (the
  body in NED), so the viewer shows each attitude as a rotating body; static
  on each: ``ViewCoordinates.FRD`` (the body axes), ``TransformAxes3D`` (the
  axes drawn) and a ``Boxes3D`` body shape under ``.../body``;
* ``angles/{estimate|reference}/{roll|pitch|heading}``: ``Scalars`` [deg];
* ``errors/{roll|pitch|heading|inclination|total}``: ``Scalars`` [deg].

The file also carries a default blueprint (a blueprint store beside the
recording, application id ``ahrsref``): a 3-D view of ``world``, a time series
of the errors and one each of roll, pitch and heading (estimate and reference
together). The viewer uses it until the user edits the layout.

Long runs are thinned to at most `MAX_ROWS` rows per entity.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

MAX_ROWS = 200_000
APPLICATION_ID = "ahrsref"
#: Body box colours (RGB): the estimate orange, the reference grey-blue.
COLORS = {"estimate": (230, 120, 20), "reference": (90, 120, 170)}


def default_blueprint() -> Any:
    """The layout: the attitudes in 3-D on the left, the errors and the angles over time on the right."""
    import rerun.blueprint as rrb

    angles = [rrb.TimeSeriesView(origin="angles", name=f"{k} (deg)",
                                 contents=[f"$origin/estimate/{k}", f"$origin/reference/{k}"])
              for k in ("roll", "pitch", "heading")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="attitude (NED, body FRD)"),
            rrb.Vertical(rrb.TimeSeriesView(origin="errors", name="errors (deg)"), *angles),
            column_shares=[2, 3]),
        collapse_panels=True)


def write_recording(res: Any, path: Path) -> Path:
    """Write ``res`` (a `ScoreResult`) to ``path`` (.rrd). rerun's file writer failing (a file-size
    limit, a full disk: "File-writer thread shut down prematurely") is an OSError naming the file."""
    import errno
    import os

    os.environ.setdefault("RUST_LOG", "off")  # rerun's own log lines: its failure is raised here instead
    try:
        return _write_recording(res, path)
    except RuntimeError as exc:
        raise OSError(errno.EIO, f"rerun could not write the recording ({str(exc).splitlines()[0]}; a "
                      "file-size limit or a full disk?)", str(path)) from None


def _write_recording(res: Any, path: Path) -> Path:
    import rerun as rr

    from ahrsref.geometry import quat_to_euler_zyx

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{res.run_name}-{res.estimate}-{res.reference}")
    rec.save(str(path), default_blueprint=default_blueprint())
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    step = max(1, -(-res.t_s.size // MAX_ROWS))
    t = (res.t_s - res.t_s[0])[::step]
    times = [rr.TimeColumn("time", duration=t)]
    for name, q in (("estimate", res.q_est), ("reference", res.q_ref)):
        qq = q[::step]
        ok = np.isfinite(qq).all(axis=1)
        xyzw = np.where(ok[:, None], qq[:, [1, 2, 3, 0]], np.array([0.0, 0.0, 0.0, 1.0]))
        rec.log(f"world/{name}", rr.ViewCoordinates.FRD, rr.TransformAxes3D(axis_length=1.0), static=True)
        rr.send_columns(f"world/{name}", indexes=times, columns=rr.Transform3D.columns(quaternion=xyzw),
                        recording=rec)
        rr.log(f"world/{name}/body", rr.Boxes3D(half_sizes=[[0.5, 0.2, 0.1]], colors=[COLORS[name]]),
               static=True, recording=rec)
        eul = np.degrees(quat_to_euler_zyx(qq))
        for i, k in ((2, "roll"), (1, "pitch"), (0, "heading")):
            rr.send_columns(f"angles/{name}/{k}", indexes=times, columns=rr.Scalars.columns(scalars=eul[:, i]),
                            recording=rec)
    for k, e in res.errors_deg.items():
        vals = np.where(res.mask, e, np.nan)[::step]
        rr.send_columns(f"errors/{k}", indexes=times, columns=rr.Scalars.columns(scalars=vals), recording=rec)
    rec.flush()
    rec.disconnect()
    return path
