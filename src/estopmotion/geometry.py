"""Vectorised geometry kernels over ``(V, F)`` arrays.

``V`` is ``(n, 3) float64``, ``F`` is ``(m, 3) int64``.  No function here loops over vertices
or faces in Python.  Edge convention: the edge of face ``f`` at slot ``k`` joins
``F[f, k]`` and ``F[f, (k + 1) % 3]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


# ----------------------------------------------------------------------------------------
# faces and vertices


def face_cross(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unnormalised face normals ``(v2 - v1) x (v3 - v1)``; length is twice the area."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return np.cross(b - a, c - a)


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas, ``(m,)``."""
    return 0.5 * np.linalg.norm(face_cross(V, F), axis=1)


def vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas ``(n,)``: a third of each incident face's area (units L^2)."""
    return np.bincount(F.ravel(), weights=np.repeat(face_areas(V, F) / 3.0, 3), minlength=len(V))


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit face normals, ``(m, 3)`` (zero for degenerate faces)."""
    c = face_cross(V, F)
    n = np.linalg.norm(c, axis=1, keepdims=True)
    return np.divide(c, n, out=np.zeros_like(c), where=n > 0)


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, ``(n, 3)``."""
    c = face_cross(V, F)
    idx = F.ravel()
    w = np.repeat(c, 3, axis=0)  # the face's vector for each of its three corners
    N = np.stack([np.bincount(idx, weights=w[:, j], minlength=len(V)) for j in range(3)], axis=1)
    n = np.linalg.norm(N, axis=1, keepdims=True)
    return np.divide(N, n, out=np.zeros_like(N), where=n > 0)


def face_centroids(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return V[F].mean(axis=1)


def internal_angles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Corner angles ``(m, 3)``: angle at ``F[f, k]``."""
    P = V[F]
    out = np.empty(F.shape, dtype=np.float64)
    for k in range(3):
        u = P[:, (k + 1) % 3] - P[:, k]
        w = P[:, (k + 2) % 3] - P[:, k]
        out[:, k] = np.arctan2(np.linalg.norm(np.cross(u, w), axis=1), np.einsum("ij,ij->i", u, w))
    return out


def bounding_box_diagonal(V: np.ndarray) -> float:
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


# ----------------------------------------------------------------------------------------
# edges and adjacency


@dataclass(frozen=True)
class EdgeTopology:
    """Unique undirected edges and their faces.

    Attributes:
        edges: ``(E, 2)`` vertex pairs with ``edges[:, 0] < edges[:, 1]``.
        face_edges: ``(m, 3)`` edge index of each face slot.
        edge_faces: ``(E, 2)`` the first two faces of each edge, ``-1`` where absent.
        edge_face_count: ``(E,)`` how many faces use the edge (1 boundary, 2 interior, >2
            non-manifold).
    """

    edges: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray
    edge_face_count: np.ndarray

    @property
    def interior(self) -> np.ndarray:
        """Indices of edges with exactly two faces."""
        return np.flatnonzero(self.edge_face_count == 2)

    @property
    def boundary(self) -> np.ndarray:
        return np.flatnonzero(self.edge_face_count == 1)


def _edge_keys(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """One int64 per undirected edge: ``min * n + max`` (1-D keys sort ~10x faster than rows)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return lo.astype(np.int64) * np.int64(n) + hi


def edge_topology(F: np.ndarray) -> EdgeTopology:
    """Unique edges, face-to-edge and edge-to-face adjacency of a triangle list.

    Edges are sorted lexicographically by ``(min vertex, max vertex)``; ``edge_faces`` lists
    the faces of an edge in increasing face order.
    """
    F = np.asarray(F, dtype=np.int64)
    m = len(F)
    n = int(F.max()) + 1 if m else 1
    keys = _edge_keys(F, np.roll(F, -1, axis=1), n).ravel()  # slot k: F[k] -> F[k+1]
    order = np.argsort(keys, kind="stable")  # stable: faces of an edge in increasing order
    sk = keys[order]
    first = np.ones(len(sk), dtype=bool)
    first[1:] = sk[1:] != sk[:-1]
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, len(sk)))
    ukeys = sk[starts]
    inv = np.empty(len(keys), dtype=np.int64)
    inv[order] = np.cumsum(first) - 1
    edges = np.stack([ukeys // n, ukeys % n], axis=1)
    face_of_half = order // 3
    ef = np.full((len(ukeys), 2), -1, dtype=np.int64)
    ef[:, 0] = face_of_half[starts]
    two = counts >= 2
    ef[two, 1] = face_of_half[starts[two] + 1]
    return EdgeTopology(edges, inv.reshape(m, 3), ef, counts.astype(np.int64))


def unique_edges(F: np.ndarray) -> np.ndarray:
    """``(E, 2)`` unique undirected edges."""
    return edge_topology(F).edges


def edge_lengths(V: np.ndarray, E: np.ndarray) -> np.ndarray:
    return np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)


def vertex_adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """Symmetric ``n x n`` 0/1 adjacency matrix of the edge graph."""
    E = unique_edges(F)
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    return (A + A.T).tocsr()


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric ``n x n`` edge graph weighted by edge length (mesh units): the input of
    ``scipy.sparse.csgraph``'s shortest paths, whose distances are edge-path distances along
    the mesh (a few % above the geodesic distance on a regular mesh)."""
    n = len(V)
    E = unique_edges(np.asarray(F))
    L = edge_lengths(np.asarray(V, dtype=np.float64), E)
    return sp.coo_matrix((np.r_[L, L], (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n)).tocsr()


def connected_components(F: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Number of components among referenced vertices and a label per vertex.

    Unreferenced vertices get label ``-1`` and are not counted.
    """
    from scipy.sparse.csgraph import connected_components as cc

    _, labels = cc(vertex_adjacency(F, n), directed=False)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    labels = labels.astype(np.int64)
    uniq, relabel = np.unique(labels[used], return_inverse=True)
    out = np.full(n, -1, dtype=np.int64)
    out[used] = relabel.ravel()
    return len(uniq), out


def nonmanifold_vertices(F: np.ndarray, n: int) -> np.ndarray:
    """Vertices whose incident faces form more than one edge-connected fan (bow-ties).

    Corners ``(f, k)`` are graph nodes; two corners of the same vertex are joined when their
    faces share an edge through that vertex.  A manifold vertex has one component of corners.
    """
    topo = edge_topology(F)
    m = len(F)
    inner = topo.interior
    f0, f1 = topo.edge_faces[inner, 0], topo.edge_faces[inner, 1]
    rows, cols = [], []
    for end in range(2):
        v = topo.edges[inner, end]
        k0 = np.argmax(F[f0] == v[:, None], axis=1)
        k1 = np.argmax(F[f1] == v[:, None], axis=1)
        rows.append(3 * f0 + k0)
        cols.append(3 * f1 + k1)
    lab = component_roots(3 * m, np.concatenate(rows), np.concatenate(cols))
    vert_of_corner = F.ravel()
    pairs = np.unique(vert_of_corner * np.int64(3 * m) + lab)  # distinct (vertex, fan) pairs
    fans = np.bincount(pairs // (3 * m), minlength=n)
    return np.flatnonzero(fans > 1)


def component_roots(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(count,)`` label of every node of the undirected graph with edges ``(a[k], b[k])``:
    the smallest node of its connected component.

    Hooking and pointer jumping in numpy (Shiloach & Vishkin 1982): every round links the
    root of each edge's larger label to the smaller one, then points every node at its root;
    rounds stop when every edge joins equal labels.  The same partition as
    ``scipy.sparse.csgraph.connected_components`` (other label values), without importing
    SciPy's graph package and, through it, ``scipy.sparse.linalg`` (~0.1 s of the ``register``
    command's start-up, docs/benchmarks.md "Issue 16, registration speed").
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    lab = np.arange(count, dtype=np.int64)
    while True:
        la, lb = lab[a], lab[b]
        differ = la != lb
        if not differ.any():
            return lab
        lo, hi = np.minimum(la[differ], lb[differ]), np.maximum(la[differ], lb[differ])
        np.minimum.at(lab, hi, lo)  # hi is a root (lab[hi] == hi): it now points lower, never in a cycle
        while True:  # point every node at its root
            up = lab[lab]
            if (up == lab).all():
                break
            lab = up


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """Ordered vertex loops of the open boundary, longest first.

    Boundary half-edges keep the face orientation, so each loop is traversed consistently.
    The walk follows half-edges (not vertices), so a vertex where two holes touch (a pinched
    boundary) appears in both loops.  If inconsistent winding breaks a chain, the open chain
    is returned as it is.  Runs over the boundary only (its size, not the mesh's).
    """
    F = np.asarray(F, dtype=np.int64)
    half = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    topo = edge_topology(F)
    bmask = topo.edge_face_count[topo.face_edges.ravel()] == 1
    bh = half[bmask]
    if len(bh) == 0:
        return []
    tails, heads = bh[:, 0].tolist(), bh[:, 1].tolist()
    out: dict[int, list[int]] = {}
    for h, t in enumerate(tails):
        out.setdefault(t, []).append(h)
    used = [False] * len(bh)
    loops: list[np.ndarray] = []
    for h0 in range(len(bh)):
        if used[h0]:
            continue
        used[h0] = True
        start, cur = tails[h0], heads[h0]
        loop = [start]
        while cur != start:
            loop.append(cur)
            nxt = next((h for h in out.get(cur, ()) if not used[h]), None)
            if nxt is None:
                break  # open chain
            used[nxt] = True
            cur = heads[nxt]
        loops.append(np.array(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def dihedral_angles(V: np.ndarray, F: np.ndarray, topo: EdgeTopology | None = None) -> np.ndarray:
    """Signed dihedral angle per interior edge (``topo.interior`` order), in radians.

    Zero for a flat pair, positive where the surface is convex (the two normals turn away
    from each other over the edge), i.e. ``pi - interior angle``.
    """
    topo = topo or edge_topology(F)
    inner = topo.interior
    N = face_normals(V, F)
    n0, n1 = N[topo.edge_faces[inner, 0]], N[topo.edge_faces[inner, 1]]
    e = V[topo.edges[inner, 1]] - V[topo.edges[inner, 0]]
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    sin = np.einsum("ij,ij->i", np.cross(n0, n1), e)
    cos = np.einsum("ij,ij->i", n0, n1)
    ang = np.arctan2(sin, cos)
    # orient the sign by the edge direction as seen from face 0 (so convex is positive)
    f0 = topo.edge_faces[inner, 0]
    a = topo.edges[inner, 0]
    k = np.argmax(F[f0] == a[:, None], axis=1)
    forward = F[f0, (k + 1) % 3] == topo.edges[inner, 1]
    return np.where(forward, ang, -ang)


# ----------------------------------------------------------------------------------------
# volumes and tetrahedra


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-oriented mesh (divergence theorem)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def volume_gradient(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``d signed_volume / d V``, ``(n, 3)``: per face ``(b x c, c x a, a x b) / 6`` summed at its corners.

    For a closed outward mesh this is a third of the area-weighted vertex normal; moving every
    vertex by ``h`` along a unit normal field ``N`` changes the volume at the rate
    ``sum_i volume_gradient_i . N_i`` (the surface area when ``N`` is the exact normal field).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    G = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1) / 6.0  # (m, 3 corners, 3)
    idx = F.ravel()
    Gf = G.reshape(-1, 3)
    return np.stack([np.bincount(idx, weights=Gf[:, j], minlength=len(V)) for j in range(3)], axis=1)


def face_tet_volumes(V: np.ndarray, F: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """Signed volume of the tetrahedron (origin, v1, v2, v3) per face.

    Summed over a closed mesh this is the enclosed volume whatever ``origin`` is; the thesis'
    volume energy (4.63) uses one global point (default: the vertex centroid).
    """
    o = V.mean(axis=0) if origin is None else np.asarray(origin, dtype=np.float64)
    a, b, c = V[F[:, 0]] - o, V[F[:, 1]] - o, V[F[:, 2]] - o
    return np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0


def surface_tetrahedra(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-face tetrahedra of thesis equation (3.1), ``(m, 4, 3)``.

    ``v4 = (v1 + v2 + v3) / 3 + c / sqrt(|c|)`` with ``c = (v2 - v1) x (v3 - v2)``: the fourth
    vertex sits above the centroid along the normal at height ``sqrt(2 * area)``, so the
    tetrahedron scales like the triangle (Liu et al. 2011).
    """
    P = V[F]
    c = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 1])
    s = np.sqrt(np.linalg.norm(c, axis=1, keepdims=True))
    v4 = P.mean(axis=1) + np.divide(c, s, out=np.zeros_like(c), where=s > 0)
    return np.concatenate([P, v4[:, None, :]], axis=1)


def tetrahedra_volumes(T: np.ndarray) -> np.ndarray:
    """Signed volumes of ``(m, 4, 3)`` tetrahedra."""
    d = T[:, :3] - T[:, 3:4]
    return np.linalg.det(d) / 6.0


def surface_tet_volumes(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Volume of each (3.1) surface tetrahedron: ``area * sqrt(2 area) / 3`` (positive)."""
    return np.abs(tetrahedra_volumes(surface_tetrahedra(V, F)))


# ----------------------------------------------------------------------------------------
# curvature and operators


def gaussian_curvature(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Angle-defect Gaussian curvature per vertex, thesis equation (5.8).

    ``K(v) = 3 (2 pi - sum theta_i) / sum A_i`` (one third of each incident face's area is the
    vertex's share).  The thesis is silent on boundaries; we use the geodesic-curvature
    convention ``pi - sum theta_i`` there: zero along a straight boundary of a flat patch,
    and the discrete Gauss-Bonnet sum ``sum K A / 3`` equals ``2 pi chi`` with or without
    boundary.
    """
    n = len(V)
    ang = internal_angles(V, F)
    A = face_areas(V, F)
    sum_ang = np.bincount(F.ravel(), weights=ang.ravel(), minlength=n)
    sum_area = np.bincount(F.ravel(), weights=np.repeat(A, 3), minlength=n)
    full = np.full(n, 2 * np.pi)
    topo = edge_topology(F)
    bverts = np.unique(topo.edges[topo.boundary])
    full[bverts] = np.pi
    return np.divide(3.0 * (full - sum_ang), sum_area, out=np.zeros(n), where=sum_area > 0)


def cotangent_laplacian(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Cotangent Laplacian ``L`` (libigl convention: symmetric, negative semi-definite)."""
    import igl

    return sp.csr_matrix(igl.cotmatrix(V, F))


def mass_matrix(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Diagonal Voronoi mass matrix (libigl)."""
    import igl

    return sp.csr_matrix(igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI))


# ----------------------------------------------------------------------------------------
# normalisation


@dataclass(frozen=True)
class UnitBox:
    """Similarity that maps a mesh into the unit bounding box and back.

    ``to_unit(V) = (V - center) * scale`` puts the bounding box's centre at the origin and its
    longest side at length 1 (the thesis reports distances "within a 1 x 1 x 1 bounding box").
    """

    center: np.ndarray
    scale: float

    @classmethod
    def of(cls, V: np.ndarray) -> "UnitBox":
        lo, hi = V.min(axis=0), V.max(axis=0)
        ext = float((hi - lo).max())
        return cls(center=(lo + hi) / 2.0, scale=1.0 / ext if ext > 0 else 1.0)

    def to_unit(self, V: np.ndarray) -> np.ndarray:
        return (np.asarray(V) - self.center) * self.scale

    def from_unit(self, V: np.ndarray) -> np.ndarray:
        return np.asarray(V) / self.scale + self.center

    def length_to_unit(self, d):
        return np.asarray(d) * self.scale

    def length_from_unit(self, d):
        return np.asarray(d) / self.scale
