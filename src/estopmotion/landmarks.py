"""Landmark pairs between a source and a target mesh (``estopmotion.landmarks/1``).

File format (see shared/DESIGN.md)::

    {"format": "estopmotion.landmarks/1",
     "pairs": [{"source_vertex": 12, "target_vertex": 345},
               {"source_vertex": 80, "target_point": [0.1, 0.5, -0.2]}]}

Indices are 0-based positions in the file as written; a target point is in the target
file's coordinates.  A pair may carry an optional ``"confidence"`` (0..1, written by
``estopmotion landmarks suggest``); reading accepts and ignores it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import LandmarkError, first_few
from .fileio import read_json, write_json_atomic

FORMAT = "estopmotion.landmarks/1"
MIN_PAIRS = 3


@dataclass(frozen=True)
class LandmarkPairs:
    """Resolved pairs: source vertex indices and target positions (target coordinates).

    ``target_vertex`` holds the target vertex index where the file gave one, else -1.
    """

    source_vertex: np.ndarray  # (k,) int64
    target_point: np.ndarray  # (k, 3) float64
    target_vertex: np.ndarray  # (k,) int64, -1 where a point was given
    path: str | None = None

    def __len__(self) -> int:
        return int(len(self.source_vertex))


def parse_landmarks(data: dict, path: str | None = None) -> list[dict]:
    """Check the JSON structure and return the raw pair dicts."""
    if not isinstance(data, dict):
        raise LandmarkError("expected a JSON object with 'format' and 'pairs'", path)
    fmt = data.get("format")
    if fmt != FORMAT:
        raise LandmarkError(f"unknown format {fmt!r}, expected {FORMAT!r}", path)
    pairs = data.get("pairs")
    if not isinstance(pairs, list):
        raise LandmarkError("'pairs' must be a list", path)
    for i, p in enumerate(pairs):
        if not isinstance(p, dict) or "source_vertex" not in p:
            raise LandmarkError(f"pair {i} has no 'source_vertex'", path)
        if ("target_vertex" in p) == ("target_point" in p):
            raise LandmarkError(f"pair {i} needs exactly one of 'target_vertex' or 'target_point'", path)
    return pairs


def _as_index(value, what: str, path: str | None) -> int:
    """An integer index; rejects booleans and non-integral numbers such as 3.7."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer)) \
            or (isinstance(value, float) and not (np.isfinite(value) and value == int(value))):
        raise LandmarkError(f"{what} must be an integer, got {value!r}", path)
    if abs(int(value)) >= 2**62:  # json reads any number of digits; int64 arrays hold less
        raise LandmarkError(f"{what} {int(value)} is not a vertex index (far out of range)", path)
    return int(value)


def resolve_landmarks(
    pairs: list[dict], n_source: int, target_V: np.ndarray, path: str | None = None
) -> LandmarkPairs:
    """Turn raw pairs into arrays and validate them against both meshes.

    Rejected: fewer than three pairs, non-integer or out-of-range indices, a source vertex
    used twice, non-finite target points, and target positions that are (nearly) collinear
    (a similarity is then undetermined).
    """
    src = np.array([_as_index(p["source_vertex"], f"pair {i}: source_vertex", path) for i, p in enumerate(pairs)],
                   dtype=np.int64)
    # the source side first (count, range, duplicates), so that a file for another mesh is
    # named as such before its targets are read; the targets are checked once parsed
    check_pairs(src, np.zeros((len(src), 3)), n_source, path, frame=False)
    n_t = len(target_V)
    tv = np.full(len(src), -1, dtype=np.int64)
    pts = np.zeros((len(src), 3))
    for i, p in enumerate(pairs):  # k is tens of pairs: parsing, not a hot path
        if "target_vertex" in p:
            j = _as_index(p["target_vertex"], f"pair {i}: target_vertex", path)
            if not 0 <= j < n_t:
                raise LandmarkError(
                    f"pair {i}: target_vertex {j} out of range 0..{n_t - 1}; is this landmark file for another mesh?", path)
            tv[i] = j
            pts[i] = target_V[j]
        else:
            try:
                q = np.asarray(p["target_point"], dtype=np.float64)
            except (TypeError, ValueError):
                raise LandmarkError(f"pair {i}: target_point must be three numbers", path) from None
            if q.shape != (3,) or not np.isfinite(q).all():
                raise LandmarkError(f"pair {i}: target_point must be three finite numbers", path)
            pts[i] = q
    check_pairs(src, pts, n_source, path)
    return LandmarkPairs(src, pts, tv, path)


def check_pairs(src_idx, points, n_source: int, path: str | None = None, *, min_pairs: int = MIN_PAIRS,
                frame: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Check landmark arrays against the source mesh; return them as ``(int64 (k,), float64 (k, 3))``.

    The one array-level landmark check (the registration, the virtual clay, the
    initialisations and the pipeline all call it).  Rejected with a :class:`LandmarkError`
    naming ``path``, the count and the fix: indices that are not a 1-D integer array, fewer
    than ``min_pairs`` pairs, a count different from the points', indices out of
    ``0..n_source-1``, a source vertex used twice, non-finite points, and with ``frame``
    points (nearly) collinear, which cannot fix the similarity of the landmark alignment.
    """
    src = np.asarray(src_idx)
    if src.ndim != 1 or (len(src) and not np.issubdtype(src.dtype, np.integer)):
        raise LandmarkError(f"landmark source vertices must be a 1-D array of vertex indices, got shape "
                            f"{src.shape} of {src.dtype}", path)
    src = src.astype(np.int64)
    pts = np.asarray(points, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) != len(src):
        raise LandmarkError(f"{len(src)} landmark source vertices but target points of shape {pts.shape}: "
                            f"give one 3-D point per source vertex", path)
    if len(src) < min_pairs:
        raise LandmarkError(f"{len(src)} landmark pairs given, at least {min_pairs} are needed", path)
    bad = np.flatnonzero((src < 0) | (src >= n_source))
    if len(bad):
        raise LandmarkError(
            f"{len(bad)} source_vertex indices out of range 0..{n_source - 1} (pairs {first_few(bad)}, "
            f"values {first_few(src[bad])}); is this landmark file for another mesh?", path)
    uniq, counts = np.unique(src, return_counts=True)
    if (counts > 1).any():
        raise LandmarkError(f"source vertices used by more than one pair: {first_few(uniq[counts > 1])} "
                            "(give each source vertex one target)", path)
    nonfinite = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if len(nonfinite):
        raise LandmarkError(f"{len(nonfinite)} landmark target points are not finite (pairs {first_few(nonfinite)})",
                            path)
    if frame:
        _check_not_collinear(pts, path)
    return src, pts


#: correlation below which a landmark file is taken to be for another scan (:func:`check_fit`)
MIN_CORRELATION = 0.5


def check_fit(pairs: LandmarkPairs, template, scan, path: str | Path | None = None, *, scan_index=None) -> None:
    """Catch a landmark file made for another mesh whose indices happen to be in range.

    ``template`` and ``scan`` are :class:`~estopmotion.mesh.Mesh` values.  Two checks: target
    points must lie on this scan (within 5% of its size), and the landmark layout must
    resemble the template's: the correlation between the pairwise distances of the
    template's landmark vertices and those of their targets (invariant to rigid motion and
    scale).  Measured on the demo: 0.99-1.0 for the real files, 0.90 when half of the body is
    folded by 90 degrees, -0.04-0.09 for another pose's file, and below 0.31 for 99 % of
    random vertex choices; so a limit of 0.5 (:data:`MIN_CORRELATION`) rejects wrong files
    and keeps strongly articulated poses.  The layout check needs at least 5 pairs.
    ``scan_index``: a :class:`~estopmotion.closest.SurfaceIndex` of ``scan`` already built, or None.
    """
    from .closest import SurfaceIndex

    path = path if path is not None else pairs.path
    diag = float(np.linalg.norm(scan.V.max(0) - scan.V.min(0)))
    d = (scan_index or SurfaceIndex(scan.V, scan.F)).query(pairs.target_point).distances
    far = np.flatnonzero(d > 0.05 * diag)
    if len(far):
        raise LandmarkError(
            f"{len(far)} of {len(pairs)} target points lie farther than 5% of the scan size from "
            f"{Path(scan.path).name} (first pair {int(far[0])}, {d[far[0]]:.3g} away): "
            "is this landmark file for another scan?",
            path,
        )
    if len(pairs) < 5:
        return
    da = _pairwise_distances(template.V[pairs.source_vertex])
    db = _pairwise_distances(pairs.target_point)
    if da.std() == 0 or db.std() == 0:
        return
    r = float(np.corrcoef(da, db)[0, 1])
    if r < MIN_CORRELATION:
        raise LandmarkError(
            f"the landmarks do not match {Path(scan.path).name}: the distances between them on the template and "
            f"on the scan are unrelated (correlation {r:.2f}, expected > {MIN_CORRELATION}); "
            "is this landmark file for another scan?",
            path,
        )


def _pairwise_distances(P: np.ndarray) -> np.ndarray:
    """Distances between every two of the points ``P`` ``(k, 3)``, pair ``(i, j)`` with ``i < j`` in
    row order (the order of ``scipy.spatial.distance.pdist``, which :func:`check_fit` used: that
    import cost ~0.1 s of the ``register`` command for ~200 distances)."""
    P = np.asarray(P, dtype=np.float64)
    i, j = np.triu_indices(len(P), k=1)
    return np.sqrt(((P[i] - P[j]) ** 2).sum(axis=1))


def farthest_point_sample(V: np.ndarray, k: int, seed: int = 0) -> np.ndarray:
    """``k`` well-spread vertex indices by farthest-point sampling (deterministic per seed).

    Starts at a seeded random vertex and repeatedly takes the vertex farthest (Euclidean) from
    those chosen: stand-in landmarks for benchmarks and tests, or a starting set to edit.
    One vectorised distance update per sample (``k`` is tens).
    """
    V = np.asarray(V, dtype=np.float64)
    idx = [int(np.random.default_rng(seed).integers(len(V)))]
    d = np.linalg.norm(V - V[idx[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(V - V[i], axis=1))
    return np.array(idx, dtype=np.int64)


def suppress_nearby(V: np.ndarray, order, radius: float, kept: list[int] | None = None) -> list[int]:
    """Greedy non-maximum suppression: take the vertices of ``order`` (best first) in turn unless
    one already kept (``kept`` first) lies within ``radius`` (Euclidean, V's units).

    Salient points of the analysis and of the landmark suggestions are thinned this way.
    """
    kept = list(kept or [])
    for i in order:
        if not kept or np.min(np.linalg.norm(V[kept] - V[int(i)], axis=1)) > radius:
            kept.append(int(i))
    return kept


def _check_not_collinear(P: np.ndarray, path: str | None) -> None:
    c = P - P.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] == 0 or s[1] / s[0] < 1e-6:
        raise LandmarkError("landmarks are collinear (or coincide): they cannot fix an orientation", path)


def load_landmarks(path: str | Path, n_source: int, target_V: np.ndarray) -> LandmarkPairs:
    """Read and validate a landmark file against the source vertex count and target mesh."""
    path = Path(path)
    data = read_json(path, LandmarkError, "landmark file", '{"format": ..., "pairs": [...]}')
    return resolve_landmarks(parse_landmarks(data, str(path)), n_source, target_V, str(path))


def save_landmarks(path: str | Path, source_vertex, target_vertex=None, target_point=None, confidence=None) -> None:
    """Write a landmark file (atomically).  Give ``target_vertex`` or ``target_point`` per pair.

    ``confidence`` (optional, one value in 0..1 per pair) is written as each pair's
    ``"confidence"`` (suggested pairs); readers ignore it.
    """
    src = np.asarray(source_vertex, dtype=np.int64)
    pairs = []
    for i, s in enumerate(src.tolist()):
        if target_vertex is not None and int(np.asarray(target_vertex)[i]) >= 0:
            pairs.append({"source_vertex": s, "target_vertex": int(np.asarray(target_vertex)[i])})
        else:
            pairs.append({"source_vertex": s, "target_point": [float(x) for x in np.asarray(target_point)[i]]})
        if confidence is not None:
            pairs[-1]["confidence"] = round(float(np.asarray(confidence)[i]), 4)
    write_json_atomic(path, {"format": FORMAT, "pairs": pairs})
