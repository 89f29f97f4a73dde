"""Scan cleanup: from a raw photogrammetry mesh to a clean, textured template (thesis 3.2.1-3.2.2).

The thesis cleaned each scan by hand (OpenFlipper, Maya) into a genus-0, 2-manifold,
isotropic mesh of 1k-10k faces and remapped the texture.  :func:`clean_mesh` does it in one
call; every step reports counts before/after (:class:`CleanReport`).

Which library does what:

- **pymeshlab** (MeshLab filters): exact duplicate vertices/faces, unreferenced vertices and
  null (zero-area) faces (``meshing_remove_*``); non-manifold edges (remove the fewest faces)
  and non-manifold vertices (split); hole filling (``meshing_close_holes``, followed by
  ``set_selection_none`` because it leaves the new faces selected and a later filter would
  then only act on those); coherent orientation (``meshing_re_orient_faces_coherently``);
  self-intersection count (``compute_selection_by_self_intersections_per_face``); isotropic
  remeshing (``meshing_isotropic_explicit_remeshing``, Botsch & Kobbelt 2004) and quadric
  edge-collapse decimation (Garland & Heckbert 1997).
- **pymeshfix** (MeshFix, Attene 2010): the robust fallback that guarantees a watertight,
  self-intersection-free single component when the filters above leave something broken
  (it keeps only the largest component, so it runs per component with ``keep="all"``).
- **libigl** (optional ``method="volume"``): fast generalised winding number on a grid and
  marching cubes, rebuilding a folded scan as the boundary of its solid.
- **numpy / estopmotion.geometry**: component selection by area, outward check (signed
  volume > 0, else every face is flipped), final verification with :func:`validate.diagnose`.
- **estopmotion.closest** (libigl AABB): the texture transfer (:func:`transfer_uvs`);
  **estopmotion.metrics**: the Hausdorff measure.

Everything runs in the unit box (:class:`geometry.UnitBox`) so that absolute thresholds mean
the same on every scan; the returned mesh is in the input's coordinates and units.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from . import geometry as g
from .errors import MeshError, OptionError
from .limits import check_clean_faces
from .mesh import Mesh
from .validate import check_basic, diagnose
from .metrics import one_sided_distances, sample_surface
from .progress import ProgressFn, report

__all__ = [
    "CleanOptions", "CleanStep", "CleanReport", "Counts", "clean_mesh", "transfer_uvs", "target_edge_length",
    "uv_charts", "count_self_intersections",
]


@dataclass(frozen=True)
class CleanOptions:
    """What :func:`clean_mesh` should produce.

    Attributes:
        faces: target face count of the result (None: about the cleaned input's count).
            The result is within ``face_tolerance`` of it.
        keep: ``"largest"`` keeps the component with the largest area (the character; scans
            carry floating junk), ``"all"`` keeps every component with at least
            ``min_component_faces`` faces (then the result may have several components).
        min_component_faces: with ``keep="all"``, smaller components are dropped.
        remesh: isotropic remeshing to the edge length of the face budget; without it the
            repaired mesh is only decimated (never refined) to the budget.
        remesh_iterations: iterations of the isotropic remesher per attempt.
        face_tolerance: relative face-count tolerance (the issue asks for 10 %; 0.05 leaves room).
        max_surface_distance: remesher's reprojection tolerance as a fraction of the target
            edge length (keeps the result on the scan's surface).
        transfer_texture: carry per-corner UVs (and the material) over when the input has them.
        method: ``"surface"`` repairs the scan's own triangles (closest to the input);
            ``"volume"`` rebuilds the repaired surface as the boundary of its solid
            (generalised winding number on a grid, marching cubes; Jacobson et al. 2013):
            no self-intersections and the handles and flaps of folded scans mostly gone, but
            flaps inside the solid are dropped, so it lies farther from the raw scan
            (measurements: docs/benchmarks.md, "Cleanup").  Recommended: "surface", "volume"
            for folded scans.
        voxel: grid spacing of ``method="volume"`` as a fraction of the diagonal (0.01).
    """

    faces: int | None = None
    keep: Literal["largest", "all"] = "largest"
    min_component_faces: int = 20
    remesh: bool = True
    remesh_iterations: int = 10
    face_tolerance: float = 0.05
    max_surface_distance: float = 0.15
    transfer_texture: bool = True
    method: Literal["surface", "volume"] = "surface"
    voxel: float = 0.01

    def validate(self) -> None:
        if self.faces is not None and (not isinstance(self.faces, (int, np.integer)) or isinstance(self.faces, bool)
                                       or self.faces < 20):
            raise OptionError(f"--faces must be an integer of at least 20, got {self.faces!r}")
        if self.faces is not None:
            check_clean_faces(int(self.faces))
        if self.keep not in ("largest", "all"):
            raise OptionError(f"keep must be 'largest' or 'all', got {self.keep!r}")
        if self.min_component_faces < 1:
            raise OptionError(f"min_component_faces must be at least 1, got {self.min_component_faces}")
        if not 0 < self.face_tolerance < 0.5:
            raise OptionError(f"face_tolerance must be in (0, 0.5), got {self.face_tolerance}")
        if self.remesh_iterations < 1:
            raise OptionError(f"remesh_iterations must be at least 1, got {self.remesh_iterations}")
        if self.method not in ("surface", "volume"):
            raise OptionError(f"method must be 'surface' or 'volume', got {self.method!r}")
        if not 0.002 <= self.voxel <= 0.05:
            raise OptionError(f"voxel must be between 0.002 and 0.05 (fraction of the diagonal), got {self.voxel}")
        if not self.max_surface_distance > 0:
            raise OptionError(f"max_surface_distance must be positive, got {self.max_surface_distance}")


@dataclass(frozen=True)
class Counts:
    """Topology counts of a mesh at one point of the cleanup."""

    vertices: int
    faces: int
    components: int
    boundary_edges: int
    nonmanifold_edges: int

    @classmethod
    def of(cls, V: np.ndarray, F: np.ndarray) -> "Counts":
        if len(F) == 0:
            return cls(len(V), 0, 0, 0, 0)
        topo = g.edge_topology(F)
        ncomp, _ = g.connected_components(F, len(V))
        return cls(len(V), len(F), int(ncomp), int((topo.edge_face_count == 1).sum()),
                   int((topo.edge_face_count > 2).sum()))


@dataclass(frozen=True)
class CleanStep:
    """One cleanup step: what ran, counts before and after, seconds, and details."""

    name: str
    tool: str
    before: Counts
    after: Counts
    seconds: float
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class CleanReport:
    """Everything :func:`clean_mesh` did.

    ``hausdorff`` holds distances in the input's units and (``*_rel``) as fractions of the
    bounding-box diagonal of the input's kept part: ``kept_to_clean`` (max over the input's
    *kept* part, i.e. without the dropped junk components, of the distance to the clean
    surface), ``clean_to_input`` (max over the clean surface of the distance to the kept
    part, leaving out the points that project onto its open boundary, i.e. the filled holes),
    ``max`` of both, and ``clean_to_input_with_holes`` (the same including the hole fills,
    which measures the size of the largest hole more than the cleanup).  The kept part is
    the input's faces that survive the repairs (not junk components, fins on non-manifold
    edges, flipped faces): ``kept_area_fraction`` says how much of the area that is.
    """

    steps: tuple[CleanStep, ...]
    diagnosis: dict
    hausdorff: dict
    target_faces: int
    textured: bool
    self_intersections: int | None
    seconds: float

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["steps"] = [dataclasses.asdict(s) for s in self.steps]
        return d


# ----------------------------------------------------------------------------------------
# helpers


def target_edge_length(area: float, faces: int) -> float:
    """Edge length of an equilateral triangulation of ``area`` with ``faces`` triangles.

    Each equilateral triangle of side ``l`` has area ``sqrt(3)/4 l^2``, so
    ``l = sqrt(4 A / (sqrt(3) F))``.
    """
    return float(np.sqrt(4.0 * area / (np.sqrt(3.0) * faces)))


def _ms_from(V: np.ndarray, F: np.ndarray):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(V, dtype=np.float64),
                               face_matrix=np.ascontiguousarray(F, dtype=np.int32)))
    return ms


def _ms_arrays(ms) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def _compact(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices, renumbering faces."""
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    new = np.cumsum(used) - 1
    return V[used], new[F]


def _components(V: np.ndarray, F: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of vertex-connected components and the component label per face."""
    n, lab = g.connected_components(F, len(V))
    return n, lab[F[:, 0]]


def count_self_intersections(V: np.ndarray, F: np.ndarray) -> int:
    """Number of faces that intersect another face of the mesh (pymeshlab)."""
    ms = _ms_from(V, F)
    ms.compute_selection_by_self_intersections_per_face()
    n = int(ms.current_mesh().selected_face_number())
    return n


def _orient_outward(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, bool]:
    """Flip the faces of every closed component whose signed volume is negative."""
    n, flab = _components(V, F)
    F = F.copy()
    flipped = False
    for c in range(n):
        sel = flab == c
        if g.signed_volume(V, F[sel]) < 0:
            F[sel] = F[sel][:, ::-1]
            flipped = True
    return F, flipped


def _meshfix(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MeshFix repair of one component: watertight, manifold, no self-intersections."""
    import pymeshfix

    mf = pymeshfix.MeshFix(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int32))
    mf.repair(joincomp=False, remove_smallest_components=True)
    return np.asarray(mf.points, dtype=np.float64), np.asarray(mf.faces, dtype=np.int64)


def _problems(V: np.ndarray, F: np.ndarray, degenerate: bool = True) -> list[str]:
    """Problems that make a closed-surface stage reject the mesh (empty list: sound).

    ``degenerate=False`` ignores sliver faces (before remeshing, which removes them)."""
    if len(F) == 0:
        return ["no faces left"]
    d = diagnose(Mesh(V, F))
    probs = [p for p in d["problems"] if "separate components" not in p
             and (degenerate or "degenerate faces" not in p)]
    return probs


def _clean_to_input_off_fills(V, F, RV, RF, KV, KF, samples: int = 20000, seed: int = 0) -> float:
    """Max distance from the clean surface ``(V, F)`` to the input's kept part ``(KV, KF)``,
    leaving out the points that lie on hole fills.

    ``(RV, RF)`` is the repaired mesh before remeshing: the input's faces plus the faces that
    closed its holes.  A face of it whose centroid is off the input surface (farther than
    1e-6 of the diagonal) is a fill; a clean point whose closest repaired face is a fill is
    over a hole, where "distance to the input" measures the hole's size (the cap of a big
    hole is closer to the opposite wall than to its rim), not the cleanup.
    """
    from .closest import SurfaceIndex

    diag = g.bounding_box_diagonal(KV)
    kept_index = SurfaceIndex(KV, KF)
    fill = kept_index.query(g.face_centroids(RV, RF)).distances > 1e-6 * diag
    P = np.concatenate([sample_surface(V, F, samples, seed), V[np.unique(F.ravel())]])
    on_fill = fill[SurfaceIndex(RV, RF).query(P).faces]
    if on_fill.all():
        return 0.0
    return float(kept_index.query(P[~on_fill]).distances.max())


# ----------------------------------------------------------------------------------------
# texture


def uv_charts(F: np.ndarray, FUV: np.ndarray, n_uv: int) -> np.ndarray:
    """Chart (connected UV island) label per face: faces sharing a UV index are joined."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components as cc

    m = len(FUV)
    rows = np.repeat(np.arange(m), 3)
    A = sp.coo_matrix((np.ones(3 * m), (rows, FUV.ravel())), shape=(m, n_uv)).tocsr()
    _, lab = cc(A @ A.T, directed=False)
    return lab.astype(np.int64)


def _uv_stretch(uv: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """UV-space area over 3D area per face (``uv``: ``(m, 3, 2)`` corner UVs)."""
    a, b = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / np.maximum(g.face_areas(V, F), 1e-300)


def transfer_uvs(source: Mesh, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner UVs for ``(V, F)`` from the textured ``source`` by closest-point transfer.

    Every corner of every new face is projected onto the source surface (libigl AABB) and
    gets the barycentric interpolation of the source face's per-corner UVs.  Where a new face
    straddles a UV seam of the source, its corners would land in different UV islands and the
    face would span the texture between them; so the chart (UV island) holding the new face's
    centroid is taken as the face's chart and corners that landed elsewhere are re-projected
    onto that chart only (closest point restricted to the chart's faces).  Faces whose UV
    area is still out of proportion to their 3D area (more than 8x the source face's under
    their centroid: a chart that meets itself across a cut) take the affine UV map of the source face under their
    centroid for all three corners.

    Sound because the clean mesh stays within about 1 % of the diagonal of the source surface
    (checked by :func:`clean_mesh`'s Hausdorff measure), so closest points are the
    corresponding points.  Not sound where that fails: filled holes (no texture there, they
    get the colour at the hole's rim), thin parts thinner than the distance to the surface
    (a corner may snap to the opposite side), and charts smaller than one clean face (the
    face takes the texture of one chart only, so the detail of the smaller island is lost).

    Returns ``(UV, FUV)``: unique UV rows and an ``(m, 3)`` index per corner.
    """
    from .closest import SurfaceIndex

    if not source.has_uv:
        raise MeshError("source mesh has no texture coordinates", source.path)
    SV, SF, SUV, SFUV = source.V, source.F, source.UV, source.FUV
    charts = uv_charts(SF, SFUV, len(SUV))
    index = SurfaceIndex(SV, SF)
    cen = index.query(V[F].mean(axis=1))
    face_chart = charts[cen.faces]  # chart of each new face
    corners = index.query(V[F.ravel()])
    hit_face = corners.faces.reshape(-1, 3)
    bary = corners.barycentric.reshape(-1, 3, 3)
    wrong = charts[hit_face] != face_chart[:, None]
    if wrong.any():
        fi, ki = np.nonzero(wrong)
        need = face_chart[fi]
        for c in np.unique(need):
            sel = need == c
            faces_c = np.flatnonzero(charts == c)
            sub = SurfaceIndex(SV, SF[faces_c]).query(V[F[fi[sel], ki[sel]]])
            hit_face[fi[sel], ki[sel]] = faces_c[sub.faces]
            bary[fi[sel], ki[sel]] = sub.barycentric
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=2, keepdims=True)
    uv = np.einsum("fkj,fkjd->fkd", bary, SUV[SFUV[hit_face]])  # (m, 3, 2)
    # a chart can also meet itself across a cut (a sleeve cut open along one side): the
    # corners then share the chart but not the side, and the face's UV area blows up against
    # its 3D area.  Those faces take the affine UV map of the one source face under their
    # centroid, extended to their corners (a small extrapolation, no seam crossed).
    blown = np.flatnonzero(_uv_stretch(uv, V, F) > 8.0 * _uv_stretch(SUV[SFUV], SV, SF)[cen.faces])
    if len(blown):
        cf = np.repeat(cen.faces[blown], 3)
        from .closest import barycentric

        b = barycentric(SV, SF, cf, V[F[blown].ravel()])  # unclamped: affine extension
        uv[blown] = np.einsum("pj,pjd->pd", b, SUV[SFUV[cf]]).reshape(-1, 3, 2)
    UV, FUV = np.unique(np.round(uv.reshape(-1, 2), 9), axis=0, return_inverse=True)
    return UV, FUV.reshape(-1, 3).astype(np.int64)


# ----------------------------------------------------------------------------------------
# the cleanup


class _Recorder:
    def __init__(self, progress: ProgressFn | None, total: int, path: str | None = None):
        self.steps: list[CleanStep] = []
        self.progress = progress
        self.total = total
        self.path = path

    def run(self, name: str, tool: str, V, F, fn):
        report(self.progress, len(self.steps), self.total, name)
        if len(F) == 0:
            raise MeshError(f"no faces left before the cleanup step '{name}' (everything was degenerate, "
                            "duplicate or junk)", self.path)
        before = Counts.of(V, F)
        t = time.perf_counter()
        try:
            out = fn(V, F)
        except (MeshError, OptionError):
            raise
        except Exception as exc:  # a library refusing this input: one clear line, not a traceback
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise MeshError(f"cleanup step '{name}' ({tool}) failed on this mesh: {msg}", self.path) from None
        V2, F2 = out[0], out[1]
        detail = out[2] if len(out) > 2 else {}
        self.steps.append(CleanStep(name, tool, before, Counts.of(V2, F2), round(time.perf_counter() - t, 4), detail))
        return V2, F2


def _basic(V, F):
    """Exact duplicates, unreferenced vertices, null faces (pymeshlab)."""
    ms = _ms_from(V, F)
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_remove_unreferenced_vertices()
    V2, F2 = _ms_arrays(ms)
    # faces repeating a vertex (pymeshlab's null-face test is by area only)
    ok = (F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 0] != F2[:, 2])
    V2, F2 = _compact(V2, F2[ok])
    return V2, F2, {"vertices_removed": int(len(V) - len(V2)), "faces_removed": int(len(F) - len(F2))}


def _select_components(V, F, keep: str, min_faces: int):
    n, flab = _components(V, F)
    if n <= 1:
        return V, F, {"components": int(n), "kept": int(n)}
    areas = np.bincount(flab, weights=g.face_areas(V, F), minlength=n)
    counts = np.bincount(flab, minlength=n)
    if keep == "largest":
        keep_c = np.array([int(np.argmax(areas))])
    else:
        keep_c = np.flatnonzero(counts >= min_faces)
        if len(keep_c) == 0:
            keep_c = np.array([int(np.argmax(areas))])
    V2, F2 = _compact(V, F[np.isin(flab, keep_c)])
    return V2, F2, {"components": int(n), "kept": int(len(keep_c)),
                    "dropped_area_fraction": float(1 - areas[keep_c].sum() / areas.sum())}


def _nonmanifold(V, F, method: str = "Remove Faces"):
    ms = _ms_from(V, F)
    ms.meshing_repair_non_manifold_edges(method=method)
    ms.meshing_repair_non_manifold_vertices(vertdispratio=0)
    ms.meshing_repair_non_manifold_edges(method="Remove Faces")  # splitting can expose more
    ms.meshing_repair_non_manifold_vertices(vertdispratio=0)
    ms.meshing_remove_unreferenced_vertices()
    V2, F2 = _ms_arrays(ms)
    return V2, F2


def _fill_holes(V, F):
    """pymeshlab's hole filling; MeshFix's (``fill_small_boundaries``) for what it leaves."""
    topo = g.edge_topology(F)
    nb = int((topo.edge_face_count == 1).sum())
    if nb == 0:
        return V, F, {"holes": 0}
    detail = {"holes": len(g.boundary_loops(F))}
    ms = _ms_from(V, F)
    try:
        ms.meshing_close_holes(maxholesize=nb + 1, selfintersection=False, newfaceselected=False)
        ms.set_selection_none()
        V, F = _ms_arrays(ms)
    except Exception as exc:  # pymeshlab refuses some boundaries; MeshFix follows
        detail["pymeshlab_error"] = str(exc).splitlines()[0]
    loops = g.boundary_loops(F) if (g.edge_topology(F).edge_face_count == 1).any() else []
    if loops:
        # what pymeshlab leaves (loops through non-manifold corners, tiny triangles): close
        # each remaining loop with a fan around its centroid, oriented against the loop
        # (boundary loops run along their faces' orientation); remeshing evens it out later
        detail["left_by_pymeshlab"] = int(sum(len(l) for l in loops))
        newV, newF = [V], [F]
        nv = len(V)
        for loop in loops:
            if len(loop) < 3:
                continue
            if len(loop) == 3:
                newF.append(loop[::-1][None, :])
                continue
            newV.append(V[loop].mean(axis=0)[None, :])
            nxt = np.roll(loop, -1)
            newF.append(np.stack([nxt, loop, np.full(len(loop), nv)], axis=1))
            nv += 1
        V, F = np.concatenate(newV), np.concatenate(newF).astype(np.int64)
        detail["filled_by"] = "pymeshlab + centroid fans"
    return V, F, detail


def _inconsistent_faces(F: np.ndarray) -> tuple[int, np.ndarray]:
    """Interior edges whose two faces traverse them the same way, and those faces."""
    topo = g.edge_topology(F)
    inner = topo.interior
    f0, f1 = topo.edge_faces[inner, 0], topo.edge_faces[inner, 1]
    a, b = topo.edges[inner, 0], topo.edges[inner, 1]

    def forward(f):
        k = np.argmax(F[f] == a[:, None], axis=1)
        return F[f, (k + 1) % 3] == b

    bad = forward(f0) == forward(f1)
    return int(bad.sum()), np.unique(np.concatenate([f0[bad], f1[bad]]))


def _orient(V, F):
    """Coherent orientation (pymeshlab), then outward (signed volume).

    pymeshlab orients by a flood fill from a seed face; on a surface that is not orientable
    (a few flipped faces glued into the scan) that moves the seam anywhere and can make it
    longer, so the flood fill is kept only if it leaves fewer inconsistent edges.  The faces
    on the edges still inconsistent are deleted: the holes step closes the gap.
    """
    n0, _ = _inconsistent_faces(F)
    detail = {"inconsistent_edges": n0}
    if n0:
        ms = _ms_from(V, F)
        ms.meshing_re_orient_faces_coherently()
        V2, F2 = _ms_arrays(ms)
        n1, _ = _inconsistent_faces(F2)
        if n1 <= n0 and len(F2) == len(F):
            V, F, n0 = V2, F2, n1
        if n0:
            _, bad = _inconsistent_faces(F)
            keep = np.ones(len(F), dtype=bool)
            keep[bad] = False
            V, F = _compact(V, F[keep])
            detail["deleted_faces"] = int(len(bad))
    F, flipped = _orient_outward(V, F)
    detail["flipped_to_outward"] = flipped
    return V, F, detail


def _repair_per_component(V, F, keep: str, min_faces: int):
    """MeshFix on each component that is not closed and manifold; sound ones are kept as they are."""
    n, flab = _components(V, F)
    parts, fixed = [], 0
    for c in range(n):
        Vc, Fc = _compact(V, F[flab == c])
        if _problems(Vc, Fc, degenerate=False):
            Vc, Fc = _meshfix(Vc, Fc)
            fixed += 1
        if len(Fc):
            parts.append((Vc, Fc))
    if not parts:
        return V[:0], F[:0], {"meshfix_components": fixed}
    if keep == "largest" or len(parts) == 1:
        Vc, Fc = max(parts, key=lambda p: g.face_areas(*p).sum())
    else:
        parts = [p for p in parts if len(p[1]) >= min_faces] or parts
        offs = np.cumsum([0] + [len(p[0]) for p in parts])
        Vc = np.concatenate([p[0] for p in parts])
        Fc = np.concatenate([p[1] + o for p, o in zip(parts, offs)])
    Fc, _ = _orient_outward(Vc, Fc)
    return Vc, Fc, {"meshfix_components": fixed}


def _fix_degenerate(V: np.ndarray, F: np.ndarray, rounds: int = 4):
    """Remove sliver faces from a closed mesh without opening it.

    Needles (two corners at one position) are collapsed by merging coincident vertices
    (pymeshlab ``meshing_merge_close_vertices``) and dropping the faces that then repeat a
    vertex; caps (a corner on the opposite edge) get their longest edge flipped when the
    other diagonal is not an edge yet.  Only the handful of degenerate faces is visited.
    """
    import pymeshlab

    from .validate import degenerate_faces

    diag = g.bounding_box_diagonal(V)
    flips = merged = 0
    for _ in range(rounds):
        deg = degenerate_faces(V, F)
        if len(deg) == 0:
            break
        e = np.stack([V[F[deg, 1]] - V[F[deg, 0]], V[F[deg, 2]] - V[F[deg, 1]], V[F[deg, 0]] - V[F[deg, 2]]], 1)
        lens = np.linalg.norm(e, axis=2)
        if (lens.min(axis=1) < 1e-7 * diag).any():  # needles
            ms = _ms_from(V, F)
            ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(1e-7 * diag))
            V2, F2 = _ms_arrays(ms)
            ok = (F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 0] != F2[:, 2])
            V2, F2 = _compact(V2, F2[ok])
            if not _problems(V2, F2, degenerate=False):
                merged += len(F) - len(F2)
                V, F = V2, F2
                continue
        F = F.copy()
        topo = g.edge_topology(F)
        edge_set = set(map(tuple, topo.edges.tolist()))
        for f, k in zip(deg.tolist(), np.argmax(lens, axis=1).tolist()):
            ei = topo.face_edges[f, k]
            if topo.edge_face_count[ei] != 2:
                continue
            a, b, c = F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3]
            o = topo.edge_faces[ei, 0] if topo.edge_faces[ei, 1] == f else topo.edge_faces[ei, 1]
            d = int(np.setdiff1d(F[o], [a, b])[0]) if len(np.setdiff1d(F[o], [a, b])) == 1 else -1
            if d < 0 or (min(c, d), max(c, d)) in edge_set or set(F[o].tolist()) != {a, b, d}:
                continue
            F[f] = (a, d, c)
            F[o] = (d, b, c)
            flips += 1
            break  # topology changed: recompute
    # what is left (collinear corners of a flat hole fill, flips undone by their neighbours):
    # half a Laplacian step on the corners of those faces only
    smoothed = 0
    for _ in range(rounds):
        deg = degenerate_faces(V, F)
        if len(deg) == 0:
            break
        A = g.vertex_adjacency(F, len(V))
        vs = np.unique(F[deg].ravel())
        nb = np.asarray(A[vs].sum(axis=1)).ravel()
        mean = (A[vs] @ V) / np.maximum(nb, 1)[:, None]
        V = V.copy()
        V[vs] = 0.5 * V[vs] + 0.5 * mean
        smoothed += len(vs)
    return V, F, {"flipped_edges": flips, "merged_needle_faces": merged, "smoothed_vertices": smoothed,
                  "left": int(len(degenerate_faces(V, F)))}


def _resolve_intersections(V, F, target: int, opts: CleanOptions):
    """Remove self-intersections with MeshFix where that keeps the shape.

    MeshFix deletes the intersecting triangles and re-fills the gaps.  On a scan folded
    over itself (the raw Rob scans: a fifth of the faces intersect) that deletes whole limbs,
    so its result is accepted only if it keeps at least 90 % of the faces and stays within
    0.5 % of the diagonal (unit box: 0.5 % of ~1.7) of the remeshed surface; otherwise the
    self-intersections are reported and left.
    """
    n = count_self_intersections(V, F)
    if n == 0:
        return V, F, {"found": 0, "left": 0}
    detail = {"found": n}
    V2, F2 = _meshfix(V, F)
    ok = len(F2) >= 0.9 * len(F) and not _problems(V2, F2)
    if ok:
        diag = g.bounding_box_diagonal(V)
        d = max(one_sided_distances(V2, F2, V, F, samples=5000).max(),
                one_sided_distances(V, F, V2, F2, samples=5000).max())
        ok = d <= 0.005 * diag
        detail["meshfix_distance_rel"] = float(d / diag)
    if ok:
        F2, _ = _orient_outward(V2, F2)
        left = count_self_intersections(V2, F2)
        if left < n:
            detail.update(left=left, resolved_by="pymeshfix")
            return V2, F2, detail
    detail.update(left=n, resolved_by=None,
                  note="MeshFix would change the shape too much; self-intersections left as they are")
    return V, F, detail


def _remesh_once(V, F, length: float, iterations: int, maxdist: float, smooth: bool = True):
    import pymeshlab

    ms = _ms_from(V, F)
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations, targetlen=pymeshlab.PureValue(length), featuredeg=30.0, checksurfdist=True,
        maxsurfdist=pymeshlab.PureValue(maxdist), splitflag=True, collapseflag=True,
        swapflag=True, smoothflag=smooth, reprojectflag=True)
    return _ms_arrays(ms)


def _decimate(V, F, faces: int):
    ms = _ms_from(V, F)
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(faces), preservetopology=True, preservenormal=True, optimalplacement=True,
        qualitythr=0.3, autoclean=True, planarquadric=True)
    return _ms_arrays(ms)


def _to_budget(V, F, target: int, opts: CleanOptions):
    """Isotropic remeshing (and/or decimation) to ``target`` faces within the tolerance."""
    tol = opts.face_tolerance
    detail: dict = {"target_faces": int(target)}
    # a much denser input is first decimated to 1.5x the budget: remeshing is then cheaper
    if len(F) > 3 * target:
        V, F = _decimate(V, F, int(1.5 * target))
        detail["pre_decimated_to"] = int(len(F))
    if not opts.remesh:
        if len(F) > target * (1 + tol):
            V, F = _decimate(V, F, target)
        detail["attempts"] = []
        return V, F, detail
    area = float(g.face_areas(V, F).sum())
    diag = g.bounding_box_diagonal(V)
    attempts = []

    def series(smooth: bool):
        # the remesher lands ~10-30 % above the equilateral count (its triangles are not all
        # equilateral and it keeps feature edges): start a little longer
        length = 1.08 * target_edge_length(area, target)
        best = best_key = None
        for _ in range(5):
            V2, F2 = _remesh_once(V, F, length, opts.remesh_iterations, opts.max_surface_distance * length, smooth)
            ratio = len(F2) / target
            # remeshing a self-intersecting scan can pinch an edge (non-manifold); repairing
            # that afterwards cuts the pinch and flattens it, so a sound attempt is preferred
            sound = not _problems(V2, F2, degenerate=False)
            attempts.append({"edge_length": length, "faces": int(len(F2)), "sound": sound, "smooth": smooth})
            key = (not sound, abs(np.log(ratio)) > np.log1p(tol), abs(np.log(ratio)))
            if best is None or key < best_key:
                best, best_key = (V2, F2), key
            if sound and abs(ratio - 1) <= tol:
                break
            if abs(ratio - 1) <= tol:
                length *= 1.0 + 0.01 * (len(attempts) % 2 * 2 - 1)  # same budget, another sampling
            else:
                length *= float(np.sqrt(ratio)) * (1.0 if ratio > 1 else 0.98)
        dist = float(one_sided_distances(V, F, *best, samples=5000).max() / diag)
        return best, best_key, dist

    best, key, dist = series(True)
    detail["distance_rel"] = dist
    if dist > 0.008:
        # tangential smoothing slides vertices along the surface; where a raw scan folds over
        # itself it slides them from one sheet onto the other and cuts the fold (1 % of the
        # diagonal on the Rob T-pose).  Without it the triangles are less even but stay put.
        best2, key2, dist2 = series(False)
        if key2[:2] <= key[:2] and dist2 < dist:
            best, dist = best2, dist2
            detail.update(distance_rel=dist2, smoothing=False)
    V2, F2 = best
    if len(F2) > target * (1 + tol):  # remeshing overshot: decimate the rest of the way
        V3, F3 = _decimate(V2, F2, target)
        if not _problems(V3, F3, degenerate=False) or _problems(V2, F2, degenerate=False):
            V2, F2 = V3, F3
            detail["decimated_to"] = int(len(F2))
    detail["attempts"] = attempts
    return V2, F2, detail


def _volumetric(V: np.ndarray, F: np.ndarray, voxel: float):
    """The boundary of the solid the closed, oriented surface ``(V, F)`` encloses.

    The generalised winding number (libigl's fast approximation, Barill et al. 2018) is 1
    inside and 0 outside even where the surface folds through itself; marching cubes on
    ``0.5 - w`` over a grid of spacing ``voxel * diagonal`` gives a watertight, manifold,
    self-intersection-free surface; the largest component is kept (bubbles and flaps go).
    """
    import igl

    h = voxel * g.bounding_box_diagonal(V)
    lo, hi = V.min(axis=0) - 2 * h, V.max(axis=0) + 2 * h
    n = np.ceil((hi - lo) / h).astype(int) + 1
    xs = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    Z, Y, X = np.meshgrid(xs[2], xs[1], xs[0], indexing="ij")  # x fastest, as igl expects
    GV = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    w = igl.fast_winding_number(V, F, GV)
    MV, MF, _ = igl.marching_cubes(0.5 - w, GV, int(n[0]), int(n[1]), int(n[2]), 0.0)
    MV, MF, _ = _basic(np.asarray(MV, dtype=np.float64), np.asarray(MF, dtype=np.int64))
    MV, MF, _ = _select_components(MV, MF, "largest", 1)
    MF, _ = _orient_outward(MV, MF)
    return MV, MF, {"grid": [int(x) for x in n], "voxel": float(h)}


def _repair_chain(rec: "_Recorder", V, F, keep: str, minf: int, rounds: int = 3, tag: str = "",
                  nm_method: str = "Remove Faces"):
    """non-manifold -> components -> orientation -> holes, repeated while something is left.

    ``nm_method``: pymeshlab's non-manifold edge repair, "Remove Faces" (the fewest faces
    that make the edge manifold; right for the fins and flaps of a raw scan) or "Split
    Vertices" (keeps every face; right for a pinch the remesher made, where removing faces
    would cut the pinched part off and the hole filling would flatten it).
    """
    for r in range(rounds):
        sfx = tag + (f" #{r + 1}" if r else "")
        method = nm_method if r == 0 else "Remove Faces"
        V, F = rec.run("non-manifold" + sfx, f"pymeshlab repair non-manifold edges ({method.lower()})/vertices",
                       V, F, lambda V, F: _nonmanifold(V, F, method))
        V, F = rec.run("components" + sfx, "numpy", V, F, lambda V, F: _select_components(V, F, keep, minf))
        V, F = rec.run("orientation" + sfx, "pymeshlab re-orient coherently + signed volume", V, F, _orient)
        V, F = rec.run("holes" + sfx, "pymeshlab close holes", V, F, _fill_holes)
        if len(F) == 0 or not _problems(V, F, degenerate=False):
            break
    return V, F


def clean_mesh(mesh: Mesh, options: CleanOptions = CleanOptions(),
               progress: ProgressFn | None = None) -> tuple[Mesh, CleanReport]:
    """Repair, fill, orient and remesh a scan; carry its texture over.

    Steps (each a :class:`CleanStep` with counts before/after and seconds): ``basic``
    (duplicate/unreferenced vertices, duplicate and degenerate faces), ``components`` (keep
    the largest by area, or all above ``min_component_faces``), then up to three rounds of
    ``non-manifold`` / ``components`` / ``orientation`` (coherent, then outward) / ``holes``,
    ``repair`` (MeshFix on a component the rounds left open or non-manifold), ``remesh``
    (isotropic to the face budget; or ``decimate`` without remeshing), a light repair round
    if the remesher pinched an edge, ``verify`` (slivers, MeshFix as the last resort),
    ``self-intersections`` (MeshFix where it keeps the shape), ``texture``.

    Returns the clean mesh (input coordinates and units; the input's material; per-corner UVs
    when the input had them) and the report.  The input mesh is not modified.  Raises
    :class:`MeshError` if the result is still not a closed, 2-manifold, consistently outward
    surface (single component with ``keep="largest"``), saying what is wrong.
    """
    options.validate()
    check_basic(mesh)
    t0 = time.perf_counter()
    box = g.UnitBox.of(mesh.V)
    V, F = box.to_unit(mesh.V), mesh.F.copy()
    rec = _Recorder(progress, 14, mesh.path)
    keep, minf = options.keep, options.min_component_faces

    V, F = rec.run("basic", "pymeshlab remove duplicate/unreferenced/null", V, F, _basic)
    if len(F) < 4:
        raise MeshError(f"only {len(F)} non-degenerate faces: too little surface to make a closed mesh of", mesh.path)
    basic_V, basic_F = V, F
    V, F = rec.run("components", "numpy", V, F, lambda V, F: _select_components(V, F, keep, minf))
    V, F = _repair_chain(rec, V, F, keep, minf)
    V, F = rec.run("repair", "pymeshfix", V, F, lambda V, F: _repair_per_component(V, F, keep, minf))
    if len(F) == 0:
        raise MeshError("cleanup removed every face (nothing closed could be made of this scan)", mesh.path)
    repaired_V, repaired_F = V, F  # input faces + hole fills, before remeshing
    # the input's kept part: its faces that survive the repairs (junk components, fins on
    # non-manifold edges and flipped faces are dropped), for the Hausdorff measure
    from .closest import SurfaceIndex

    surv = SurfaceIndex(V, F).query(g.face_centroids(basic_V, basic_F)).distances
    keep_mask = surv <= 1e-6 * g.bounding_box_diagonal(basic_V)
    kept_V, kept_F = _compact(basic_V, basic_F[keep_mask])
    basic_area = g.face_areas(basic_V, basic_F)
    kept_area_fraction = float(basic_area[keep_mask].sum() / basic_area.sum())
    target = int(options.faces) if options.faces is not None else int(len(kept_F))
    if options.method == "volume":
        V, F = rec.run("volume", "libigl fast winding number + marching cubes", V, F,
                       lambda V, F: _volumetric(V, F, options.voxel))
    V, F = rec.run("remesh" if options.remesh else "decimate",
                   "pymeshlab isotropic remeshing / quadric decimation", V, F,
                   lambda V, F: _to_budget(V, F, target, options))

    probs = _problems(V, F, degenerate=False)
    if probs:  # remeshing a self-intersecting scan can pinch edges: repair lightly again
        V, F = _repair_chain(rec, V, F, keep, minf, rounds=2, tag=" (after remesh)", nm_method="Split Vertices")

    def verify(V, F):
        probs = _problems(V, F)
        detail = {"problems_found": probs}
        if any("degenerate" in p for p in probs):
            V, F, detail["degenerate"] = _fix_degenerate(V, F)
            probs = _problems(V, F)
        if probs:
            V, F, _ = _repair_per_component(V, F, keep, minf)
            V, F, _ = _fix_degenerate(V, F)
        return V, F, detail

    V, F = rec.run("verify", "estopmotion diagnose + pymeshfix", V, F, verify)
    V, F = rec.run("self-intersections", "pymeshlab detect + pymeshfix", V, F,
                   lambda V, F: _resolve_intersections(V, F, target, options))
    F, _ = _orient_outward(V, F)
    probs = _problems(V, F)
    if keep == "largest" and _components(V, F)[0] > 1:
        probs.append(f"{_components(V, F)[0]} separate components")
    if probs:
        raise MeshError("cleanup could not produce a closed 2-manifold outward surface: " + "; ".join(probs), mesh.path)
    nsi = count_self_intersections(V, F)

    # Hausdorff (unit box, converted back): the input's kept part -> clean, and clean -> the
    # kept part leaving out the hole fills
    d_kc = float(one_sided_distances(kept_V, kept_F, V, F).max())
    d_ci = _clean_to_input_off_fills(V, F, repaired_V, repaired_F, kept_V, kept_F)
    d_all = float(one_sided_distances(V, F, kept_V, kept_F).max())
    diag_unit = g.bounding_box_diagonal(kept_V)
    to_in = float(box.length_from_unit(1.0))
    hd = {"kept_to_clean": d_kc * to_in, "clean_to_input": d_ci * to_in, "max": max(d_ci, d_kc) * to_in,
          "clean_to_input_with_holes": d_all * to_in, "diagonal": diag_unit * to_in,
          "kept_to_clean_rel": d_kc / diag_unit, "clean_to_input_rel": d_ci / diag_unit,
          "max_rel": max(d_ci, d_kc) / diag_unit, "clean_to_input_with_holes_rel": d_all / diag_unit,
          "kept_area_fraction": kept_area_fraction}

    Vout = box.from_unit(V)
    UV = FUV = None
    textured = False
    if options.transfer_texture and mesh.has_uv:
        report(progress, len(rec.steps), rec.total, "texture")
        t = time.perf_counter()
        UV, FUV = transfer_uvs(mesh, Vout, F)
        textured = True
        c = Counts.of(Vout, F)
        rec.steps.append(CleanStep("texture", "closest-point UV transfer (libigl AABB)", c, c,
                                   round(time.perf_counter() - t, 4), {"uv_count": int(len(UV))}))
    out = Mesh(Vout, F, UV, FUV, mesh.material if (textured or not mesh.has_uv) else None,
               path=mesh.path, transform=np.eye(4), units=mesh.units)
    report(progress, rec.total, rec.total, "done")
    rep = CleanReport(tuple(rec.steps), diagnose(out), hd, target, textured, nsi,
                      round(time.perf_counter() - t0, 3))
    return out, rep
