"""Binary glTF (GLB) writing, and the per-vertex UV layout glTF needs (split at UV seams)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import atomic_path
from ..mesh import Mesh
from .obj import texture_image


def write_glb(mesh: Mesh, path: Path) -> None:
    """Write one textured mesh as GLB, atomically; vertices split at UV seams (glTF needs
    one UV per vertex)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(_glb_bytes(mesh))


def split_at_seams(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Per-vertex UV layout for formats that need it (glTF, PLY with UVs).

    Returns ``(V2, F2, UV2, vmap)`` where every distinct (vertex, uv) corner pair becomes a
    vertex and ``vmap[i]`` is the original vertex of new vertex ``i``.  Without UVs the mesh
    is returned as is with the identity map.
    """
    if not mesh.has_uv:
        return mesh.V, mesh.F, None, np.arange(mesh.n_vertices)
    k = np.int64(max(len(mesh.UV), 1))
    keys = mesh.F.ravel().astype(np.int64) * k + mesh.FUV.ravel()  # (vertex, uv) as one int64:
    uniq, inv = np.unique(keys, return_inverse=True)  # same order as rows, ~10x faster
    vmap, uv_of = uniq // k, uniq % k
    return mesh.V[vmap], inv.reshape(-1, 3).astype(np.int64), mesh.UV[uv_of], vmap


def _glb_bytes(mesh: Mesh) -> bytes:
    import trimesh

    V2, F2, UV2, _ = split_at_seams(mesh)
    tm = trimesh.Trimesh(V2, F2, process=False, validate=False)
    img = texture_image(mesh)
    if UV2 is not None:
        mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img, metallicFactor=0.0, roughnessFactor=1.0)
        tm.visual = trimesh.visual.TextureVisuals(uv=UV2, material=mat)
    return trimesh.exchange.gltf.export_glb(trimesh.Scene(tm))


