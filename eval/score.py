"""Score one attitude table of a run against another (``ahrsref score``).

`score_tracks` scores two attitude trajectories given as arrays (`Track`:
t, q[, sigma]) with the run's imu, speed aiding and scored mask; `score` is
the same for two attitude tables of the run. Both return a typed
`ScoreResult`; `ahrsref.eval.report` renders it.
The estimate's samples are the scoring grid: the reference is slerped to
them (after alignment); samples where either is missing (NaN, outside the
reference, a gap in it) or outside the run's ``scored`` mask are left out.

Besides DESIGN.md's metrics (``metrics_json``), ``details_json`` holds:

* ``segments``: the STATS per segment (rest, motion, turn, straight);
* ``reference_certifies``: for a reference with sigma columns, the share of
  samples whose reference is good enough to certify the spec (3 sigma_ref
  below a third of the limit), per axis, and whether that share reaches 95 %;
* the seed paper's evaluations: ``static_positions`` (per rest span of 5 s or
  more, by the IMU's rest detector, the mean error per axis, its Table 2), ``dynamic`` (roll and pitch
  error std over the motion, its Figure 6), and ``trend`` (the least-squares
  slope of each error over the run in deg/h, its Figure 8's divergence check:
  ``diverging`` when the fitted change over the run exceeds a third of the
  limit).

A heading that is relative (meta.json ``smoothed_heading = relative`` for the
table named ``smoothed``: a run smoothed without a magnetometer, its heading
the gyro's from a free start) has no north to score against: heading
alignment is then required, and applied when not asked for, with a one-line
warning and a note in the report.

Spec: pass when roll and pitch stay below ``roll_pitch_limit_deg`` and heading
below ``heading_limit_deg`` on every scored sample (max_abs: the seed paper's
FMS test draws the bound as a limit, not an average); the RMS verdict is in
the details.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ahrsref import timeseries
from ahrsref.datasets.run import Run
from ahrsref.errors import AhrsrefWarning, InputError
from ahrsref.eval import align as al
from ahrsref.eval.metrics import AXES, all_stats, errors_deg, segments

STATIC_MIN_S = 5.0
CERTIFY_SHARE = 0.95
#: A time-stamp gap after which a relative heading restarts (the smoother's default gap_split_s) [s].
GAP_S = 1.0


@dataclass
class ScoreResult:
    """Errors of ``estimate`` against ``reference`` and everything derived from them."""

    run_name: str
    estimate: str
    reference: str
    t_s: np.ndarray
    errors_deg: dict[str, np.ndarray]
    mask: np.ndarray
    alignment: al.Alignment
    stats: dict[str, Any]
    roll_pitch_limit_deg: float
    heading_limit_deg: float
    q_est: np.ndarray
    q_ref: np.ndarray
    ref_sigma_deg: np.ndarray | None
    segments: dict[str, Any] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(self.mask.sum())

    @property
    def passed(self) -> bool:
        s = self.stats
        vals = [s["roll"]["max_abs"], s["pitch"]["max_abs"], s["heading"]["max_abs"]]
        if any(v is None for v in vals):
            return False
        return bool(vals[0] < self.roll_pitch_limit_deg and vals[1] < self.roll_pitch_limit_deg
                    and vals[2] < self.heading_limit_deg)

    def metrics_json(self) -> dict[str, Any]:
        """DESIGN.md's metrics.json, exactly its keys."""
        return {"estimate": self.estimate, "reference": self.reference, "samples": self.samples,
                "alignment": self.alignment.to_json(), "errors_deg": self.stats,
                "spec": {"roll_pitch_limit_deg": self.roll_pitch_limit_deg,
                         "heading_limit_deg": self.heading_limit_deg, "pass": self.passed}}

    def details_json(self) -> dict[str, Any]:
        return {"run": self.run_name, "segments": self.segments, "alignment_notes": self.alignment.notes,
                **self.details}


def _scored_mask(run: Run, t: np.ndarray) -> np.ndarray:
    if run.scored is None or len(run.scored) == 0:
        return np.ones(t.size, dtype=bool)
    ts = run.scored["t"].to_numpy()
    sc = run.scored["scored"].to_numpy().astype(bool)
    i = np.clip(np.searchsorted(ts, t), 1, max(ts.size - 1, 1))
    nearest = np.where(np.abs(t - ts[i - 1]) <= np.abs(ts[np.minimum(i, ts.size - 1)] - t), i - 1, i)
    return sc[np.clip(nearest, 0, ts.size - 1)]


@dataclass(frozen=True)
class Track:
    """An attitude trajectory to score: the arrays of an attitude table.

    Attributes:
        name: what it is called in the outputs (``ekf``, ``smoothed``, ...).
        t_s: (N,) time stamps [s], increasing.
        q_nb_wxyz: (N, 4) body -> NED quaternions, scalar first (NaN rows: missing).
        sigma_rpy_rad: (N, 3) 1-sigma of roll, pitch, yaw [rad], or None.
    """

    name: str
    t_s: np.ndarray
    q_nb_wxyz: np.ndarray
    sigma_rpy_rad: np.ndarray | None = None

    @classmethod
    def from_table(cls, name: str, df: Any) -> Track:
        """The arrays of an attitude table (t, qw, qx, qy, qz [, sigma_roll, sigma_pitch, sigma_yaw])."""
        q = df[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
        sig = None
        if {"sigma_roll", "sigma_pitch", "sigma_yaw"} <= set(df.columns):
            sig = df[["sigma_roll", "sigma_pitch", "sigma_yaw"]].to_numpy(dtype=np.float64)
        return cls(name, df["t"].to_numpy(dtype=np.float64), q, sig)


def track(run: Run, name: str) -> Track:
    """The attitude table ``name`` of ``run`` as a `Track`."""
    if name not in run.attitude:
        have = ", ".join(sorted(run.attitude)) or "none"
        raise InputError(f"{run.name}: no attitude table {name!r} (the run has: {have})")
    return Track.from_table(name, run.attitude[name])


def _imu_rest(run: Run, t: np.ndarray) -> np.ndarray:
    """The IMU rest detector at times ``t`` (and the speed near zero, with a speed stream)."""
    ti = run.t_s
    still = np.zeros(ti.size, dtype=bool)
    for a, b in timeseries.rest_spans(ti, run.imu[["gx", "gy", "gz"]].to_numpy(), run.f_b_m_s2):
        still[a:b] = True
    if "speed" in run.aiding and len(run.aiding["speed"]) >= 2:
        sp = run.aiding["speed"]
        still &= np.interp(ti, sp["t"].to_numpy(), sp["speed_m_s"].to_numpy()) < 0.05
    idx = np.clip(np.searchsorted(ti, t), 0, ti.size - 1)
    out: np.ndarray = still[idx] & (t >= ti[0]) & (t <= ti[-1])
    return out


def relative_heading_tables(run: Run, names: tuple[str, ...]) -> list[str]:
    """Those of ``names`` whose heading is relative (``smoothed`` with meta.json ``smoothed_heading = relative``)."""
    return [n for n in names if n == "smoothed" and run.meta.get("smoothed_heading") == "relative"]


def score(run: Run, estimate: str, reference: str, align: set[str] | None = None,
          roll_pitch_limit_deg: float = 1.0, heading_limit_deg: float = 3.0) -> ScoreResult:
    """Score ``estimate`` against ``reference`` (attitude table names of ``run``): `score_tracks`."""
    return score_tracks(run, track(run, estimate), track(run, reference), align, roll_pitch_limit_deg,
                        heading_limit_deg, relative_heading=relative_heading_tables(run, (estimate, reference)))


def _check_tracks(run: Run, est: Track, ref: Track) -> tuple[np.ndarray, np.ndarray]:
    """Overlap in time and at least two valid samples each; returns the valid rows (estimate, reference)."""
    t_e, t_r = est.t_s, ref.t_s
    if t_e[-1] < t_r[0] or t_r[-1] < t_e[0]:
        raise InputError(f"{run.name}: {est.name} ({t_e[0]:.2f}-{t_e[-1]:.2f} s) and {ref.name} "
                         f"({t_r[0]:.2f}-{t_r[-1]:.2f} s) do not overlap in time")
    # the reference may have NaN rows (lost tracking): drop them, but not across a gap
    ok_r = np.isfinite(ref.q_nb_wxyz).all(axis=1)
    ok_e = np.isfinite(est.q_nb_wxyz).all(axis=1)
    if ok_r.sum() < 2 or ok_e.sum() < 2:
        which, n_ok = (ref.name, int(ok_r.sum())) if ok_r.sum() < 2 else (est.name, int(ok_e.sum()))
        raise InputError(f"{run.name}: attitude/{which} has {n_ok} valid sample(s), scoring needs at least 2")
    return ok_e, ok_r


def _reference_at(alignment: al.Alignment, t_e: np.ndarray, ref: Track,
                  ok_r: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The aligned reference slerped to ``t_e`` (NaN across its gaps) and its sigma [deg] there."""
    t_r = ref.t_s
    q_ref = al.apply(alignment, t_e, t_r[ok_r], ref.q_nb_wxyz[ok_r])
    # no slerp across a reference gap (NaN rows or a time gap over 2 x its median step)
    dt_r = float(np.median(np.diff(t_r)))
    good_t = t_r[ok_r]
    tq = t_e - alignment.time_offset_s
    j = np.clip(np.searchsorted(good_t, tq, side="right"), 1, good_t.size - 1)  # good_t[j-1] <= tq
    on_sample = np.isclose(tq, good_t[j - 1], rtol=0.0, atol=1e-9)
    gap = ((good_t[j] - good_t[j - 1]) > 2.0 * dt_r + 1e-9) & ~on_sample
    q_ref[gap] = np.nan
    sigma = None
    if ref.sigma_rpy_rad is not None:
        sig_deg = np.degrees(ref.sigma_rpy_rad)
        sigma = np.column_stack([np.interp(tq, t_r, sig_deg[:, i]) for i in range(3)])
    return q_ref, sigma


def score_tracks(run: Run, estimate: Track, reference: Track, align: set[str] | None = None,
                 roll_pitch_limit_deg: float = 1.0, heading_limit_deg: float = 3.0,
                 relative_heading: list[str] | None = None) -> ScoreResult:
    """Score ``estimate`` against ``reference``; ``run`` gives the rest detector's data (imu, speed
    aiding) and the ``scored`` mask (its attitude tables are not read). ``relative_heading``: the
    names of the two whose heading is relative (heading alignment is then applied)."""
    what = set(align or ())
    bad = what - {"time", "mount", "heading"}
    if bad:
        raise InputError(f"--align {','.join(sorted(bad))}: expected any of time, mount, heading")
    note = None
    if relative_heading is None:
        relative_heading = relative_heading_tables(run, (estimate.name, reference.name))
    if relative_heading:
        names = list(dict.fromkeys(relative_heading))
        which = " and ".join(f"attitude/{n}" for n in names)
        note = (f"{which} {'has' if len(names) == 1 else 'have'} a relative heading (meta.json smoothed_heading "
                "= relative: no magnetometer); heading alignment is required and was applied")
        gaps = int(np.sum(np.diff(run.t_s) > GAP_S))
        if gaps:
            note += (f"; the run has {gaps} gap(s) after which the relative heading restarts, and one heading "
                     "offset was fitted over all parts: heading errors after a gap are not meaningful")
        if "heading" not in what:
            what.add("heading")
            warnings.warn(f"{run.name}: {note} (--align heading)", AhrsrefWarning, stacklevel=3)
    ok_e, ok_r = _check_tracks(run, estimate, reference)
    t_e, q_e = estimate.t_s, estimate.q_nb_wxyz
    t_r, q_r = reference.t_s, reference.q_nb_wxyz
    scored = _scored_mask(run, t_e)
    fit = ok_e & scored  # the alignment is fitted where the score is taken

    def aligned() -> tuple[al.Alignment, np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
        alignment = al.align(t_e[fit], q_e[fit], t_r[ok_r], q_r[ok_r], what) if what else al.Alignment()
        q_ref, sigma = _reference_at(alignment, t_e, reference, ok_r)
        return alignment, q_ref, sigma, errors_deg(q_e, q_ref)

    # the IMU rest detector (for the segments) does not depend on the alignment: side by side
    (alignment, q_ref, sigma, err), rest = al.in_threads(aligned, lambda: _imu_rest(run, t_e))
    valid = ok_e & np.isfinite(q_ref).all(axis=1)
    mask = valid & scored
    if mask.sum() == 0:
        raise InputError(f"{run.name}: no sample where both {estimate.name} and {reference.name} are valid "
                         "(and scored)")
    if (~valid).any():
        warnings.warn(f"{run.name}: {int((~valid).sum())} of {t_e.size} {estimate.name} samples not scored: "
                      f"{int((~ok_e).sum())} invalid in {estimate.name}, the rest outside {reference.name} or in "
                      "its gaps", AhrsrefWarning, stacklevel=3)
    res = ScoreResult(run_name=run.name, estimate=estimate.name, reference=reference.name, t_s=t_e,
                      errors_deg=err, mask=mask, alignment=alignment, stats=all_stats(err, mask),
                      roll_pitch_limit_deg=float(roll_pitch_limit_deg), heading_limit_deg=float(heading_limit_deg),
                      q_est=q_e, q_ref=q_ref, ref_sigma_deg=sigma)
    seg = segments(t_e, q_ref, rest)
    res.segments = {name: {"samples": int((m & mask).sum()), "errors_deg": all_stats(err, m & mask)}
                    for name, m in seg.items()}
    _paper_sections(res, seg["rest"])
    if note is not None:
        res.details["notes"].insert(0, note)
        res.details["relative_heading"] = list(relative_heading or ())
    return res


def _paper_sections(res: ScoreResult, rest: np.ndarray) -> None:
    t, err, mask = res.t_s, res.errors_deg, res.mask
    d: dict[str, Any] = {}
    s = res.stats
    d["spec_rms"] = {"pass": bool(
        s["roll"]["rms"] < res.roll_pitch_limit_deg and s["pitch"]["rms"] < res.roll_pitch_limit_deg
        and s["heading"]["rms"] < res.heading_limit_deg)}
    if res.ref_sigma_deg is not None:
        limits = np.array([res.roll_pitch_limit_deg, res.roll_pitch_limit_deg, res.heading_limit_deg])
        good = 3.0 * res.ref_sigma_deg[mask] < limits / 3.0
        share = good.mean(axis=0)
        d["reference_certifies"] = {
            "share": {"roll": float(share[0]), "pitch": float(share[1]), "heading": float(share[2])},
            "rule": "3 sigma_ref < limit / 3", "required_share": CERTIFY_SHARE,
            "certifies": bool((share >= CERTIFY_SHARE).all())}
    spans = timeseries.long_spans(t, rest & mask, STATIC_MIN_S)
    d["static_positions"] = [
        {"t_start_s": float(t[a]), "t_end_s": float(t[b - 1]),
         **{f"{k}_mean_deg": float(np.nanmean(err[k][a:b][mask[a:b]])) for k in ("roll", "pitch", "heading")}}
        for a, b in spans]
    moving = mask & ~rest
    d["dynamic"] = {f"{k}_std_deg": (float(np.std(err[k][moving])) if moving.any() else None)
                    for k in ("roll", "pitch")}
    trend: dict[str, Any] = {}
    span_h = float(t[mask][-1] - t[mask][0]) / 3600.0 if mask.sum() > 1 else 0.0
    for k, lim in (("roll", res.roll_pitch_limit_deg), ("pitch", res.roll_pitch_limit_deg),
                   ("heading", res.heading_limit_deg)):
        if mask.sum() > 10 and span_h > 0:
            slope = float(np.polyfit((t[mask] - t[mask][0]) / 3600.0, err[k][mask], 1)[0])
            trend[k] = {"deg_per_h": slope, "change_over_run_deg": slope * span_h,
                        "diverging": bool(abs(slope * span_h) > lim / 3.0)}
    d["trend"] = trend
    d["heading_max_abs_vs_limit"] = {"max_abs_deg": s["heading"]["max_abs"], "limit_deg": res.heading_limit_deg}
    from ahrsref.geometry import quat_to_euler_zyx

    pitch_ref = np.degrees(np.abs(quat_to_euler_zyx(res.q_ref[mask])[:, 1]))
    steep = int(np.sum(pitch_ref > 75.0))
    d["notes"] = []
    if steep:
        d["notes"].append(f"{steep} scored samples have the reference pitched beyond 75 deg, where roll and "
                          "heading as ZYX Euler angles are ill-conditioned: their errors (and the spec verdict) "
                          "there overstate the attitude error; inclination and total do not")
    res.details = d


def summary_rows(results: list[ScoreResult]) -> list[dict[str, Any]]:
    """One row per result (the table ``score`` prints and writes for several runs)."""
    rows = []
    for r in results:
        row: dict[str, Any] = {"run": r.run_name, "samples": r.samples}
        for k in AXES:
            row[f"{k}_rms"] = r.stats[k]["rms"]
            row[f"{k}_max"] = r.stats[k]["max_abs"]
        row["pass"] = r.passed
        rows.append(row)
    return rows


def fmt(x: float | None, nd: int = 3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"
