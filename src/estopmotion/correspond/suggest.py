"""Suggested landmark pairs: salient points matched consistently with one pose change (thesis 5.3).

Thesis 5.3: "landmark selection could also be replaced by salient point detection".  Steps:

1. Salient points and descriptors on both meshes (:mod:`.descriptors`: extremities and HKS
   feature points; wave- and heat-kernel signatures).
2. Candidate matches: every template salient point with its ``CANDIDATES`` scan salient
   points of most similar descriptor.
3. RANSAC (Fischler & Bolles 1981) over three candidate matches: a hypothesis is kept only
   when its three pairs preserve geodesic distances (relative error below ``geo_tol``: a pose
   change of clay bends it but barely stretches it); it fixes a similarity (Umeyama), and a
   candidate is an inlier when it lands within ``extrinsic_tol`` of the bounding-box diagonal
   under that similarity *and* preserves its geodesic distances to the three.  The geodesic
   test alone cannot tell left from right on a symmetric character (a mirror map is an
   isometry too); the extrinsic one can (a proper similarity cannot mirror), and it is loose
   so that bent limbs still count.  The hypothesis with the largest weighted inlier count wins.
4. Pruning: pairs whose mean relative geodesic distortion to the others exceeds ``geo_tol``
   are dropped one at a time (worst first); the other candidates are re-admitted one at a
   time, best first, when geodesically consistent and when the similarity refitted with them
   keeps every pair within ``extrinsic_tol``.
5. Optional filling up to ``count`` pairs.  ``fill_method = "zoomout"`` (default): a point
   map seeded by the geodesic coordinates of the kept pairs and refined by ZoomOut (Melzi et
   al. 2019, :func:`estopmotion.dense.zoomout_matches`); its most confident matches (cycle
   consistent with the inverse map, geodesic coordinates kept, where the pairs' similarity
   puts them) are taken best first, one per ``nms_radius`` (so they spread over the
   character).  ``"geodesic"``: farthest-point template vertices matched by the geodesic
   coordinates alone (:func:`estopmotion.dense.dense_correspondence`; the earlier method).

Confidence per pair, 0..1: ``exp(-(c / sigma_c)^2) * exp(-(g / geo_tol)^2)`` with ``c`` the
descriptor distance of the pair and ``g`` its mean geodesic distortion; filled pairs get their
map (or dense) confidence times the lowest salient confidence, so the picker lists them last.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError, OptionError
from ..transforms import apply_transform, similarity_transform
from .descriptors import ShapeInfo, shape_info

CANDIDATES = 5  # scan salient points considered per template salient point
FILL_METHODS = ("zoomout", "geodesic")


@dataclass(frozen=True)
class SuggestOptions:
    """Knobs of :func:`suggest_pairs` (distances relative to the scan's bounding-box diagonal).

    Attributes:
        count: pairs to return at most (0: every consistent salient pair); 15 (thesis: 10-15).
        fill: top up to ``count`` with dense geodesic-coordinate matches of farthest-point
            template vertices when fewer salient pairs are consistent; True.
        geo_tol: relative geodesic distortion a consistent pair may have; 0.2 (0.15 before:
            measured 0.18-0.22 equally good and better on the centaur and pcow, 0.25 worse on
            the cat; docs/benchmarks.md "Suggested pairs, third round").
        extrinsic_tol: distance under the RANSAC similarity an inlier may have; 0.25
            (loose: bent limbs move far, a mirrored match moves farther).
        iterations: RANSAC hypotheses; 3000.
        nms_radius: one salient point per this fraction of the diagonal; 0.06.
        seed: RANSAC seed (deterministic results); 0.
        refine: move each kept pair's scan point, within ``nms_radius``, to the vertex whose
            descriptor and leave-one-out geodesic coordinates best match (salient points of
            two meshings are not at the same spot); True.
        fill_method: "zoomout" (functional-map refinement of the dense seed, Melzi et al.
            2019; measured better on every benchmark pair, docs/benchmarks.md) or "geodesic"
            (geodesic coordinates of the kept pairs only); "zoomout".
        stability: with ``fill_method = "zoomout"`` and at least 4 kept pairs, a map match is
            filled in only when it moves less than this (fraction of the scan diagonal) under
            every map seeded with one kept pair left out (:func:`estopmotion.dense.seed_spread`);
            None (off).  Measured at 0.015 (docs/benchmarks.md "Suggested pairs, fourth round"):
            more fill-up pairs within 2 % (8 of the 9 benchmark pairs at >= 80 %, was 7; cat
            71 -> 89 %, pcow 53 -> 77 %, none lower), but registration from the pairs worse on
            the cat (4.11 -> 5.29 % GT error), pcow and cheburashka.  Our reading, not proven:
            the matches it drops lie farther out (on the cat the fill-up moves toward the body),
            where a roughly right pair still guides the registration.
            For fewer, surer pairs to check by hand (the leave-one-out maps: ~1 s of CPU more,
            cat 1.9-2.3 -> 3.2-3.3 s).
    """

    count: int = 15
    fill: bool = True
    geo_tol: float = 0.2
    extrinsic_tol: float = 0.25
    iterations: int = 3000
    nms_radius: float = 0.06
    seed: int = 0
    refine: bool = True
    fill_method: str = "zoomout"
    stability: float | None = None

    def validate(self) -> None:
        if self.stability is not None and not (np.isfinite(self.stability) and 0 < self.stability < 1):
            raise OptionError(f"stability must be in (0, 1) or None, got {self.stability}")
        if self.fill_method not in FILL_METHODS:
            raise OptionError(f"fill_method must be one of {', '.join(FILL_METHODS)}, got {self.fill_method!r}")
        if isinstance(self.count, bool) or not isinstance(self.count, int) or not 0 <= self.count <= 1000:
            raise OptionError(f"count must be a whole number in 0..1000 (0: all consistent pairs), got {self.count!r}")
        for name in ("geo_tol", "extrinsic_tol", "nms_radius"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 < v < 1):
                raise OptionError(f"{name} must be in (0, 1), got {v}")
        if int(self.iterations) < 1:
            raise OptionError(f"iterations must be >= 1, got {self.iterations}")


@dataclass(frozen=True)
class Suggestions:
    """Suggested pairs, most confident first: source vertices, target vertices and points, confidences."""

    source_vertex: np.ndarray
    target_vertex: np.ndarray
    target_point: np.ndarray
    confidence: np.ndarray
    kind: tuple[str, ...]  # "salient" or "dense" per pair
    transform: np.ndarray  # 4x4 similarity template -> scan fitted to the pairs

    def __len__(self) -> int:
        return int(len(self.source_vertex))


def _geo_matrix(info: ShapeInfo, idx: np.ndarray) -> np.ndarray:
    return info.geo.distances(idx)[:, idx] / np.sqrt(info.geo.area)


def _rel(ga: np.ndarray, gb: np.ndarray) -> np.ndarray:
    """Relative geodesic distortion ``|ga - gb| / max(ga, gb)`` (0 where both vanish)."""
    return np.abs(ga - gb) / np.maximum(np.maximum(ga, gb), 1e-12)


def _one_to_one(order: np.ndarray, ci: np.ndarray, cj: np.ndarray) -> np.ndarray:
    """Greedy one-to-one selection of candidates in ``order`` (each i and each j once)."""
    used_i, used_j, out = set(), set(), []
    for c in order:
        if ci[c] in used_i or cj[c] in used_j:
            continue
        used_i.add(ci[c])
        used_j.add(cj[c])
        out.append(int(c))
    return np.asarray(out, dtype=np.int64)


def _ransac(A: ShapeInfo, B: ShapeInfo, ci, cj, cost, GA, GB, opts: SuggestOptions) -> np.ndarray:
    """Candidate ids of the best hypothesis' inliers (one-to-one)."""
    rng = np.random.default_rng(opts.seed)
    pa, pb = A.V[A.salient[ci]], B.V[B.salient[cj]]
    sig = max(float(np.median(cost)), 1e-6)
    p = np.exp(-(cost / sig) ** 2)
    p = p / p.sum()
    best, best_score = np.zeros(0, dtype=np.int64), -1.0
    nc = len(ci)
    for _ in range(int(opts.iterations)):
        s = rng.choice(nc, 3, replace=False, p=p)
        if len(set(ci[s].tolist())) < 3 or len(set(cj[s].tolist())) < 3:
            continue
        g = _rel(GA[np.ix_(ci[s], ci[s])], GB[np.ix_(cj[s], cj[s])])
        if g.max() > opts.geo_tol:
            continue
        T = similarity_transform(pa[s], pb[s], scale=True)
        res = np.linalg.norm(apply_transform(T, pa) - pb, axis=1) / B.diag
        ge = _rel(GA[np.ix_(ci, ci[s])], GB[np.ix_(cj, cj[s])])  # (nc, 3)
        ge[s] = 0.0
        gerr = ge.max(axis=1)
        ok = np.flatnonzero((res < opts.extrinsic_tol) & (gerr < opts.geo_tol))
        if len(ok) < 3:
            continue
        w = (1 - res[ok] / opts.extrinsic_tol) * (1 - gerr[ok] / opts.geo_tol)
        sel = _one_to_one(ok[np.argsort(-w, kind="stable")], ci, cj)
        score = float(((1 - res[sel] / opts.extrinsic_tol) * (1 - gerr[sel] / opts.geo_tol)).sum())
        if score > best_score:
            best, best_score = sel, score
    return best


def _prune(sel: np.ndarray, ci, cj, GA, GB, geo_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop the most distorting pair while any exceeds ``geo_tol``; return (kept, their mean distortion)."""
    sel = np.asarray(sel, dtype=np.int64)
    while len(sel) > 3:
        D = _rel(GA[np.ix_(ci[sel], ci[sel])], GB[np.ix_(cj[sel], cj[sel])])
        m = D.sum(axis=1) / (len(sel) - 1)
        worst = int(np.argmax(m))
        if m[worst] <= geo_tol:
            return sel, m
        sel = np.delete(sel, worst)
    D = _rel(GA[np.ix_(ci[sel], ci[sel])], GB[np.ix_(cj[sel], cj[sel])])
    return sel, D.sum(axis=1) / max(len(sel) - 1, 1)


def _readmit(sel, ci, cj, cost, GA, GB, A, B, opts) -> np.ndarray:
    """Add candidates consistent with the kept pairs, best first, one at a time.

    A candidate must keep its mean geodesic distortion to the kept pairs below ``geo_tol``,
    and the similarity refitted to the kept pairs *plus it* must place every one of them within
    ``extrinsic_tol``.  Refitting per candidate, instead of judging all of them under the kept
    pairs' similarity, matters when the kept pairs cluster on one part: three pairs on a
    cat's tail and hind foot extrapolate to its head with 123 % of the diagonal of error, so a
    right head pair was refused (measured, docs/benchmarks.md "Suggested pairs, third round").
    """
    pa, pb = A.V[A.salient[ci]], B.V[B.salient[cj]]
    gerr = _rel(GA[np.ix_(ci, ci[sel])], GB[np.ix_(cj, cj[sel])]).mean(axis=1)
    ok = np.flatnonzero(gerr < opts.geo_tol)
    out = [int(c) for c in sel]
    used_i, used_j = set(ci[out].tolist()), set(cj[out].tolist())
    for c in ok[np.argsort(gerr[ok] + cost[ok], kind="stable")]:
        if ci[c] in used_i or cj[c] in used_j:
            continue
        trial = out + [int(c)]
        T = similarity_transform(pa[trial], pb[trial], scale=True)
        if np.linalg.norm(apply_transform(T, pa[trial]) - pb[trial], axis=1).max() < opts.extrinsic_tol * B.diag:
            out = trial
            used_i.add(ci[c])
            used_j.add(cj[c])
    return np.asarray(out, dtype=np.int64)


def suggest_pairs(template_V, template_F, scan_V, scan_F, options: SuggestOptions = SuggestOptions()) -> Suggestions:
    """Suggested landmark pairs template -> scan with a confidence each (see the module docstring).

    Parameters
    ----------
    template_V, template_F, scan_V, scan_F : arrays
        The template and the scan, each a cleaned, reasonably even mesh; any relative placement,
        orientation and scale.
    options : SuggestOptions

    Returns
    -------
    Suggestions
        At least 3 pairs, most confident first.  Raises :class:`LandmarkError` when fewer than
        three consistent pairs are found (pick them by hand: ``estopmotion pick``).
    """
    options.validate()
    from ..dense import ZOOMOUT_MAX

    k = ZOOMOUT_MAX if options.fill and options.count and options.fill_method == "zoomout" else 0
    A = shape_info(template_V, template_F, nms_radius=options.nms_radius, what="template", eigenpairs_k=k)
    B = shape_info(scan_V, scan_F, nms_radius=options.nms_radius, what="scan", eigenpairs_k=k)
    if len(A.salient) < 3 or len(B.salient) < 3:
        raise LandmarkError(f"{len(A.salient)} salient points on the template and {len(B.salient)} on the scan: "
                            "at least 3 each are needed to suggest pairs; pick them by hand (estopmotion pick)")
    da, db = A.descriptor[A.salient], B.descriptor[B.salient]
    Dd = np.linalg.norm(da[:, None, :] - db[None, :, :], axis=2)  # (ma, mb)
    m = min(CANDIDATES, len(B.salient))
    top = np.argsort(Dd, axis=1, kind="stable")[:, :m]
    ci = np.repeat(np.arange(len(A.salient)), m)
    cj = top.ravel()
    cost = Dd[ci, cj]
    GA, GB = _geo_matrix(A, A.salient), _geo_matrix(B, B.salient)
    sel = _ransac(A, B, ci, cj, cost, GA, GB, options)
    if len(sel) < 3:
        raise LandmarkError("no three salient points of the template and the scan match consistently "
                            "(different characters, or a scan too broken for geodesics): pick pairs by hand "
                            "(estopmotion pick)")
    sel, _ = _prune(sel, ci, cj, GA, GB, options.geo_tol)
    sel = _readmit(sel, ci, cj, cost, GA, GB, A, B, options)
    sel, gerr = _prune(sel, ci, cj, GA, GB, options.geo_tol)
    sig_c = max(float(np.median(cost)), 1e-6)
    conf = np.exp(-(cost[sel] / sig_c) ** 2) * np.exp(-(gerr / options.geo_tol) ** 2)
    src = A.salient[ci[sel]]
    tv = B.salient[cj[sel]]
    if options.refine and len(src) >= 4:
        tv = _refine(A, B, src, tv, options)
    kinds = ["salient"] * len(sel)
    order = np.argsort(-conf, kind="stable")
    src, tv, conf = src[order], tv[order], conf[order]
    if options.count and len(src) > options.count:
        src, tv, conf = src[: options.count], tv[: options.count], conf[: options.count]
        kinds = kinds[: options.count]
    elif options.fill and options.count and len(src) < options.count:
        fill = _fill_map if options.fill_method == "zoomout" else _fill
        src, tv, conf, kinds = fill(A, B, src, tv, conf, kinds, options)
    T = similarity_transform(A.V[src], B.V[tv], scale=True)
    return Suggestions(src.astype(np.int64), tv.astype(np.int64), B.V[tv].copy(), conf, tuple(kinds), T)


def _refine(A: ShapeInfo, B: ShapeInfo, src: np.ndarray, tv: np.ndarray, opts: SuggestOptions) -> np.ndarray:
    """Each pair's scan vertex moved within ``nms_radius`` to the best descriptor + geodesic-coordinate match.

    Cost of a scan vertex ``y`` for template vertex ``a``: ``|D_A(a) - D_B(y)|^2 / s_d^2 +
    |g_A(a) - g_B(y)|^2 / s_g^2`` with ``g`` the geodesic coordinates to the *other* pairs
    (leave-one-out) over ``sqrt(area)``, both normalised by their median over the ball.
    """
    from scipy.spatial import cKDTree

    ga = A.geo.distances(src)[:, src].T / np.sqrt(A.geo.area)  # (k, k): a_i to a_l
    gB = B.geo.distances(tv) / np.sqrt(B.geo.area)  # (k, nB)
    tree = cKDTree(B.V)
    out = tv.copy()
    k = len(src)
    for i in range(k):
        ball = np.asarray(tree.query_ball_point(B.V[tv[i]], opts.nms_radius * B.diag), dtype=np.int64)
        others = np.delete(np.arange(k), i)
        cd = np.linalg.norm(B.descriptor[ball] - A.descriptor[src[i]], axis=1) ** 2
        cg = ((gB[others][:, ball] - ga[i, others][:, None]) ** 2).sum(axis=0)
        cost = cd / max(float(np.median(cd)), 1e-12) + cg / max(float(np.median(cg)), 1e-12)
        out[i] = ball[int(np.argmin(cost))]
    return out


def _fill(A: ShapeInfo, B: ShapeInfo, src, tv, conf, kinds, opts: SuggestOptions):
    """Top up with dense matches of farthest-point template vertices away from the kept pairs.

    Geodesic coordinates to the kept pairs (:mod:`estopmotion.dense`), searched only among the
    scan vertices within ``extrinsic_tol`` of where the pairs' similarity puts the vertex: with
    few pairs a mirror-symmetric character has two equally good matches, the similarity tells
    which side is which.
    """
    from scipy.spatial import cKDTree

    from ..dense import CONFIDENCE_SIGMA
    from ..landmarks import farthest_point_sample

    T = similarity_transform(A.V[src], B.V[tv], scale=True)
    ga = A.geo.distances(src).T / np.sqrt(A.geo.area)  # (nA, k)
    gb = B.geo.distances(tv).T / np.sqrt(B.geo.area)  # (nB, k)
    tree = cKDTree(B.V)
    extra = farthest_point_sample(A.V, 4 * opts.count)
    R = opts.nms_radius * A.diag
    src_l, tv_l, conf_l, kinds = list(src), list(tv), list(conf), list(kinds)
    floor = float(min(conf))
    for v in extra:
        if len(src_l) >= opts.count:
            break
        if np.min(np.linalg.norm(A.V[src_l] - A.V[v], axis=1)) <= R:
            continue
        ball = np.asarray(tree.query_ball_point(apply_transform(T, A.V[v][None])[0], opts.extrinsic_tol * B.diag),
                          dtype=np.int64)
        if len(ball) == 0:
            continue
        r = np.linalg.norm(gb[ball] - ga[v], axis=1)
        j = int(ball[int(np.argmin(r))])
        if j in tv_l:
            continue
        rel = float(r.min()) / max(float(np.linalg.norm(ga[v])), 1e-12)
        src_l.append(int(v))
        tv_l.append(j)
        conf_l.append(float(np.exp(-(rel / CONFIDENCE_SIGMA) ** 2)) * floor)  # never above the salient pairs
        kinds.append("dense")
    return np.asarray(src_l), np.asarray(tv_l), np.asarray(conf_l), kinds


def _fill_map(A: ShapeInfo, B: ShapeInfo, src, tv, conf, kinds, opts: SuggestOptions):
    """Top up with the most confident matches of a ZoomOut map seeded by the kept pairs.

    Candidates are the template vertices whose match lies within ``extrinsic_tol`` of where
    the pairs' similarity puts them (which side is which on a mirror-symmetric character),
    ordered by the map's confidence (:class:`estopmotion.dense.MapMatches`) and thinned to one
    per ``nms_radius`` around the kept pairs and each other, each scan vertex used once.  With
    ``opts.stability`` only candidates whose match passes the leave-one-out test
    (:func:`_stable_matches`) are taken.
    """
    from ..dense import spectral_shape, zoomout_matches

    SA = spectral_shape(A.V, A.F, solver=A.geo, phi=A.phi)
    SB = spectral_shape(B.V, B.F, solver=B.geo, phi=B.phi)
    mm = zoomout_matches(SA, SB, src, tv)
    T = similarity_transform(A.V[src], B.V[tv], scale=True)
    ext = np.linalg.norm(apply_transform(T, A.V) - B.V[mm.target_vertex], axis=1) / B.diag
    order = np.argsort(-mm.confidence, kind="stable")
    order = order[ext[order] < opts.extrinsic_tol]
    used = set(int(j) for j in tv)
    order = np.asarray([int(v) for v in order if int(mm.target_vertex[v]) not in used], dtype=np.int64)
    stable, chunk = _stable_matches(SA, SB, src, tv, mm.target_vertex, opts), len(order)
    if stable is not None:  # the test on a prefix of the order at a time, until the fill-up is full
        chunk = STABILITY_CHUNK
    kept, extra = [], []
    for s in range(0, len(order), max(chunk, 1)):
        kept += [int(v) for v in order[s:s + chunk]] if stable is None else stable(order[s:s + chunk])
        extra = _spread_picks(A, src, kept, mm.target_vertex, used, opts)
        if len(src) + len(extra) >= opts.count:
            break
    floor = float(min(conf))
    extra = np.asarray(extra, dtype=np.int64)
    return (np.concatenate([src, extra]), np.concatenate([tv, mm.target_vertex[extra]]),
            np.concatenate([conf, mm.confidence[extra] * floor]), list(kinds) + ["dense"] * len(extra))


#: candidates given the leave-one-out test at a time (the test stops once the fill-up is full)
STABILITY_CHUNK = 512


def _stable_matches(SA, SB, src, tv, target_vertex, opts: SuggestOptions):
    """A filter of candidate template vertices: those whose map match is stable under leaving one pair out.

    :func:`estopmotion.dense.seed_spread` below ``opts.stability``.  None (every candidate
    passes) with ``stability=None`` or fewer than 4 kept pairs: two pairs left cannot place a
    match (a mirror image fits them as well), so every match would move.
    """
    from ..dense import leave_one_out_maps, seed_spread

    if opts.stability is None or len(src) < 4:
        return None
    maps = leave_one_out_maps(SA, SB, src, tv)

    def stable(rows: np.ndarray) -> list[int]:
        rows = np.asarray(rows, dtype=np.int64)
        if len(rows) == 0:
            return []
        return [int(v) for v in rows[seed_spread(SA, SB, maps, target_vertex, rows) < opts.stability]]

    return stable


def _spread_picks(A: ShapeInfo, src, order: list[int], target_vertex, used: set, opts: SuggestOptions) -> list[int]:
    """The first of ``order`` one per ``nms_radius`` (around the kept pairs and each other), each scan vertex once."""
    from ..landmarks import suppress_nearby

    picked = suppress_nearby(A.V, order, opts.nms_radius * A.diag, [int(v) for v in src])[len(src):]
    extra, seen = [], set(used)
    for v in picked:
        j = int(target_vertex[v])
        if j in seen:
            continue
        seen.add(j)
        extra.append(v)
        if len(src) + len(extra) >= opts.count:
            break
    return extra
