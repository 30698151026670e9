"""Render a score: metrics.json (DESIGN.md), details.json, PNG plots, report.md,
report.html (plots embedded), recording.rrd and an evo result zip.

Everything is written into a temporary folder beside ``out_dir`` first, which
replaces ``out_dir`` as a whole only when all of it succeeded
(`ahrsref.atomic.atomic_folder`: no partial output, and no earlier output left
beside the new one); `check_out_dir` first refuses a folder that holds anything
score did not write. The summary files are each written atomically.
"""

from __future__ import annotations

import base64
import html
import json
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ahrsref.atomic import atomic_folder, write_text
from ahrsref.eval.metrics import AXES
from ahrsref.eval.score import ScoreResult, fmt, summary_rows


def table_md(res: ScoreResult) -> list[str]:
    lines = ["| error [deg] | mean | mean abs | std | rms | max abs | p95 abs |", "|---|---|---|---|---|---|---|"]
    for k in AXES:
        s = res.stats[k]
        lines.append(f"| {k} | " + " | ".join(fmt(s[c]) for c in ("mean", "mean_abs", "std", "rms", "max_abs",
                                                                     "p95_abs")) + " |")
    return lines


def text_table(res: ScoreResult) -> str:
    """The short table ``score`` prints."""
    out = [f"{res.run_name}: {res.estimate} against {res.reference}, {res.samples} samples",
           f"{'error [deg]':<12} {'rms':>8} {'max abs':>8} {'mean':>8}"]
    for k in AXES:
        s = res.stats[k]
        out.append(f"{k:<12} {fmt(s['rms']):>8} {fmt(s['max_abs']):>8} {fmt(s['mean']):>8}")
    a = res.alignment
    out.append(f"alignment: time {a.time_offset_s * 1e3:+.1f} ms, mount (roll, pitch, yaw) "
               f"({a.mount_rpy_deg[0]:+.3f}, {a.mount_rpy_deg[1]:+.3f}, {a.mount_rpy_deg[2]:+.3f}) deg, "
               f"heading {a.heading_offset_deg:+.3f} deg")
    out.append(f"spec (roll/pitch < {res.roll_pitch_limit_deg:g} deg, heading < {res.heading_limit_deg:g} deg "
               f"on every sample): {'PASS' if res.passed else 'FAIL'}")
    out += [f"note: {n}" for n in res.alignment.notes + res.details.get("notes", [])]
    cert = res.details.get("reference_certifies")
    if cert is not None and not cert["certifies"]:
        sh = cert["share"]
        out.append(f"note: the reference cannot certify {certify_axes(cert)} (3 sigma below a third of the "
                   f"limit on {100 * sh['roll']:.0f} / {100 * sh['pitch']:.0f} / {100 * sh['heading']:.0f} % "
                   "of samples, roll / pitch / heading)")
    return "\n".join(out)


def certify_axes(cert: dict[str, Any]) -> str:
    """The axes a reference cannot certify, in words ("heading", "roll and pitch", ...)."""
    bad = [k for k in ("roll", "pitch", "heading") if cert["share"][k] < cert["required_share"]]
    return " and ".join(bad) if len(bad) < 3 else "roll, pitch and heading"


def _markdown(res: ScoreResult, plots: list[Path], extra: list[str]) -> str:
    d = res.details
    a = res.alignment
    lines = [f"# {res.run_name}: {res.estimate} against {res.reference}", "",
             f"{res.samples} scored samples over {res.t_s[res.mask][-1] - res.t_s[res.mask][0]:.1f} s. "
             "The error is est * ref^-1 in the nav frame (DESIGN.md).", "",
             "## Spec check", "",
             f"- roll / pitch < {res.roll_pitch_limit_deg:g} deg and heading < {res.heading_limit_deg:g} deg on "
             f"every scored sample: **{'PASS' if res.passed else 'FAIL'}** (on RMS: "
             f"{'pass' if d['spec_rms']['pass'] else 'fail'})"]
    cert = d.get("reference_certifies")
    if cert is not None:
        sh = cert["share"]
        verdict = "it can certify the spec" if cert["certifies"] else \
            f"**it cannot certify {certify_axes(cert)}**: a score there may hide errors the reference shares"
        lines.append(f"- reference sigma: 3 sigma below a third of the limit on {100 * sh['roll']:.1f} / "
                     f"{100 * sh['pitch']:.1f} / {100 * sh['heading']:.1f} % of samples (roll / pitch / heading): "
                     f"{verdict}")
    lines += ["", "## Alignment (estimate minus reference)", "",
              f"- time offset {a.time_offset_s:+.4f} s (positive: the estimate lags)",
              f"- mounting (roll, pitch, yaw) ({a.mount_rpy_deg[0]:+.3f}, {a.mount_rpy_deg[1]:+.3f}, "
              f"{a.mount_rpy_deg[2]:+.3f}) deg", f"- heading offset {a.heading_offset_deg:+.3f} deg"]
    lines += [f"- note: {n}" for n in a.notes]
    lines += [f"- note: {n}" for n in d.get("notes", [])]
    lines += ["", "## Errors (whole run)", "", *table_md(res), "",
              "## By segment (rest: the IMU rest detector; turns: the reference yaw rate)", "",
              "| segment | samples | roll rms | pitch rms | heading rms | total rms |", "|---|---|---|---|---|---|"]
    for name, seg in res.segments.items():
        e = seg["errors_deg"]
        lines.append(f"| {name} | {seg['samples']} | {fmt(e['roll']['rms'])} | {fmt(e['pitch']['rms'])} | "
                     f"{fmt(e['heading']['rms'])} | {fmt(e['total']['rms'])} |")
    lines += ["", "## Static test (per rest span of 5 s or more: mean error, the paper's Table 2)", ""]
    if d["static_positions"]:
        lines += ["| span [s] | roll | pitch | heading |", "|---|---|---|---|"]
        for p in d["static_positions"]:
            lines.append(f"| {p['t_start_s']:.1f}-{p['t_end_s']:.1f} | {p['roll_mean_deg']:+.3f} | "
                         f"{p['pitch_mean_deg']:+.3f} | {p['heading_mean_deg']:+.3f} |")
    else:
        lines.append("No rest span of 5 s or more.")
    dyn = d["dynamic"]
    lines += ["", "## Dynamic test (error std over the motion, the paper's Figure 6)", "",
              f"- roll {fmt(dyn['roll_std_deg'])} deg, pitch {fmt(dyn['pitch_std_deg'])} deg", "",
              "## Trend (divergence check, the paper's Figure 8)", ""]
    for k, tr in d["trend"].items():
        lines.append(f"- {k}: {tr['deg_per_h']:+.3f} deg/h, {tr['change_over_run_deg']:+.3f} deg over the run"
                     f"{' (**diverging**)' if tr['diverging'] else ''}")
    h = d["heading_max_abs_vs_limit"]
    lines += [f"- heading max abs {fmt(h['max_abs_deg'])} deg against the {h['limit_deg']:g} deg bound", "",
              "## Plots", ""]
    lines += [f"![{p.stem}]({p.name})" for p in plots]
    lines += ["", "Also here: `metrics.json`, `details.json`, `recording.rrd` (rerun), "
              f"`{res.estimate}_vs_{res.reference}.zip` (evo_res).", *extra]
    return "\n".join(lines) + "\n"


def _html(markdown: str, folders: list[Path]) -> str:
    """A plain HTML rendering of the report with the PNGs embedded (no Markdown library)."""
    body: list[str] = []
    in_table = False
    for line in markdown.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            if not in_table:
                body.append("<table>")
                in_table = True
            body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("!["):
            name = line[line.index("(") + 1:line.rindex(")")]
            src = next((f / name for f in folders if (f / name).is_file()), None)
            if src is not None:
                data = base64.b64encode(src.read_bytes()).decode("ascii")
                body.append(f'<p><img alt="{html.escape(name)}" src="data:image/png;base64,{data}" '
                            'style="max-width:100%"></p>')
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line.lstrip('#').strip())}</h{level}>")
        elif line.startswith("- "):
            body.append(f"<li>{html.escape(line[2:]).replace('**', '')}</li>")
        elif line.strip():
            body.append(f"<p>{html.escape(line).replace('**', '')}</p>")
    if in_table:
        body.append("</table>")
    style = "body{font-family:sans-serif;max-width:1000px;margin:auto}td{border:1px solid #ccc;padding:2px 6px}"
    return f"<!doctype html><html><head><meta charset='utf-8'><style>{style}</style></head><body>" + \
        "\n".join(body) + "</body></html>\n"


OUTPUT_NAMES = ("metrics.json", "details.json", "report.md", "report.html", "recording.rrd",
                "errors_time.png", "errors_hist.png", "attitude_time.png")


def _is_score_metrics(path: Path) -> bool:
    """``path`` is a metrics.json that score wrote (estimate, reference, errors_deg)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and {"estimate", "reference", "errors_deg"} <= set(data)


def check_out_dir(out_dir: Path, res_names: list[str], folders: list[str] | None = None) -> None:
    """Refuse an output folder that is a file, has a file on its way, where an output name is a
    folder, or that holds what score did not write: a folder that is not empty must be an earlier
    score's (its metrics.json score's own; nothing but score's outputs, ``res_names`` and
    ``folders``), since its outputs replace the folder as a whole."""
    import fnmatch

    from ahrsref.errors import InputError

    for a in (out_dir, *out_dir.parents):
        if a.exists() and not a.is_dir():
            raise InputError(f"--out {out_dir}: {a} is a file, expected a folder")
    for name in (*OUTPUT_NAMES, *res_names):
        if (out_dir / name).is_dir():
            raise InputError(f"--out {out_dir}: {out_dir / name} is a folder, where score writes a file")
    if not out_dir.is_dir():
        return
    ours = {*OUTPUT_NAMES, *res_names, *(folders or [])}
    foreign = sorted(p.name for p in out_dir.iterdir()  # hidden ones too (.git): the folder is replaced
                     if p.name not in ours and not fnmatch.fnmatch(p.name, "*_vs_*.zip"))
    metrics = out_dir / "metrics.json"
    if metrics.exists() and not _is_score_metrics(metrics):
        foreign.insert(0, "metrics.json (not a score's)")
    if foreign:
        raise InputError(f"--out {out_dir}: holds files score did not write ({', '.join(foreign[:3])}"
                         f"{', ...' if len(foreign) > 3 else ''}); expected a new folder or an earlier score's")


def write_outputs(res: ScoreResult, out_dir: Path, extra_md: list[str] | None = None,
                  extra_files: dict[str, Path] | None = None) -> list[Path]:
    """Write every output of ``res`` into ``out_dir``; returns the files written.

    ``extra_md`` lines end the report; ``extra_files`` (name -> path) are
    copied beside it first, so the report can refer to them.
    """
    from ahrsref.eval.evo import write_evo_zip
    from ahrsref.eval.plots import SCORE_PLOT_NAMES, score_plots
    from ahrsref.eval.recording import write_recording

    with atomic_folder(out_dir) as tmp:  # the folder as a whole: no earlier output is left beside these
        for name, src in (extra_files or {}).items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, tmp / name)
        (tmp / "metrics.json").write_text(json.dumps(res.metrics_json(), indent=2) + "\n", encoding="utf-8")
        (tmp / "details.json").write_text(json.dumps(res.details_json(), indent=2) + "\n", encoding="utf-8")
        plots = [tmp / name for name in SCORE_PLOT_NAMES]
        wait_for_plots = _beside(score_plots, res, tmp)  # drawn on the other core meanwhile
        try:
            try:
                write_recording(res, tmp / "recording.rrd")
            except OSError as exc:  # name the destination, not the temporary
                raise OSError(exc.errno, exc.strerror, str(out_dir / "recording.rrd")) from None
            write_evo_zip(res, tmp / f"{res.estimate}_vs_{res.reference}.zip")
        finally:
            wait_for_plots()
        md = _markdown(res, plots, extra_md or [])
        (tmp / "report.md").write_text(md, encoding="utf-8")
        (tmp / "report.html").write_text(_html(md, [tmp, out_dir]), encoding="utf-8")
        written = [out_dir / f.relative_to(tmp) for f in sorted(tmp.rglob("*")) if f.is_file()]
    return written


def _beside(fn: Callable[..., Any], *args: Any) -> Callable[[], None]:
    """Start ``fn(*args)`` in a forked process (nothing is pickled: the child has the
    parent's memory) and return the function that waits for it. Its warnings are
    warned again here and its exception raised here; a child that dies is a
    RuntimeError. Where fork does not exist: run now, in this process."""
    import multiprocessing

    if "fork" not in multiprocessing.get_all_start_methods():
        fn(*args)
        return lambda: None
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child() -> None:
        error: BaseException | None = None
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                fn(*args)
            except BaseException as exc:  # every failure goes back to the parent
                error = exc
        said = [(str(w.message), w.category) for w in caught]
        try:
            send.send((error, said))
        except Exception:  # an exception that does not pickle
            send.send((RuntimeError(f"{type(error).__name__}: {error}"), said))

    proc = ctx.Process(target=child, daemon=True)
    proc.start()
    send.close()

    def wait() -> None:
        try:
            exc, caught = recv.recv()
        except EOFError:  # the child's end closed with nothing sent: it died (reaped first, for its code)
            proc.join()
            exc, caught = RuntimeError(f"the process drawing the plots died (exit code {proc.exitcode})"), []
        finally:
            recv.close()
            proc.join()
        for message, category in caught:
            warnings.warn(message, category, stacklevel=3)
        if exc is not None:
            raise exc

    return wait


def write_summary(results: list[ScoreResult], out_dir: Path) -> list[Path]:
    """summary.csv and summary.md across runs (like evo_res's table)."""
    import pandas as pd

    rows = summary_rows(results)
    df = pd.DataFrame(rows)
    df.insert(1, "folder", [r.details.get("folder", "") for r in results])
    csv = out_dir / "summary.csv"
    write_text(csv, df.to_csv(index=False))
    cols = ["run", "samples", *[f"{k}_rms" for k in AXES], "pass"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    md = write_text(out_dir / "summary.md", "\n".join(lines) + "\n")
    return [csv, md]


def summary_text(results: list[ScoreResult]) -> str:
    rows = summary_rows(results)
    head = f"{'run':<32} {'samples':>8} {'roll rms':>9} {'pitch rms':>9} {'head rms':>9} {'total rms':>9}  spec"
    out = [head]
    for r in rows:
        out.append(f"{r['run'][:32]:<32} {r['samples']:>8} {fmt(r['roll_rms']):>9} {fmt(r['pitch_rms']):>9} "
                   f"{fmt(r['heading_rms']):>9} {fmt(r['total_rms']):>9}  {'PASS' if r['pass'] else 'FAIL'}")
    vals = np.array([[r['roll_rms'], r['pitch_rms'], r['heading_rms'], r['total_rms']] for r in rows], dtype=float)
    m = np.nanmean(vals, axis=0)
    out.append(f"{'mean':<32} {'':>8} {m[0]:>9.3f} {m[1]:>9.3f} {m[2]:>9.3f} {m[3]:>9.3f}")
    return "\n".join(out)
