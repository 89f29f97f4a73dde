"""Init ``rigid``: the landmark similarity (Umeyama), then non-rigid ICP (thesis Algorithm 2)."""
from __future__ import annotations

from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from ..progress import ProgressFn


def run(source: Mesh, target: Mesh, pairs: LandmarkPairs, options: dict, progress: ProgressFn | None = None):
    """:func:`estopmotion.register.register_meshes` with ``options["register"]`` (or the defaults)."""
    from ..register import register_meshes

    opts = options.get("register")
    kw = {"options": opts} if opts is not None else {}
    return register_meshes(source, target, pairs, progress=progress, **kw)
