"""PLY, STL, OFF, GLB and glTF read through trimesh, as ``Mesh`` values.

Vertex order is the file's (``process=False``); STL stores a triangle soup, so its vertices
are merged by position.  glTF node transforms are applied and recorded (``Mesh.transform``),
and glTF's metres recorded as ``units``.  A UTF-8 byte-order mark before a text header (ASCII
PLY, OFF, ASCII STL, glTF) is skipped; trimesh itself would reject the file.
"""
from __future__ import annotations

import io
import logging
import warnings
from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..fileio import UTF8_BOM, read_input_bytes
from ..mesh import Material, Mesh
from .sniff import check_stl, check_text_header, has_bom

# trimesh logs parser fallbacks as warnings with tracebacks; with no handler anywhere Python
# prints them to stderr, which would break the CLI's one-line errors.  A library's logger
# gets a NullHandler (records still propagate to any handler the application configures).
logging.getLogger("trimesh").addHandler(logging.NullHandler())


def read_stl(path: Path) -> Mesh:
    check_stl(path)
    return read_with_trimesh(path, ".stl")


def read_text_header_format(path: Path) -> Mesh:
    """OFF and glTF: the text header is checked first (see :func:`sniff.check_text_header`)."""
    suffix = path.suffix.lower()
    check_text_header(path, suffix)
    return read_with_trimesh(path, suffix)


def read_ply(path: Path) -> Mesh:
    return read_with_trimesh(path, ".ply")


def read_glb(path: Path) -> Mesh:
    return read_with_trimesh(path, ".glb")


def _trimesh_load(path: Path, suffix: str):
    import trimesh

    force = "scene" if suffix in (".glb", ".gltf") else None
    if suffix != ".glb" and has_bom(path):  # text after a byte-order mark: hand trimesh the rest
        data = read_input_bytes(path, MeshError)[len(UTF8_BOM):]
        resolver = trimesh.resolvers.FilePathResolver(str(path))
        return trimesh.load(io.BytesIO(data), file_type=suffix[1:], resolver=resolver, process=False, force=force)
    return trimesh.load(str(path), process=False, force=force)


def read_with_trimesh(path: Path, suffix: str) -> Mesh:
    """Any format trimesh reads, as a ``Mesh`` (see the module docstring)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        # garbage numbers make trimesh's casts and normals warn: the checks below decide
        warnings.simplefilter("ignore")
        return _to_mesh(path, suffix, _trimesh_load(path, suffix))


def _to_mesh(path: Path, suffix: str, loaded) -> Mesh:
    import trimesh

    transform = np.eye(4)
    units = None
    if isinstance(loaded, trimesh.Scene):
        units = "m"  # glTF 2.0 specifies metres
        items = []
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            geom = loaded.geometry[gname]
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                items.append((T, geom))
        if not items:
            raise MeshError("contains no triangles", path)
        if len(items) == 1:
            transform, tm = items[0]
            tm = tm.copy()
            tm.apply_transform(transform)
        else:
            parts = []
            for T, geom in items:
                g = geom.copy()
                g.apply_transform(T)
                parts.append(g)
            tm = trimesh.util.concatenate(parts)
    else:
        tm = loaded
    if not isinstance(tm, trimesh.Trimesh):
        raise MeshError(f"contains no triangle surface (got {type(tm).__name__})", path)
    if suffix == ".stl":
        tm.merge_vertices()  # STL stores a triangle soup: vertex identity is position
    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    UV = FUV = None
    material = None
    vis = getattr(tm, "visual", None)
    if vis is not None and getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None:
        uv = np.asarray(vis.uv, dtype=np.float64)
        if len(uv) == len(V):
            UV, FUV = uv[:, :2].copy(), F.copy()
        mat = getattr(vis, "material", None)
        img = getattr(mat, "image", None) if mat is not None else None
        if img is None and mat is not None:
            img = getattr(mat, "baseColorTexture", None)
        if mat is not None:
            material = Material(name=getattr(mat, "name", None) or "material0", image=img)
    return Mesh(V, F, UV, FUV, material, path=str(path), transform=transform, units=units)


