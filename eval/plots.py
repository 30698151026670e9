"""Figures, rendered with matplotlib into PNG files.

Each is a `matplotlib.figure.Figure` of its own, saved and dropped: no pyplot,
no `matplotlib.use()` (which would switch a notebook's live backend).

Calibration figures (`calibration_plots`):

* ``mag_horizontal.png``: the seed paper's Figure 4, the horizontal field
  (x-y) of the samples taken near level, before and after calibration, each
  with its fitted circle (radius F cos(dip); the raw one is the calibrated
  circle mapped back through the fit);
* ``mag_sphere.png``: raw and calibrated samples in 3-D on the fitted sphere;
* ``mag_norm_hist.png``: histograms of the field norm before and after.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _figure(figsize: tuple[float, float]) -> Any:
    """A figure of its own (no pyplot state, no backend switch: a live Jupyter session is left alone)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def calibration_plots(raw_ut: np.ndarray, cal: Any, out_dir: Path, level: np.ndarray | None = None) -> list[Path]:
    """Write the three magnetometer figures for raw samples (N, 3) and a
    `MagCalibration` into ``out_dir``; returns their paths. ``level`` (N,)
    marks the samples taken near level: the horizontal-field figure shows
    those (as the paper's rate-table circle) when there are at least 50."""
    out_dir.mkdir(parents=True, exist_ok=True)
    raw = np.asarray(raw_ut, dtype=np.float64)
    step = max(1, raw.shape[0] // 5000)  # enough points to see, few enough to draw
    r = raw[::step]
    c = cal.apply(r)
    f = cal.field_norm_ut
    paths = []

    theta = np.linspace(0.0, 2 * np.pi, 361)
    use_level = level is not None and int(np.sum(level)) >= 50
    r_h = raw[level] if use_level else r
    c_h = cal.apply(r_h)
    cz = float(np.median(c_h[:, 2])) if use_level else 0.0
    rad = float(np.sqrt(max(f * f - cz * cz, 0.0)))
    circle_c = np.column_stack([rad * np.cos(theta), rad * np.sin(theta), np.full(theta.size, cz)])
    circle_raw = circle_c @ np.linalg.inv(cal.soft_iron).T + cal.hard_iron_ut
    fig = _figure((10, 5))
    ax = fig.subplots(1, 2)
    for a, pts, curve, title in ((ax[0], r_h, circle_raw, "before (raw)"),
                                 (ax[1], c_h, circle_c, "after (calibrated)")):
        a.plot(pts[:, 0], pts[:, 1], ".", ms=2, alpha=0.4, label="samples")
        a.plot(curve[:, 0], curve[:, 1], "r-", lw=1.2, label="fitted circle")
        a.plot([0], [0], "k+")
        a.set_aspect("equal")
        a.set_xlabel("x [uT]")
        a.set_ylabel("y [uT]")
        a.set_title(title)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    which = f"{r_h.shape[0]} samples within 5 deg of level" if use_level else "all samples (few near level)"
    fig.suptitle(f"horizontal field, {cal.fit} fit, coverage {cal.coverage}: {which}")
    fig.tight_layout()
    paths.append(out_dir / "mag_horizontal.png")
    fig.savefig(paths[-1], dpi=110)

    fig = _figure((10, 5))
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    sphere = [f * np.cos(u) * np.sin(v), f * np.sin(u) * np.sin(v), f * np.cos(v)]
    for i, (pts, title) in enumerate(((r - cal.hard_iron_ut, "raw - hard iron"), (c, "calibrated"))):
        a = fig.add_subplot(1, 2, i + 1, projection="3d")
        a.plot_wireframe(*sphere, color="0.8", lw=0.4)
        a.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1, alpha=0.5)
        a.set_title(title)
        a.set_xlabel("x")
        a.set_ylabel("y")
        a.set_zlabel("z")
        a.set_box_aspect((1, 1, 1))
    fig.suptitle(f"field samples on the fitted sphere ({f:.1f} uT)")
    fig.tight_layout()
    paths.append(out_dir / "mag_sphere.png")
    fig.savefig(paths[-1], dpi=110)

    fig = _figure((7, 4))
    a = fig.subplots()
    n_raw, n_cal = np.linalg.norm(raw, axis=1), np.linalg.norm(cal.apply(raw), axis=1)
    bins = np.linspace(min(n_raw.min(), n_cal.min()), max(n_raw.max(), n_cal.max()), 80)
    a.hist(n_raw, bins=bins, alpha=0.6, label=f"raw ({100 * n_raw.std() / n_raw.mean():.1f} %)")
    a.hist(n_cal, bins=bins, alpha=0.6, label=f"calibrated ({cal.residual_pct:.2f} %)")
    a.set_xlabel("field norm [uT]")
    a.set_ylabel("samples")
    a.legend()
    a.set_title("field norm before and after (std / mean)")
    fig.tight_layout()
    paths.append(out_dir / "mag_norm_hist.png")
    fig.savefig(paths[-1], dpi=110)
    return paths


#: The score figures, in the order `score_plots` writes them.
SCORE_PLOT_NAMES = ("errors_time.png", "errors_hist.png", "attitude_time.png")
#: Time buckets of a long series drawn as its min-max envelope (a 1000-pixel-wide
#: axis shows no more, and a one-sample spike still shows).
ENVELOPE_BUCKETS = 2000


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = ENVELOPE_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """A series thinned for drawing: per time bucket its minimum and maximum (NaN
    ignored; a bucket of NaN stays NaN, so gaps stay gaps). Fewer samples than
    2 x ``buckets``: returned as they are."""
    if t.size <= 2 * buckets:
        return t, y
    edges = np.linspace(0, t.size, buckets + 1).astype(np.int64)[:-1]
    with np.errstate(invalid="ignore"):
        lo, hi = np.fmin.reduceat(y, edges), np.fmax.reduceat(y, edges)
    mid = np.append(edges, t.size)
    tt = np.repeat(0.5 * (t[mid[:-1]] + t[np.maximum(mid[1:] - 1, 0)]), 2)
    yy = np.empty(2 * buckets)
    yy[0::2], yy[1::2] = lo, hi
    return tt, yy


def _layout(fig: Any, top: float = 0.93) -> None:
    """Fixed margins (tight_layout measured every text box, and took as long as drawing)."""
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=top, hspace=0.25, wspace=0.25)


def score_plots(res: Any, out_dir: Path) -> list[Path]:
    """Score figures for a `ScoreResult`: ``errors_time.png`` (roll, pitch, heading
    error over time with the reference's 3-sigma band and the spec limits),
    ``errors_hist.png`` and ``attitude_time.png`` (both attitudes over time:
    the heading panel is the seed paper's Figure 5 / 8 view). Long series are
    drawn as their min-max envelope (`envelope`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / n for n in SCORE_PLOT_NAMES]
    for draw, path in zip((_errors_time, _errors_hist, _attitude_time), paths, strict=True):
        draw(res).savefig(path, dpi=100)
    return paths


_AXES = ("roll", "pitch", "heading")


def _limits(res: Any) -> tuple[float, float, float]:
    return res.roll_pitch_limit_deg, res.roll_pitch_limit_deg, res.heading_limit_deg


def _errors_time(res: Any) -> Any:
    t, m = res.t_s - res.t_s[0], res.mask
    fig = _figure((10, 8))
    axes = fig.subplots(3, 1, sharex=True)
    for i, (a, k, lim) in enumerate(zip(axes, _AXES, _limits(res), strict=True)):
        a.plot(*envelope(t, np.where(m, res.errors_deg[k], np.nan)), lw=0.8,
               label=f"{res.estimate} - {res.reference}")
        if res.ref_sigma_deg is not None:
            ts, s3 = envelope(t, 3 * res.ref_sigma_deg[:, i])
            if ts.size < t.size:  # the band's outer edge: each bucket's largest sigma
                ts, s3 = ts[1::2], s3[1::2]
            a.fill_between(ts, -s3, s3, color="0.6", alpha=0.4, label="reference 3 sigma")
        for sgn in (-1, 1):
            a.axhline(sgn * lim, color="r", ls="--", lw=0.8)
        a.set_ylabel(f"{k} error [deg]")
        a.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{res.run_name}: {res.estimate} against {res.reference} (red: spec limits)")
    _layout(fig)
    return fig


def _errors_hist(res: Any) -> Any:
    fig = _figure((12, 3.6))
    axes = fig.subplots(1, 3)
    for a, k, lim in zip(axes, _AXES, _limits(res), strict=True):
        e = res.errors_deg[k][res.mask]
        lo, hi = float(e.min()), float(e.max())
        pad = max(1e-6, 1e-3 * max(abs(lo), abs(hi)))  # a constant error still gets a finite bin
        counts, edges = np.histogram(e, bins=60, range=(lo - pad, hi + pad))
        a.stairs(counts, edges, fill=True)
        for sgn in (-1, 1):
            a.axvline(sgn * lim, color="r", ls="--", lw=0.8)
        a.set_xlabel(f"{k} error [deg]")
        a.set_title(f"rms {np.sqrt(np.mean(e**2)):.3f}, max {np.abs(e).max():.3f}")
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.16, top=0.9, wspace=0.3)
    return fig


def _attitude_time(res: Any) -> Any:
    from ahrsref.geometry import quat_to_euler_zyx

    t = res.t_s - res.t_s[0]
    fig = _figure((10, 8))
    axes = fig.subplots(3, 1, sharex=True)
    eul_e = np.degrees(quat_to_euler_zyx(res.q_est))[:, ::-1]
    eul_r = np.degrees(quat_to_euler_zyx(res.q_ref))[:, ::-1]
    for i, (a, k) in enumerate(zip(axes, _AXES, strict=True)):
        a.plot(*envelope(t, eul_r[:, i]), lw=1.0, label=res.reference)
        a.plot(*envelope(t, eul_e[:, i]), lw=0.8, label=res.estimate)
        a.set_ylabel(f"{k} [deg]")
        a.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{res.run_name}: attitude over time")
    _layout(fig)
    return fig


def tune_plot(df: Any, names: list[str], path: Path) -> Path:
    """Mean score (over runs and the other parameters) against each of ``names``
    (the most important first, at most two), one panel each."""
    names = names[:2] or []
    fig = _figure((5.5 * max(1, len(names)), 4))
    axes = fig.subplots(1, max(1, len(names)), squeeze=False)
    for a, n in zip(axes[0], names, strict=False):
        g = df.groupby(n)["score"]
        x = np.asarray(g.mean().index, dtype=float)
        a.plot(x, g.mean().to_numpy(), "o-", label="mean over runs and other parameters")
        a.plot(x, g.min().to_numpy(), "v--", label="best")
        if x.min() > 0 and x.max() / x.min() > 20:
            a.set_xscale("log")
        a.set_xlabel(n)
        a.set_ylabel("score (lower is better)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    if not names:
        axes[0][0].text(0.5, 0.5, "one point only", ha="center")
    fig.suptitle("tuning: score against the most important parameters")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
