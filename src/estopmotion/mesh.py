"""The Mesh value: positions, triangles, per-corner UVs and a material.

Vertex identity is the file's own: an OBJ's vertices are its ``v`` lines in order and are
never split along UV or normal seams.  UVs are kept per face corner (``UV`` + ``FUV``), so
any mesh with the template's connectivity can be written back textured with
:meth:`Mesh.with_vertices`.

Reading and writing files is :mod:`estopmotion.io` (``load_mesh``, ``save_mesh``), checking
meshes :mod:`estopmotion.validate` (``check_basic``, ``require``, ``diagnose``).  Their old
names here keep working for one release through a lazy module ``__getattr__`` (nothing in
the package uses them).
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MeshError


@dataclass(frozen=True, eq=False)
class Material:
    """A single diffuse material: colour and an optional texture image file."""

    name: str = "material0"
    diffuse: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: Path | None = None  # absolute path of the image file, if it exists on disk
    image: object | None = field(default=None, repr=False)  # PIL image when only in memory


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh with optional per-corner texture coordinates.

    Attributes:
        V: ``(n, 3) float64`` vertex positions, in the coordinates and units of the file
            (after the file's own node transform, see ``transform``).
        F: ``(m, 3) int64`` triangles, counter-clockwise seen from outside.
        UV: ``(k, 2) float64`` texture coordinates, or None.
        FUV: ``(m, 3) int64`` index into ``UV`` per face corner, or None.
        material: the diffuse material and texture, or None.
        path: the file the mesh came from, for error messages.
        transform: ``4x4`` matrix that was applied to the file's raw coordinates to obtain
            ``V`` (identity except for glTF node transforms).
        units: the unit the file declares (glTF: ``"m"``), or None when the format has none.
    """

    V: np.ndarray
    F: np.ndarray
    UV: np.ndarray | None = None
    FUV: np.ndarray | None = None
    material: Material | None = None
    path: str | None = None
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    units: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "V", np.ascontiguousarray(self.V, dtype=np.float64))
        object.__setattr__(self, "F", np.ascontiguousarray(self.F, dtype=np.int64))
        if self.UV is not None:
            object.__setattr__(self, "UV", np.ascontiguousarray(self.UV, dtype=np.float64))
            object.__setattr__(self, "FUV", np.ascontiguousarray(self.FUV, dtype=np.int64))

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.F.shape[0])

    @property
    def has_uv(self) -> bool:
        return self.UV is not None and self.FUV is not None

    @property
    def name(self) -> str:
        return self.path if self.path else "<mesh>"

    def with_vertices(self, V: np.ndarray, path: str | None = None) -> "Mesh":
        """The same connectivity, UVs and material with new vertex positions."""
        V = np.asarray(V, dtype=np.float64)
        if V.shape != self.V.shape:
            raise MeshError(f"new vertices have shape {V.shape}, expected {self.V.shape}", self.path)
        return dataclasses.replace(self, V=V, path=path if path is not None else self.path)

    def same_connectivity(self, other: "Mesh") -> bool:
        return self.V.shape == other.V.shape and np.array_equal(self.F, other.F)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` with exactly these vertices and faces (no processing)."""
        import trimesh

        return trimesh.Trimesh(self.V, self.F, process=False, validate=False)


# ----------------------------------------------------------------------------------------
# names that moved (deprecated here; kept for one release)

_MOVED = {
    **dict.fromkeys(("load_mesh", "save_mesh", "READ_FORMATS", "WRITE_FORMATS", "FORMATS"), "estopmotion.io"),
    **dict.fromkeys(("texture_image", "write_material"), "estopmotion.io.obj"),
    "split_at_seams": "estopmotion.io.glb",
    **dict.fromkeys(("check_basic", "check_arrays", "degenerate_faces", "require", "diagnose"), "estopmotion.validate"),
}


def __getattr__(name: str):
    """PEP 562: forward a name that moved to its new module, imported on first use (so
    importing this module never imports :mod:`estopmotion.io`, which imports it)."""
    target = _MOVED.get(name)
    if target is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(target), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MOVED))
