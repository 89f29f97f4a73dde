"""Init ``auto``: the initialisation the character's deformation calls for (thesis 2.2 -> 5.3).

Section 5.3 asks for the helper choice to follow the character's class automatically.  Before
registering, :func:`choose` makes a quick analysis of the pair -- the template aligned onto the
scan by the landmark similarity (Umeyama), then:

* **overlap** ``volume(T(template) & scan) / volume(T(template))`` sampled on a grid inside
  the template (:func:`estopmotion.analysis.overlap.sampled_overlap`; generalized winding
  numbers, so an open raw scan is fine) and its scale of deformation (thesis 2.2.1);
* **whole-mesh motion from the landmark pairs** (the only correspondences before
  registration): the residual of the similarity, of an affine map (its singular values are
  the principal stretches, as :mod:`estopmotion.analysis.motion` measures them, here over
  their geometric mean) and of the
  best rigid motion of every small group of neighbouring landmarks (a part that is almost
  rigid but turns against the rest), all over the template's RMS radius;

and picks (thresholds are the module constants, every number goes into the result):

1. similarity residual <= :data:`SMALL_RESIDUAL` and small overlap (>= 0.8): **rigid** --
   the similarity is already close and NRICP alone does the rest (fastest);
2. a group of landmarks moves rigidly (residual <= :data:`PART_RIGID_TOL`) but turned by at
   least :data:`PART_TURN_DEG` against the global fit, and the table has an init named
   ``parts`` (looked up at run time): **parts**;
3. otherwise non-rigid: **deform** (virtual clay, thesis Algorithm 3, all its steps), with local stiffness
   (``stiffness = "idw"``, thesis 4.58) when the motion is a squash -- the affine fit explains
   it (residual <= :data:`AFFINE_FIT`) and a stretch differs from 1 by more than
   :data:`SQUASH_STRETCH` -- and the user left the global default; a large deformation
   (overlap < 0.4) also notes that more landmarks would help.

After a clay registration the plain one is run as well -- the two best candidates -- and kept
instead when its Hausdorff distance is lower by more than :data:`CHECK_MARGIN`.  The kept
registration is then **polished**: one more NRICP from its result over the last
:data:`POLISH_LEVELS` stiffness levels of the schedule (:func:`polish`), kept when its surface
Hausdorff distance to the scan is not higher.  (The two are compared before the polish: it
brings every start onto the surface -- the elastic cow's clay from 0.032 to 0.0145, below the
plain one's 0.0155 -- but not its correspondence: the clay's ground-truth error there stays
12 % above the plain one's.)  Finally the two are **merged by region** (:func:`merge`): the
other candidate, polished too, replaces the kept one, with a smooth blend, where the kept one
lies farther from the scan by more than the scan's sampling resolution (a patch the kept NRICP
left off the scan, e.g. where its correspondences were rejected by the normal test), when that
lowers the Hausdorff distance without adding flipped or collapsed faces.  The choice and why are
recorded in ``RegistrationResult.solver["auto"]`` (``merged_with`` names the candidate merged in).
Measured against the fixed choices in docs/benchmarks.md ("Init auto", "Issue 13, auto merges").
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from ..progress import ProgressFn

#: Similarity residual (over the template's RMS radius) at or below which the deformation is small.
SMALL_RESIDUAL = 0.05
#: Overlap at or above which the deformation is small (thesis 2.2.1, Table 2.2's small).
SMALL_OVERLAP = 0.8
#: Overlap below which the deformation is large.
LARGE_OVERLAP = 0.4
#: Affine residual (over the RMS radius) at or below which the motion is one linear map.
AFFINE_FIT = 0.03
#: A principal stretch further than this from 1 makes an affine motion a squash.
SQUASH_STRETCH = 0.05
#: Landmarks per neighbourhood tested for a rigid part (the landmark and its nearest ones).
PART_LANDMARKS = 4
#: Rigid residual of a neighbourhood (over its own RMS radius) at or below which it moves rigidly.
PART_RIGID_TOL = 0.03
#: Turn (degrees) of a rigid neighbourhood against the global fit from which it is a turning part.
PART_TURN_DEG = 15.0
#: After the clay, the plain registration (init rigid, 5-20x cheaper) is run too and kept when its
#: Hausdorff distance to the scan (the thesis' measure, Table 5.4) is lower by more than this
#: fraction: the clay is there to improve on it, and a clearly worse surface fit means it did
#: not (elastic cow 1 -> 25: 0.032 against 0.018).  Chosen on bench/register.py and
#: bench/deform.py (docs/benchmarks.md, "Init auto"); the clay's better correspondence is kept
#: for smaller Hausdorff differences (TOSCA horse: +14 % Hausdorff, -28 % ground-truth error).
CHECK_MARGIN = 0.25
#: Stiffness levels (the schedule's softest) of the polishing NRICP run from a registration's
#: result.  The schedule's last levels stop after ``max_inner`` = 3 inner iterations while the
#: correspondences still move; a second pass over the two softest levels from the result cost
#: 1.4-4 s on the 10k-face TOSCA pairs (load 7) and lowered the surface Hausdorff of every
#: init there (horse clay 0.0217 -> 0.0185, plain 0.0190 -> 0.0160, parts 0.0221 -> 0.0156;
#: centaur plain 0.0361 -> 0.0342) with the ground-truth error equal or lower.
POLISH_LEVELS = 2
#: Length of the blend of a merged region (:func:`merge`) into the kept registration, over the
#: largest distance between the two registrations' positions of the region's vertices: the
#: weight falls from 1 to 0 (smoothstep) over that length of the kept mesh's edges.  On TOSCA
#: centaur0 -> 2 and horse0 -> 7 (10k faces), taking the plain registration where the clay lay
#: farther from the scan, 1 / 2 gave Hausdorff 0.0360 / 0.0478 and 0.0185 / 0.0185 with
#: ground-truth error 1.21 / 1.24 % and 0.92 / 0.93 % (the clay: 0.0444, 1.21 %; 0.0222,
#: 0.92 %) after the fold repair; a ramp of 3 rings of 1-ring means (diffusion, no length)
#: gave 0.0342 but 10 more flipped faces on the centaur.
MERGE_RAMP = 1.0
#: Rounds of the merge's fold repair (:func:`open_blend_folds`), each a ring wider (as
#: :func:`estopmotion.register.unfold.unfold`'s ``rounds``): centaur 20 flipped faces after the
#: blend, 9 after the repair (the clay alone 12), no collapsed face.
REPAIR_ROUNDS = 4
#: Grid cells along the template's longest side for the sampled overlap.
OVERLAP_GRID = 24


def _rms(X: np.ndarray) -> float:
    return float(np.sqrt(((X - X.mean(axis=0)) ** 2).sum(axis=1).mean()))


def _affine(P: np.ndarray, Q: np.ndarray) -> tuple[float, tuple[float, float, float]]:
    """RMS residual of the least-squares affine map P -> Q and its principal stretches, divided
    by their geometric mean (a uniform scale -- other units -- gives 1, 1, 1; a volume-keeping
    squash by ``a`` gives ``a, a^-1/2, a^-1/2``)."""
    if len(P) < 4 or np.linalg.matrix_rank(P - P.mean(axis=0), tol=1e-9 * max(_rms(P), 1e-300)) < 3:
        return float("nan"), (float("nan"),) * 3
    X = np.c_[P, np.ones(len(P))]
    M, *_ = np.linalg.lstsq(X, Q, rcond=None)
    res = float(np.sqrt(((X @ M - Q) ** 2).sum(axis=1).mean()))
    sv = np.linalg.svd(M[:3].T, compute_uv=False)
    sv = sv / np.cbrt(np.prod(sv)) if np.prod(sv) > 0 else sv
    return res, tuple(float(s) for s in sv)


def _turning_parts(P: np.ndarray, Q: np.ndarray, R_global: np.ndarray, scale: float) -> list[dict]:
    """Neighbourhoods of landmarks that move rigidly but turn against the global rotation."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from ..transforms import apply_transform, decompose_similarity, similarity_transform

    k = min(PART_LANDMARKS, len(P))
    if len(P) < PART_LANDMARKS + 3 or k < 3:
        return []
    _, nbr = cKDTree(P).query(P, k=k)
    found = []
    for i, idx in enumerate(nbr):
        p, q = P[idx], Q[idx]
        size = _rms(p)
        if size <= 0 or np.linalg.matrix_rank(p - p.mean(axis=0), tol=1e-6 * size) < 2:
            continue
        # a similarity of the group (scans in other units scale it), its residual over its size
        T = similarity_transform(p, q)
        s_part, R, _ = decompose_similarity(T)
        res = float(np.sqrt(((apply_transform(T, p) - q) ** 2).sum(axis=1).mean())) / (size * s_part)
        if abs(s_part / scale - 1) > 0.1:  # a group that changes size is not a rigid part
            continue
        turn = float(np.degrees(Rotation.from_matrix(R @ R_global.T).magnitude()))
        if res <= PART_RIGID_TOL and turn >= PART_TURN_DEG:
            found.append({"landmarks": [int(j) for j in idx], "rigid_residual": res, "turn_deg": turn})
    return found


def measure(source: Mesh, target: Mesh, pairs: LandmarkPairs) -> dict:
    """The quick analysis of :func:`choose`: overlap and landmark-pair motion, numbers only."""
    from ..analysis.heuristic import scale_of_deformation
    from ..analysis.overlap import sampled_overlap
    from ..transforms import apply_transform, decompose_similarity, similarity_transform

    t0 = time.perf_counter()
    P = source.V[np.asarray(pairs.source_vertex)]
    Q = np.asarray(pairs.target_point, dtype=np.float64)
    T = similarity_transform(P, Q)
    s, R, _ = decompose_similarity(T)
    size = _rms(source.V) * s
    sim_res = float(np.sqrt(((apply_transform(T, P) - Q) ** 2).sum(axis=1).mean())) / size
    aff_res, stretches = _affine(P, Q)
    ov = sampled_overlap(source.V, source.F, target.V, target.F, T, OVERLAP_GRID)
    parts = _turning_parts(P, Q, R, s) if sim_res > SMALL_RESIDUAL else []
    return {"overlap": ov, "scale_of_deformation": None if ov is None else scale_of_deformation(ov).value,
            "similarity_scale": s, "similarity_residual": sim_res, "affine_residual": aff_res / size,
            "stretches": list(stretches), "turning_parts": parts, "landmarks": int(len(P)),
            "seconds": time.perf_counter() - t0}


def choose(m: dict, available: tuple[str, ...], deform_stiffness: str = "global") -> tuple[str, dict, list[str]]:
    """``(init name, option changes, reasons)`` from :func:`measure`'s numbers (module docstring rules)."""
    ov, sim = m["overlap"], m["similarity_residual"]
    ovs = "n/a" if ov is None else f"{ov:.3f}"
    if sim <= SMALL_RESIDUAL and (ov is None or ov >= SMALL_OVERLAP):
        return "rigid", {}, [f"small deformation: landmark similarity residual {sim:.3f} <= {SMALL_RESIDUAL} of the "
                             f"size and overlap {ovs} >= {SMALL_OVERLAP}: the similarity + NRICP suffices"]
    why = [f"landmark similarity residual {sim:.3f} > {SMALL_RESIDUAL} of the size or overlap {ovs} < {SMALL_OVERLAP}"]
    if m["turning_parts"]:
        best = max(m["turning_parts"], key=lambda p: p["turn_deg"])
        part = (f"landmarks {best['landmarks']} move rigidly (residual {best['rigid_residual']:.3f}) but turn "
                f"{best['turn_deg']:.0f} deg against the rest: an almost-rigid part that turns")
        if "parts" in available:
            return "parts", {}, why + [part + " -> parts"]
        why.append(part + "; no 'parts' init in the table, so clay")
    changes = {}
    st = [abs(x - 1) for x in m["stretches"] if np.isfinite(x)]
    if np.isfinite(m["affine_residual"]) and m["affine_residual"] <= AFFINE_FIT and st and max(st) > SQUASH_STRETCH:
        why.append(f"affine fit residual {m['affine_residual']:.3f} <= {AFFINE_FIT} with stretches "
                   f"{', '.join(f'{x:.3f}' for x in m['stretches'])}: a squash")
        if deform_stiffness == "global":
            changes["stiffness"] = "idw"
            why.append("local stiffness (IDW, thesis 4.58) for the squash")
    else:
        why.append("non-rigid: virtual clay first (thesis Algorithm 3)")
    if ov is not None and ov < LARGE_OVERLAP:
        why.append(f"large deformation (overlap {ov:.3f} < {LARGE_OVERLAP}): more landmarks would help "
                   f"({m['landmarks']} given)")
    return "deform", changes, why


def polish(source: Mesh, target: Mesh, pairs: LandmarkPairs, mesh: Mesh, res, register_options=None):
    """One more NRICP from ``mesh`` (a registration of ``source`` onto ``target``) over the last
    :data:`POLISH_LEVELS` stiffness levels; ``(mesh, result, info)``, the polished pair only
    when its surface Hausdorff distance is not higher (``info`` says which and the numbers)."""
    from ..register import NricpOptions, register

    h0 = getattr(res, "hausdorff", None)
    if h0 is None or not np.isfinite(h0):  # nothing to compare the polish with
        return mesh, res, {"levels": [], "seconds": 0.0, "hausdorff_before": h0, "hausdorff_after": None,
                           "kept": False}
    ropt = register_options or NricpOptions()
    k = min(POLISH_LEVELS, len(ropt.stiffness))
    lw = ropt.landmark_weight
    opt = dataclasses.replace(ropt, stiffness=tuple(ropt.stiffness[-k:]), fine_steps=min(ropt.fine_steps, k),
                              landmark_weight=lw if np.ndim(lw) == 0 else tuple(lw[-k:]), landmark_only_steps=0,
                              prebend=None)
    t0 = time.perf_counter()
    p = register(source.V, source.F, target.V, target.F, pairs.source_vertex, pairs.target_point, options=opt,
                 V_init=mesh.V)
    info = {"levels": list(opt.stiffness), "seconds": time.perf_counter() - t0, "hausdorff_before": res.hausdorff,
            "hausdorff_after": p.hausdorff}
    if not (p.hausdorff <= res.hausdorff):
        return mesh, res, {**info, "kept": False}
    out = dataclasses.replace(p, history=list(res.history) + list(p.history), seconds=res.seconds + p.seconds,
                              alignment=res.alignment, solver={**res.solver, "polish": {**info, "kept": True}})
    return source.with_vertices(p.V), out, {**info, "kept": True}


def _vertex_distance(F: np.ndarray, n: int, face_distance: np.ndarray) -> np.ndarray:
    """``(n,)`` distance of every vertex's incident faces to the scan (the largest; unit box):
    a face that spans air counts for its corners too."""
    d = np.zeros(n)
    np.maximum.at(d, np.asarray(F).ravel(), np.repeat(np.asarray(face_distance, dtype=np.float64), 3))
    return d


def blend_weights(V: np.ndarray, F: np.ndarray, selected: np.ndarray, ramp: float) -> np.ndarray:
    """``(n,)`` weights in [0, 1]: 1 on the ``selected`` vertices, falling to 0 with the edge-path
    distance ``r`` from them along the mesh ``(V, F)`` as the smoothstep of ``1 - r / ramp``
    (mesh units; :func:`merge` passes :data:`MERGE_RAMP` times the largest displacement it blends)."""
    from scipy.sparse.csgraph import dijkstra

    from ..geometry import edge_graph

    r = dijkstra(edge_graph(V, F), indices=np.flatnonzero(selected), min_only=True, limit=ramp)
    x = np.clip(1.0 - r / ramp, 0.0, 1.0) if ramp > 0 else np.asarray(selected, dtype=np.float64)
    return x * x * (3.0 - 2.0 * x)


def open_blend_folds(V0: np.ndarray, V: np.ndarray, F: np.ndarray, flipped: np.ndarray,
                     rounds: int = REPAIR_ROUNDS) -> np.ndarray:
    """``V`` with the folds a blend made opened: every connected region of faces flipped
    (:func:`estopmotion.metrics.flipped_faces` against the template ``V0``) that are not in
    ``flipped`` (the faces flipped before the blend) is re-solved, its outside fixed, so that
    its edges match the template's turned and scaled by the region's best similarity (the
    Poisson system of :mod:`estopmotion.register.unfold`, without a scan: it keeps each face's
    shape, where smoothing toward the 1-ring mean collapsed 78 faces on the TOSCA centaur);
    grown by a ring a round while such folds remain, at most ``rounds`` rounds (recommended
    :data:`REPAIR_ROUNDS`).  Returns a copy."""
    from ..geometry import unique_edges, vertex_adjacency
    from ..metrics import flipped_faces
    from ..register.unfold import grow_rings, relax_components

    V0, out, F = np.asarray(V0, dtype=np.float64), np.array(V, dtype=np.float64), np.asarray(F)
    n = len(out)
    A, E = vertex_adjacency(F, n), unique_edges(F)
    for r in range(rounds):
        new = flipped_faces(V0, out, F) & ~flipped
        if not new.any():
            break
        seed = np.zeros(n, dtype=bool)
        seed[F[new].ravel()] = True
        out, _ = relax_components(V0, out, E, grow_rings(seed, A, r), A)
    return out


def merge(source: Mesh, target: Mesh, pairs: LandmarkPairs, kept: tuple, other: tuple):
    """Per-region merge of two registrations of ``source`` onto ``target`` (``(mesh, result)``
    each, with metrics): where a vertex of the ``kept`` one lies farther from the scan than the
    ``other``'s by more than the scan's sampling resolution
    (:func:`estopmotion.analysis.motion.sampling_resolution`, how finely the scan fixes a vertex
    along it: smaller differences are noise), it takes the other's position, blended into the
    kept one over :data:`MERGE_RAMP` times the largest distance between the two there
    (:func:`blend_weights`); the folds the blend makes are opened (:func:`open_blend_folds`).
    Returns ``(mesh, result, info)``, the merged pair only when its surface Hausdorff distance
    is lower and it has no more flipped or collapsed faces than the kept one.

    Why: the kept registration has the better correspondence (the analysis and the check chose
    it) but can leave a patch off the scan where the other one fits it -- the TOSCA centaur's
    front leg, where template and scan normals are 96-124 degrees apart and the clay's NRICP
    rejects every correspondence (docs/benchmarks.md, issue 13).  Distances are the results'
    ``face_distance`` (unit box of the target); no ground truth.
    """
    from ..analysis.motion import sampling_resolution
    from ..geometry import UnitBox
    from ..metrics import flipped_faces
    from ..register import fit_metrics

    t0 = time.perf_counter()
    (mk, rk), (mo, ro) = kept, other
    info = {"vertices": 0, "blended": 0, "hausdorff_before": getattr(rk, "hausdorff", None),
            "hausdorff_after": None, "kept": False}
    if getattr(rk, "face_distance", None) is None or getattr(ro, "face_distance", None) is None:
        return mk, rk, info
    n, F = len(mk.V), np.asarray(source.F)
    box = UnitBox.of(target.V)
    noise = sampling_resolution(target.V, target.F) * float(box.scale)
    sel = _vertex_distance(F, n, rk.face_distance) > _vertex_distance(F, n, ro.face_distance) + noise
    info.update(vertices=int(sel.sum()), noise=noise)
    if not sel.any():
        return mk, rk, info
    ramp = MERGE_RAMP * float(np.linalg.norm(mo.V[sel] - mk.V[sel], axis=1).max())
    w = blend_weights(mk.V, F, sel, ramp)
    V = mk.V + w[:, None] * (mo.V - mk.V)
    V = open_blend_folds(source.V, V, F, flipped_faces(source.V, mk.V, F))
    met = fit_metrics(source.V, V, F, target.V, target.F)
    src = np.asarray(pairs.source_vertex)
    lres = (float(np.linalg.norm(box.to_unit(V[src]) - box.to_unit(np.asarray(pairs.target_point)), axis=1).mean())
            if len(src) else 0.0)
    flips = (rk.guard.get("flipped_faces", 0), met["guard"]["flipped_faces"])
    collapsed = (rk.guard.get("collapsed_faces", 0), met["guard"]["collapsed_faces"])
    info.update(blended=int((w > 0).sum()), ramp=ramp, hausdorff_after=met["hausdorff"], flipped_before=int(flips[0]),
                flipped_after=int(flips[1]), collapsed_before=int(collapsed[0]), collapsed_after=int(collapsed[1]),
                seconds=time.perf_counter() - t0)
    if not (met["hausdorff"] < rk.hausdorff and flips[1] <= flips[0] and collapsed[1] <= collapsed[0]):
        return mk, rk, info
    info["kept"] = True
    out = dataclasses.replace(rk, V=V, landmark_residual=lres, solver={**rk.solver, "merge": info}, **met)
    return source.with_vertices(V), out, info


def _run(source, target, pairs, init: str, opts: dict, progress):
    """The table's ``init``, or for ``"clay"`` the clay with all its steps, then NRICP."""
    from . import get_init

    if init == "clay":
        # the analysis already says the deformation is not small: the clay runs all its steps
        # (threshold 0) instead of stopping at the "close enough" Hausdorff 0.09 of the deform
        # init -- measured better on the gallop horse (bench/deform.py, docs/benchmarks.md)
        from .deform import deform_then_register

        return deform_then_register(source, target, pairs, deform_options=opts.get("deform"),
                                    register_options=opts.get("register"), hausdorff_threshold=0.0, progress=progress)
    return get_init(init).load()(source, target, pairs, opts, progress)


def _polished(source, target, pairs, mesh, res, opts: dict, why: list[str]):
    """:func:`polish` the kept registration; the reason appended to ``why``."""
    mesh, res, info = polish(source, target, pairs, mesh, res, opts.get("register"))
    if info["hausdorff_after"] is None:
        why.append("not polished (the result reports no Hausdorff distance to compare with)")
    else:
        why.append(f"polished over stiffness {info['levels']} ({info['seconds']:.1f} s): Hausdorff "
                   f"{info['hausdorff_before']:.4f} -> {info['hausdorff_after']:.4f}, "
                   + ("kept" if info["kept"] else "not lower, the unpolished one kept"))
    return mesh, res


def _merged(source, target, pairs, kept: tuple, other: tuple, other_name: str, why: list[str]):
    """:func:`merge` the kept registration with the other (polished) candidate; the reason appended to ``why``."""
    mesh, res, info = merge(source, target, pairs, kept, other)
    if "noise" not in info:
        why.append(f"not merged with the {other_name} registration (no face distances to compare)")
    elif not info["vertices"]:
        why.append(f"not merged with the {other_name} registration: it lies closer to the scan nowhere by more than "
                   f"the scan's sampling resolution {info['noise']:.4f}")
    else:
        why.append(f"merged with the {other_name} registration where it lies closer to the scan by more than the "
                   f"scan's sampling resolution {info['noise']:.4f} ({info['vertices']} vertices, blended over "
                   f"{info['blended']}; {info['seconds']:.1f} s): Hausdorff {info['hausdorff_before']:.4f} -> "
                   f"{info['hausdorff_after']:.4f}, "
                   f"flipped faces {info['flipped_before']} -> {info['flipped_after']}, collapsed "
                   f"{info['collapsed_before']} -> {info['collapsed_after']}, "
                   + ("kept" if info["kept"] else "not better, the unmerged one kept"))
    return mesh, res


def run(source: Mesh, target: Mesh, pairs: LandmarkPairs, options: dict, progress: ProgressFn | None = None):
    """The table's signature: measure, choose, run the chosen init; ``solver["auto"]`` says what and why."""
    from ..deform import DeformOptions
    from . import INITS

    m = measure(source, target, pairs)
    dopt = options.get("deform") or DeformOptions()
    name, changes, why = choose(m, tuple(n for n in INITS if n != "auto"), dopt.stiffness)
    opts = dict(options)
    if changes:
        opts["deform"] = dataclasses.replace(dopt, **changes)
    other_name = None
    if name == "deform":
        why.append("clay runs all its steps (no early 'close enough' stop): the deformation is not small")
        mesh, res = _run(source, target, pairs, "clay", opts, progress)
        plain_mesh, plain = _run(source, target, pairs, "rigid", opts, progress)
        h_clay, h_plain = getattr(res, "hausdorff", None), getattr(plain, "hausdorff", None)
        if h_clay is not None and h_plain is not None and h_plain < (1 - CHECK_MARGIN) * h_clay:
            why.append(f"checked: the plain registration's Hausdorff {h_plain:.4f} is more than {CHECK_MARGIN:.0%} "
                       f"below the clay's {h_clay:.4f}: kept the plain one (rigid)")
            name, (mesh, res), (plain_mesh, plain) = "rigid", (plain_mesh, plain), (mesh, res)  # clay: the other
        elif h_clay is not None and h_plain is not None:
            why.append(f"checked: clay Hausdorff {h_clay:.4f}, plain {h_plain:.4f} (kept the clay unless the plain one "
                       f"is more than {CHECK_MARGIN:.0%} lower)")
        mesh, res = _polished(source, target, pairs, mesh, res, opts, why)
        other_name = "clay" if name == "rigid" else "plain"
        *other, pinfo = polish(source, target, pairs, plain_mesh, plain, opts.get("register"))
        why.append(f"the {other_name} registration polished too, for the merge ({pinfo['seconds']:.1f} s)")
        mesh, res = _merged(source, target, pairs, (mesh, res), tuple(other), other_name, why)
    else:
        mesh, res = _run(source, target, pairs, name, opts, progress)
        mesh, res = _polished(source, target, pairs, mesh, res, opts, why)
    merged = res.solver.get("merge", {}).get("kept", False)
    record = {"picked": name, "merged_with": other_name if merged else None,
              "options": changes, "why": why, "measurements": m}
    return mesh, dataclasses.replace(res, solver={**res.solver, "auto": record})
