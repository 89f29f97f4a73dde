"""PLY writing: binary little-endian with double coordinates (reading goes through trimesh,
see :mod:`estopmotion.io.trimesh_formats`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import atomic_path
from ..mesh import Mesh


def write_ply(mesh: Mesh, path: Path) -> None:
    """Write positions (``double``) and triangles, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(_ply_bytes(mesh))


def _ply_bytes(mesh: Mesh) -> bytes:
    """Binary little-endian PLY with ``double`` coordinates (trimesh writes ``float``, which
    loses precision on a round trip) and ``int`` triangle lists."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by estopmotion\n"
        f"element vertex {mesh.n_vertices}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {mesh.n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    faces = np.zeros(mesh.n_faces, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = mesh.F
    return header + mesh.V.astype("<f8").tobytes() + faces.tobytes()


