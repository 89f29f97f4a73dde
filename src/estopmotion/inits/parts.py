"""Init ``parts``: every part of the template starts from its own similarity (thesis 5.2.1, "Enhancement 4").

The thesis registered Hellidropter's propeller and head separately (Table 5.7: faster, fewer
landmarks).  Registering parts separately tears the mesh, so here the parts only shape the
*start*, and one whole-body NRICP (:func:`estopmotion.register.register`) finishes:

1. each part ``k`` gets the similarity ``T_k`` (Umeyama) of the landmark pairs on it; a part
   whose landmarks do not span a plane (one or two, or collinear) is hinged at its border with
   a part already placed (:func:`_joint_fit`: a leg with one landmark on its paw swings about
   the hip), or, without such a neighbour, keeps the rotation and scale of the all-landmark
   similarity and is moved so its landmarks' centroid lands on theirs;
2. skinning weights: the one-hot part indicators diffused over the template by one implicit
   heat step ``(M - t L) W = M H`` (cotangent Laplacian ``L``, Voronoi mass ``M``, libigl),
   ``t = (transition * diagonal)**2``; the constant is in the kernel of ``L``, so every
   vertex's weights sum to 1 and the blend spans a few ``transition`` diagonals around each
   border (our choice: the thesis blends nothing, it registers the parts separately; cutting
   the heat kernel's tails with a smoothstep made narrower joints that folded);
3. joints with a landmark in them: the weight that landmark asks for (:func:`landmark_weights`:
   the blend of its two parts that lands it on its target) is held there and the joint's band
   re-solved around it (:func:`joint_weights`: a volumetric biharmonic spline by default), then
   the parts' similarities are refitted with the new weights (twice): where the scan shows how
   far along the joint the turn has got, the start follows it instead of the heat kernel's profile;
4. blending: the screw (log-linear) blend of the parts' rigid motions (Alexa 2002,
   :func:`blend_rigid_log`; or dual-quaternion skinning, Kavan et al. 2007) after a
   per-vertex log-blended scale, which, unlike linear blending, does not collapse a joint
   whose parts turned far apart (150 degrees);
5. the fold guard (:func:`estopmotion.metrics.fold_guard`) checks the blended start: where
   faces flipped, wider transitions (2, 4, 8 times) are tried and the narrowest with the fewest
   flipped faces kept (until issue 12's second round: the first without any, up to 8 times
   wider, which on the TOSCA cat blurred every leg over the body);
6. a second start (``PartsOptions.arap``): the blend bent as rigidly as possible until every
   landmark sits on its target (:func:`arap_to_landmarks`), where per-part similarities leave
   a bending spine 4-15 % of the diagonal off at the landmarks; both starts are finished by
   NRICP (the second with more inner iterations) and the blend's is kept unless the other
   ends clearly closer to the scan (:func:`_closest_finish`); on a large pose (the blend misses
   its landmarks by more than ``PartsOptions.large_pose``, :func:`landmark_miss`) that second
   finish runs a finer stiffness schedule (:func:`continuation_schedule`) and the dense
   correspondence term, which hold the vertices between far-apart landmarks, pulling harder
   where the landmarks leave a large gap (:func:`landmark_gap`);
7. the joints' profiles (``PartsOptions.profile``): with the parts' similarities refined on the
   scan (:func:`icp_parts`), every joint's transition along its axis (:func:`joint_axis`) is
   fitted to the scan and the landmarks (:func:`fit_profiles`: a monotone piecewise-linear profile,
   twelve numbers per joint, and the axis's direction), and that start replaces the blend unless it
   folds more faces or is not much closer to the scan (:func:`_profile_start`): the heat kernel's
   profile, its long tails and the anchors' uneven spread round a tube left the 150-degree twist
   8-10 degrees behind.

``parts = "auto"``: the parts come from motion segmentation
(:func:`estopmotion.segment.segment_motion`) of a first whole-body registration (init
``rigid``); parts with fewer than three landmarks join their neighbours; of the two results the
one closer to the scan (Chamfer) is returned (:func:`_closer_of`, ``solver["parts"]["kept"]``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError, OptionError
from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from ..progress import ProgressFn, report
from ..transforms import cross_matrix


def continuation_schedule(first: float = 50.0, last: float = 0.4, levels: int = 16) -> tuple[float, ...]:
    """NRICP stiffness levels ``alpha_l = first (last / first)**(l / (levels - 1))``, ``l = 0..levels-1``.

    The geometric schedule of Amberg et al. 2007 (section 3.2: "alpha is decreased" from a stiff
    start, each level initialised by the previous one) between the same ends as
    ``NricpOptions.stiffness`` (50 -> 0.4, dimensionless), but in finer steps: with 16 levels each
    lowers the stiffness by a factor 0.72 instead of 0.33-0.42.  A continuation: every level
    starts next to its own minimum, so a start 20-32 % of the diagonal from its pose slides less
    along the scan before the soft levels (TOSCA quadrupeds with limb landmarks, the part init's
    ARAP finish at 20 inner iterations: cat 2.04 / 8.57 -> 1.91 / 7.95 % mean / max ground-truth
    error, horse 1.18 / 6.63 -> 1.04 / 6.50 %, docs/benchmarks.md "Parts, fourth round").
    Recommended: the defaults (16 levels; 11 gave 1.94 / 8.09 and 1.07 / 6.51, 24 within 0.02 %
    of 16).
    """
    if not (first > 0 and last > 0 and last <= first and int(levels) >= 1):
        raise OptionError(f"a stiffness schedule needs first >= last > 0 and levels >= 1, got {first}, {last}, {levels}")
    return tuple(float(x) for x in np.geomspace(float(first), float(last), int(levels)))


#: the stiffness schedule of the part init's ARAP finish (:func:`continuation_schedule`, ``PartsOptions.arap_stiffness``)
ARAP_STIFFNESS = continuation_schedule()


@dataclass(frozen=True)
class PartsOptions:
    """Options of init ``parts`` (``[register] parts`` in character.toml, ``--parts`` of ``register``).

    ``parts``: a parts file (``estopmotion.parts/1``) of the template, or ``"auto"`` (motion
    segmentation of a first registration); ``transition``: width of the blend between parts as a
    fraction of the template's bounding-box diagonal (recommended 0.05); ``max_parts``: at most
    this many parts with ``"auto"`` (recommended 4); ``digest``: the parts file's SHA-256 (set by
    the CLI and the pipeline so the cache follows the file's content); ``scan_parts``: a parts
    file of the scan whose part names are the template's: NRICP then rejects every
    correspondence that lands on another part than its template vertex's (CLI ``--scan-parts``).
    ``fit_weights``: landmarks inside a joint set the blend there (:func:`landmark_weights`,
    :func:`joint_weights`; recommended True); ``blend``: ``"log"`` (recommended: the screw
    blend of Alexa 2002, :func:`blend_rigid_log`) or ``"dq"`` (dual quaternions, Kavan et al.
    2007, the blend before issue 12's second round); ``volumetric``: a joint's weights are spread
    through the solid (:func:`_volumetric_band`; recommended True) rather than along the
    surface; ``joint_stiffness``: NRICP's stiffness in the middle of a joint relative to inside
    a part (:func:`joint_stiffness`; 1 = uniform, recommended; 0.1 lowered the twist's max error
    by a tenth but doubled the folds on the TOSCA cat, docs/benchmarks.md); ``unfold``: NRICP's
    finish opens the faces it folded (:mod:`estopmotion.register.unfold`, as
    ``NricpOptions.unfold``, which is off for the other inits; recommended True); ``icp``: every
    part's similarity refined by ICP of its core on the scan (:func:`icp_parts`; recommended False);
    ``arap``: the blended start is also bent as rigidly as possible onto the landmarks
    (:func:`arap_to_landmarks`) and finished by NRICP with at least ``arap_inner`` inner
    iterations per stiffness level (``NricpOptions.max_inner``; recommended 20: from such a
    start the default 3 stop long before a level has converged, TOSCA horse15 -> horse0 with
    limb landmarks 1.77 % with 3, 1.40 with 10, 1.17-1.18 with 20); the blended start's finish is
    kept unless this one ends clearly closer to the scan (:func:`_closest_finish`; recommended
    True; the second finish takes 1.5-2.5 times the first's on the bench cases).  ``profile``:
    every joint's transition along its axis, and the axis, are fitted to the scan
    (:func:`fit_profiles`, the parts' similarities refined by :func:`icp_parts` first) and that
    start kept unless it folds more faces or is not much closer to the scan (:func:`_profile_start`,
    :data:`PROFILE_MARGIN`; recommended True: the synthetic twist 60 / 90 / 150 degrees 0.18 / 1.82,
    0.27 / 2.64, 0.45 / 4.18 -> 0.05 / 0.33, 0.06 / 0.51, 0.09 / 0.86 % mean / max of the diagonal;
    rejected, so the result is unchanged, on Hellidropter and the TOSCA cases, at 1-4 s).
    ``arap_stiffness``: the stiffness schedule of that finish (``NricpOptions.stiffness``;
    recommended :data:`ARAP_STIFFNESS`, 16 levels 50 -> 0.4, :func:`continuation_schedule`;
    ``None``: the registration options' schedule, as before issue 12's fourth round).
    ``arap_dense_weight``: that finish's ``NricpOptions.dense_weight`` at least (thesis
    Enhancement 3, :mod:`estopmotion.register.dense_term`: every vertex also pulled towards its
    geodesic-coordinate match from the landmarks, fading with the stiffness), which holds the
    vertices between far-apart landmarks where the closest points let them slide along the
    scan; recommended 3 (TOSCA quadrupeds, limb landmarks: cat 1.91 -> 1.81 %, horse 1.04 ->
    0.98 % mean ground-truth error; 10 halves the error with spread landmarks but adds folds
    with limb ones, docs/benchmarks.md "Parts, fourth round"); 0: off.  ``gap_dense_weight``
    replaces it where the landmarks leave a vertex farther than ``landmark_gap`` of the
    template's diagonal along the mesh (:func:`landmark_gap`): there the closest points and the
    landmarks alone cannot place the vertices, and the dense matches are the only pull
    (recommended 10 and 0.2: the TOSCA quadrupeds' 12 spread landmarks leave gaps of 0.26 / 0.37
    (cat / horse), where 10 takes the mean ground-truth error with a parts file from 2.96 / 2.14
    to 1.98 / 1.81 %; their 16 limb landmarks 0.16 / 0.18, where 10 added folds and raised the
    maximum, and TOSCA cat0 -> cat2 with 20 landmarks 0.15, so those keep 3;
    docs/benchmarks.md "Parts, fifth round").  Those apply only to a large pose: where the
    blended start misses its landmarks by more than ``large_pose`` of the scan's diagonal on
    average (:func:`landmark_miss`; recommended 0.05: the TOSCA quadruped pairs miss by 6-23 %,
    where they lower the error; Hellidropter, the twists and TOSCA horse0 -> horse7 by 0.3-4.1 %,
    where the ARAP start is already near its pose and the longer schedule only slid vertices
    along the scan: Hellidropter's vertex Hausdorff +2-3 %, up to +29 % with the dense pull as
    well); elsewhere the ARAP finish is the registration options' schedule and dense weight, as
    before.
    """

    parts: str = "auto"
    transition: float = 0.05
    max_parts: int = 4
    digest: str = ""
    scan_parts: str | None = None
    joint_stiffness: float = 1.0
    fit_weights: bool = True
    blend: str = "log"
    volumetric: bool = True
    unfold: bool = True
    icp: bool = False
    arap: bool = True
    arap_inner: int = 20
    profile: bool = True
    arap_stiffness: tuple[float, ...] | None = ARAP_STIFFNESS
    arap_dense_weight: float = 3.0
    large_pose: float = 0.05
    gap_dense_weight: float = 10.0
    landmark_gap: float = 0.2

    def validate(self) -> None:
        if not isinstance(self.parts, str) or not self.parts:
            raise OptionError("parts must be a parts file or \"auto\"")
        if not (isinstance(self.transition, (int, float)) and 0 < self.transition <= 1):
            raise OptionError(f"transition must be in (0, 1] (fraction of the diagonal), got {self.transition!r}")
        if not (isinstance(self.max_parts, int) and 1 <= self.max_parts <= 32):
            raise OptionError(f"max_parts must be an integer in 1..32, got {self.max_parts!r}")
        if self.blend not in ("log", "dq"):
            raise OptionError(f"blend must be 'log' or 'dq', got {self.blend!r}")
        for name in ("fit_weights", "volumetric", "unfold", "icp", "arap", "profile"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise OptionError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if not (isinstance(self.arap_inner, (int, np.integer)) and 1 <= self.arap_inner <= 1000):
            raise OptionError(f"arap_inner must be an integer in 1..1000, got {self.arap_inner!r}")
        if self.arap_stiffness is not None:
            a = np.asarray(self.arap_stiffness, dtype=float)
            if a.ndim != 1 or len(a) == 0 or not np.isfinite(a).all() or (a <= 0).any() or (np.diff(a) > 0).any():
                raise OptionError(f"arap_stiffness must be a non-increasing schedule of positive numbers, got "
                                  f"{self.arap_stiffness!r}")
        if not (isinstance(self.arap_dense_weight, (int, float)) and np.isfinite(self.arap_dense_weight)
                and self.arap_dense_weight >= 0):
            raise OptionError(f"arap_dense_weight must be >= 0, got {self.arap_dense_weight!r}")
        if not (isinstance(self.gap_dense_weight, (int, float)) and np.isfinite(self.gap_dense_weight)
                and self.gap_dense_weight >= 0):
            raise OptionError(f"gap_dense_weight must be >= 0, got {self.gap_dense_weight!r}")
        if not (isinstance(self.landmark_gap, (int, float)) and np.isfinite(self.landmark_gap) and self.landmark_gap > 0):
            raise OptionError(f"landmark_gap must be > 0 (fraction of the diagonal), got {self.landmark_gap!r}")
        if not (isinstance(self.large_pose, (int, float)) and np.isfinite(self.large_pose) and self.large_pose >= 0):
            raise OptionError(f"large_pose must be >= 0 (fraction of the diagonal), got {self.large_pose!r}")
        if not (isinstance(self.joint_stiffness, (int, float)) and 0 < self.joint_stiffness <= 1):
            raise OptionError(f"joint_stiffness must be in (0, 1], got {self.joint_stiffness!r}")


def check_part_landmarks(parts, pairs: LandmarkPairs, where: str | None = None) -> None:
    """Every part must hold at least one landmark's source vertex (:class:`LandmarkError` naming the part)."""
    have = np.bincount(parts.labels[np.asarray(pairs.source_vertex, dtype=np.int64)], minlength=parts.count)
    empty = [parts.names[i] for i in np.flatnonzero(have == 0)]
    if empty:
        raise LandmarkError(f"part {empty[0]!r} has no landmark ({len(empty)} of {parts.count} parts have none): "
                            f"add a landmark on {empty[0]!r} (estopmotion pick), or merge it with its neighbour in "
                            "the parts file", where)


def _spans_plane(P: np.ndarray) -> bool:
    """Three or more points not (nearly) collinear: enough for a similarity of their own."""
    if len(P) < 3:
        return False
    sv = np.linalg.svd(P - P.mean(0), compute_uv=False)
    return bool(sv[1] > 1e-3 * max(sv[0], 1e-300))


def _joint_fit(V0: np.ndarray, P: np.ndarray, Q: np.ndarray, w: np.ndarray, ring: np.ndarray,
               T_parent: np.ndarray) -> np.ndarray:
    """Similarity of a part with too few landmarks to turn on its own (``P`` -> ``Q``, weights
    ``w``): it stays attached at its joint and swings about it, as a skeleton's bone would.

    The joint is the centroid of ``ring`` (the part's vertices next to the part ``T_parent``
    already placed); it follows ``T_parent`` with 10 times the landmarks' weight, so the fit
    (weighted Kabsch of the parent-scaled points) is nearly a turn about it that brings the
    landmarks onto their targets; the ring's vertices, following ``T_parent`` with a tenth of
    the landmarks' weight, only fix the twist about the line joint -> landmark, which one or
    two landmarks leave free.  The part keeps the parent's scale.  A leg with one landmark on
    its paw swings about the hip onto it, where a translation alone would tear it from the body.
    """
    from ..transforms import similarity_transform

    s = float(np.cbrt(np.linalg.det(T_parent[:3, :3])))
    tw = max(1.0, float(w.sum()))
    X = np.vstack([P, V0[ring].mean(0, keepdims=True), V0[ring]])
    Y = X[len(P):] @ T_parent[:3, :3].T + T_parent[:3, 3]
    Y = np.vstack([Q, Y])
    wr = np.concatenate([w, [10.0 * tw], np.full(len(ring), 0.1 * tw / len(ring))])
    T = similarity_transform(s * X, Y, scale=False, weights=wr)
    S = np.eye(4)
    S[:3, :3] *= s
    return T @ S


def part_transforms(V0: np.ndarray, labels: np.ndarray, k: int, src: np.ndarray, tgt: np.ndarray,
                    weights: np.ndarray | None = None, F: np.ndarray | None = None) -> np.ndarray:
    """``(k, 4, 4)`` similarity per part from the landmark pairs on it (see the module docstring, step 1).

    ``weights`` ``(n, k)`` (the skinning weights): a landmark counts for part ``i`` with weight
    ``weights[v, i]**2``, so one in the middle of a joint, which moved half with each part,
    does not tilt either part's similarity much.  ``F`` (the faces): a part whose landmarks of
    weight above 1/2 do not span a plane is hinged at its border with a neighbour already placed
    (:func:`_joint_fit`; parts are placed in order, those with their own similarity first);
    without ``F``, or without such a neighbour, it keeps the all-landmark rotation and scale,
    moved so its landmarks' centroid lands on theirs.
    """
    from ..transforms import similarity_transform

    T_all = similarity_transform(V0[src], tgt, scale=True)
    out = np.repeat(T_all[None], k, axis=0)
    lab = labels[src]
    placed = np.zeros(k, dtype=bool)
    pending = []
    for i in range(k):
        on = lab == i
        P, Q = V0[src[on]], tgt[on]
        if len(P) == 0:
            continue
        w = np.ones(len(P)) if weights is None else np.maximum(weights[src[on], i] ** 2, 1e-6)
        if _spans_plane(P[w > 0.25]):  # landmarks that mostly move with the part (weight > 1/2) turn it
            out[i] = similarity_transform(P, Q, scale=True, weights=w)
            placed[i] = True
        else:
            pending.append((i, P, Q, w))
    if F is not None and placed.any() and pending:
        from ..geometry import unique_edges

        E = unique_edges(F)
        E = E[labels[E[:, 0]] != labels[E[:, 1]]]  # edges across a border
        a, b = np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]]  # both directions
        while pending:
            for item in pending:
                i, P, Q, w = item
                mine = (labels[a] == i) & placed[labels[b]]
                if not mine.any():
                    continue
                parent = int(np.bincount(labels[b[mine]], minlength=k).argmax())
                ring = np.unique(a[mine & (labels[b] == parent)])
                out[i] = _joint_fit(V0, P, Q, w, ring, out[parent])
                placed[i] = True
                pending.remove(item)
                break
            else:
                break
    for i, P, Q, w in pending:  # too few to turn the part: the global rotation and scale, moved onto its landmarks
        out[i][:3, 3] += Q.mean(0) - (P.mean(0) @ T_all[:3, :3].T + T_all[:3, 3])
    return out


def skinning_weights(V: np.ndarray, F: np.ndarray, labels: np.ndarray, k: int, transition: float,
                     anchors: tuple[np.ndarray, np.ndarray] | None = None, volumetric: bool = False) -> np.ndarray:
    """``(n, k)`` weights: one implicit heat step of the one-hot part indicators (module docstring, step 2).

    ``anchors`` ``(ids (a,), values (a, k))``: weights the landmarks asked for
    (:func:`landmark_weights`); the bands of the joints holding them are then re-solved around
    them (:func:`joint_weights`; ``volumetric``: through the solid, :func:`_volumetric_band`,
    else along the surface).  Our addition (the thesis blends nothing).
    """
    import scipy.sparse as sp

    from ..geometry import bounding_box_diagonal, cotangent_laplacian, mass_matrix
    from ..sparse import SPDFactor

    n = len(V)
    H = np.zeros((n, k))
    H[np.arange(n), labels] = 1.0
    if k == 1:
        return H
    L = cotangent_laplacian(V, F)
    M = mass_matrix(V, F)
    t = (transition * bounding_box_diagonal(V)) ** 2
    W = SPDFactor(sp.csr_matrix(M - t * L)).solve(M @ H)
    W = np.clip(W, 0.0, None)
    W = W / np.maximum(W.sum(1, keepdims=True), 1e-300)
    if anchors is not None and len(anchors[0]):
        if volumetric:
            from ..geometry import vertex_adjacency

            W = joint_weights(L, M, W, anchors, V=V, A=vertex_adjacency(F, n))
        else:
            W = joint_weights(L, M, W, anchors)
    return W


def _volumetric_band(V: np.ndarray, A, W: np.ndarray, free: np.ndarray, val: np.ndarray, ids: np.ndarray,
                     rings: int = 2, max_points: int = 1000) -> np.ndarray:
    """The free band's weights by the volumetric biharmonic spline of the fixed values around it.

    The fixed values are the anchors' and those of the ``rings`` rings of fixed vertices around
    the band (two rings: the weights leave the band with the slope they had); they are
    interpolated in space by ``f(x) = sum_j c_j |x - x_j| + d^T [x, 1]``, the radial basis of the
    biharmonic equation in three dimensions (Duchon 1977; Carr et al. 2001), so the transition
    is spread through the solid between the band's edges as in a bent piece of clay, not along
    the surface (where a neck that widens into a ball would take the blend around the ball's
    underside).  At most ``max_points`` constraints (a regular subset of the rings).
    """
    m = free.copy()
    for _ in range(int(rings)):
        m = m | (A @ m.astype(np.float64) > 0)
    ring = np.flatnonzero(m & ~free)
    ring = ring[:: max(1, int(np.ceil(len(ring) / max_points)))]
    c = np.unique(np.concatenate([ring, ids]))
    X = V[c]
    Phi = np.linalg.norm(X[:, None] - X[None], axis=2)
    P = np.hstack([X, np.ones((len(X), 1))])
    K = np.block([[Phi, P], [P.T, np.zeros((4, 4))]])
    rhs = np.vstack([val[c], np.zeros((4, W.shape[1]))])
    try:
        coef = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:  # coplanar constraints: the affine part is not determined
        coef = np.linalg.lstsq(K, rhs, rcond=None)[0]
    out = val.copy()
    fi = np.flatnonzero(free)
    for lo in range(0, len(fi), 2000):  # in chunks: a (rows x constraints) distance block at a time
        Y = V[fi[lo:lo + 2000]]
        out[fi[lo:lo + 2000]] = (np.linalg.norm(Y[:, None] - X[None], axis=2) @ coef[: len(c)]
                                 + np.hstack([Y, np.ones((len(Y), 1))]) @ coef[len(c):])
    out = np.clip(out, 0.0, None)
    return out / np.maximum(out.sum(1, keepdims=True), 1e-300)


def joint_weights(L, M, W: np.ndarray, anchors: tuple[np.ndarray, np.ndarray], core: float = 0.99,
                  V: np.ndarray | None = None, A=None) -> np.ndarray:
    """Weights ``(n, k)`` re-solved inside the joints that hold an anchor: biharmonic, everything else fixed.

    An anchor ``(id, values)`` between parts ``a`` and ``b`` (its two largest values) frees the
    band of that joint: the vertices where ``a`` and ``b`` together weigh more than ``core``
    (recommended 0.99) and each of them more than ``1 - core``.  The free vertices get the
    minimiser of the biharmonic energy ``tr(W^T L M^-1 L W)`` (Jacobson et al. 2011, bounded
    biharmonic weights, without the bounds: clipped to [0, 1] and renormalised) with the anchors
    at their values and every other vertex at its heat weight; fixed values that sum to one give
    free ones that sum to one.
    """
    import scipy.sparse as sp

    from ..sparse import SPDFactor

    n, k = W.shape
    ids = np.asarray(anchors[0], dtype=np.int64)
    vals = np.asarray(anchors[1], dtype=np.float64)
    free = np.zeros(n, dtype=bool)
    for v in vals:
        a, b = np.argsort(v)[-2:]
        free |= (W[:, a] + W[:, b] > core) & (np.minimum(W[:, a], W[:, b]) > 1.0 - core)
    free[ids] = False
    if not free.any():
        return W
    val = W.copy()
    val[ids] = vals
    if V is not None:
        return _volumetric_band(V, A, W, free, val, ids)
    fi, xi = np.flatnonzero(free), np.flatnonzero(~free)
    mi = 1.0 / np.maximum(M.diagonal(), 1e-300)
    L = sp.csr_matrix(L)
    Q = sp.csr_matrix(L.T @ sp.diags(mi) @ L)
    Qff = Q[fi][:, fi]
    rhs = -(Q[fi][:, xi] @ val[xi])
    out = val.copy()
    out[fi] = SPDFactor(sp.csr_matrix(Qff + 1e-12 * abs(Qff.diagonal()).mean() * sp.identity(len(fi)))).solve(rhs)
    out = np.clip(out, 0.0, None)
    return out / np.maximum(out.sum(1, keepdims=True), 1e-300)


def _quat(R: np.ndarray) -> np.ndarray:
    """``(k, 4)`` unit quaternions ``(w, x, y, z)`` of proper rotations ``(k, 3, 3)``."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, v1, w2, v2 = a[..., :1], a[..., 1:], b[..., :1], b[..., 1:]
    return np.concatenate([w1 * w2 - (v1 * v2).sum(-1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], -1)


def _se3_v(w: np.ndarray) -> np.ndarray:
    """``V(w) = I + (1 - cos a)/a^2 [w] + (a - sin a)/a^3 [w]^2`` (``a = |w|``), which maps a
    twist's linear part to the translation of its exponential, ``(..., 3, 3)``."""
    a = np.linalg.norm(w, axis=-1)[..., None, None]
    small = a < 1e-8
    a_ = np.where(small, 1.0, a)
    c1 = np.where(small, 0.5, (1 - np.cos(a_)) / a_ ** 2)
    c2 = np.where(small, 1.0 / 6.0, (a_ - np.sin(a_)) / a_ ** 3)
    K = cross_matrix(w)
    return np.eye(3) + c1 * K + c2 * (K @ K)


def blend_rigid_log(R: np.ndarray, t: np.ndarray, W: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``Y`` ``(n, 3)`` moved by the log-linear blend of the rigid motions ``y -> R_k y + t_k``
    (``R`` ``(k, 3, 3)``, ``t`` ``(k, 3)``) with weights ``W`` ``(n, k)``: Alexa 2002 ("Linear
    combination of transformations"), taken relative to each vertex's heaviest part ``a``,

        M(v) = M_a exp( sum_k W_vk log(M_a^-1 M_k) )      (se(3) exponential and logarithm),

    which for two parts is the screw geodesic (ScLERP): a part turned by ``phi`` about an axis
    gives a joint vertex of weight ``w`` the turn ``w phi`` exactly (dual-quaternion blending
    is only close to that, and 10-15 degrees off at ``phi`` = 150).
    """
    from scipy.spatial.transform import Rotation

    k = len(R)
    Rrel = np.einsum("aji,bjk->abik", R, R)  # R_a^T R_b
    trel = np.einsum("aji,abj->abi", R, t[None, :, :] - t[:, None, :])  # R_a^T (t_b - t_a)
    w = Rotation.from_matrix(Rrel.reshape(-1, 3, 3)).as_rotvec().reshape(k, k, 3)
    u = np.linalg.solve(_se3_v(w), trel[..., None])[..., 0]  # (k, k, 3)
    a = W.argmax(1)
    ww = np.einsum("nb,nbi->ni", W, w[a])
    uu = np.einsum("nb,nbi->ni", W, u[a])
    Rb = Rotation.from_rotvec(ww).as_matrix()
    tb = np.einsum("nij,nj->ni", _se3_v(ww), uu)
    Yl = np.einsum("nij,nj->ni", Rb, Y) + tb  # the relative motion, then part a's
    return np.einsum("nij,nj->ni", R[a], Yl) + t[a]


def blend_similarities(V0: np.ndarray, T: np.ndarray, W: np.ndarray, center: np.ndarray | None = None,
                       blend: str = "dq") -> np.ndarray:
    """Positions of ``V0`` under the per-part similarities ``T`` ``(k, 4, 4)`` blended by ``W`` ``(n, k)``.

    The scale is blended in log space and applied about ``center`` (default: the centroid of
    ``V0``, the template's), the rigid motions by dual quaternions (antipodal quaternions aligned
    with each vertex's heaviest part).
    """
    from scipy.spatial.transform import Rotation

    c = V0.mean(0) if center is None else np.asarray(center, dtype=np.float64)
    s = np.cbrt(np.linalg.det(T[:, :3, :3]))
    R = T[:, :3, :3] / s[:, None, None]
    t = T[:, :3, 3] + (s[:, None] * np.einsum("kij,j->ki", R, c))  # x -> R (s (x - c)) + t'
    if blend == "log":
        return blend_rigid_log(R, t, W, np.exp(W @ np.log(s))[:, None] * (V0 - c))
    q = _quat(R)
    qd = 0.5 * _qmul(np.concatenate([np.zeros((len(t), 1)), t], 1), q)
    ref = q[W.argmax(1)]
    sign = np.sign(ref @ q.T)
    sign[sign == 0] = 1.0
    Ws = W * sign
    b0, bd = Ws @ q, Ws @ qd
    nrm = np.linalg.norm(b0, axis=1, keepdims=True)
    b0, bd = b0 / nrm, bd / nrm
    conj = b0 * np.array([1.0, -1, -1, -1])
    tv = 2.0 * _qmul(bd, conj)[:, 1:]
    Rv = Rotation.from_quat(np.concatenate([b0[:, 1:], b0[:, :1]], 1)).as_matrix()
    sv = np.exp(W @ np.log(s))
    return np.einsum("nij,nj->ni", Rv, sv[:, None] * (V0 - c)) + tv


def joint_stiffness(W: np.ndarray, low: float) -> np.ndarray:
    """Per-vertex NRICP stiffness factor ``(n,)`` from the skinning weights ``W`` ``(n, k)``
    (``vertex_stiffness`` of :func:`estopmotion.register.register`): 1 inside a part (one weight
    1), ``low`` where two parts weigh the same (the middle of a joint), ``low + (1 - low) d**2``
    with ``d`` the difference of the vertex's two largest weights.
    """
    Ws = np.sort(W, axis=1)
    d = Ws[:, -1] - (Ws[:, -2] if W.shape[1] > 1 else 0.0)
    return low + (1.0 - low) * d ** 2


def _pair_blends(V0: np.ndarray, T: np.ndarray, v: np.ndarray, own: int, grid: np.ndarray,
                 blend: str = "dq") -> tuple[np.ndarray, np.ndarray]:
    """Blended positions ``(k, g, 3)`` of the template point ``v`` with weight ``1 - w`` on part
    ``own`` and ``w`` on part ``b``, for every part ``b`` and every ``w`` of ``grid``; and those weights ``(k, g, k)``."""
    k, g = len(T), len(grid)
    Wg = np.zeros((k, g, k))
    Wg[:, :, own] = 1.0 - grid[None, :]
    Wg[np.arange(k), :, np.arange(k)] += grid[None, :]
    Wg[own, :, :] = 0.0
    Wg[own, :, own] = 1.0
    P = blend_similarities(np.repeat(v[None], k * g, 0), T, Wg.reshape(-1, k), center=V0.mean(0), blend=blend)
    return P.reshape(k, g, 3), Wg


def landmark_weights(V0: np.ndarray, labels: np.ndarray, T: np.ndarray, src: np.ndarray, tgt: np.ndarray,
                     W: np.ndarray | None = None, gain: float = 0.5, steps: int = 41, blend: str = "dq",
                     band: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """The skinning weights each landmark asks for: ``(ids (a,), values (a, k))``.

    A landmark between two parts (in a joint) moved partly with each: for every landmark the
    blend (:func:`blend_similarities`) of its own part ``a`` with weight ``1 - w`` and one other
    part ``b`` with weight ``w`` is evaluated on a grid of ``steps`` values of ``w`` in [0, 1], and
    the ``(b, w)`` that brings it closest to its target is kept when it removes at least ``gain``
    (recommended 0.5) of the residual of its own part's similarity alone: a landmark whose
    residual comes from a deformation inside its part (a squashed body), which no blend explains,
    gives no anchor.  With the heat weights ``W`` ``(n, k)`` only landmarks in a joint count:
    ``b`` must weigh more than ``band`` (recommended 1e-3) at the landmark.  Our addition (the thesis has no blend): the transition then follows the
    landmarks in a joint instead of the heat kernel's profile.
    """
    grid = np.linspace(0.0, 1.0, int(steps))
    ids, vals = [], []
    for v_id, q in zip(src, tgt):
        own = int(labels[v_id])
        P, Wg = _pair_blends(V0, T, V0[v_id], own, grid, blend)
        r = np.linalg.norm(P - q, axis=2)  # (k, g)
        if W is not None:  # only the parts whose band reaches the landmark
            r[(W[v_id] <= band) & (np.arange(len(T)) != own)] = np.inf
        r0 = r[own, 0]
        b, j = np.unravel_index(np.argmin(r), r.shape)
        if r[b, j] <= (1.0 - gain) * r0 and r0 > 0:
            ids.append(int(v_id))
            vals.append(Wg[b, j])
    k = len(T)
    return np.asarray(ids, dtype=np.int64), np.asarray(vals, dtype=np.float64).reshape(-1, k)


def icp_parts(V0: np.ndarray, F: np.ndarray, T: np.ndarray, W: np.ndarray, index, normals: np.ndarray,
              src: np.ndarray, tgt: np.ndarray, core: float = 0.99, min_vertices: int = 30) -> np.ndarray:
    """Each part's similarity refined by similarity ICP of its core on the scan
    (:func:`estopmotion.register.rigid.rigid_icp`, Besl & McKay 1992, its landmarks kept in).

    The core: the vertices whose weight of the part exceeds ``core`` and the faces among them;
    parts with fewer than ``min_vertices`` core vertices keep their landmark fit.  Where a
    joint's landmarks pull a part's Umeyama fit (a few degrees on the twist), the part's own
    surface sets it right, so the blend in the joint starts from the parts' true motions.
    """
    from ..register.rigid import rigid_icp
    from ..transforms import apply_transform

    out = T.copy()
    for i in range(len(T)):
        mask = W[:, i] > core
        if mask.sum() < min_vertices:
            continue
        ff = F[mask[F].all(1)]
        if len(ff) < min_vertices:
            continue
        remap = -np.ones(len(V0), dtype=np.int64)
        ids = np.flatnonzero(mask)
        remap[ids] = np.arange(len(ids))
        on = mask[src]
        P = apply_transform(T[i], V0[ids])
        C = rigid_icp(P, remap[ff], index, normals, remap[src[on]], tgt[on])
        out[i] = C @ T[i]
    return out


def arap_to_landmarks(V0: np.ndarray, F: np.ndarray, X: np.ndarray, ids: np.ndarray, Q: np.ndarray,
                      iters: int = 30, tol: float = 1e-6, min_weight: float = 1e-2) -> np.ndarray:
    """The start ``X`` ``(n, 3)`` bent as rigidly as possible until its landmarks ``ids`` sit exactly on ``Q``.

    As-rigid-as-possible surface deformation (Sorkine & Alexa 2007, spokes energy
    ``sum_i sum_j w_ij |(x_i - x_j) - R_i (r_i - r_j)|^2``) whose rest shape ``r`` is ``X``
    itself (the blended start, so the joints keep the blend's turn) and whose handles are the
    landmarks: local steps fit every vertex's rotation ``R_i`` (polar factor of its edge
    covariance), global steps solve the Laplace system with the handles fixed.  Weights: the
    template's cotangent weights clamped below at ``min_weight`` (recommended 1e-2) times their
    mean magnitude (negative cotangents of long thin faces would make the system indefinite).
    ``iters`` at most (recommended 30: 5 left the TOSCA horse15 -> horse0 finish with 3 inner
    iterations at 2.33 %, 20-50 at 1.7-1.8 %, docs/benchmarks.md), fewer once no vertex moves more than ``tol`` times the bounding
    box diagonal.  Where per-part similarities cannot describe a pose (a spine that bends),
    the landmark residual of the blend (4-15 % of the diagonal on the TOSCA cat) is spread over
    the body instead of left at the landmarks.  Our addition (the thesis has no part blend).
    """
    import scipy.sparse as sp

    from ..geometry import bounding_box_diagonal, cotangent_laplacian
    from ..interpolate import polar_decomposition
    from ..sparse import SPDFactor

    n = len(V0)
    ids, inv = np.unique(np.asarray(ids, dtype=np.int64), return_inverse=True)
    Qa = np.zeros((len(ids), 3))
    np.add.at(Qa, inv, np.asarray(Q, dtype=np.float64))
    Qa /= np.bincount(inv, minlength=len(ids))[:, None]  # a vertex named twice: the mean of its targets
    C = sp.coo_matrix(cotangent_laplacian(V0, F))
    off = C.row != C.col
    r, c, w = C.row[off], C.col[off], C.data[off]  # both directions of every edge, w = (cot a + cot b) / 2
    w = np.maximum(w, min_weight * np.abs(w).mean())
    L = sp.csr_matrix((-w, (r, c)), shape=(n, n))
    L = sp.csr_matrix(L - sp.diags(np.asarray(L.sum(1)).ravel()))  # positive semi-definite
    E = X[r] - X[c]  # rest edges: the start's
    free = np.ones(n, dtype=bool)
    free[ids] = False
    fi = np.flatnonzero(free)
    # a faint pull to the start (1e-6 of a mean diagonal entry) keeps the system positive definite
    # where no landmark holds a piece (a separate shell, an unreferenced vertex): that piece stays put
    pull = 1e-6 * float(L.diagonal().mean())
    Lff, Lfx = L[fi][:, fi], L[fi][:, ids]
    factor = SPDFactor(sp.csr_matrix(Lff + pull * sp.identity(len(fi))))
    fixed_rhs = Lfx @ Qa - pull * np.asarray(X, dtype=np.float64)[fi]
    Y = np.array(X, dtype=np.float64)
    Y[ids] = Qa
    eps = tol * bounding_box_diagonal(X)
    for _ in range(int(iters)):
        cov = (w[:, None, None] * (Y[r] - Y[c])[:, :, None] * E[:, None, :]).reshape(-1, 9)
        cov = np.stack([np.bincount(r, cov[:, j], minlength=n) for j in range(9)], 1).reshape(n, 3, 3)
        R, _ = polar_decomposition(cov)
        be = (0.5 * w)[:, None] * np.einsum("eij,ej->ei", R[r] + R[c], E)
        b = np.stack([np.bincount(r, be[:, j], minlength=n) for j in range(3)], 1)
        step = factor.solve(b[fi] - fixed_rhs)
        moved = float(np.abs(step - Y[fi]).max()) if len(fi) else 0.0
        Y[fi] = step
        if moved < eps:
            break
    return Y


def _start_candidates(source: Mesh, parts, src, tgt, transition: float, fit_weights: bool, blend: str,
                      volumetric: bool, icp=None):
    """``(W, T, anchors)`` of the heat weights and, with ``fit_weights``, of the anchored ones
    (:func:`landmark_weights`, :func:`skinning_weights` with anchors, the similarities refitted; twice).
    ``icp`` ``(scan index, scan vertex normals)``: every fit refined on the scan (:func:`icp_parts`)."""
    def fit(W):
        T = part_transforms(source.V, parts.labels, parts.count, src, tgt, W, source.F)
        return T if icp is None else icp_parts(source.V, source.F, T, W, *icp, src, tgt)

    W0 = W = skinning_weights(source.V, source.F, parts.labels, parts.count, transition)
    T = fit(W)
    out = [(W0, T, None)]
    if fit_weights and parts.count > 1:
        for _ in range(2):
            anchors = landmark_weights(source.V, parts.labels, T, src, tgt, W0, blend=blend)
            if not len(anchors[0]):
                break
            W = skinning_weights(source.V, source.F, parts.labels, parts.count, transition, anchors,
                                 volumetric=volumetric)
            T = fit(W)
        else:
            out.append((W, T, anchors))
    return out


def parts_start(source: Mesh, pairs: LandmarkPairs, parts, *, transition: float = 0.05,
                fit_weights: bool = True, blend: str = "log", volumetric: bool = True,
                target: Mesh | None = None, icp_refine: bool = False,
                profile: bool = False) -> tuple[np.ndarray, dict]:
    """The blended start of the template on the scan (target coordinates) and what it did.

    ``fit_weights``: the weights are also re-solved with the landmarks' own
    (:func:`landmark_weights`) as anchors and the parts' similarities refitted with them; with
    the scan (``target``) that start is kept only when its vertices lie closer to the scan on
    average (a landmark whose residual comes from a deformation inside its part can ask for a
    blend that only fits the landmark: measured on TOSCA horse0->horse7, where the anchored start
    was 0.15 % of the diagonal farther from the scan and its ground-truth error 0.5 % higher,
    while on the twists it was closer and lower).  Without ``target`` the anchored start is used.
    ``profile`` (needs ``target``): then every joint's profile fitted to the scan
    (:func:`_profile_start`, on the joints of the narrowest transition), ``info["profile"]``.
    """
    from ..geometry import UnitBox
    from ..metrics import fold_guard

    src = np.asarray(pairs.source_vertex, dtype=np.int64)
    tgt = np.asarray(pairs.target_point, dtype=np.float64)
    scale0 = UnitBox.of(source.V).scale
    index = icp = scan = None
    if target is not None and (fit_weights or icp_refine or profile) and parts.count > 1:
        from ..closest import SurfaceIndex

        index = SurfaceIndex(target.V, target.F)
        if icp_refine or profile:
            from ..geometry import vertex_normals

            scan = (index, vertex_normals(target.V, target.F))
            icp = scan if icp_refine else None
    best = None
    for attempt in range(4):  # the narrowest transition with the fewest flipped faces
        cands = _start_candidates(source, parts, src, tgt, transition, fit_weights, blend, volumetric, icp)
        Vs = [blend_similarities(source.V, T, W, blend=blend) for W, T, _ in cands]
        pick = len(cands) - 1
        if index is not None and len(cands) > 1:
            pick = int(np.argmin([index.query(X).distances.mean() for X in Vs]))
        (W, T, anchors), V = cands[pick], Vs[pick]
        guard = fold_guard(source.V, V, source.F, scale0=scale0, scale=UnitBox.of(V).scale)
        if best is None or guard["flipped_faces"] < best[0]["flipped_faces"]:
            best = (guard, V, W, anchors, transition, T)
        if attempt == 0:
            W_heat = cands[0][0]  # the profile fit's joints: the bands of the narrowest transition
        if guard["flipped_faces"] == 0:
            break
        transition *= 2.0
    guard, V, W, anchors, transition, T = best
    extra = {}
    if profile and scan is not None:
        V, W, guard, extra["profile"] = _profile_start(source, parts, src, tgt, scan, blend, V, W, guard, T, W_heat,
                                                       refined=icp_refine)
    return V, {"parts": list(parts.names), "sizes": [int(x) for x in parts.sizes()], "transition": transition,
               "start_guard": guard, "anchors": 0 if anchors is None else int(len(anchors[0])), "weights": W, **extra}


#: :func:`_profile_start` keeps the fitted profile only when it brings the start's mean distance to
#: the scan below this fraction of the blend's.  The fit lowers that distance wherever it runs (it
#: minimises it); a large drop says the blend's profile was what kept the start off the scan.
#: Measured: the twists' fits 0.08-0.23 of the blend's distance (parts file and parts auto, 60-150
#: degrees); Hellidropter 1 -> 2 with parts auto 0.55, where the fitted start's finish had a larger
#: surface Hausdorff (0.0388 -> 0.0462) and far area (0.14 -> 0.29 %) (docs/benchmarks.md, "Parts,
#: fourth round").
PROFILE_MARGIN = 0.35


def _profile_start(source: Mesh, parts, src, tgt, scan, blend: str, V, W, guard, T, W_heat, refined: bool = False):
    """The start with every joint's profile fitted to the scan (:func:`fit_profiles`), the parts'
    similarities first refined on the scan (:func:`icp_parts`, unless ``refined``), or the given
    start ``V`` (weights ``W``, fold guard ``guard``) when that fit folds more faces or does not
    bring the start's mean closest-point distance to the scan below :data:`PROFILE_MARGIN` times
    the given start's.

    Returns ``(V, W, guard, info)`` with ``info = {"kept", "distance": [given, fitted]}``.
    Why the guard: on a tube (the twist) the joint's axis carries the transition and the fit
    removes the start's lag; at a hip or a shoulder of the TOSCA quadrupeds the same fit folded
    24-77 faces of the start (docs/benchmarks.md, "Parts, fourth round").
    """
    from ..geometry import UnitBox
    from ..metrics import fold_guard

    index, normals = scan
    Tp = T if refined else icp_parts(source.V, source.F, T, W_heat, index, normals, src, tgt)
    Wp = fit_profiles(source.V, source.F, parts.labels, Tp, W_heat, index, normals, src, tgt, blend=blend)
    Vp = blend_similarities(source.V, Tp, Wp, blend=blend)
    gp = fold_guard(source.V, Vp, source.F, scale0=UnitBox.of(source.V).scale, scale=UnitBox.of(Vp).scale)
    d = [float(index.query(X).distances.mean()) for X in (V, Vp)]
    kept = gp["flipped_faces"] <= guard["flipped_faces"] and d[1] < PROFILE_MARGIN * d[0]
    info = {"kept": bool(kept), "distance": d, "flipped": int(gp["flipped_faces"])}
    return (Vp, Wp, gp, info) if kept else (V, W, guard, info)


def _auto_parts(source: Mesh, target: Mesh, pairs: LandmarkPairs, opts, register_options, progress):
    """Motion segmentation of a first whole-body registration; parts with fewer than three landmarks
    (no similarity of their own: typically the band of a joint) join their neighbours.

    Returns ``(parts, first mesh, first RegistrationResult)``: the first registration competes
    with the part-based one (:func:`run`)."""
    from ..register import register_meshes
    from ..segment import grow_labels, make_parts, segment_motion

    kw = {"options": register_options} if register_options is not None else {}
    first, first_res = register_meshes(source, target, pairs, **kw)
    parts = segment_motion(source.V, first.V, source.F, k=opts.max_parts)
    have = np.bincount(parts.labels[np.asarray(pairs.source_vertex)], minlength=parts.count) >= 3
    if not have.any():
        return make_parts(np.zeros(source.n_vertices, dtype=np.int64)), first, first_res
    if not have.all():
        lab = np.where(have[parts.labels], parts.labels, -1)
        parts = make_parts(grow_labels(source.F, lab))
    return parts, first, first_res


def scan_face_parts(parts, scan_parts, scan_F: np.ndarray, where: str | None = None) -> np.ndarray:
    """``(m_scan,)`` the template's part id of every scan face (the scan parts matched by name)."""
    from ..segment import PartsError

    unknown = [n for n in scan_parts.names if n not in parts.names]
    if unknown:
        raise PartsError(f"scan part {unknown[0]!r} is not a part of the template ({', '.join(parts.names)}): "
                         "name the scan's parts like the template's", where)
    remap = np.array([parts.names.index(n) for n in scan_parts.names])
    return remap[scan_parts.face_labels(scan_F)]


def part_rejection_term(template_labels: np.ndarray, scan_face_labels: np.ndarray):
    """An :data:`estopmotion.register.nricp.EXTRA_TERMS` function that cancels the data term of every
    correspondence landing on a scan face of another part than its template vertex's.

    The data term is linear in its 0/1 weights, so the same closest points with weight ``-1``
    where the parts differ remove those pairs exactly (a rejection, as the built-in ones: the
    vertex then follows its neighbours).  It recomputes the iteration's closest points and
    rejections (deterministic, so they are the data term's own); on the coarse pass of a large
    template (other vertices) it does nothing.
    """
    from ..register import nricp as nr

    def term(state):
        if len(state.P) != len(template_labels) or state.level < state.options.landmark_only_steps:
            return None
        cp, nt = state.target.query(state.P)
        cos_t = np.cos(np.radians(state.options.normal_threshold_deg))
        wf = nr._correspondence_weights(state.P, state.F, cp, nt, state.target, state.options, cos_t, False)
        wrong = wf * (scan_face_labels[cp.faces] != template_labels)
        if not wrong.any():
            return None
        return nr._data_term(state.pat, state.outer, state.Dh, -wrong, cp.points)

    return term


def run(source: Mesh, target: Mesh, pairs: LandmarkPairs, options: dict, progress: ProgressFn | None = None):
    """The table's signature: part-based start (``options["parts"]``) then NRICP (``options["register"]``)."""
    from ..register import NricpOptions, register
    from ..segment import load_parts

    popt = options.get("parts") or PartsOptions()
    popt.validate()
    ropt = options.get("register") or NricpOptions()
    if popt.unfold and not ropt.unfold:  # the parts init opens its folds (PartsOptions.unfold)
        ropt = dataclasses.replace(ropt, unfold=True)
    report(progress, 0, 3, "parts")
    first = None
    if popt.parts == "auto":
        parts, *first = _auto_parts(source, target, pairs, popt, ropt, progress)
    else:
        parts = load_parts(popt.parts, source.n_vertices, source.F)
        check_part_landmarks(parts, pairs, popt.parts)
    report(progress, 1, 3, "blend")
    V_init, info = parts_start(source, pairs, parts, transition=popt.transition, fit_weights=popt.fit_weights,
                               blend=popt.blend, volumetric=popt.volumetric, target=target,
                               icp_refine=popt.icp, profile=popt.profile)
    report(progress, 2, 3, "nricp")
    from ..register import nricp as nr

    hook = None
    if popt.scan_parts is not None:
        scan = load_parts(popt.scan_parts, target.n_vertices, target.F)
        hook = part_rejection_term(parts.labels, scan_face_parts(parts, scan, target.F, popt.scan_parts))
        info_scan = {"scan_parts": list(scan.names)}
    else:
        info_scan = {}
    # the hook is in the table only while this registration runs (registrations run one at a time)
    if hook is not None:
        nr.EXTRA_TERMS["part_rejection"] = hook
    try:
        ks = None
        if popt.joint_stiffness != 1.0 and parts.count > 1:
            ks = joint_stiffness(info.pop("weights"), popt.joint_stiffness)
        starts, opts = [V_init], [ropt]
        if popt.arap:  # the second candidate: bent onto the landmarks, finished with more inner iterations and levels
            starts.append(arap_to_landmarks(source.V, source.F, V_init, pairs.source_vertex, pairs.target_point))
            o = dataclasses.replace(ropt, max_inner=max(ropt.max_inner, popt.arap_inner))
            info["landmark_miss"] = landmark_miss(V_init, pairs.source_vertex, pairs.target_point, target.V)
            info["large_pose"] = bool(info["landmark_miss"] > popt.large_pose)
            if info["large_pose"]:  # far from its pose between the landmarks: finer levels, a dense pull
                info["landmark_gap"] = landmark_gap(source.V, source.F, pairs.source_vertex)
                dw = popt.gap_dense_weight if info["landmark_gap"] > popt.landmark_gap else popt.arap_dense_weight
                o = dataclasses.replace(o, dense_weight=max(ropt.dense_weight, float(dw)))
                if popt.arap_stiffness is not None and np.ndim(ropt.landmark_weight) == 0:  # (per-level weights: keep theirs)
                    o = dataclasses.replace(o, stiffness=tuple(float(x) for x in popt.arap_stiffness))
            opts.append(o)
        results = [register(source.V, source.F, target.V, target.F, pairs.source_vertex, pairs.target_point,
                            options=o, V_init=X, vertex_stiffness=ks) for X, o in zip(starts, opts)]
    finally:
        if hook is not None:
            nr.EXTRA_TERMS.pop("part_rejection", None)
    pick = _closest_finish(results)
    V_init, res = starts[pick], results[pick]
    if popt.arap:
        info["start"] = ("blend", "arap")[pick]
        info["finish_chamfer"] = [float(r.fit["chamfer"]) if r.fit else float("nan") for r in results]
    info.pop("weights", None)
    info.update(info_scan)
    res = dataclasses.replace(res, history=[V_init] + list(res.history), solver={**res.solver, "parts": info})
    report(progress, 3, 3, "done")
    mesh, res = _closer_of(source, res, *first, info) if first is not None else (source.with_vertices(res.V), res)
    if popt.unfold:  # the folds the relaxation left, untangled on the scan (issue 12, sixth round)
        from ..register import untangle_result

        opened = untangle_result(res, source.V, source.F, target.V, target.F, pairs.source_vertex)
        if opened.V is not res.V:
            mesh = source.with_vertices(opened.V)
        res = opened
    return mesh, res


def landmark_miss(X: np.ndarray, ids: np.ndarray, Q: np.ndarray, scan_V: np.ndarray) -> float:
    """Mean distance of the start's landmark vertices ``X[ids]`` to their targets ``Q``, as a
    fraction of the scan's bounding-box diagonal (dimensionless).

    How far the per-part similarities are from describing the pose: a rigid part motion gives
    0, a spine or neck that bends between the landmarks of one part (TOSCA quadrupeds: 0.06-0.23
    for the blended start) a large value; the part init's ARAP finish treats a start above
    ``PartsOptions.large_pose`` (recommended 0.05) as a large pose.
    """
    from ..geometry import bounding_box_diagonal

    d = np.linalg.norm(np.asarray(X, dtype=np.float64)[np.asarray(ids, dtype=np.int64)] - np.asarray(Q, dtype=np.float64),
                       axis=1)
    return float(d.mean() / max(bounding_box_diagonal(np.asarray(scan_V, dtype=np.float64)), 1e-300)) if len(d) else 0.0


def landmark_gap(V: np.ndarray, F: np.ndarray, ids: np.ndarray) -> float:
    """The largest distance of a template vertex to its nearest landmark vertex along the mesh,
    as a fraction of the template's bounding-box diagonal (dimensionless).

    ``max_v min_l d_G(v, a_l)`` with ``d_G`` the shortest path over the edge graph (Dijkstra from
    all landmarks ``ids`` at once; it exceeds the geodesic distance by a few % on a regular
    mesh); a vertex of a piece without a landmark counts as infinitely far.  How far the
    registration has to reach from the landmarks: the TOSCA quadrupeds' 12 farthest-point
    landmarks (spread by Euclidean distance over a lying body) leave 0.26 (cat0) and 0.37
    (horse15), their 16 geodesic farthest-point ones (the extremities first) 0.16 and 0.18; the
    20 farthest-point landmarks of TOSCA cat0 -> cat2 0.15 (docs/benchmarks.md "Parts, fifth
    round").  ``PartsOptions.landmark_gap`` (0.2) sets the dense pull of a large pose by it.
    """
    from scipy.sparse.csgraph import dijkstra

    from ..geometry import bounding_box_diagonal, edge_graph

    V = np.asarray(V, dtype=np.float64)
    d = dijkstra(edge_graph(V, np.asarray(F, dtype=np.int64)), indices=np.unique(np.asarray(ids, dtype=np.int64)),
                 min_only=True)
    return float(d.max() / max(bounding_box_diagonal(V), 1e-300))


#: :func:`_closest_finish` takes a later start's registration only when its Chamfer distance is
#: below this fraction of the first's.  The ARAP finish runs more inner iterations, which alone
#: bring an already converged fit a few % closer to the scan while its vertices slide along it:
#: on the twists (bench and tests/test_parts_init.py) its Chamfer ratio was 0.94-0.98 with a
#: 0.02-0.07 % of the diagonal *larger* mean ground-truth error; on the four TOSCA quadruped
#: cases 0.49-0.84 with a smaller one (docs/benchmarks.md, "Parts, third round").
FINISH_MARGIN = 0.9


def _closest_finish(results: list, margin: float = FINISH_MARGIN) -> int:
    """Index of the registration to keep: the first (the blended start's) unless another ends
    clearly closer to the scan (symmetric Chamfer distance below ``margin`` times the first's;
    the smallest of those; :data:`FINISH_MARGIN`).  Of the blended start and its ARAP bend onto
    the landmarks (:func:`arap_to_landmarks`, ``PartsOptions.arap``) neither wins everywhere
    (ARAP: TOSCA horse15 -> horse0 with limb landmarks, 2.71 -> 1.18 % mean ground-truth error,
    Chamfer 45 % lower; the blend: the 150-degree twist, 0.45 against 0.51 %, Chamfer within 3 %)."""
    ch = np.array([r.fit["chamfer"] if r.fit else np.inf for r in results], dtype=np.float64)
    if not np.isfinite(ch[0]):
        return 0
    better = np.flatnonzero(ch < margin * ch[0])
    return int(better[np.argmin(ch[better])]) if len(better) else 0


def _closer_of(source: Mesh, res, first_mesh: Mesh, first_res, info: dict):
    """``parts = "auto"``: the part-based result, or the first whole-body registration when that
    one lies closer to the scan (smaller symmetric Chamfer distance, :func:`estopmotion.metrics.fit_report`).

    Motion segmentation finds "parts" on a character that only bent or squashed too; their
    blended start then ends farther from the scan than whole-body NRICP (measured: pcow,
    cheburashka, TOSCA centaur, docs/benchmarks.md), and on those four cases and the horse the
    smaller Chamfer distance picked the smaller ground-truth error.
    """
    if first_res.fit and res.fit and first_res.fit["chamfer"] < res.fit["chamfer"]:
        kept = {**info, "kept": "whole-body", "parts_chamfer": float(res.fit["chamfer"])}
        return first_mesh, dataclasses.replace(first_res, solver={**first_res.solver, "parts": kept})
    info["kept"] = "parts"
    return source.with_vertices(res.V), res


#: Knots of the joint profile ``g`` (:func:`profile_weights`) on the normalised axial coordinate in [0, 1].
PROFILE_KNOTS = np.linspace(0.0, 1.0, 13)


def joint_axis(V0: np.ndarray, F: np.ndarray, labels: np.ndarray, lo: int,
               hi: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(centre (3,), axis (3,))`` of the joint between parts ``lo`` and ``hi``: the border
    loop's centroid and the normal of its least-squares plane (smallest principal axis of the
    vertices on edges across the border), oriented towards ``hi``'s centroid; ``None`` when
    the parts do not touch.  On a tube the border loop goes round it and its normal is the
    tube's axis."""
    from ..geometry import unique_edges

    E = unique_edges(F)
    la, lb = labels[E[:, 0]], labels[E[:, 1]]
    on = ((la == lo) & (lb == hi)) | ((la == hi) & (lb == lo))
    if on.sum() < 3:
        return None
    P = V0[np.unique(E[on])]
    c = P.mean(0)
    d = np.linalg.svd(P - c, full_matrices=False)[2][-1]
    if (V0[labels == hi].mean(0) - c) @ d < 0:
        d = -d
    return c, d


def joint_coordinates(V0: np.ndarray, F: np.ndarray, labels: np.ndarray, W: np.ndarray, band: float = 1e-3):
    """The joints of the skinning weights ``W`` ``(n, k)`` and every joint vertex's place along its joint's axis.

    Returns ``(ids (m,), lo (m,), hi (m,), u (m,), pair (m,))``: the vertices whose second-largest
    weight exceeds ``band`` (recommended 1e-3), the two parts ``lo < hi`` of their two largest
    weights, their position along the joint's axis (:func:`joint_axis`) scaled to [0, 1] over the
    joint's vertices (0 on ``lo``'s side), and the joint's index.  Vertices of a joint whose
    parts do not touch are left out.
    """
    order = np.argsort(W, axis=1)
    a, b = order[:, -1], order[:, -2]
    ids = np.flatnonzero(W[np.arange(len(W)), b] > band)
    lo, hi = np.minimum(a[ids], b[ids]), np.maximum(a[ids], b[ids])
    keys, pair = np.unique(lo * W.shape[1] + hi, return_inverse=True)
    u = np.full(len(ids), np.nan)
    for p, key in enumerate(keys):
        ax = joint_axis(V0, F, labels, int(key // W.shape[1]), int(key % W.shape[1]))
        if ax is None:
            continue
        on = pair == p
        s = (V0[ids[on]] - ax[0]) @ ax[1]
        u[on] = (s - s.min()) / max(s.max() - s.min(), 1e-300)
    keep = np.isfinite(u)
    _, pair = np.unique(pair[keep], return_inverse=True)
    return ids[keep], lo[keep], hi[keep], u[keep], pair


def profile_values(x: np.ndarray) -> np.ndarray:
    """Monotone profile values at :data:`PROFILE_KNOTS` from free parameters ``x`` ``(K - 1,)``:
    ``G_0 = 0``, ``G_j = sum_{i<j} e^{x_i} / sum_i e^{x_i}`` (so ``G_K = 1`` and ``G`` never
    decreases); equal ``x_i`` give the identity ``G = knots`` (uniform knots)."""
    e = np.exp(x - x.max())
    return np.concatenate([[0.0], np.cumsum(e) / e.sum()])


def _profile_rows(W: np.ndarray, lo: np.ndarray, hi: np.ndarray, u: np.ndarray, pair: np.ndarray,
                  X: np.ndarray) -> np.ndarray:
    """Rows ``W`` ``(m, k)`` of joint vertices with the weights of ``lo`` / ``hi`` set to
    ``s (1 - g)`` / ``s g``, ``s`` their sum and ``g = g_pair(u)`` (:func:`profile_weights`)."""
    G = np.stack([profile_values(x) for x in X])  # (p, K)
    j = np.clip(np.searchsorted(PROFILE_KNOTS, u, side="right") - 1, 0, len(PROFILE_KNOTS) - 2)
    f = (u - PROFILE_KNOTS[j]) / (PROFILE_KNOTS[j + 1] - PROFILE_KNOTS[j])
    g = (1 - f) * G[pair, j] + f * G[pair, j + 1]
    out = W.copy()
    r = np.arange(len(W))
    s = W[r, lo] + W[r, hi]
    out[r, lo], out[r, hi] = s * (1 - g), s * g
    return out


def profile_weights(W: np.ndarray, joints, X: np.ndarray) -> np.ndarray:
    """``W`` ``(n, k)`` with every joint's profile remapped to ``g_p(u)`` (:func:`joint_coordinates`).

    ``joints``: ``(ids, lo, hi, u, pair)`` of :func:`joint_coordinates`; ``X`` ``(p, K - 1)``: the
    parameters of :func:`profile_values` of every joint ``p``; ``g_p`` is piecewise linear through
    ``(PROFILE_KNOTS, profile_values(X[p]))``.  The two weights of a joint vertex keep their sum,
    so the weights still sum to one; ``X = 0`` gives ``g(u) = u``, the weight linear along the axis.
    """
    ids, lo, hi, u, pair = joints
    out = W.copy()
    out[ids] = _profile_rows(W[ids], lo, hi, u, pair, X)
    return out


def _tilted_coordinate(V0: np.ndarray, ids: np.ndarray, pair: np.ndarray, axes, tilt: np.ndarray) -> np.ndarray:
    """``u`` ``(m,)`` of :func:`joint_coordinates` along every joint's axis tilted by ``tilt`` ``(p, 2)``:
    ``d = (d0 + t1 e1 + t2 e2) / |.|`` with ``e1, e2`` perpendicular to the axis ``d0``, the
    positions scaled to [0, 1] over the joint's vertices."""
    u = np.empty(len(ids))
    for p, (c, d0, e1, e2) in enumerate(axes):
        on = pair == p
        d = d0 + tilt[p, 0] * e1 + tilt[p, 1] * e2
        t = (V0[ids[on]] - c) @ (d / np.linalg.norm(d))
        u[on] = (t - t.min()) / max(t.max() - t.min(), 1e-300)
    return u


def fit_profiles(V0: np.ndarray, F: np.ndarray, labels: np.ndarray, T: np.ndarray, W: np.ndarray, index,
                 normals: np.ndarray, src: np.ndarray, tgt: np.ndarray, blend: str = "log", iters: int = 4,
                 landmark_weight: float = 1.0, smooth: float = 2e-3, max_points: int = 1000,
                 fit_axis: bool = True) -> np.ndarray:
    """Skinning weights ``(n, k)`` whose transition along every joint's axis is fitted to the scan.

    Every joint's profile ``g(u)`` (:func:`profile_weights`: monotone, piecewise linear through
    :data:`PROFILE_KNOTS` on the axial coordinate ``u`` of :func:`joint_coordinates`) is chosen so
    the blend of the parts' similarities ``T`` (:func:`blend_similarities`, kept fixed) lies on the
    scan: ``iters`` (recommended 4) rounds of point-to-plane ICP (Chen & Medioni 1992), closest
    points ``c_v`` and normals ``n_v`` of the scan (``index``, vertex ``normals``) then a
    trust-region least-squares solve (``scipy.optimize.least_squares``, at most 20 evaluations) of

        sum_v (n_v . (x_v(g) - c_v))^2 + landmark_weight sum_l |x_l(g) - q_l|^2
            + smooth^2 (m / p) sum_j (G_{j-1} - 2 G_j + G_{j+1})^2

    in units of the template's bounding-box diagonal, over at most ``max_points`` (recommended
    1000) joint vertices (a regular subset, ``m`` of them, and the landmarks'), ``p`` joints,
    ``G`` the knot values.
    ``fit_axis`` (recommended True): the axis's direction is fitted too (two more numbers per
    joint, :func:`_tilted_coordinate`), since a border drawn across a limb at a slant tilts the
    border loop's normal off the limb.  Twelve to fourteen parameters per joint instead of one
    weight per vertex: the fit is posed where the scan shows how far the turn has got at each
    place along the axis (a non-circular cross-section), which the closest-point term of NRICP,
    acting vertex by vertex against the stiffness term, barely corrects (the twist's 8-10 degree
    lag, docs/benchmarks.md).
    """
    import scipy.sparse as sp
    from scipy.optimize import least_squares

    from ..geometry import bounding_box_diagonal

    ids, lo, hi, u, pair = joints = joint_coordinates(V0, F, labels, W)
    if not len(ids):
        return W
    npair = int(pair.max()) + 1
    K = len(PROFILE_KNOTS)
    na = 2 if fit_axis else 0
    npar = K - 1 + na
    axes = []
    for p in range(npair):
        i0 = np.flatnonzero(pair == p)[0]
        c, d0 = joint_axis(V0, F, labels, int(lo[i0]), int(hi[i0]))
        e1 = np.linalg.svd(d0[None])[2][1]
        axes.append((c, d0, e1, np.cross(d0, e1)))
    c = V0.mean(0)
    diag = bounding_box_diagonal(V0)
    lm = np.isin(src, ids)
    sub = np.union1d(np.arange(0, len(ids), max(1, int(np.ceil(len(ids) / max_points)))), np.searchsorted(ids, src[lm]))
    pos, lt = np.searchsorted(ids[sub], src[lm]), tgt[lm] / diag
    Vs, Ws, ps = V0[ids[sub]], W[ids[sub]], pair[sub]
    sl, ss = np.sqrt(landmark_weight), smooth * np.sqrt(len(sub) / npair)
    # a residual depends on its own joint's parameters only (a landmark: on its vertex's joint)
    owner = np.concatenate([ps, np.repeat(ps[pos], 3), np.repeat(np.arange(npair), K - 2)])
    sparsity = sp.csr_matrix(np.repeat(owner[:, None] == np.arange(npair)[None], npar, axis=1).astype(np.int8))

    def coords(X):
        return _tilted_coordinate(V0, ids, pair, axes, X[:, K - 1:]) if na else u

    def positions(xx):
        X = xx.reshape(npair, npar)
        Wx = _profile_rows(Ws, lo[sub], hi[sub], coords(X)[sub], ps, X[:, : K - 1])
        return blend_similarities(Vs, T, Wx, center=c, blend=blend) / diag

    x = np.zeros(npair * npar)
    for _ in range(int(iters)):
        cp = index.query(positions(x) * diag)
        nv = (normals[index.F[cp.faces]] * cp.barycentric[:, :, None]).sum(1)
        nv /= np.maximum(np.linalg.norm(nv, axis=1, keepdims=True), 1e-300)
        cq = cp.points / diag

        def res(xx):
            P = positions(xx)
            G = np.stack([profile_values(r) for r in xx.reshape(npair, npar)[:, : K - 1]])
            return np.concatenate([((P - cq) * nv).sum(1), sl * (P[pos] - lt).ravel(),
                                   ss * np.diff(G, 2, axis=1).ravel()])

        x = least_squares(res, x, method="trf", max_nfev=20, jac_sparsity=sparsity).x
    X = x.reshape(npair, npar)
    return profile_weights(W, (ids, lo, hi, coords(X), pair), X[:, : K - 1])
