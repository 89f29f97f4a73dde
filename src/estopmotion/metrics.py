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
