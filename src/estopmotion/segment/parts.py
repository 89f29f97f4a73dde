"""Parts of a mesh: per-vertex part ids plus names (``estopmotion.parts/1``).

File format (documented in README.md next to the landmarks format)::

    {"format": "estopmotion.parts/1",
     "vertices": 457, "faces": 908, "connectivity": "3f2a...",
     "names": ["body", "propeller"],
     "labels": [0, 0, 1, ...]}

``labels[i]`` is the part of vertex ``i`` (0-based positions in the mesh file as written) and
indexes ``names``; every part has at least one vertex.  ``vertices``, ``faces`` and
``connectivity`` (the first 16 hex digits of the SHA-256 of the faces as little-endian int64)
tie the file to its mesh, so a file made for another mesh with the same vertex count is
rejected instead of silently mislabelling it.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import EStopMotionError, first_few
from ..fileio import read_json, write_json_atomic

FORMAT = "estopmotion.parts/1"


class PartsError(EStopMotionError):
    """A parts file is malformed or belongs to another mesh."""


@dataclass(frozen=True)
class Parts:
    """Per-vertex part ids ``labels`` ``(n,)`` into ``names`` (one name per part)."""

    labels: np.ndarray
    names: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.names)

    def face_labels(self, F: np.ndarray) -> np.ndarray:
        """``(m,)`` part of each face: the majority of its three vertices (the first vertex's on a tie)."""
        L = self.labels[np.asarray(F)]
        same12 = L[:, 1] == L[:, 2]
        return np.where(same12 & (L[:, 0] != L[:, 1]), L[:, 1], L[:, 0])

    def sizes(self) -> np.ndarray:
        return np.bincount(self.labels, minlength=self.count)


def connectivity_digest(F: np.ndarray) -> str:
    """First 16 hex digits of the SHA-256 of the faces (little-endian int64)."""
    return hashlib.sha256(np.ascontiguousarray(F, dtype="<i8").tobytes()).hexdigest()[:16]


def make_parts(labels, names=None) -> Parts:
    """Relabel ``labels`` to ``0..k-1`` in order of first appearance (empty parts dropped); default names ``part0``..."""
    labels = np.asarray(labels, dtype=np.int64).ravel()
    _, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first)
    remap = np.empty(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    new = remap[inv]
    if names is None:
        names = tuple(f"part{i}" for i in range(len(order)))
    else:
        u = np.unique(labels)
        names = tuple(str(names[int(u[j])]) for j in order)
    return Parts(new, names)


def save_parts(path: str | Path, parts: Parts, F: np.ndarray) -> Path:
    """Write ``parts`` of the mesh with faces ``F`` atomically."""
    data = {"format": FORMAT, "vertices": int(len(parts.labels)), "faces": int(len(F)),
            "connectivity": connectivity_digest(F), "names": list(parts.names),
            "labels": [int(x) for x in parts.labels]}
    write_json_atomic(path, data)
    return Path(path)


def parse_parts(data, n_vertices: int, F: np.ndarray, path: str | None = None) -> Parts:
    """Validate the JSON object of a parts file against the mesh ``(n_vertices, F)``."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise PartsError(f"unknown format {got!r}, expected {FORMAT!r}", path)
    names, labels = data.get("names"), data.get("labels")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise PartsError("'names' must be a non-empty list of non-empty strings", path)
    if len(set(names)) != len(names):
        raise PartsError("part names must be distinct", path)
    if not isinstance(labels, list):
        raise PartsError("'labels' must be a list with one part id per vertex", path)
    if data.get("vertices") not in (None, len(labels)) or len(labels) != n_vertices:
        raise PartsError(f"has {len(labels)} vertex labels, the mesh has {n_vertices} vertices: "
                         "a parts file for another mesh (run 'estopmotion segment' on this one)", path)
    if (data.get("faces") is not None and data["faces"] != len(F)) or \
            (data.get("connectivity") is not None and data["connectivity"] != connectivity_digest(F)):
        raise PartsError("was made for another mesh with the same vertex count (its faces differ); "
                         "run 'estopmotion segment' on this mesh", path)
    if not all(isinstance(x, int) and not isinstance(x, bool) for x in labels):
        raise PartsError("'labels' must be integers (part ids)", path)
    lab = np.asarray(labels, dtype=np.int64)
    bad = np.flatnonzero((lab < 0) | (lab >= len(names)))
    if len(bad):
        raise PartsError(f"{len(bad)} vertices have unknown part ids (not 0..{len(names) - 1}), "
                         f"e.g. vertices {first_few(bad)}", path)
    empty = [names[i] for i in np.flatnonzero(np.bincount(lab, minlength=len(names)) == 0)]
    if empty:
        raise PartsError(f"part {empty[0]!r} has no vertex; remove it from 'names'", path)
    return Parts(lab, tuple(names))


def load_parts(path: str | Path, n_vertices: int, F: np.ndarray) -> Parts:
    """Read and validate a parts file against its mesh (vertex count and faces)."""
    path = Path(path)
    data = read_json(path, PartsError, "parts file", '{"format": ..., "names": [...], "labels": [...]}')
    return parse_parts(data, n_vertices, F, str(path))
