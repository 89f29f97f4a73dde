"""Mesh validation: the invariants every stage relies on and the ones a stage states.

``check_basic`` (faces present, finite coordinates, indices in range) runs on every load;
``require`` checks what a stage needs (closed, manifold, non-degenerate, one component);
``diagnose`` counts everything later stages would reject, for ``estopmotion check``.
Every problem is a :class:`~estopmotion.errors.MeshError` naming the file, the count and
the first offending elements.

Foundation layer: imports only :mod:`estopmotion.mesh`, :mod:`estopmotion.geometry` and
:mod:`estopmotion.errors`.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MeshError, first_few
from .mesh import Mesh


# ----------------------------------------------------------------------------------------
# the file's own numbering, for messages an artist can act on


@dataclass(frozen=True)
class FileFaces:
    """Where each triangle of a mesh comes from in its file, as the file counts.

    Attributes:
        face: ``(m,) int64`` the file's face number of every triangle, from 1 (a polygon's
            fan triangles share its number).
        line: ``(m,) int64`` the line of that face, from 1.
        text: the text of every face line, by face number - 1.
        vertex_base: what the file calls vertex 0 (OBJ: 1).
    """

    face: np.ndarray
    line: np.ndarray
    text: list[str]
    vertex_base: int = 1


# file suffix -> function(mesh) giving its FileFaces, or None when the mesh is no longer the
# file's (edited, cleaned).  estopmotion.io registers one per format whose users see indices
# (OBJ); this module imports nothing above it.
_LOCATORS: dict[str, Callable[[Mesh], FileFaces | None]] = {}


def register_locator(suffix: str, locate: Callable[[Mesh], FileFaces | None]) -> None:
    """Let messages about meshes read from ``suffix`` files quote the file's numbering."""
    _LOCATORS[suffix.lower()] = locate


def file_faces(mesh: Mesh) -> FileFaces | None:
    """The file numbering of ``mesh``'s triangles, or None (no file, or not the file's)."""
    locate = _LOCATORS.get(Path(mesh.path).suffix.lower()) if mesh.path else None
    if locate is None:
        return None
    try:
        return locate(mesh)
    except Exception:  # only decorates a message: never turn a user error into a crash
        return None


def _in_file(mesh: Mesh, tris: np.ndarray, say: Callable[[int, int], str], k: int = 3) -> str:
    """``"; in the file (1-based, as it counts): face 3 (line 12: 'f 1 1 2') <say>, ..."`` for
    the first ``k`` file faces among triangles ``tris``, or "" when the file cannot tell.

    ``say(t, base)`` describes triangle ``t`` with vertex numbers offset by ``base``.
    """
    ff = file_faces(mesh)
    if ff is None or not len(tris):
        return ""
    shown: dict[int, int] = {}
    for t in np.asarray(tris).tolist():
        shown.setdefault(int(ff.face[t]), t)
        if len(shown) == k:
            break
    items = [f"face {f} (line {ff.line[t]}: '{ff.text[f - 1]}') {say(t, ff.vertex_base)}" for f, t in shown.items()]
    more = ", ..." if len(np.unique(ff.face[tris])) > k else ""
    base = "1-based" if ff.vertex_base == 1 else f"from {ff.vertex_base}"
    return f" (triangles counted from 0); in the file ({base}, as it counts): {', '.join(items)}{more}"


def _vertices_in_file(mesh: Mesh, items: list) -> str:
    """``" (as the file numbers vertices, from 1: [(1, 2)])"`` for vertex ids or id pairs
    quoted from 0, or "" when the mesh is not its file's."""
    ff = file_faces(mesh)
    if ff is None:
        return ""
    b = ff.vertex_base
    shifted = [tuple(v + b for v in x) if isinstance(x, tuple) else int(x) + b for x in items]
    return f" (as the file numbers vertices, from {b}: {first_few(shifted)})"


def _repeats_vertex(F: np.ndarray) -> np.ndarray:
    """``(m,) bool``: the triangle names one vertex twice."""
    return (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])


def _repeated(F: np.ndarray, t: int, base: int) -> str:
    a, b, c = F[t].tolist()
    r = a if a in (b, c) else b
    return f"repeats vertex {r + base}"




def _count(n: int, singular: str, plural: str) -> str:
    return f"{n} {singular if n == 1 else plural}"


def check_basic(mesh: Mesh) -> None:
    """Raise :class:`MeshError` unless the mesh has faces, finite coordinates, indices in range."""
    p = mesh.path
    if mesh.V.ndim != 2 or mesh.V.shape[1] != 3:
        raise MeshError(f"vertices have shape {mesh.V.shape}, expected (n, 3)", p)
    if mesh.F.ndim != 2 or mesh.F.shape[1] != 3:
        raise MeshError(f"faces have shape {mesh.F.shape}, expected (m, 3)", p)
    if len(mesh.V) == 0:
        raise MeshError("mesh has no vertices", p)
    if len(mesh.F) == 0:
        raise MeshError("mesh has no faces", p)
    bad = np.flatnonzero(~np.isfinite(mesh.V).all(axis=1))
    if len(bad):
        raise MeshError(f"{_count(len(bad), 'vertex has', 'vertices have')} NaN or infinite coordinates, first {first_few(bad)}", p)
    out = np.flatnonzero(((mesh.F < 0) | (mesh.F >= len(mesh.V))).any(axis=1))
    if len(out):
        raise MeshError(
            f"{_count(len(out), 'face indexes', 'faces index')} vertices out of range 0..{len(mesh.V) - 1}, "
            f"first {first_few(out)}"
            + _in_file(mesh, out, lambda t, b: f"refers to a vertex outside {b}..{len(mesh.V) - 1 + b}"), p
        )


def check_arrays(V, F, name: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`check_basic` for bare arrays: returns contiguous ``(V float64, F int64)``.

    ``name`` (e.g. ``"key 1"``, ``"target mesh"``) stands where a file name would in the error.
    """
    m = Mesh(V, F, path=name)
    check_basic(m)
    return m.V, m.F


def degenerate_faces(V: np.ndarray, F: np.ndarray, rel_area: float = 1e-12) -> np.ndarray:
    """Indices of faces with a repeated vertex or area below ``rel_area * diag^2``."""
    from .geometry import face_areas

    rep = _repeats_vertex(F)
    diag = float(np.linalg.norm(V.max(0) - V.min(0))) if len(V) else 0.0
    small = face_areas(V, F) <= rel_area * diag * diag
    return np.flatnonzero(rep | small)


def require(
    mesh: Mesh,
    *,
    closed: bool = False,
    manifold: bool = False,
    non_degenerate: bool = False,
    single_component: bool = False,
) -> None:
    """Raise :class:`MeshError` if the mesh violates any requirement a stage states.

    ``closed`` implies ``manifold``: every edge must have exactly two faces.
    """
    from . import geometry as g

    check_basic(mesh)
    p = mesh.path
    F = mesh.F
    if non_degenerate:
        deg = degenerate_faces(mesh.V, F)
        if len(deg):
            rep = _repeats_vertex(F)
            raise MeshError(
                f"{_count(len(deg), 'degenerate (zero-area) face', 'degenerate (zero-area) faces')}, first {first_few(deg)}"
                + _in_file(mesh, deg, lambda t, b: _repeated(F, t, b) if rep[t] else "has zero area")
                + "; remove them or run 'estopmotion clean'", p)
    if manifold or closed:
        rep = np.flatnonzero(_repeats_vertex(F))
        if len(rep):  # not a triangle at all: its "edges" would be reported as non-manifold
            raise MeshError(
                f"{_count(len(rep), 'face repeats', 'faces repeat')} a vertex (degenerate, a triangle needs three "
                f"different vertices), first {first_few(rep)}" + _in_file(mesh, rep, lambda t, b: _repeated(F, t, b))
                + "; remove them or run 'estopmotion clean'", p)
        topo = g.edge_topology(F)
        nm = np.flatnonzero(topo.edge_face_count > 2)
        if len(nm):
            pairs = [tuple(e) for e in topo.edges[nm[:5]].tolist()]
            raise MeshError(f"{_count(len(nm), 'non-manifold edge', 'non-manifold edges')} (more than two faces), "
                            f"first {first_few(pairs)}" + _vertices_in_file(mesh, pairs), p)
        nmv = g.nonmanifold_vertices(F, len(mesh.V))
        if len(nmv):
            raise MeshError(f"{_count(len(nmv), 'non-manifold vertex', 'non-manifold vertices')} (bow-tie), "
                            f"first {first_few(nmv)}" + _vertices_in_file(mesh, nmv[:5].tolist()), p)
    if closed:
        topo = g.edge_topology(mesh.F)
        bnd = np.flatnonzero(topo.edge_face_count == 1)
        if len(bnd):
            loops = g.boundary_loops(mesh.F)
            raise MeshError(
                f"surface is not closed: {len(bnd)} boundary edges in {len(loops)} holes "
                f"(first edges {first_few([tuple(e) for e in topo.edges[bnd[:5]].tolist()])}"
                f"{_vertices_in_file(mesh, [tuple(e) for e in topo.edges[bnd[:5]].tolist()])}); "
                "run 'estopmotion clean' first",
                p,
            )
    if single_component:
        n = g.connected_components(mesh.F, len(mesh.V))[0]
        if n > 1:
            raise MeshError(f"mesh has {n} separate components, expected one", p)


def diagnose(mesh: Mesh) -> dict:
    """What later stages would reject, as counts (used by ``estopmotion check``).

    Keys: vertices, faces, unreferenced_vertices, duplicate_faces, degenerate_faces,
    boundary_edges, holes, nonmanifold_edges, nonmanifold_vertices, components, genus
    (closed single component only, else None), volume, inverted (closed with negative
    volume), inconsistent_winding (interior edges traversed the same way by both faces),
    and ``problems``: a list of one-line descriptions.
    """
    from . import geometry as g

    V, F = mesh.V, mesh.F
    topo = g.edge_topology(F)
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    S = np.sort(F, axis=1)
    S = S[np.lexsort((S[:, 2], S[:, 1], S[:, 0]))]  # rows sorted: duplicates are neighbours
    dup = int((S[1:] == S[:-1]).all(axis=1).sum()) if len(S) else 0
    deg = degenerate_faces(V, F)
    nbnd = int((topo.edge_face_count == 1).sum())
    nnm = int((topo.edge_face_count > 2).sum())
    nmv = g.nonmanifold_vertices(F, len(V)) if nnm == 0 else np.array([], dtype=np.int64)
    ncomp, _ = g.connected_components(F, len(V))
    # winding: on an interior edge the two faces must traverse it in opposite directions
    inner = topo.interior
    f0, f1 = topo.edge_faces[inner, 0], topo.edge_faces[inner, 1]
    a = topo.edges[inner, 0]
    b = topo.edges[inner, 1]

    def forward(f):
        k = np.argmax(F[f] == a[:, None], axis=1)
        return F[f, (k + 1) % 3] == b

    bad_wind = int((forward(f0) == forward(f1)).sum())
    closed = nbnd == 0 and nnm == 0
    vol = g.signed_volume(V, F) if closed else None
    genus = None
    if closed and ncomp == 1 and len(nmv) == 0:
        chi = int(used.sum()) - len(topo.edges) + len(F)
        genus = (2 - chi) // 2
    holes = len(g.boundary_loops(F)) if nbnd else 0
    d = {
        "vertices": len(V), "faces": len(F), "unreferenced_vertices": int((~used).sum()),
        "duplicate_faces": int(dup), "degenerate_faces": int(len(deg)), "boundary_edges": nbnd,
        "holes": holes, "nonmanifold_edges": nnm, "nonmanifold_vertices": int(len(nmv)),
        "components": int(ncomp), "genus": genus, "volume": vol,
        "inverted": bool(vol is not None and vol < 0 and bad_wind == 0),
        "inconsistent_winding": bad_wind,
    }
    probs = []
    if nbnd:
        probs.append(f"open boundary: {nbnd} boundary edges in {holes} holes")
    if nnm:
        probs.append(f"{nnm} non-manifold edges")
    if len(nmv):
        probs.append(f"{len(nmv)} non-manifold vertices")
    if ncomp > 1:
        probs.append(f"{ncomp} separate components")
    if len(deg):
        probs.append(f"{len(deg)} degenerate faces")
    if dup:
        probs.append(f"{dup} duplicate faces")
    if bad_wind:
        probs.append(f"{bad_wind} edges with inconsistent winding")
    if d["inverted"]:
        probs.append("normals point inwards (negative volume)")
    d["problems"] = probs
    return d
