"""report.html's interactive 3D viewer: the animation's GLB in three.js, with a frame slider.

One entry of :data:`estopmotion.export.report.SECTIONS` (placed after "Animation").  The
report stays one self-contained file that works offline from ``file://``: the GLB is
embedded (base64), and so are the three.js modules the page needs -- the files the picker
already ships (``picker/static/vendor/``, three.js 0.187.0 from npm, unmodified; nothing is
vendored twice) -- as text that ``data/viewer/viewer.js`` turns into ``blob:`` modules.
The slider shows frame ``i`` by setting the GLB's own animation to key time
``i * hold / fps``; Play runs that animation at its own speed.
"""
from __future__ import annotations

import base64
import html
from pathlib import Path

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


def glb_for_report(anim: Animation, out_dir: Path, settings: ExportSettings) -> bytes:
    """The GLB this run wrote (``OUT/<name>.glb``), or the same built in memory when ``glb`` is not a format."""
    from .gltf import glb_bytes

    path = Path(out_dir) / f"{anim.safe_name}.glb"
    if "glb" in settings.formats and path.is_file():
        return path.read_bytes()
    data, _ = glb_bytes(anim.template, anim.frames, fps=settings.fps, hold=settings.hold, smooth=settings.smooth,
                        frame_names=anim.frame_names(), name=anim.safe_name)
    return data


def section(anim: Animation, out_dir: Path, settings: ExportSettings) -> str | None:
    """The viewer's HTML: a canvas, a frame slider, Play, and the embedded GLB and modules."""
    glb = base64.b64encode(glb_for_report(anim, out_dir, settings)).decode("ascii")
    modules = "\n".join(f'<script type="text/plain" id="{i}">{_script_text((VENDOR / f).read_text("utf-8"))}</script>'
                        for i, f in MODULES.items())
    k = len(anim.frames)
    return "\n".join([
        f"<style>{CSS}</style>",
        "<h2>3D viewer</h2>",
        '<div id="esm-viewer">',
        f'<canvas id="esm-viewer-canvas" aria-label="{html.escape(anim.name)} in 3D"></canvas>',
        '<div class="controls"><button id="esm-play" type="button">Play</button>',
        f'<input id="esm-frame" type="range" min="0" max="{k - 1}" step="1" value="0" aria-label="frame">',
        f'<span id="esm-frame-label">frame 1 / {k}</span></div>',
        '<p class="note" id="esm-viewer-status">Loading the 3D viewer (needs JavaScript and WebGL)...</p>',
        "</div>",
        f'<script type="application/octet-stream" id="esm-glb">{glb}</script>',
        modules,
        f'<script type="module">{_script_text(VIEWER_JS.read_text("utf-8"))}</script>',
    ])
