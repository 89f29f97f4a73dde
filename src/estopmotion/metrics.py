"""Quality metrics: per-face distortion, surface-to-surface distances, correspondence error.

* :func:`area_distortion` / :func:`volume_distortion`: thesis equation (3.6),
  ``d = current / initial - 1`` per triangle, as used in Tables 3.1/3.2.  The "volume" of a
  triangle is the volume of its surface tetrahedron (thesis equation (3.1), Liu et al. 2011),
  ``A * sqrt(2 A) / 3``, so a uniform scale ``s`` gives ``s**2 - 1`` (area) and ``s**3 - 1``
  (volume) on every face.  The thesis averages the per-triangle values without weights;
  :func:`distortion_stats` does the same.
* :func:`surface_distances`: symmetric Hausdorff and Chamfer distances measured
  point-to-surface: each surface is sampled area-uniformly (seeded) plus its own vertices and
  the samples are projected onto the other surface with :class:`closest.SurfaceIndex`.
  Vertex-to-vertex distances would depend on the tessellation and overestimate the gap.
* :func:`surface_distance_report`: the same in scan units and in the unit box (the thesis
  reports distances "within a 1 x 1 x 1 bounding box").
* :func:`correspondence_error`: per-vertex distance to ground-truth positions, as fractions
  of the ground truth's bounding-box diagonal.

Everything is a pure function over ``(V, F)`` arrays and returns plain floats (JSON-ready).
"""
from __future__ import annotations

import numpy as np

from .closest import SurfaceIndex
from .geometry import UnitBox, bounding_box_diagonal, face_areas, surface_tet_volumes


def _as_vf(V, F, name: str) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"{name}: vertices must have shape (n, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError(f"{name}: faces must have shape (m, 3) with m > 0, got {F.shape}")
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"{name}: face index out of range [0, {len(V)})")
    return V, F


def _same_shape(V0, V, F) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V0, F = _as_vf(V0, F, "reference mesh")
    V = np.asarray(V, dtype=np.float64)
    if V.shape != V0.shape:
        raise ValueError(f"deformed vertices have shape {V.shape}, reference has {V0.shape}")
    return V0, V, F


def _relative(current: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """``current / initial - 1``; NaN where the initial value is zero (degenerate face)."""
    out = np.full(current.shape, np.nan)
    np.divide(current, initial, out=out, where=initial > 0)
    return out - 1.0


# ----------------------------------------------------------------------------------------
# distortion (3.6)


def area_distortion(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Relative area distortion per face, thesis (3.6): ``A(V) / A(V0) - 1``, ``(m,)``.

    Negative where a triangle shrinks, positive where it grows.  NaN for faces that are
    degenerate (zero area) in the reference ``V0``.
    """
    V0, V, F = _same_shape(V0, V, F)
    return _relative(face_areas(V, F), face_areas(V0, F))


def volume_distortion(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Relative volume distortion per face, ``vol(V) / vol(V0) - 1``, ``(m,)``.

    ``vol`` is the volume of the face's surface tetrahedron of thesis (3.1) (fourth vertex
    above the centroid at height ``sqrt(2 * area)``), so it depends on the triangle only and
    scales with the cube of a uniform scale.  NaN for faces degenerate in ``V0``.
    """
    V0, V, F = _same_shape(V0, V, F)
    return _relative(surface_tet_volumes(V, F), surface_tet_volumes(V0, F))


def distortion_stats(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> dict:
    """Mean and standard deviation of (3.6) over the faces, as in Tables 3.1/3.2.

    Returns ``area_mean, area_std, area_abs_mean, volume_mean, volume_std,
    volume_abs_mean`` (unweighted over faces, ignoring faces degenerate in ``V0``; population
    standard deviation).  ``*_abs_mean`` is the mean magnitude, which does not let shrinking
    and growing faces cancel.
    """
    dA = area_distortion(V0, V, F)
    dV = volume_distortion(V0, V, F)
    out = {}
    for key, d in (("area", dA), ("volume", dV)):
        d = d[np.isfinite(d)]
        if len(d) == 0:
            out.update({f"{key}_mean": float("nan"), f"{key}_std": float("nan"),
                        f"{key}_abs_mean": float("nan")})
            continue
        out[f"{key}_mean"] = float(d.mean())
        out[f"{key}_std"] = float(d.std())
        out[f"{key}_abs_mean"] = float(np.abs(d).mean())
    return out


# ----------------------------------------------------------------------------------------
# surface distances


def sample_surface(V: np.ndarray, F: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` points distributed uniformly by area on the triangles ``(V, F)``, seeded.

    Faces are drawn with probability proportional to area; inside a face the point is
    ``(1 - sqrt(r1)) a + sqrt(r1) (1 - r2) b + sqrt(r1) r2 c`` (uniform on the triangle).
    """
    V, F = _as_vf(V, F, "mesh")
    if count <= 0:
        return np.zeros((0, 3))
    A = face_areas(V, F)
    total = A.sum()
    rng = np.random.default_rng(seed)
    if not np.isfinite(total) or total <= 0:
        fi = rng.integers(0, len(F), size=count)
    else:
        cdf = np.cumsum(A) / total
        fi = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(F) - 1)
    r1 = np.sqrt(rng.random(count))[:, None]
    r2 = rng.random(count)[:, None]
    a, b, c = V[F[fi, 0]], V[F[fi, 1]], V[F[fi, 2]]
    return (1.0 - r1) * a + r1 * (1.0 - r2) * b + r1 * r2 * c


def _probe_points(V: np.ndarray, F: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """Area-uniform samples plus the referenced vertices of the mesh."""
    used = np.unique(F.ravel())
    return np.concatenate([sample_surface(V, F, samples, seed), V[used]], axis=0)


def one_sided_distances(VA, FA, VB, FB, *, samples: int = 20000, seed: int = 0) -> np.ndarray:
    """Distances from probe points of surface A (samples + vertices) to surface B."""
    VA, FA = _as_vf(VA, FA, "mesh A")
    VB, FB = _as_vf(VB, FB, "mesh B")
    return SurfaceIndex(VB, FB).query(_probe_points(VA, FA, samples, seed)).distances


def surface_distances(VA, FA, VB, FB, *, samples: int = 20000, seed: int = 0) -> dict:
    """Symmetric point-to-surface distances between meshes A and B, in the input units.

    Each surface is probed with ``samples`` area-uniform points (seed ``seed`` for A,
    ``seed + 1`` for B) plus its vertices; each probe is projected onto the other surface.

    Returns ``a_to_b_max, b_to_a_max, a_to_b_mean, b_to_a_mean``, ``hausdorff`` (the larger
    max) and ``chamfer`` (the mean of the two mean distances).  The Hausdorff value is a lower
    bound of the true one that converges as ``samples`` grows.
    """
    dab = one_sided_distances(VA, FA, VB, FB, samples=samples, seed=seed)
    dba = one_sided_distances(VB, FB, VA, FA, samples=samples, seed=seed + 1)
    out = {
        "a_to_b_max": float(dab.max()),
        "b_to_a_max": float(dba.max()),
        "a_to_b_mean": float(dab.mean()),
        "b_to_a_mean": float(dba.mean()),
    }
    out["hausdorff"] = max(out["a_to_b_max"], out["b_to_a_max"])
    out["chamfer"] = 0.5 * (out["a_to_b_mean"] + out["b_to_a_mean"])
    return out


def hausdorff(VA, FA, VB, FB, **kw) -> float:
    """Symmetric point-to-surface Hausdorff distance (see :func:`surface_distances`)."""
    return surface_distances(VA, FA, VB, FB, **kw)["hausdorff"]


def chamfer(VA, FA, VB, FB, **kw) -> float:
    """Chamfer distance: mean of the two mean point-to-surface distances."""
    return surface_distances(VA, FA, VB, FB, **kw)["chamfer"]


def surface_distance_report(VA, FA, VB, FB, unit: UnitBox | None = None, **kw) -> dict:
    """Hausdorff/Chamfer in the unit box and in scan units.

    ``hausdorff``, ``chamfer``: in the unit box of ``unit`` (default: the unit box of B, the
    target scan), i.e. as a fraction of the longest bounding-box side.
    ``hausdorff_units``, ``chamfer_units``: in the units of the input coordinates.
    Also ``unit_scale`` (unit-box length per scan unit) and the one-sided values in scan
    units (``a_to_b_max_units`` ...).
    """
    d = surface_distances(VA, FA, VB, FB, **kw)
    box = unit if unit is not None else UnitBox.of(np.asarray(VB, dtype=np.float64))
    s = float(box.scale)
    out = {
        "hausdorff": d["hausdorff"] * s,
        "chamfer": d["chamfer"] * s,
        "hausdorff_units": d["hausdorff"],
        "chamfer_units": d["chamfer"],
        "unit_scale": s,
    }
    for k in ("a_to_b_max", "b_to_a_max", "a_to_b_mean", "b_to_a_mean"):
        out[f"{k}_units"] = d[k]
    return out


# ----------------------------------------------------------------------------------------
# correspondence


def correspondence_error(V: np.ndarray, V_gt: np.ndarray) -> dict:
    """Per-vertex error ``|V - V_gt|`` against ground-truth positions of the same vertices.

    Returns ``mean, median, p95, max`` as fractions of the bounding-box diagonal of ``V_gt``
    (plus ``diagonal``, that length in the input units).
    """
    V = np.asarray(V, dtype=np.float64)
    V_gt = np.asarray(V_gt, dtype=np.float64)
    if V.shape != V_gt.shape or V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ValueError(f"positions have shape {V.shape}, ground truth {V_gt.shape}: "
                         "need the same non-empty (n, 3)")
    diag = bounding_box_diagonal(V_gt)
    if not np.isfinite(diag) or diag <= 0:
        raise ValueError("ground truth has a zero or non-finite bounding box")
    e = np.linalg.norm(V - V_gt, axis=1) / diag
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
        "diagonal": diag,
    }


# ----------------------------------------------------------------------------------------
# fold and flatten guard, fit (issue 12)

#: Far-area thresholds of :func:`fit_report`, fractions of the target's unit box.
FAR_THRESHOLDS = (0.01, 0.02, 0.05)


def _neighbour_normal_sum(V: np.ndarray, F: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """Sum of the unit normals of each face's edge neighbours (``nb`` ``(m, 3)``, -1 on a boundary)."""
    from .geometry import face_normals

    n = face_normals(V, F)
    return (n[np.maximum(nb, 0)] * (nb >= 0)[:, :, None]).sum(1), n


def face_neighbours(F: np.ndarray) -> np.ndarray:
    """``(m, 3)`` the face across each edge slot (``F[k] -> F[k+1]``), -1 on a boundary."""
    from .geometry import edge_topology

    topo = edge_topology(F)
    other = topo.edge_faces[topo.face_edges]  # (m, 3, 2) the first two faces of each slot's edge
    me = np.arange(len(F))[:, None]
    return np.where(other[:, :, 0] == me, other[:, :, 1], other[:, :, 0])


def flipped_faces(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Faces whose normal turned against the template's, ``(m,)`` bool (a fold).

    A global comparison would call every face of a part turned by more than 90 degrees
    "flipped", and comparing each face with the best rotation of its neighbourhood misfires
    where a joint twists strongly, so each face is compared with its own neighbours: it is
    flipped when its unit normal points away from the sum of its edge neighbours' unit normals
    (negative dot product) in ``V`` but not in the template ``V0``.  A face pushed through its
    neighbours flips; a face that is only sheared, stretched or turned with them does not.
    Inside a larger folded-over region only the region's rim is counted (its interior faces
    agree with each other): the count is a lower bound of the folded faces, zero only without
    folds.  Degenerate faces (zero area) are left to :func:`collapsed_faces`.
    """
    V0, V, F = _same_shape(V0, V, F)
    nb = face_neighbours(F)
    m0, n0 = _neighbour_normal_sum(V0, F, nb)
    m, n = _neighbour_normal_sum(V, F, nb)
    return ((n * m).sum(1) < 0) & ((n0 * m0).sum(1) > 0)


def collapsed_faces(V0: np.ndarray, V: np.ndarray, F: np.ndarray, *, scale0: float = 1.0, scale: float = 1.0,
                    fraction: float = 0.05) -> np.ndarray:
    """Faces whose area fell below ``fraction`` of the template's, ``(m,)`` bool.

    Areas are compared in unit-box terms: ``A(V) * scale**2 < fraction * A(V0) * scale0**2``
    with ``scale0``/``scale`` the unit-box scales (:class:`~estopmotion.geometry.UnitBox`) of
    the template and of the scan, so the overall size change between the files does not count.
    Recommended ``fraction`` 0.05 (a face squashed to a twentieth of its area).
    """
    V0, V, F = _same_shape(V0, V, F)
    a0 = face_areas(V0, F) * scale0 ** 2
    a = face_areas(V, F) * scale ** 2
    return (a0 > 0) & (a < fraction * a0)


def fold_guard(V0: np.ndarray, V: np.ndarray, F: np.ndarray, *, scale0: float = 1.0, scale: float = 1.0,
               fraction: float = 0.05) -> dict:
    """``flipped_faces``, ``collapsed_faces`` (counts) and the share of the template's area they hold."""
    flip = flipped_faces(V0, V, F)
    col = collapsed_faces(V0, V, F, scale0=scale0, scale=scale, fraction=fraction)
    A0 = face_areas(np.asarray(V0, dtype=np.float64), np.asarray(F, dtype=np.int64))
    tot = A0.sum() if A0.sum() > 0 else 1.0
    return {"flipped_faces": int(flip.sum()), "collapsed_faces": int(col.sum()),
            "flipped_area": float(A0[flip].sum() / tot), "collapsed_area": float(A0[col].sum() / tot),
            "collapse_fraction": float(fraction)}


def fit_report(V: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, *, unit: UnitBox | None = None,
               samples: int = 20000, seed: int = 0, thresholds=FAR_THRESHOLDS,
               scan_index: SurfaceIndex | None = None, vertex_distances: bool = False) -> dict:
    """How well the registered template ``(V, F)`` covers the scan ``(Vt, Ft)``, in the scan's unit box.

    * ``hausdorff_surface``: symmetric Hausdorff over ``samples`` area-uniform points of each
      surface plus its vertices (what the thesis' Table 5.4 measures between surfaces);
      ``template_to_scan_max`` / ``scan_to_template_max`` its two sides and ``*_p99`` their
      99th percentiles (one stray sample does not set them);
    * ``hausdorff_vertex``: the same from the vertices alone (each mesh's vertices onto the
      other surface), the tessellation-dependent figure that misses faces spanning air;
    * ``far_area``: for each threshold ``t`` (default 1, 2, 5 % of the unit box) the fraction
      of the template's area farther than ``t`` from the scan, estimated from the area-uniform
      samples (standard error about ``sqrt(f (1 - f) / samples)``);
    * ``chamfer``: mean of the two sides' mean distances.

    With the same ``samples`` and ``seed`` the probes are those of :func:`surface_distances`, so
    ``hausdorff_surface`` and ``chamfer`` equal :func:`surface_distance_report`'s values.
    ``scan_index``: a :class:`SurfaceIndex` of the scan already built (saves rebuilding it);
    ``vertex_distances``: also return every template vertex's distance (``(n,)`` array under
    ``"vertex_distances"``; not JSON, pop it before writing a report).
    """
    V, F = _as_vf(V, F, "registered mesh")
    Vt, Ft = _as_vf(Vt, Ft, "scan")
    box = unit if unit is not None else UnitBox.of(Vt)
    s = float(box.scale)
    to_scan, to_tmpl = scan_index or SurfaceIndex(Vt, Ft), SurfaceIndex(V, F)
    ps = sample_surface(V, F, samples, seed)
    pt = sample_surface(Vt, Ft, samples, seed + 1)
    used = np.unique(F)
    vt = Vt[np.unique(Ft)]
    d_s = to_scan.query(ps).distances * s
    d_t = to_tmpl.query(pt).distances * s
    d_all = to_scan.query(V).distances * s  # every vertex (the fit map needs them all)
    d_vs = d_all[used]
    d_vt = to_tmpl.query(vt).distances * s
    a2b = np.concatenate([d_s, d_vs])
    b2a = np.concatenate([d_t, d_vt])
    out = {
        "hausdorff_surface": float(max(a2b.max(), b2a.max())),
        "template_to_scan_max": float(a2b.max()), "scan_to_template_max": float(b2a.max()),
        "template_to_scan_p99": float(np.percentile(a2b, 99)), "scan_to_template_p99": float(np.percentile(b2a, 99)),
        "chamfer": float(0.5 * (a2b.mean() + b2a.mean())),
        "hausdorff_vertex": float(max(d_vs.max(), d_vt.max())),
        "far_area": {f"{t:g}": float((d_s > t).mean()) for t in thresholds},
        "samples": int(samples),
    }
    if vertex_distances:
        out["vertex_distances"] = d_all
    return out


def vertex_distances(V: np.ndarray, F: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, *,
                     unit: UnitBox | None = None, scan_index: SurfaceIndex | None = None,
                     known: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every vertex and of every face (the larger of its centroid's and its
    vertices' mean) of ``(V, F)`` to the scan surface, in the scan's unit box: what a fit map
    colours.  The centroid catches a face that spans air between two scan parts with its
    corners on the scan.  ``known``: the vertices' distances already measured (unit box), e.g.
    ``fit_report(..., vertex_distances=True)["vertex_distances"]``."""
    V, F = _as_vf(V, F, "registered mesh")
    Vt, Ft = _as_vf(Vt, Ft, "scan")
    box = unit if unit is not None else UnitBox.of(Vt)
    idx = scan_index or SurfaceIndex(Vt, Ft)
    dv = np.asarray(known, dtype=np.float64) if known is not None else idx.query(V).distances * box.scale
    dc = idx.query(V[F].mean(1)).distances * box.scale
    return dv, np.maximum(dc, dv[F].mean(1))
