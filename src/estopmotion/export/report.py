"""A self-contained ``report.html`` of a reconstruction (every image embedded as base64).

Sections: the animation (contact sheet, playback), per-stage timings, registration quality
per key pose (Hausdorff and Chamfer distance to the scan, landmark residual, iterations and
the energy per iteration as in thesis Figures 5-5/5-6), and interpolation distortion per
frame with its distribution over faces (as thesis Figure 3-13).

Distortion is thesis equation (3.6), ``d = current / initial - 1`` per triangle (area) and per
surface tetrahedron (volume, eq. 3.1), measured for every frame against the key pose that
starts its segment (the "initial" shape of that interpolation), through
:mod:`estopmotion.metrics`.  Key poses themselves are measured against the previous key.
"""
from __future__ import annotations

import base64
import importlib
import html
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings
from ..fileio import write_text_atomic


def frame_distortions(F: np.ndarray, frames: np.ndarray, key_index) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-face area and volume distortion (3.6) of every frame against its segment's start key."""
    from ..metrics import area_distortion, volume_distortion

    keys = sorted(int(k) for k in key_index)
    A, Vd = [], []
    for i in range(len(frames)):
        earlier = [k for k in keys if k < i]
        ref = earlier[-1] if earlier else i  # segment start (a key: the previous key)
        A.append(area_distortion(frames[ref], frames[i], F))
        Vd.append(volume_distortion(frames[ref], frames[i], F))
    return A, Vd


def _fig_png(fig) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    return buf.getvalue()


def _img(data: bytes, mime: str, alt: str, width: str | None = None) -> str:
    style = f' style="max-width:{width}"' if width else ""
    return f'<img alt="{html.escape(alt)}"{style} src="data:{mime};base64,{base64.b64encode(data).decode()}">'


def _flatten_energies(e) -> list[float]:
    out: list[float] = []

    def walk(x):
        if isinstance(x, (list, tuple, np.ndarray)):
            for y in x:
                walk(y)
        elif isinstance(x, dict):
            for k in ("energy", "total", "E"):
                if k in x:
                    walk(x[k])
                    return
        elif x is not None:
            try:
                out.append(float(x))
            except (TypeError, ValueError):
                pass

    walk(e)
    return out


def energy_plot(poses) -> bytes | None:
    from matplotlib.figure import Figure

    curves = [(p.name, _flatten_energies(p.energies)) for p in poses]
    curves = [(n, c) for n, c in curves if c]
    if not curves:
        return None
    fig = Figure(figsize=(6.4, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    for name, c in curves:
        ax.plot(np.arange(1, len(c) + 1), c, marker=".", label=name)
    if all(min(c) > 0 for _, c in curves):
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("NRICP energy")
    ax.set_title("Registration energy per iteration (cf. thesis Figs. 5-5, 5-6)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _fig_png(fig)


def distortion_plots(A: list[np.ndarray], Vd: list[np.ndarray], key_index) -> tuple[bytes, bytes]:
    from matplotlib.figure import Figure

    k = len(A)
    keys = set(int(i) for i in key_index)
    x = np.arange(k)
    am = np.array([np.nanmean(a) for a in A])
    asd = np.array([np.nanstd(a) for a in A])
    vm = np.array([np.nanmean(v) for v in Vd])
    vsd = np.array([np.nanstd(v) for v in Vd])
    fig = Figure(figsize=(6.4, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    ax.errorbar(x, am, yerr=asd, marker="o", ms=3, capsize=2, label="area (mean ± σ)")
    ax.errorbar(x + 0.15, vm, yerr=vsd, marker="s", ms=3, capsize=2, label="volume (mean ± σ)")
    for kk in keys:
        ax.axvline(kk, color="0.8", lw=0.8, zorder=0)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("frame (grey lines: key poses)")
    ax.set_ylabel("relative distortion (3.6)")
    ax.set_title("Distortion per frame against its segment's start key")
    ax.legend(fontsize=8)
    fig.tight_layout()
    per_frame = _fig_png(fig)

    inb = [i for i in range(k) if i not in keys] or list(range(k))
    a_all = np.concatenate([A[i] for i in inb])
    v_all = np.concatenate([Vd[i] for i in inb])
    a_all, v_all = a_all[np.isfinite(a_all)], v_all[np.isfinite(v_all)]
    fig = Figure(figsize=(6.4, 3.4))
    for j, (data, label) in enumerate(((a_all, "area"), (v_all, "volume"))):
        ax = fig.add_subplot(1, 2, j + 1)
        if len(data):
            lo, hi = np.percentile(data, [0.5, 99.5])
            if hi <= lo:
                lo, hi = lo - 1e-3, hi + 1e-3
            ax.hist(np.clip(data, lo, hi), bins=60, density=True, color=("tab:blue", "tab:orange")[j], alpha=0.8)
        ax.set_title(f"{label}: all faces of all in-betweens", fontsize=9)
        ax.set_xlabel("relative distortion")
    fig.suptitle("Distribution of distortions (cf. thesis Fig. 3-13)", fontsize=10)
    fig.tight_layout()
    return per_frame, _fig_png(fig)


def _interpolation(anim: Animation, project=None) -> str:
    """The body of report.html's Interpolation section: distortion per frame and its distribution
    (plots), the in-betweens' table (as thesis Tables 3.1/3.2) and the per-frame table."""
    F, k = anim.template.F, len(anim.frames)
    A, Vd = frame_distortions(F, anim.frames, anim.key_index)
    per_frame, hist = distortion_plots(A, Vd, anim.key_index)
    parts = [f"<p>{_img(per_frame, 'image/png', 'distortion per frame')}</p>",
             f"<p>{_img(hist, 'image/png', 'distortion distribution')}</p>"]
    keys = set(int(i) for i in anim.key_index)
    inb = [i for i in range(k) if i not in keys]
    if inb:
        a_all = np.concatenate([A[i] for i in inb])
        v_all = np.concatenate([Vd[i] for i in inb])
        parts.append("<p>All in-betweens (as thesis Tables 3.1/3.2):</p>")
        parts.append(_table(
            ["character", "faces", "landmarks", "method", "area distortion", "σ", "volume distortion", "σ"],
            [[html.escape(anim.name), str(anim.template.n_faces), _landmark_counts(anim, project), html.escape(str(anim.method)),
              _fmt(np.nanmean(a_all)), _fmt(np.nanstd(a_all)), _fmt(np.nanmean(v_all)), _fmt(np.nanstd(v_all))]]))
    vols = [st.get("volume") if isinstance(st, dict) else None for st in (anim.stats or [])]
    have_vol = len(vols) == k and vols[0] not in (None, 0) and all(v is not None for v in vols)
    rows = []
    for i in range(k):
        row = [f"{i}{' (key)' if i in keys else ''}", _fmt(np.nanmean(A[i])), _fmt(np.nanstd(A[i])),
               _fmt(np.nanmean(Vd[i])), _fmt(np.nanstd(Vd[i]))]
        if have_vol:
            row.append(_fmt(vols[i] / vols[0] - 1.0))
        rows.append(row)
    head = ["frame", "area mean", "area σ", "volume mean", "volume σ"]
    if have_vol:
        head.append("enclosed volume vs frame 0")
    parts.append(_table(head, rows))
    parts.append("<p class='note'>Relative distortion (thesis eq. 3.6) per triangle (area) and per surface "
                 "tetrahedron (volume, eq. 3.1) of every frame against the key pose that starts its segment; "
                 "averages are unweighted over faces, as in thesis Tables 3.1/3.2.</p>")
    return "\n".join(parts)


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return "–"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        x = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x))
    if not np.isfinite(x):
        return "–"
    return f"{x:.{digits}g}"


def _landmark_counts(anim: Animation, project=None) -> str:
    """Landmark pairs per pose (e.g. ``14``, or ``12-14`` when they differ)."""
    import json

    n = [p.landmark_pairs for p in anim.poses if p.landmark_pairs is not None]
    for p in project.poses if project is not None and not n else ():
        try:
            n.append(len(json.loads(Path(p.landmarks).read_text())["pairs"]))
        except (OSError, ValueError, KeyError, TypeError):
            pass
    if not n:
        return "–"
    return str(n[0]) if min(n) == max(n) else f"{min(n)}-{max(n)}"


def _input_rows(anim: Animation, project=None) -> list[list[str]]:
    """Template and per-pose scan / landmark files, from the animation (or the project)."""
    if anim.template_path is not None:
        template, poses = anim.template_path, [(p.name, p.scan, p.landmarks) for p in anim.poses]
    elif project is not None:
        template, poses = project.template, [(p.name, p.scan, p.landmarks) for p in project.poses]
    else:
        return []
    rows = [["template", html.escape(str(template))]]
    rows += [[html.escape(n), html.escape(f"{s}  |  landmarks: {lm}")] for n, s, lm in poses]
    return rows


def _table(head: list[str], rows: list[list], cls: str | None = None) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    attr = f' class="{cls}"' if cls else ""
    return f"<table{attr}><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1100px;color:#222;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #ddd;padding-bottom:.2em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:right}
th{background:#f4f1ec}td:first-child,th:first-child{text-align:left}img{max-width:100%;border:1px solid #eee}
.note{color:#555;font-size:.92em}.warn{color:#a33}table.text td{text-align:left}
"""


@dataclass(frozen=True)
class ReportSection:
    """An extra section of report.html (one entry of :data:`SECTIONS`).

    ``section`` is ``"module:function"`` with ``section(anim, out_dir, settings) -> str | None``
    returning HTML (user-given names escaped with :func:`html.escape`; images embedded as data
    URIs, the report stays one self-contained file), None to leave it out; it is placed after the
    built-in section named ``after`` (``animation``, ``registration``, ``interpolation``,
    ``inputs``).
    """

    name: str
    section: str
    after: str = "registration"

    def render(self, anim: Animation, out_dir: Path, settings: ExportSettings) -> str | None:
        mod, fn = self.section.split(":")
        return getattr(importlib.import_module(mod), fn)(anim, out_dir, settings)


#: Extra report sections, one entry each (a 3D viewer, a fit map, the character analysis...):
#: a new section is one function in its own module plus one entry here.
SECTIONS: list[ReportSection] = [
    ReportSection("viewer", "estopmotion.export.viewer:section", after="animation"),
    ReportSection("fit", "estopmotion.export.fitmap:section"),  # fit, fold guard and fit map per pose (issue 12)
    ReportSection("analysis", "estopmotion.export.analysis_section:section", after="registration"),
]


#: Where :func:`write_report` finds pieces another process rendered beforehand (``anim.extras[PARTS_KEY]``:
#: part name -> HTML from :func:`part`; a batch renders them beside the previews, :mod:`~estopmotion.pipeline.batch`).
PARTS_KEY = "report parts"
#: The pieces of report.html that :func:`part` renders alone, heaviest first: a section of
#: :data:`SECTIONS` by name (the fit maps), the energy plot, the Interpolation section's body
#: (its two plots and the per-frame distortions, :func:`frame_distortions`, 0.65 s alone).  Their
#: matplotlib figures are ~85 % of the report's CPU (cheburashka 13k faces: fit maps 36 %,
#: distortion 31 %, energy 17 %, profiled).
PARTS = ("fit", "energy", "distortion")


def part(name: str, anim: Animation, base: Path, settings: ExportSettings, *, project=None) -> str:
    """One of :data:`PARTS` as the HTML ``write_report`` puts in its place (``""``: nothing to show);
    the same bytes whichever process renders it (``project``: as :func:`write_report`'s)."""
    if name == "energy":
        ep = energy_plot(anim.poses)
        return f"<p>{_img(ep, 'image/png', 'energy per iteration')}</p>" if ep else ""
    if name == "distortion":
        return _interpolation(anim, project)
    sec = next((s for s in SECTIONS if s.name == name), None)
    if sec is None:
        raise ValueError(f"no report part {name!r}: one of {', '.join(PARTS)}")
    return sec.render(anim, base, settings) or ""


def _part(name: str, anim: Animation, base: Path, settings: ExportSettings, **kw) -> str:
    """:func:`part`, or what another process rendered for it (``anim.extras[PARTS_KEY]``)."""
    done = (anim.extras or {}).get(PARTS_KEY) or {}
    return done[name] if name in done else part(name, anim, base, settings, **kw)


def _extra(after: str, anim: Animation, base: Path, settings: ExportSettings) -> list[str]:
    out = []
    for sec in SECTIONS:
        if sec.after == after:
            h = _part(sec.name, anim, base, settings) if sec.name in PARTS else sec.render(anim, base, settings)
            if h:
                out.append(h)
    return out


def write_report(
    anim: Animation,
    path: str | Path,
    *,
    images: dict | None = None,
    base: str | Path | None = None,
    settings: ExportSettings | None = None,
    project=None,
    warnings: list[str] | None = None,
) -> Path:
    """Write the HTML report of an :class:`~estopmotion.animation.Animation` atomically.

    ``images``: preview key -> path relative to ``base`` (embedded); ``project``: optional,
    for animations that do not carry their input files (``anim.template_path``).
    """
    path = Path(path)
    base = Path(base) if base is not None else path.parent
    images = images or {}
    k = len(anim.frames)
    settings = settings if settings is not None else ExportSettings()
    fps, hold = settings.fps, settings.hold
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(anim.name)} – E-StopMotion report</title>",
             f"<style>{CSS}</style></head><body>",
             f"<h1>{html.escape(anim.name)}: reconstruction report</h1>",
             f"<p>{len(anim.poses)} key poses, {k} frames, template {anim.template.n_vertices} vertices / "
             f"{anim.template.n_faces} faces; playback {fps:g} fps on {'ones' if hold == 1 else 'twos' if hold == 2 else f'{hold}s'}"
             f" = {k * hold / fps:.2f} s; interpolation <b>{html.escape(str(anim.method))}</b>.</p>"]
    align_note = {
        "similarity": "Every registered key pose was moved into the first pose's frame by the least-squares "
                      "similarity (rotation, translation, uniform scale; Umeyama) of all its vertices onto the first "
                      "registered pose, so a turntable offset between scans does not make the animation jump.",
        "rigid": "Every registered key pose was moved into the first pose's frame by the least-squares rigid "
                 "motion of all its vertices onto the first registered pose.",
        "none": "Key poses were used in their own scan's coordinates (no alignment).",
    }.get(anim.align, "")
    parts.append(f"<p class='note'>{align_note} All outputs are in the first scan's coordinates and units.</p>")
    for w in warnings or []:
        parts.append(f"<p class='warn'>warning: {html.escape(w)}</p>")

    parts.append("<h2>Animation</h2>")
    for key, alt in (("contact_sheet", "contact sheet of key poses (red) and in-betweens"), ("playback_gif", "playback")):
        rel = images.get(key)
        if rel and (base / rel).exists():
            mime = "image/gif" if rel.endswith(".gif") else "image/png"
            parts.append(f"<p>{_img((base / rel).read_bytes(), mime, alt)}</p>")

    parts += _extra("animation", anim, base, settings)

    parts.append("<h2>Stages</h2>")
    # every stage that ran, in the pipeline's order (the order it filled the timings in)
    rows = [] if "clean" in anim.timings else [["clean", "not run (no [clean] section)"]]
    rows += [[st, _fmt(sec, 3)] for st, sec in anim.timings.items()]
    parts.append(_table(["stage", "seconds"], rows))
    parts.append("<p class='note'>Seconds as measured when the stage ran (a stage reused from the cache keeps its "
                 "original time).</p>")

    parts.append("<h2>Registration</h2>")
    rows = []
    for p in anim.poses:
        rows.append([html.escape(p.name), f"{p.scan_vertices} / {p.scan_faces}", _fmt(p.hausdorff), _fmt(p.chamfer),
                     _fmt(p.landmark_residual), _fmt(p.iterations), _fmt(p.seconds, 3),
                     _fmt(p.alignment.get("scale")), _fmt(p.alignment.get("rms"))])
    parts.append(_table(["pose", "scan V / F", "Hausdorff", "Chamfer", "landmark residual", "iterations", "seconds",
                         "align scale", "align rms"], rows))
    parts.append("<p class='note'>Hausdorff and Chamfer: point-to-surface distances between the registered template "
                 "and its scan; landmark residual: mean distance of the landmark vertices to their targets; all three "
                 "in the scan's unit box (fractions of its longest bounding-box side, as the thesis reports them). "
                 "align rms: residual of the alignment onto the first pose in scan units (the shape change between "
                 "the poses, not an error).</p>")
    ep = _part("energy", anim, base, settings)
    if ep:
        parts.append(ep)

    parts += _extra("registration", anim, base, settings)

    parts.append("<h2>Interpolation</h2>")
    parts.append(_part("distortion", anim, base, settings, project=project))

    parts += _extra("interpolation", anim, base, settings)

    if anim.clean_reports:
        parts.append("<h2>Cleanup</h2>")
        for role, rep in anim.clean_reports.items():
            parts.append(f"<h3>{html.escape(role)}</h3><pre>{html.escape(str(rep))[:4000]}</pre>")

    inputs = _input_rows(anim, project)
    if inputs:
        parts.append("<h2>Inputs</h2>")
        parts.append(_table(["role", "file"], inputs, cls="text"))
    parts += _extra("inputs", anim, base, settings)
    parts.append("<p class='note'>Written by estopmotion.</p></body></html>\n")
    write_text_atomic(path, "\n".join(parts))
    return path


def planned(name: str, template, settings: ExportSettings) -> list[str]:
    """What :func:`write` writes into OUT."""
    return ["report.html"]


def write(animation: Animation, out_dir: str | Path, settings: ExportSettings) -> list[Path]:
    """Export step ``report``: ``OUT/report.html``, embedding the previews when they were written."""
    from .preview import PREVIEW_FILES

    out = Path(out_dir)
    images = {k: v for k, v in PREVIEW_FILES.items() if settings.preview and (out / v).is_file()}
    return [write_report(animation, out / "report.html", images=images, base=out, settings=settings,
                         warnings=list(animation.warnings))]
