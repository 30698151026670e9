"""The rerun recording of a score: written with ``send_columns`` (whole columns,
not a call per row) to a ``.rrd`` file, without a viewer.

Entities (timeline ``time``, seconds from the run's start):

* ``world/estimate`` and ``world/reference``: ``Transform3D`` rotations (the
  body in NED), so the viewer shows each attitude as a rotating body; a
  ``Boxes3D`` body shape is logged once (static) under each;
* ``angles/{estimate|reference}/{roll|pitch|heading}``: ``Scalars`` [deg];
* ``errors/{roll|pitch|heading|inclination|total}``: ``Scalars`` [deg].

Long runs are thinned to at most `MAX_ROWS` rows per entity.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

MAX_ROWS = 200_000


def write_recording(res: Any, path: Path) -> Path:
    """Write ``res`` (a `ScoreResult`) to ``path`` (.rrd)."""
    import rerun as rr

    from ahrsref.geometry import quat_to_euler_zyx

    rec = rr.RecordingStream("ahrsref", recording_id=f"{res.run_name}-{res.estimate}-{res.reference}")
    rec.save(str(path))
    step = max(1, -(-res.t_s.size // MAX_ROWS))
    t = (res.t_s - res.t_s[0])[::step]
    times = [rr.TimeColumn("time", duration=t)]
    for name, q in (("estimate", res.q_est), ("reference", res.q_ref)):
        qq = q[::step]
        ok = np.isfinite(qq).all(axis=1)
        xyzw = np.where(ok[:, None], qq[:, [1, 2, 3, 0]], np.array([0.0, 0.0, 0.0, 1.0]))
        rr.send_columns(f"world/{name}", indexes=times, columns=rr.Transform3D.columns(quaternion=xyzw),
                        recording=rec)
        rr.log(f"world/{name}/body", rr.Boxes3D(half_sizes=[[0.5, 0.2, 0.1]]), static=True, recording=rec)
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
