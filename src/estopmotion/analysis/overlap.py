"""Scale of deformation between two poses: the overlap of their volumes (thesis 2.2.1).

"Considering the source and target globally aligned, the overlap is defined as the ratio
between the volume of intersection for the two meshes and the source mesh volume."  The
thesis estimated it visually from photographs (and suggested implicit surfaces); here it is
computed exactly with mesh booleans (manifold3d) on closed 2-manifold scans::

    overlap = volume(T(source) & target) / volume(T(source))

with ``T`` the global alignment of the source onto the target:

* **landmarks given**: the least-squares similarity (or rigid motion, ``scale=False``) of the
  landmark pairs, :func:`estopmotion.transforms.similarity_transform` -- the same alignment
  the pipeline uses between a template and a scan.
* **no landmarks**: principal axes of the solids (volume centroid and inertia tensor, exact
  for a closed mesh), the source scaled to the target's volume (``scale=True``: clay keeps
  its volume, so a volume difference between scans is their units), then symmetric rigid
  ICP from each of the four proper sign choices of the axes and from the identity rotation;
  the start with the lowest symmetric RMS surface distance wins.  :attr:`Alignment.method` says which was used.
* ``align="none"``: the meshes as they are (closed-form tests; scans already registered).

The overlap's class (small >= 80 %, intermediate >= 40 %, large) is
:func:`estopmotion.analysis.heuristic.scale_of_deformation`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MeshError, OptionError
from ..geometry import bounding_box_diagonal, face_tet_volumes, signed_volume
from ..landmarks import LandmarkPairs, load_landmarks
from ..mesh import Mesh
from ..validate import require
from ..transforms import apply_transform, decompose_similarity, invert_transform, similarity_transform
from .heuristic import Scale, scale_of_deformation

ALIGNMENTS = ("auto", "landmarks", "icp", "none")

#: ICP: source points used per iteration (a fixed, evenly strided subset of the vertices).
ICP_POINTS = 2000
#: ICP: iterations from every start before the best one is refined further ...
ICP_SCREEN = 8
#: ... by at most this many more.
ICP_ITERATIONS = 40
#: ICP stops when the RMS distance improves by less than this fraction of the target's
#: bounding-box diagonal.
ICP_TOL = 1e-7


@dataclass(frozen=True)
class Alignment:
    """The global alignment ``T`` (4x4, source -> target coordinates) used for the overlap.

    ``method``: ``"landmarks"`` (k pairs), ``"principal axes + ICP"`` or ``"none"``;
    ``scale``: the similarity's scale factor (1 for rigid); ``rms``: the landmark residual
    (landmarks) or the symmetric RMS surface distance (ICP), in target units; ``start``: for
    ICP, which start won (``"axes +x+y+z"``-style sign pattern or ``"identity"``).
    """

    T: np.ndarray
    method: str
    scale: float
    rms: float
    iterations: int = 0
    start: str = ""

    def to_dict(self) -> dict:
        return {"method": self.method, "matrix": np.asarray(self.T).tolist(), "scale": float(self.scale),
                "rms": float(self.rms), "iterations": int(self.iterations), "start": self.start}


@dataclass(frozen=True)
class OverlapResult:
    """Overlap of two poses (thesis 2.2.1) and what it was computed from.

    Volumes are in the target's units cubed: ``source_volume`` is the aligned source's
    (``scale**3`` times its own), ``intersection_volume`` that of ``T(source) & target``.
    ``overlap = intersection_volume / source_volume`` in [0, 1]; ``scale_class`` its class.
    ``seconds``: wall time of alignment and boolean.  ``notes``: e.g. reversed orientation.
    """

    overlap: float
    scale_class: Scale
    source_volume: float
    target_volume: float
    intersection_volume: float
    alignment: Alignment
    seconds: float
    source: str = ""
    target: str = ""
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict:
        return {
            "source": self.source, "target": self.target,
            "overlap": float(self.overlap), "scale_of_deformation": self.scale_class.value,
            "source_volume": float(self.source_volume), "target_volume": float(self.target_volume),
            "intersection_volume": float(self.intersection_volume),
            "alignment": self.alignment.to_dict(), "seconds": float(self.seconds), "notes": list(self.notes),
        }


# ----------------------------------------------------------------------------------------
# solids


def _closed_solid(mesh: Mesh, role: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(V, F)`` of a closed 2-manifold mesh, outward; :class:`MeshError` naming the file otherwise."""
    try:
        require(mesh, closed=True, manifold=True)
    except MeshError as exc:
        problem = exc.problem
        if "estopmotion clean" not in problem:
            problem += "; run 'estopmotion clean' first"
        raise MeshError(f"{role} mesh cannot be intersected: {problem}", mesh.path) from None
    V, F, notes = mesh.V, mesh.F, []
    vol = signed_volume(V, F)
    if vol < 0:
        F = F[:, ::-1].copy()
        notes.append(f"{role} faces point inward (negative volume): used reversed")
    elif vol == 0:
        raise MeshError(f"{role} mesh encloses no volume; run 'estopmotion clean' first", mesh.path)
    return V, F, notes


def _manifold(V: np.ndarray, F: np.ndarray, role: str, path: str | None):
    import manifold3d as m3

    M = m3.Manifold(m3.Mesh64(vert_properties=np.ascontiguousarray(V, dtype=np.float64),
                              tri_verts=np.ascontiguousarray(F, dtype=np.uint64)))
    status = M.status()
    if status != m3.Error.NoError or M.is_empty():
        raise MeshError(f"{role} mesh is not a closed 2-manifold for exact booleans (manifold3d: {status.name}); "
                        "run 'estopmotion clean' first", path)
    return M


def solid_moments(V: np.ndarray, F: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, centroid and second-moment matrix (about the centroid) of a closed solid.

    Exact for the polyhedron (sum over the tetrahedra from the vertex centroid of
    ``vol/20 (sum p_i p_i^T + (sum p_i)(sum p_i)^T)``), so the principal axes do not depend
    on how densely each region is sampled.  Units: volume L^3, moments L^5.
    """
    o = V.mean(axis=0)
    a, b, c = V[F[:, 0]] - o, V[F[:, 1]] - o, V[F[:, 2]] - o
    vol = face_tet_volumes(V, F, origin=o)
    total = float(vol.sum())
    s = a + b + c  # the origin vertex contributes nothing
    cen = (vol[:, None] * s).sum(axis=0) / 4.0 / total
    M = np.einsum("f,fi,fj->ij", vol, a, a) + np.einsum("f,fi,fj->ij", vol, b, b) \
        + np.einsum("f,fi,fj->ij", vol, c, c) + np.einsum("f,fi,fj->ij", vol, s, s)
    M = M / 20.0 - total * np.outer(cen, cen)
    return total, cen + o, M


# ----------------------------------------------------------------------------------------
# alignment


def _icp(P: np.ndarray, Q: np.ndarray, idx_s, idx_t, Vs: np.ndarray, Fs: np.ndarray, T0: np.ndarray,
         tol: float, iterations: int = ICP_ITERATIONS) -> tuple[np.ndarray, float, int]:
    """Symmetric rigid ICP of the (pre-scaled) source onto the target from ``T0``.

    Each iteration pairs the source points ``P`` with their closest target points *and* the
    target points ``Q`` with their closest points on the moved source (found in the source's
    own frame: a rigid motion keeps closest points), and fits one rigid motion (Kabsch) to
    both sets.  Pairing both ways avoids one-sided ICP's pull into the target's nearest
    region.  Returns the motion, the symmetric RMS distance and the iterations.
    """
    T = T0
    best = (np.inf, T0)
    it = 0
    for it in range(1, iterations + 1):
        qt = idx_t.query(apply_transform(T, P))
        qs = idx_s.query(apply_transform(invert_transform(T), Q))
        rms = float(np.sqrt((np.mean(qt.distances ** 2) + np.mean(qs.distances ** 2)) / 2.0))
        improved = best[0] - rms
        if rms < best[0]:
            best = (rms, T)
        if improved < tol:  # converged, or got worse: keep the best motion seen
            break
        on_source = np.einsum("pk,pkj->pj", qs.barycentric, Vs[Fs[qs.faces]])
        T = similarity_transform(np.vstack([P, on_source]), np.vstack([qt.points, Q]), scale=False)
    return best[1], best[0], it


def _stride(n: int, k: int) -> np.ndarray:
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).astype(np.int64)


def align_principal_icp(Vs: np.ndarray, Fs: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, *,
                        scale: bool = True) -> Alignment:
    """Global alignment without landmarks: principal axes of the solids, then symmetric ICP.

    Parameters
    ----------
    Vs, Fs, Vt, Ft : arrays
        Closed, outward source and target meshes.
    scale : bool
        ``True`` (recommended for scans in arbitrary photogrammetry units): scale the source
        by ``cbrt(volume(target) / volume(source))`` about its centroid first -- clay keeps
        its volume, so a volume difference between two scans is their units -- then fit
        the rigid motion.  ``False``: rigid only (scans in one calibrated unit).  A fitted
        ICP scale is not used: it is biased (shrinking the source raises the overlap).

    Returns
    -------
    Alignment
        ``method="principal axes + ICP"``; ``start`` names the winning start; ``rms`` is the
        symmetric RMS surface distance in target units.

    Five starts are tried -- the four proper sign patterns of the principal axes (their order
    fixed by the inertia eigenvalues) and the identity rotation (scans are often roughly
    upright already) -- each refined by ICP; the lowest symmetric RMS distance wins.
    """
    from ..closest import SurfaceIndex

    vs, cs, Ms = solid_moments(Vs, Fs)
    vt, ct, Mt = solid_moments(Vt, Ft)
    s0 = float(np.cbrt(vt / vs)) if scale else 1.0
    S = np.eye(4)
    S[:3, :3] *= s0
    S[:3, 3] = cs - s0 * cs
    Vs1 = apply_transform(S, Vs)  # pre-scaled about its centroid
    _, Es = np.linalg.eigh(Ms)
    _, Et = np.linalg.eigh(Mt)
    idx_t = SurfaceIndex(Vt, Ft)
    idx_s = SurfaceIndex(Vs1, Fs)
    P = Vs1[_stride(len(Vs1), ICP_POINTS)]
    Q = Vt[_stride(len(Vt), ICP_POINTS)]
    tol = ICP_TOL * bounding_box_diagonal(Vt)
    starts = []
    for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        R = Et @ np.diag(signs) @ Es.T
        if np.linalg.det(R) < 0:  # eigh's bases may be left-handed: flip the smallest axis
            R = Et @ np.diag(signs) @ np.diag([-1, 1, 1]) @ Es.T
        starts.append(("axes " + "".join("+" if x > 0 else "-" for x in signs), R))
    starts.append(("identity", np.eye(3)))
    tried = []
    for name, R in starts:  # a few iterations from every start, then only the best goes on
        T0 = np.eye(4)
        T0[:3, :3] = R
        T0[:3, 3] = ct - R @ cs
        T, rms, it = _icp(P, Q, idx_s, idx_t, Vs1, Fs, T0, tol, ICP_SCREEN)
        tried.append((rms, name, T, it))
    rms, name, T, it0 = min(tried, key=lambda x: x[0])
    T, rms, it = _icp(P, Q, idx_s, idx_t, Vs1, Fs, T, tol)
    it += it0
    return Alignment(T @ S, "principal axes + ICP", s0, rms, it, name)


def align_landmarks(Vs: np.ndarray, pairs: LandmarkPairs, *, scale: bool = True) -> Alignment:
    """The landmark similarity (Umeyama; rigid with ``scale=False``) source -> target.

    ``rms`` is the RMS landmark residual after the fit, in target units.
    """
    P = Vs[pairs.source_vertex]
    T = similarity_transform(P, pairs.target_point, scale=scale)
    rms = float(np.sqrt(np.mean(np.sum((apply_transform(T, P) - pairs.target_point) ** 2, axis=1))))
    return Alignment(T, f"landmarks ({len(pairs)} pairs)", decompose_similarity(T)[0], rms)


# ----------------------------------------------------------------------------------------
# the overlap


def measure_overlap(source: Mesh, target: Mesh, landmarks: LandmarkPairs | str | Path | None = None, *,
            align: str = "auto", scale: bool = True) -> OverlapResult:
    """Overlap ``volume(T(source) & target) / volume(T(source))`` of two poses (thesis 2.2.1).

    Parameters
    ----------
    source, target : Mesh
        Closed 2-manifold meshes (any connectivity).  An open or non-manifold scan raises
        :class:`MeshError` naming the file and saying to run ``estopmotion clean`` first.
        Faces pointing inward are reversed (said in ``notes``).  Self-intersections are not
        checked (clean removes them); the booleans assume there are none.
    landmarks : LandmarkPairs, path or None
        Pairs source vertex -> target point (``estopmotion.landmarks/1``); a path is read and
        validated against both meshes.
    align : {"auto", "landmarks", "icp", "none"}
        ``"auto"``: the landmark similarity when landmarks are given, else principal axes +
        ICP.  ``"none"``: the meshes as they are.
    scale : bool
        Similarity (``True``, recommended for scans in arbitrary units) or rigid alignment.

    Returns
    -------
    OverlapResult
        The overlap in [0, 1], its scale of deformation (small >= 0.8, intermediate >= 0.4,
        else large), the volumes (target units cubed), the alignment and the wall time.
    """
    t0 = time.perf_counter()
    if align not in ALIGNMENTS:
        raise OptionError(f"align={align!r}; expected one of {', '.join(ALIGNMENTS)}")
    Vs, Fs, notes = _closed_solid(source, "source")
    Vt, Ft, notes_t = _closed_solid(target, "target")
    notes += notes_t
    if isinstance(landmarks, (str, Path)):
        landmarks = load_landmarks(landmarks, len(Vs), Vt)
    if align == "landmarks" and landmarks is None:
        raise OptionError("align='landmarks' needs a landmark file (source -> target pairs)")
    if align in ("auto", "landmarks") and landmarks is not None:
        al = align_landmarks(Vs, landmarks, scale=scale)
    elif align in ("auto", "icp"):
        al = align_principal_icp(Vs, Fs, Vt, Ft, scale=scale)
    else:
        al = Alignment(np.eye(4), "none", 1.0, 0.0)
    Xs = apply_transform(al.T, Vs)
    A = _manifold(Xs, Fs, "source", source.path)
    B = _manifold(Vt, Ft, "target", target.path)
    inter = float((A ^ B).volume())
    vs, vt = float(A.volume()), float(B.volume())
    ov = min(max(inter / vs, 0.0), 1.0)
    return OverlapResult(ov, scale_of_deformation(ov), vs, vt, inter, al, time.perf_counter() - t0,
                         source.name, target.name, tuple(notes))


def sampled_overlap(Vs: np.ndarray, Fs: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, T: np.ndarray,
                    cells: int = 24) -> float | None:
    """Overlap (thesis 2.2.1) sampled on a grid: the fraction of cell centres inside the source
    that, moved by ``T`` (source -> target), fall inside the target.

    Inside tests by libigl's fast generalized winding number (>= 0.5), which also answers for
    an open or slightly broken scan (a raw scan before ``clean``), where the exact booleans of
    :func:`measure_overlap` refuse.  ``cells`` along the source's longest side (24: ~2 %
    sampling error on the demo against the exact value).  None when the source holds no cell.
    """
    import igl

    lo, hi = Vs.min(axis=0), Vs.max(axis=0)
    h = float((hi - lo).max()) / int(cells)
    axes = [np.arange(lo[i] + h / 2, hi[i], h) for i in range(3)]
    Q = np.ascontiguousarray(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3))
    Vs, Fs = np.ascontiguousarray(Vs, dtype=np.float64), np.ascontiguousarray(Fs, dtype=np.int64)
    w = igl.fast_winding_number(Vs, Fs, Q)
    Q = Q[np.abs(w) >= 0.5]  # |w|: an inward-facing template counts the same
    if len(Q) == 0:
        return None
    X = np.ascontiguousarray(apply_transform(T, Q))
    wt = igl.fast_winding_number(np.ascontiguousarray(Vt, dtype=np.float64), np.ascontiguousarray(Ft, dtype=np.int64), X)
    return float(np.mean(np.abs(wt) >= 0.5))
