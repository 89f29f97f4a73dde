"""report.html's "Character analysis" section (one entry of :data:`estopmotion.export.report.SECTIONS`).

Shows the ``analysis`` product of the pipeline's ``analyse`` stage (carried in
:attr:`Animation.extras <estopmotion.animation.Animation.extras>`): overlap and scale of
deformation per transition, each part's fits and animation class with the numbers, the
salient points, equation (2.1)'s scores, the best two classes, the dominant class and the
category C1/C2/C3 with the explanation (thesis section 2.2).  Every string is escaped.

The row functions take :meth:`Analysis.to_dict <estopmotion.analysis.character.Analysis.to_dict>`
output (what the stage caches) and return ``(header, rows)`` of plain strings; ``estopmotion
analyse`` prints the same tables as text.  Numbers stand next to every verdict.
"""
from __future__ import annotations

import html
from pathlib import Path

from ..animation import Animation, ExportSettings


def _f(x, nd: int = 3) -> str:
    if x is None:
        return "-"
    try:
        return f"{float(x):.{nd}f}"
    except (TypeError, ValueError):
        return str(x)


def transition_rows(d: dict) -> tuple[list[str], list[list[str]]]:
    """Per transition: exact overlap, its scale class, the alignment, per-part overlaps."""
    names = list(d["parts"])
    head = ["transition", "overlap", "scale", "alignment"] + ([f"{n} overlap" for n in names] if len(names) > 1 else [])
    rows = []
    for t in d["transitions"]:
        ov = t["overlap"]
        al = ov["alignment"]
        r = [f"{d['meshes'][t['source']]} -> {d['meshes'][t['target']]}", _f(ov["overlap"], 4),
             ov["scale_of_deformation"], f"{al['method']} (scale {_f(al['scale'], 4)}, rms {_f(al['rms'], 4)})"]
        if len(names) > 1:
            r += [_f(t["part_overlaps"].get(n)) for n in names]
        rows.append(r)
    return head, rows


def _tolerances(m: dict) -> str:
    """The thresholds the verdict used (raised by the correspondence noise, analysis.motion)."""
    t = m.get("tolerances") or {}
    if not t:
        return "-"
    out = f"{_f(t['rigid'], 3)} / {_f(t['affine'], 3)} / {_f(t['bend'], 1)}"
    return out + (f" (noise {_f(m['noise'], 3)})" if m.get("noise") else "")


def motion_rows(d: dict) -> tuple[list[str], list[list[str]]]:
    """Per transition and part: the fits and the animation class they imply (empty without motion)."""
    head = ["transition", "part", "volume ratio", "rigid res.", "similarity res.", "affine res.", "rotation deg",
            "scale", "volume change", "stretches", "bend deg (net)", "tolerance rigid / affine / bend", "class"]
    rows = []
    for t in d["transitions"]:
        for m in t.get("motions") or []:
            vr = m["volume_ratio"] if m["volume_ratio"] is not None else m["area_ratio"]
            kind = "" if m["volume_ratio"] is not None else " (area)"
            rows.append([f"{t['source']} -> {t['target']}", m["name"], _f(d["parts"][m["name"]]["volume_ratio"]),
                         _f(m["rigid_residual"], 4), _f(m["similarity_residual"], 4), _f(m["affine_residual"], 4),
                         _f(m["rotation_deg"], 1), _f(m["scale"], 4), f"{float(vr) - 1:+.3f}{kind}",
                         ", ".join(_f(s) for s in m["stretches"]), f"{_f(m['bend_deg'], 1)} ({_f(m['net_bend_deg'], 1)})",
                         _tolerances(m), m["animation_label"].split(" -> ")[-1]])
    return head, rows


def part_rows(d: dict) -> tuple[list[str], list[list[str]]]:
    """Per scored part: volume ratio, class, scales, salient points and K_features."""
    head = ["part", "volume ratio", "animation class", "scales of deformation", "salient points", "K_features"]
    rows = [[p["name"], _f(p["volume_ratio"]), p["animation_label"], ", ".join(p["scales"]), str(p["salient_points"]),
             f"{p['k_features']:+d}"] for p in d.get("heuristic_parts") or []]
    return head, rows


def score_lines(d: dict) -> list[str]:
    """Equation (2.1)'s scores, the best two, dominant class, category and the explanation."""
    s = d.get("score")
    if s is None:
        return ["no score (equation 2.1 needs every part's animation class: see the notes)"]
    sc = s["scores"]
    out = ["S_char: " + ", ".join(f"{k} {float(v):.3g}" for k, v in sc.items()),
           f"best two: {' + '.join(s['best_two'])}; dominant class: {s['dominant_label'] or 'none'}; "
           f"category: {s['category'] or 'none'}" + (f" ({s['category_name']})" if s.get("category_name") else "")]
    if s.get("helpers"):
        out.append(f"helpers: {s['helpers']}")
    out += list(s["explanation"])
    return out


def _table(head: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def section(anim: Animation, out_dir: Path, settings: ExportSettings) -> str | None:
    """The HTML of the section, or None when the run has no analysis."""
    d = (anim.extras or {}).get("analysis")
    if not d:
        return None
    out = ["<h2>Character analysis</h2>",
           "<p class='note'>Thesis section 2.2 measured on the registered key poses: overlap = volume(source &amp; "
           "target) / volume(source) after aligning all vertices (exact mesh booleans; small &ge; 0.8, intermediate "
           "&ge; 0.4, else large); each part's rigid / similarity / affine fit residuals (over its RMS radius) and the "
           "animation class they imply; Table 2.2 and equation (2.1) give a score per shape-mapping class and the "
           "category.</p>", _table(*transition_rows(d))]
    head, rows = motion_rows(d)
    if rows:
        out.append(_table(head, rows))
    head, rows = part_rows(d)
    if rows:
        out.append(_table(head, rows))
    sal = d.get("salient_points") or {}
    out.append(f"<p>Salient points on the first pose: {int(sal.get('count', 0))}.</p>")
    out.append("<pre>" + html.escape("\n".join(score_lines(d))) + "</pre>")
    for n in d.get("notes") or []:
        out.append(f"<p class='note'>{html.escape(str(n))}</p>")
    rows = [[pose, c.get("picked", "?"), "; ".join(str(w) for w in c.get("why", []))]
            for pose, c in (d.get("init_choices") or {}).items()]
    if rows:
        out.append("<p>Registration init chosen by <b>auto</b> (inits/auto.py) per pose:</p>")
        out.append(_table(["pose", "picked", "why (measured before registering)"], rows))
    return "\n".join(out)
