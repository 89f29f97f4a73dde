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

import numpy as np

from .errors import MeshError, first_few
from .mesh import Mesh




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
            f"first {first_few(out)}", p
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

    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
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
    if non_degenerate:
        deg = degenerate_faces(mesh.V, mesh.F)
        if len(deg):
            raise MeshError(f"{_count(len(deg), 'degenerate (zero-area) face', 'degenerate (zero-area) faces')}, first {first_few(deg)}", p)
    if manifold or closed:
        topo = g.edge_topology(mesh.F)
        nm = np.flatnonzero(topo.edge_face_count > 2)
        if len(nm):
            pairs = [tuple(e) for e in topo.edges[nm[:5]].tolist()]
            raise MeshError(f"{_count(len(nm), 'non-manifold edge', 'non-manifold edges')} (more than two faces), first {first_few(pairs)}", p)
        nmv = g.nonmanifold_vertices(mesh.F, len(mesh.V))
        if len(nmv):
            raise MeshError(f"{_count(len(nmv), 'non-manifold vertex', 'non-manifold vertices')} (bow-tie), first {first_few(nmv)}", p)
    if closed:
        topo = g.edge_topology(mesh.F)
        bnd = np.flatnonzero(topo.edge_face_count == 1)
        if len(bnd):
            loops = g.boundary_loops(mesh.F)
            raise MeshError(
                f"surface is not closed: {len(bnd)} boundary edges in {len(loops)} holes "
                f"(first edges {first_few([tuple(e) for e in topo.edges[bnd[:5]].tolist()])}); "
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
