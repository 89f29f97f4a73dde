"""report.html's interactive 3D viewer: the animation's GLB in three.js, with a frame slider.

One entry of :data:`estopmotion.export.report.SECTIONS` (placed after "Animation").  The
report stays one self-contained file that works offline from ``file://``: the GLB is
embedded, and so are the three.js modules the page needs -- the files the picker already
ships (``picker/static/vendor/``, three.js 0.187.0 from npm, unmodified; nothing is vendored
twice) -- which ``data/viewer/viewer.js`` turns into ``blob:`` modules.  Both are embedded
gzip-compressed and base64-encoded (:func:`_packed`) and unpacked by the browser's own
``DecompressionStream``: the modules shrink from 2.3 MB of text to 0.6 MB, the demo's report
from ~5 MB to ~3 MB (docs/benchmarks.md, "Report size").
The slider shows frame ``i`` by setting the GLB's own animation to key time
``i * hold / fps``; Play runs that animation at its own speed.

When the key poses carry a fit map (``PoseResult.face_distance``, each registered face's
distance to its scan in the scan's unit box, from the parts issue's fit metrics), a "Fit map"
switch colours the mesh by it: frame ``i`` shows the map of the last key pose at or before
``i``, per vertex the mean of its faces' distances, on the fit map's fixed colour scale.
"""
from __future__ import annotations

import base64
import gzip
import html
import json
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings

VENDOR = Path(__file__).resolve().parents[1] / "picker" / "static" / "vendor"
VIEWER_JS = Path(__file__).resolve().parents[1] / "data" / "viewer" / "viewer.js"

#: element id -> vendored three.js file (relative to :data:`VENDOR`)
MODULES = {
    "esm-three-core": "three.core.js",
    "esm-three": "three.module.js",
    "esm-three-bgu": "addons/utils/BufferGeometryUtils.js",
    "esm-three-sku": "addons/utils/SkeletonUtils.js",
    "esm-three-gltf": "addons/loaders/GLTFLoader.js",
    "esm-three-orbit": "addons/controls/OrbitControls.js",
}

CSS = ("#esm-viewer{margin:.6em 0}#esm-viewer-canvas{width:100%;height:420px;display:block;border:1px solid #ddd;"
       "background:#f4f1ec;touch-action:none}#esm-viewer .controls{display:flex;gap:.8em;align-items:center;"
       "margin:.4em 0}#esm-frame{flex:1}")


def _script_text(code: str) -> str:
    """Code safe inside a ``<script type="text/plain">`` (no end tag or comment opener in it)."""
    return code.replace("</script", "<\\/script").replace("<!--", "<\\!--")


def _packed(data: bytes) -> str:
    """``data`` gzip-compressed (level 9, no timestamp: the same bytes give the same text) in
    base64, for a ``<script type="application/gzip">`` element that ``viewer.js`` unpacks."""
    return base64.b64encode(gzip.compress(data, compresslevel=9, mtime=0)).decode("ascii")


def _json_in_script(text: str) -> str:
    """JSON safe inside a ``<script>`` element (whose content is not HTML-decoded): ``<``, ``>``
    and ``&`` as JSON's own ``\\u`` escapes, which ``JSON.parse`` turns back."""
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def glb_for_report(anim: Animation, out_dir: Path, settings: ExportSettings) -> bytes:
    """The GLB this run wrote (``OUT/<name>.glb``), or the same built in memory when ``glb`` is not a format."""
    from .gltf import glb_bytes

    path = Path(out_dir) / f"{anim.safe_name}.glb"
    if "glb" in settings.formats and path.is_file():
        return path.read_bytes()
    data, _ = glb_bytes(anim.template, anim.frames, fps=settings.fps, hold=settings.hold, smooth=settings.smooth,
                        frame_names=anim.frame_names(), name=anim.safe_name)
    return data


#: top of the fit map's colour scale (scan unit box) when the fit-map module does not give one
FIT_SCALE_MAX = 0.05


def _fit_ramp(d: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] for distances: the fit map's own scale (``export.fitmap``) when it exists."""
    try:
        from .fitmap import face_colors  # the report's fit-map section (parts issue), one scale for both
    except ImportError:
        from matplotlib import colormaps

        t = np.clip(np.nan_to_num(d, nan=FIT_SCALE_MAX) / FIT_SCALE_MAX, 0.0, 1.0)
        return colormaps["inferno_r"](0.08 + 0.92 * t)[:, :3]
    return face_colors(d)


def fit_colors(anim: Animation) -> list[dict]:
    """Per key pose with a fit map: its frame, name and ``(n_glb, 3)`` uint8 colours (GLB vertex order)."""
    from ..io import split_at_seams

    F = anim.template.F
    keyed = [(int(k), p) for k, p in zip(anim.key_index, anim.poses)
             if getattr(p, "face_distance", None) is not None and len(p.face_distance) == len(F)]
    if not keyed:
        return []
    vmap = split_at_seams(anim.template)[3]
    count = np.bincount(F.ravel(), minlength=anim.template.n_vertices).astype(np.float64)
    out = []
    for frame, p in keyed:
        d = np.asarray(p.face_distance, dtype=np.float64)
        per_vertex = np.bincount(F.ravel(), weights=np.repeat(d, 3), minlength=len(count)) / np.maximum(count, 1)
        rgb = (np.clip(_fit_ramp(per_vertex[vmap]), 0, 1) * 255 + 0.5).astype(np.uint8)
        out.append({"frame": frame, "name": p.name, "rgb": rgb})
    return out


def section(anim: Animation, out_dir: Path, settings: ExportSettings) -> str | None:
    """The viewer's HTML: a canvas, a frame slider, Play, and the embedded GLB and modules."""
    glb = _packed(glb_for_report(anim, out_dir, settings))
    modules = "\n".join(f'<script type="application/gzip" id="{i}">{_packed((VENDOR / f).read_bytes())}</script>'
                        for i, f in MODULES.items())
    k = len(anim.frames)
    fits = fit_colors(anim)
    fit_json = json.dumps([{"frame": f["frame"], "name": f["name"], "rgb": base64.b64encode(f["rgb"].tobytes()).decode()}
                           for f in fits])
    fit_switch = ('<label title="Colour by each key pose\'s distance to its scan (fit map)">'
                  '<input type="checkbox" id="esm-fit"> Fit map <span id="esm-fit-label"></span></label>'
                  if fits else "")
    return "\n".join([
        f"<style>{CSS}</style>",
        "<h2>3D viewer</h2>",
        '<div id="esm-viewer">',
        f'<canvas id="esm-viewer-canvas" aria-label="{html.escape(anim.name)} in 3D"></canvas>',
        '<div class="controls"><button id="esm-play" type="button">Play</button>',
        f'<input id="esm-frame" type="range" min="0" max="{k - 1}" step="1" value="0" aria-label="frame">',
        f'<span id="esm-frame-label">frame 1 / {k}</span>{fit_switch}</div>',
        '<p class="note" id="esm-viewer-status">Loading the 3D viewer (needs JavaScript and WebGL)...</p>',
        "</div>",
        f'<script type="application/gzip" id="esm-glb">{glb}</script>',
        f'<script type="application/json" id="esm-fit-data">{_json_in_script(fit_json)}</script>',
        modules,
        f'<script type="module">{_script_text(VIEWER_JS.read_text("utf-8"))}</script>',
    ])
