"""Init ``parts``: every part of the template starts from its own similarity (thesis 5.2.1, "Enhancement 4").

The thesis registered Hellidropter's propeller and head separately (Table 5.7: faster, fewer
landmarks).  Registering parts separately tears the mesh, so here the parts only shape the
*start*, and one whole-body NRICP (:func:`estopmotion.register.register`) finishes:

1. each part ``k`` gets the similarity ``T_k`` (Umeyama) of the landmark pairs on it; a part
   whose landmarks do not span a plane (one or two, or collinear) keeps the rotation and scale
   of the all-landmark similarity and is moved so its landmarks' centroid lands on theirs;
2. skinning weights: the one-hot part indicators diffused over the template by one implicit
   heat step ``(M - t L) W = M H`` (cotangent Laplacian ``L``, Voronoi mass ``M``, libigl),
   ``t = (transition * diagonal)**2``; the constant is in the kernel of ``L``, so every
   vertex's weights sum to 1 and the blend spans a few ``transition`` diagonals around each
   border (our choice: the thesis blends nothing, it registers the parts separately; cutting
   the heat kernel's tails with a smoothstep made narrower joints that folded);
3. blending: dual-quaternion skinning (Kavan et al. 2007) of the parts' rigid motions after a
   per-vertex log-blended scale, which, unlike linear blending, does not collapse a joint
   whose parts turned far apart (150 degrees);
4. the fold guard (:func:`estopmotion.metrics.fold_guard`) checks the blended start: where
   faces flipped, the transition is widened (doubled, up to three times) before NRICP runs.

``parts = "auto"``: the parts come from motion segmentation
(:func:`estopmotion.segment.segment_motion`) of a first whole-body registration (init
``rigid``); parts with fewer than three landmarks join their neighbours.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError, OptionError
from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from ..progress import ProgressFn, report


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
    """

    parts: str = "auto"
    transition: float = 0.05
    max_parts: int = 4
    digest: str = ""
    scan_parts: str | None = None

    def validate(self) -> None:
        if not isinstance(self.parts, str) or not self.parts:
            raise OptionError("parts must be a parts file or \"auto\"")
        if not (isinstance(self.transition, (int, float)) and 0 < self.transition <= 1):
            raise OptionError(f"transition must be in (0, 1] (fraction of the diagonal), got {self.transition!r}")
        if not (isinstance(self.max_parts, int) and 1 <= self.max_parts <= 32):
            raise OptionError(f"max_parts must be an integer in 1..32, got {self.max_parts!r}")


def check_part_landmarks(parts, pairs: LandmarkPairs, where: str | None = None) -> None:
    """Every part must hold at least one landmark's source vertex (:class:`LandmarkError` naming the part)."""
    have = np.bincount(parts.labels[np.asarray(pairs.source_vertex, dtype=np.int64)], minlength=parts.count)
    empty = [parts.names[i] for i in np.flatnonzero(have == 0)]
    if empty:
        raise LandmarkError(f"part {empty[0]!r} has no landmark ({len(empty)} of {parts.count} parts have none): "
                            f"add a landmark on {empty[0]!r} (estopmotion pick), or merge it with its neighbour in "
                            "the parts file", where)


def part_transforms(V0: np.ndarray, labels: np.ndarray, k: int, src: np.ndarray, tgt: np.ndarray,
                    weights: np.ndarray | None = None) -> np.ndarray:
    """``(k, 4, 4)`` similarity per part from the landmark pairs on it (see the module docstring, step 1).

    ``weights`` ``(n, k)`` (the skinning weights): a landmark counts for part ``i`` with weight
    ``weights[v, i]**2``, so one in the middle of a joint, which moved half with each part,
    does not tilt either part's similarity much.
    """
    from ..transforms import similarity_transform

    T_all = similarity_transform(V0[src], tgt, scale=True)
    out = np.repeat(T_all[None], k, axis=0)
    lab = labels[src]
    for i in range(k):
        on = lab == i
        P, Q = V0[src[on]], tgt[on]
        if len(P) == 0:
            continue
        w = None if weights is None else np.maximum(weights[src[on], i] ** 2, 1e-6)
        sv = np.linalg.svd(P - P.mean(0), compute_uv=False) if len(P) >= 3 else np.zeros(3)
        if len(P) >= 3 and sv[1] > 1e-3 * max(sv[0], 1e-300):
            out[i] = similarity_transform(P, Q, scale=True, weights=w)
        else:  # too few to turn the part: the global rotation and scale, moved onto its landmarks
            out[i][:3, 3] += Q.mean(0) - (P.mean(0) @ T_all[:3, :3].T + T_all[:3, 3])
    return out


def skinning_weights(V: np.ndarray, F: np.ndarray, labels: np.ndarray, k: int, transition: float) -> np.ndarray:
    """``(n, k)`` weights: one implicit heat step of the one-hot part indicators (module docstring, step 2)."""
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
    return W / np.maximum(W.sum(1, keepdims=True), 1e-300)


def _quat(R: np.ndarray) -> np.ndarray:
    """``(k, 4)`` unit quaternions ``(w, x, y, z)`` of proper rotations ``(k, 3, 3)``."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, v1, w2, v2 = a[..., :1], a[..., 1:], b[..., :1], b[..., 1:]
    return np.concatenate([w1 * w2 - (v1 * v2).sum(-1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], -1)


def blend_similarities(V0: np.ndarray, T: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Positions of ``V0`` under the per-part similarities ``T`` ``(k, 4, 4)`` blended by ``W`` ``(n, k)``.

    The scale is blended in log space and applied about the template's centroid, the rigid
    motions by dual quaternions (antipodal quaternions aligned with each vertex's heaviest part).
    """
    from scipy.spatial.transform import Rotation

    c = V0.mean(0)
    s = np.cbrt(np.linalg.det(T[:, :3, :3]))
    R = T[:, :3, :3] / s[:, None, None]
    t = T[:, :3, 3] + (s[:, None] * np.einsum("kij,j->ki", R, c))  # x -> R (s (x - c)) + t'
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


def parts_start(source: Mesh, pairs: LandmarkPairs, parts, *, transition: float = 0.05) -> tuple[np.ndarray, dict]:
    """The blended start of the template on the scan (target coordinates) and what it did."""
    from ..geometry import UnitBox
    from ..metrics import fold_guard

    src = np.asarray(pairs.source_vertex, dtype=np.int64)
    scale0 = UnitBox.of(source.V).scale
    for attempt in range(4):
        W = skinning_weights(source.V, source.F, parts.labels, parts.count, transition)
        T = part_transforms(source.V, parts.labels, parts.count, src, np.asarray(pairs.target_point), W)
        V = blend_similarities(source.V, T, W)
        guard = fold_guard(source.V, V, source.F, scale0=scale0, scale=UnitBox.of(V).scale)
        if guard["flipped_faces"] == 0 or attempt == 3:
            break
        transition *= 2.0
    return V, {"parts": list(parts.names), "sizes": [int(x) for x in parts.sizes()], "transition": transition,
               "start_guard": guard}


def _auto_parts(source: Mesh, target: Mesh, pairs: LandmarkPairs, opts, register_options, progress):
    """Motion segmentation of a first whole-body registration; parts with fewer than three landmarks
    (no similarity of their own: typically the band of a joint) join their neighbours."""
    from ..register import register_meshes
    from ..segment import grow_labels, make_parts, segment_motion

    kw = {"options": register_options} if register_options is not None else {}
    first, _ = register_meshes(source, target, pairs, compute_metrics=False, **kw)
    parts = segment_motion(source.V, first.V, source.F, k=opts.max_parts)
    have = np.bincount(parts.labels[np.asarray(pairs.source_vertex)], minlength=parts.count) >= 3
    if not have.any():
        return make_parts(np.zeros(source.n_vertices, dtype=np.int64))
    if not have.all():
        lab = np.where(have[parts.labels], parts.labels, -1)
        parts = make_parts(grow_labels(source.F, lab))
    return parts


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
    report(progress, 0, 3, "parts")
    if popt.parts == "auto":
        parts = _auto_parts(source, target, pairs, popt, ropt, progress)
    else:
        parts = load_parts(popt.parts, source.n_vertices, source.F)
        check_part_landmarks(parts, pairs, popt.parts)
    report(progress, 1, 3, "blend")
    V_init, info = parts_start(source, pairs, parts, transition=popt.transition)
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
        res = register(source.V, source.F, target.V, target.F, pairs.source_vertex, pairs.target_point, options=ropt,
                       V_init=V_init)
    finally:
        if hook is not None:
            nr.EXTRA_TERMS.pop("part_rejection", None)
    info.update(info_scan)
    res = dataclasses.replace(res, history=[V_init] + list(res.history), solver={**res.solver, "parts": info})
    report(progress, 3, 3, "done")
    return source.with_vertices(res.V), res
