"""Dense correspondences from sparse landmark pairs by geodesic coordinates (thesis Enhancement 3).

The thesis (5.3, "Enhancement 3") proposes to grow a dense correspondence from the artist's
few landmarks; it names Panozzo et al. 2013 (weighted averages on surfaces) and found texture
SIFT / optical flow unreliable on clay.  We use the simpler *geodesic coordinates* of the
same idea (Panozzo et al. parametrise a point by its geodesic distances to the landmarks and
invert that map; we invert it by a nearest-neighbour search instead of their weighted-average
optimisation, which needs no per-point solve): a template vertex ``x`` gets the vector
``g(x) = (d(x, a_1), ..., d(x, a_k)) / sqrt(area)`` of its geodesic distances to the template
landmarks ``a_l``; a scan vertex ``y`` the same vector to the scan landmarks ``b_l``; ``x``
corresponds to the scan vertex whose vector is closest.  Geodesic distances are invariant to
bending (isometry), the area normalisation to scale.  Distances come from the heat method
(Crane et al. 2013, potpourri3d), vectorised over landmarks.

Confidence per vertex (0..1): ``exp(-(r / (sigma * mean |g|))^2)`` with ``r`` the descriptor
residual of the match, ``sigma = CONFIDENCE_SIGMA``; near-symmetric ambiguity or a stretch
that breaks isometry raises ``r``.

Functional maps (Ovsjanikov et al. 2012) refine that map: :func:`zoomout` (Melzi et al. 2019)
alternates between the functional map of a point map in the two Laplacian eigenbases and the
point map of it, growing the basis, which turns the seed's local errors into a smooth,
near-isometric map; :func:`zoomout_matches` scores every match by its cycle consistency with
the inverse map and its kept geodesic coordinates.  ``dense_correspondence(method="zoomout")``
(the default) returns that map; measured in docs/benchmarks.md ("Functional-map refinement").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import LandmarkError, MeshError
from .geometry import face_areas

#: relative descriptor residual at which a dense correspondence's confidence is ``exp(-1)``
CONFIDENCE_SIGMA = 0.05


@dataclass(frozen=True)
class DenseCorrespondence:
    """A target point for every source vertex.

    ``points`` ``(n, 3)`` on the target (target coordinates), ``target_vertex`` ``(n,)`` the
    target vertex it is, ``confidence`` ``(n,)`` in 0..1 (see the module docstring).
    """

    points: np.ndarray
    target_vertex: np.ndarray
    confidence: np.ndarray


class GeodesicSolver:
    """Heat-method geodesic distances on one mesh (potpourri3d), set up once, queried many times."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import potpourri3d as pp3d

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        if len(self.V) < 4 or len(self.F) < 2:
            raise MeshError(f"{len(self.V)} vertices / {len(self.F)} faces: too small for geodesic distances")
        self.area = float(face_areas(self.V, self.F).sum())
        self._solver = pp3d.MeshHeatMethodDistanceSolver(self.V, self.F)

    def distances(self, sources) -> np.ndarray:
        """``(len(sources), n)`` geodesic distances (mesh units) from each source vertex."""
        out = np.empty((len(sources), len(self.V)))
        for r, s in enumerate(np.asarray(sources, dtype=np.int64)):
            d = self._solver.compute_distance(int(s))
            out[r] = np.where(np.isfinite(d), d, np.nan)
        # a vertex of another component is unreachable: as far as the farthest reachable one
        far = np.nanmax(out, axis=1, keepdims=True)
        return np.where(np.isnan(out), far, out)


def geodesic_coordinates(solver: GeodesicSolver, landmarks) -> np.ndarray:
    """``(n, k)`` geodesic distances of every vertex to the ``k`` landmark vertices over ``sqrt(area)``."""
    return solver.distances(landmarks).T / np.sqrt(solver.area)


def nearest_vertices(V: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Index of the vertex of ``V`` nearest to each point of ``P``."""
    from scipy.spatial import cKDTree

    return cKDTree(V).query(np.asarray(P, dtype=np.float64))[1].astype(np.int64)


#: how :func:`dense_correspondence` matches by default: "geodesic" (nearest geodesic coordinates)
#: or "zoomout" (that seed refined by a functional map, :func:`zoomout_matches`)
DENSE_METHODS = ("geodesic", "zoomout")
DEFAULT_DENSE_METHOD = "zoomout"


def dense_correspondence(source_V, source_F, target_V, target_F, src_idx, tgt_points, *,
                         source_solver: GeodesicSolver | None = None,
                         target_solver: GeodesicSolver | None = None,
                         method: str | None = None) -> DenseCorrespondence:
    """A target point for every source vertex from ``k >= 3`` landmark pairs (geodesic coordinates).

    Parameters
    ----------
    source_V, source_F, target_V, target_F : arrays
        Both meshes (any units, any placement: only geodesic distances are used).
    src_idx : (k,) int
        Source landmark vertices.
    tgt_points : (k, 3)
        Their positions on the target (snapped to the nearest target vertex).
    method : "geodesic" or "zoomout", optional
        Nearest geodesic coordinates, or that map refined by ZoomOut (with its cycle and
        geodesic consistency as the confidence); default :data:`DEFAULT_DENSE_METHOD`.

    Returns
    -------
    DenseCorrespondence
        Points, target vertices and confidences; see the module docstring.  Recommended: 8 or
        more well-spread landmarks (fewer leave symmetric parts ambiguous).
    """
    from scipy.spatial import cKDTree

    src_idx = np.asarray(src_idx, dtype=np.int64)
    if len(src_idx) < 3:
        raise LandmarkError(f"{len(src_idx)} landmark pairs: dense correspondences need at least 3")
    tv = nearest_vertices(target_V, tgt_points)
    ss = source_solver or GeodesicSolver(source_V, source_F)
    ts = target_solver or GeodesicSolver(target_V, target_F)
    method = DEFAULT_DENSE_METHOD if method is None else method
    if method not in DENSE_METHODS:
        raise ValueError(f"method must be one of {DENSE_METHODS}, got {method!r}")
    if method == "zoomout":
        mm = zoomout_matches(spectral_shape(source_V, source_F, solver=ss),
                             spectral_shape(target_V, target_F, solver=ts), src_idx, tv)
        return DenseCorrespondence(np.asarray(target_V, dtype=np.float64)[mm.target_vertex], mm.target_vertex,
                                   mm.confidence)
    ga = geodesic_coordinates(ss, src_idx)
    gb = geodesic_coordinates(ts, tv)
    r, j = cKDTree(gb).query(ga)
    scale = np.maximum(np.linalg.norm(ga, axis=1) / np.sqrt(ga.shape[1]), 1e-12)
    conf = np.exp(-(r / np.sqrt(ga.shape[1]) / (CONFIDENCE_SIGMA * scale)) ** 2)
    j = j.astype(np.int64)
    return DenseCorrespondence(np.asarray(target_V, dtype=np.float64)[j], j, conf)


# --- functional maps: ZoomOut refinement of a point map (Melzi et al. 2019) -------------------

#: Laplacian eigenpairs ZoomOut grows the functional map to (recommended 60-120 for 5k-50k vertices)
ZOOMOUT_MAX = 80
#: size of the first functional map and the step of ZoomOut's spectral upsampling
ZOOMOUT_START, ZOOMOUT_STEP = 10, 5
#: vertices of each mesh the intermediate ZoomOut steps run on (the last one uses all of them)
ZOOMOUT_SAMPLES = 1500


def laplacian_eigenpairs(V: np.ndarray, F: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(lambda (k,), phi (n, k), mass (n,))`` of the Laplace-Beltrami operator of the unit-area mesh.

    Robust (intrinsic Delaunay) Laplacian and lumped mass (Sharp & Crane 2020,
    ``robust_laplacian``) after scaling the mesh to unit area, so that eigenvalues and
    eigenvectors do not depend on the scan's units; ``phi`` is mass-orthonormal
    (``phi^T M phi = I``), the constant mode dropped.  Shift-invert ARPACK with a fixed start
    vector (results repeat).
    """
    import robust_laplacian
    import scipy.sparse.linalg as sla

    from threadpoolctl import threadpool_limits

    Vu = (V - V.mean(0)) / np.sqrt(face_areas(V, F).sum())
    L, M = robust_laplacian.mesh_laplacian(np.ascontiguousarray(Vu), np.ascontiguousarray(F))
    k = int(min(k + 1, len(V) - 2))
    v0 = np.random.default_rng(0).standard_normal(len(V))
    with threadpool_limits(1, user_api="blas"):  # see zoomout_matches: faster, and as the pipeline runs it
        lam, phi = sla.eigsh(L, k, M, sigma=-1e-8, which="LM", v0=v0)
    order = np.argsort(lam)
    lam, phi = lam[order][1:], phi[:, order][:, 1:]
    return np.maximum(lam, 1e-12), phi, np.asarray(M.diagonal())


def nearest_rows(X: np.ndarray, Y: np.ndarray, chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Index and distance of the row of ``Y`` nearest (L2) to each row of ``X``.

    Brute force by ``|x|^2 - 2 x.y + |y|^2`` in float32 chunks: spectral embeddings have 10-100
    dimensions, where k-d trees degrade to the same work with more overhead.
    """
    X32, Y32 = np.asarray(X, np.float32), np.asarray(Y, np.float32)
    yy = (Y32 * Y32).sum(axis=1)
    idx = np.empty(len(X32), np.int64)
    dist = np.empty(len(X32))
    for s in range(0, len(X32), chunk):
        D = yy[None, :] - 2.0 * (X32[s:s + chunk] @ Y32.T)
        j = np.argmin(D, axis=1)
        idx[s:s + chunk] = j
        xx = (X32[s:s + chunk] ** 2).sum(axis=1)
        dist[s:s + chunk] = np.sqrt(np.maximum(D[np.arange(len(j)), j] + xx, 0.0))
    return idx, dist


def functional_map(phi_a: np.ndarray, phi_b: np.ndarray, T: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """``C (k_a, k_b)`` with ``phi_a C ~ phi_b[T]``: the functional map of the point map ``T`` (A -> B).

    Least squares over the ``rows`` of A (all by default): for a point map ``T`` sending
    vertex ``x`` of A to vertex ``T(x)`` of B, functions on B pull back to A by ``f o T``, and
    ``C`` is that pull-back in the two spectral bases (Ovsjanikov et al. 2012, eq. 2).
    """
    rows = np.arange(len(T)) if rows is None else rows
    C, *_ = np.linalg.lstsq(phi_a[rows], phi_b[T[rows]], rcond=None)
    return C


def point_map(phi_a: np.ndarray, phi_b: np.ndarray, C: np.ndarray, targets: np.ndarray | None = None):
    """Point map A -> B of the functional map ``C``: each row of ``phi_a C`` to its nearest row of ``phi_b``.

    ``targets`` restricts B to those vertices (returned as indices into B); returns ``(T, residual)``.
    """
    targets = np.arange(len(phi_b)) if targets is None else targets
    j, r = nearest_rows(phi_a @ C, phi_b[targets])
    return targets[j], r


def zoomout(phi_a: np.ndarray, phi_b: np.ndarray, T0: np.ndarray, *, start: int = ZOOMOUT_START,
            stop: int | None = None, step: int = ZOOMOUT_STEP, samples_a: np.ndarray | None = None,
            samples_b: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZoomOut (Melzi et al. 2019, Algorithm 1): refine a point map A -> B by spectral upsampling.

    From the initial map ``T0`` ``(n_a,)``, alternately fit the ``k x k`` functional map
    (:func:`functional_map`) and recover the point map from it (:func:`point_map`), ``k``
    growing from ``start`` to ``stop`` by ``step``.  Small ``k`` only sees the coarse layout
    (which part goes where), each step adds finer frequencies, so errors of the seed that are
    local get smoothed away while its global choice (left vs right) is kept.  The intermediate
    steps use only ``samples_a`` / ``samples_b`` (their "fast" variant); the last maps every
    vertex of A onto all of B.

    Returns ``(T (n_a,), residual (n_a,), C (stop, stop))``; ``residual`` is the spectral
    distance of each match (small where the map is locally consistent).
    """
    C = zoomout_functional_map(phi_a, phi_b, T0, start=start, stop=stop, step=step, samples_a=samples_a,
                               samples_b=samples_b)
    k = C.shape[0]
    T, r = point_map(phi_a[:, :k], phi_b[:, :k], C)
    return T, r, C


def zoomout_functional_map(phi_a: np.ndarray, phi_b: np.ndarray, T0: np.ndarray, *, start: int = ZOOMOUT_START,
                           stop: int | None = None, step: int = ZOOMOUT_STEP, samples_a: np.ndarray | None = None,
                           samples_b: np.ndarray | None = None) -> np.ndarray:
    """The last ``(stop, stop)`` functional map of :func:`zoomout` (same arguments), before its final point map.

    Only ``T0[samples_a]`` is read.  The point map of any vertices ``rows`` of A is then
    ``point_map(phi_a[rows, :stop], phi_b[:, :stop], C)``, as :func:`zoomout` does for all of them.
    """
    stop = min(phi_a.shape[1], phi_b.shape[1]) if stop is None else stop
    sa = np.arange(len(phi_a)) if samples_a is None else np.asarray(samples_a)
    sb = None if samples_b is None else np.asarray(samples_b)
    T = np.asarray(T0, dtype=np.int64).copy()
    ks = list(range(start, stop, step)) + [stop]
    Ts = T[sa]
    for k in ks[:-1]:
        C = functional_map(phi_a[sa, :k], phi_b[:, :k], Ts)
        Ts, _ = point_map(phi_a[sa, :k], phi_b[:, :k], C, sb)
    T[sa] = Ts
    k = ks[-1]
    return functional_map(phi_a[:, :k], phi_b[:, :k], T, rows=sa)


def inverse_point_map(phi_a: np.ndarray, phi_b: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Point map B -> A of a near-isometric functional map ``C`` (A -> B): ``C^T`` (orthogonal for an isometry)."""
    k = C.shape[0]
    T, _ = point_map(phi_b[:, :k], phi_a[:, :k], C.T)
    return T


#: cycle error (fraction of the source diagonal) at which a map match's confidence is ``exp(-1)``
CYCLE_SIGMA = 0.01
#: relative geodesic-coordinate residual at which a map match's confidence is ``exp(-1)``
MAP_GEODESIC_SIGMA = 0.1


@dataclass(frozen=True)
class SpectralShape:
    """What ZoomOut needs of one mesh: vertices, Laplacian eigenvectors, geodesics, sample vertices."""

    V: np.ndarray
    phi: np.ndarray  # (n, k) mass-orthonormal eigenvectors, constant mode dropped
    solver: GeodesicSolver
    samples: np.ndarray  # vertices the intermediate ZoomOut steps use
    diag: float


def spectral_shape(V, F, *, k: int = ZOOMOUT_MAX, solver: GeodesicSolver | None = None,
                   phi: np.ndarray | None = None) -> SpectralShape:
    """:class:`SpectralShape` of ``(V, F)``; pass ``solver`` / ``phi`` when already computed."""
    from .geometry import bounding_box_diagonal
    from .landmarks import farthest_point_sample

    V = np.asarray(V, dtype=np.float64)
    phi = laplacian_eigenpairs(V, np.asarray(F, np.int64), k)[1] if phi is None else phi
    solver = solver or GeodesicSolver(V, F)
    samples = farthest_point_sample(V, min(ZOOMOUT_SAMPLES, len(V)))
    return SpectralShape(V, phi, solver, samples, bounding_box_diagonal(V))


@dataclass(frozen=True)
class MapMatches:
    """A ZoomOut point map source -> target with per-vertex consistency measures.

    ``target_vertex`` ``(n,)``; ``cycle`` ``(n,)`` the distance (fraction of the source
    diagonal) from each vertex to its image mapped back by the inverse map; ``geodesic``
    ``(n,)`` the relative residual of its geodesic coordinates to the landmark pairs;
    ``confidence`` ``exp(-(cycle / CYCLE_SIGMA)^2 - (geodesic / MAP_GEODESIC_SIGMA)^2)``.
    """

    target_vertex: np.ndarray
    cycle: np.ndarray
    geodesic: np.ndarray
    confidence: np.ndarray


def zoomout_matches(A: SpectralShape, B: SpectralShape, src_idx, tgt_vertex) -> MapMatches:
    """Point map A -> B from ``k >= 3`` landmark pairs: geodesic-coordinate seed refined by ZoomOut.

    The seed maps each vertex of A to the vertex of B with the nearest geodesic coordinates
    (the module docstring); :func:`zoomout` then makes it a smooth, near-isometric map
    (Melzi et al. 2019), which corrects the seed where its coordinates are ambiguous (far from
    the landmarks, near-symmetric parts).  Measured on the benchmark pairs
    (docs/benchmarks.md): the share of confident matches within 2 % of the diagonal rises
    from 0-75 % (seed) to 40-100 %.
    """
    from scipy.spatial import cKDTree

    from threadpoolctl import threadpool_limits

    src_idx, tgt_vertex = np.asarray(src_idx, np.int64), np.asarray(tgt_vertex, np.int64)
    if len(src_idx) < 3:
        raise LandmarkError(f"{len(src_idx)} landmark pairs: a functional map needs at least 3")
    ga = geodesic_coordinates(A.solver, src_idx)
    gb = geodesic_coordinates(B.solver, tgt_vertex)
    T0 = cKDTree(gb).query(ga)[1].astype(np.int64)
    # one BLAS thread, as the pipeline's stages (pipeline/threads.py): the products here and
    # ARPACK's are small, and a second busy-waiting BLAS thread on a loaded machine made the
    # moved-copy suggestion (tests/test_correspond.py) 5x slower (7.9 s against 1.6 s at load 6)
    with threadpool_limits(1, user_api="blas"):
        T, _, C = zoomout(A.phi, B.phi, T0, samples_a=A.samples, samples_b=B.samples)
        back = inverse_point_map(A.phi, B.phi, C)
    cycle = np.linalg.norm(A.V[back[T]] - A.V, axis=1) / A.diag
    geo = np.linalg.norm(gb[T] - ga, axis=1) / np.maximum(np.linalg.norm(ga, axis=1), 1e-12)
    conf = np.exp(-(cycle / CYCLE_SIGMA) ** 2 - (geo / MAP_GEODESIC_SIGMA) ** 2)
    return MapMatches(T, cycle, geo, conf)


def leave_one_out_maps(A: SpectralShape, B: SpectralShape, src_idx, tgt_vertex) -> list[np.ndarray]:
    """The ZoomOut functional maps of :func:`zoomout_matches` seeded with each landmark pair left out in turn.

    ``k >= 4`` pairs give ``k`` maps ``(ZOOMOUT_MAX, ZOOMOUT_MAX)`` (each from ``k - 1`` pairs);
    :func:`seed_spread` reads matches from them.  Cost: ``k`` times the spectral part of
    ZoomOut on the sample vertices, without its final all-vertex point map.
    """
    from scipy.spatial import cKDTree

    from threadpoolctl import threadpool_limits

    src_idx, tgt_vertex = np.asarray(src_idx, np.int64), np.asarray(tgt_vertex, np.int64)
    if len(src_idx) < 4:
        raise LandmarkError(f"{len(src_idx)} landmark pairs: leaving one out needs at least 4")
    ga = geodesic_coordinates(A.solver, src_idx)[A.samples]
    gb = geodesic_coordinates(B.solver, tgt_vertex)
    T0 = np.zeros(len(A.V), np.int64)
    out = []
    with threadpool_limits(1, user_api="blas"):  # as zoomout_matches
        for i in range(len(src_idx)):
            keep = np.delete(np.arange(len(src_idx)), i)
            T0[A.samples] = cKDTree(gb[:, keep]).query(ga[:, keep])[1]
            out.append(zoomout_functional_map(A.phi, B.phi, T0, samples_a=A.samples, samples_b=B.samples))
    return out


def seed_spread(A: SpectralShape, B: SpectralShape, maps: list[np.ndarray], target_vertex, rows) -> np.ndarray:
    """``(len(rows),)`` how far each match moves when one seed pair is left out, fraction of B's diagonal.

    For template vertex ``x`` in ``rows`` matched to ``target_vertex[x]``: the largest distance
    from that target to ``x``'s match under each of the ``maps`` (:func:`leave_one_out_maps`).
    A match the whole seed agrees on stays put; one decided by a single (possibly wrong) pair,
    or by the map's arbitrary choice where the seed is ambiguous, moves.  A stability test by
    perturbing the input, our choice (not in Melzi et al. 2019).  Measured on the 9 benchmark
    pairs (docs/benchmarks.md "Suggested pairs, fourth round"): Spearman correlation with the
    true error 0.27-0.88 (the map's confidence, :class:`MapMatches`: 0.21-0.83), higher than the
    confidence's on the centaur (0.88 / 0.57), cheburashka (0.77 / 0.41) and cat (0.27 / 0.21),
    lower on the horse, pcow, wolf and demo poses 0-1 (where the confidence ranks better).
    """
    from threadpoolctl import threadpool_limits

    rows = np.asarray(rows, np.int64)
    base = B.V[np.asarray(target_vertex, np.int64)[rows]]
    spread = np.zeros(len(rows))
    with threadpool_limits(1, user_api="blas"):
        for C in maps:
            k = C.shape[0]
            j, _ = point_map(A.phi[rows, :k], B.phi[:, :k], C)
            spread = np.maximum(spread, np.linalg.norm(B.V[j] - base, axis=1))
    return spread / B.diag
