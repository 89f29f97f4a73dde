"""Exports of an animation with one connectivity (thesis section 3.3.3, applications).

* :mod:`.gltf`: one GLB with a morph target per frame and a stepped weights animation
  (games, the web, Blender, Unity).
* :mod:`.obj`: a numbered OBJ sequence sharing one MTL and texture.
* :mod:`.usd`: USD with time-sampled points (film pipelines; needs ``usd-core``).
* :mod:`.preview`: contact sheet PNG and playback GIF/MP4 rendered headless.
* :mod:`.report`: a self-contained ``report.html``.

Modules are imported on use so that a missing optional dependency only affects its format.
"""
from __future__ import annotations

FORMATS = ("glb", "obj", "usd")

__all__ = ["FORMATS"]
