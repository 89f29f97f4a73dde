"""Non-rigid registration of a template onto a key-pose scan (thesis section 5.2, Alg. 2).

``register`` (arrays) and ``register_meshes`` (Mesh values) run:

1. the initial alignment: a similarity Procrustes (Umeyama) from the landmark pairs, optionally
   refined by similarity ICP (:mod:`.rigid`); or a caller-given ``V_init`` (deform-then-register,
   thesis Algorithm 3 / "Enhancement 1");
2. optimal-step NRICP (:mod:`.nricp`) in the target's unit box, with per-vertex local stiffness
   ("Enhancement 2") when ``vertex_stiffness`` is given;
3. metrics of the result (Hausdorff/Chamfer in the target's unit box, landmark residual).

Everything returned is in the target's coordinates and units; the registered mesh has exactly
the source's vertices (count and order), faces, UVs and material.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError, OptionError
from ..geometry import UnitBox
from ..landmarks import check_fit, check_pairs
from ..limits import check_registration_size
from ..validate import check_arrays
from ..progress import ProgressFn
from .nricp import NricpOptions, NricpTrace, _TargetSurface, multires_nricp
from ..transforms import apply_transform, similarity_transform
from .rigid import rigid_icp

__all__ = ["NricpOptions", "RegistrationResult", "register", "register_meshes", "similarity_transform",
           "initial_alignment", "fit_metrics"]


@dataclass(frozen=True)
class RegistrationResult:
    """Outcome of :func:`register` (positions in the target's coordinates and units).

    Attributes:
        V: ``(n, 3)`` registered source vertices.
        history: pose after every outer (stiffness) step: the thesis' in-between poses.
        energies: NRICP energy (5.5) after every inner iteration (unit box); with the
            coarse-to-fine pass, the coarse run's energies come first.
        iterations: total inner iterations (coarse + full resolution).
        seconds: wall-clock time of alignment + NRICP (metrics excluded).
        landmark_residual: mean landmark distance, target unit box.
        hausdorff, chamfer: symmetric surface distances to the target, target unit box.
        alignment: 4x4 similarity applied to the source before NRICP (identity with V_init).
        level_iterations: inner iterations per stiffness level (coarse levels, then the
            full-resolution ones when ``coarse_faces`` applied).
        accepted_fraction: share of vertices with an accepted correspondence, per level.
        solver: sparse-solver statistics (backend, factorizations, PCG iterations).
        fit: :func:`estopmotion.metrics.fit_report` of the result (surface- and vertex-sampled
            Hausdorff, 99th percentiles, far-area fractions; target unit box), empty without metrics.
        guard: :func:`estopmotion.metrics.fold_guard` against the template: flipped and collapsed
            faces (a fold or a flattened part), empty without metrics.
        face_distance: ``(m,)`` distance of each registered face to the target (target unit
            box; :func:`estopmotion.metrics.vertex_distances`): what a fit map colours.
    """

    V: np.ndarray
    history: list
    energies: list
    iterations: int
    seconds: float
    landmark_residual: float
    hausdorff: float
    chamfer: float
    alignment: np.ndarray
    level_iterations: list = field(default_factory=list)
    accepted_fraction: list = field(default_factory=list)
    solver: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)
    guard: dict = field(default_factory=dict)
    face_distance: np.ndarray | None = None

    def summary(self) -> str:
        """One line for the CLI: the fit and the guard (unit box of the target)."""
        if not self.fit:
            return ""
        far = self.fit["far_area"]
        return (f"surface Hausdorff {self.fit['hausdorff_surface']:.4f} (p99 {self.fit['template_to_scan_p99']:.4f}), "
                f"vertex Hausdorff {self.fit['hausdorff_vertex']:.4f}; area farther than 1/2/5 %: "
                + "/".join(f"{100 * far[k]:.1f}" for k in far) + " %; "
                f"{self.guard.get('flipped_faces', 0)} flipped, {self.guard.get('collapsed_faces', 0)} collapsed faces")

    def report(self) -> dict:
        """JSON-ready summary (what ``estopmotion register --report`` writes)."""
        return {
            "hausdorff": self.hausdorff,
            "chamfer": self.chamfer,
            "landmark_residual": self.landmark_residual,
            "seconds": self.seconds,
            "iterations": self.iterations,
            "energies": [float(e) for e in self.energies],
            "level_iterations": [int(i) for i in self.level_iterations],
            "accepted_fraction": [float(a) for a in self.accepted_fraction],
            "alignment": np.asarray(self.alignment).tolist(),
            "solver": self.solver,
            "fit": self.fit,
            "guard": self.guard,
            "units": "hausdorff, chamfer, landmark_residual and the fit's distances are in the target's unit box "
                     "(fraction of its longest bounding-box side); far_area and the guard's *_area are fractions "
                     "of the template's area",
        }


def initial_alignment(source_V, target_V, target_F, src_idx, tgt_points, *, rigid_icp_refine: bool = False,
                      source_F=None, normal_threshold_deg: float = 90.0) -> np.ndarray:
    """4x4 similarity taking the source into the target's coordinates (Procrustes + ICP)."""
    T = similarity_transform(source_V[src_idx], tgt_points, scale=True)
    if rigid_icp_refine:
        box = UnitBox.of(target_V)
        surf = _TargetSurface(box.to_unit(target_V), target_F)
        Vs = box.to_unit(apply_transform(T, source_V))
        T_u = rigid_icp(Vs, source_F, surf.index, surf.normals, src_idx, box.to_unit(tgt_points),
                        normal_threshold_deg=normal_threshold_deg)
        # compose: unit -> refine -> back to target units
        S = np.eye(4)
        S[:3, :3] *= box.scale
        S[:3, 3] = -box.center * box.scale
        T = np.linalg.inv(S) @ T_u @ S @ T
    return T


#: ``NricpOptions.unfold`` keeps its result only when the surface-sampled Hausdorff distance grows
#: by at most this factor: on cheburashka 01 -> 11 the relaxation moved 879 vertices (9 of them
#: landmarks) and took it from 0.017 to 0.066, on Hellidropter it left it equal (docs/benchmarks.md).
UNFOLD_MAX_FIT_LOSS = 1.1


def _unfold_checked(Vs, V, Fs, Vt, Ft, src_idx, box, scan_index):
    """:func:`.unfold.unfold` of the registration ``V``, discarded when it costs the surface fit
    more than :data:`UNFOLD_MAX_FIT_LOSS` (5000 samples a side; the info then says why)."""
    from ..metrics import fit_report
    from .unfold import unfold

    # the smallest regions and few steps: each step slides vertices along the scan, away from the
    # scan vertices they covered (Hellidropter1 -> 2, parts: rings 1 / 20 steps took the vertex
    # Hausdorff 0.0183 -> 0.0259, rings 0 / 10 steps left it at 0.0183, every fold opened either way;
    # 5 steps were too few to open the plate of tests/test_unfold.py with its landmark pinned)
    V2, info = unfold(Vs, V, Fs, target=(Vt, Ft), fixed=src_idx, rings=0, iters=10)
    if V2 is V:
        return V, info
    h0, h1 = (fit_report(X, Fs, Vt, Ft, unit=box, scan_index=scan_index, samples=5000)["hausdorff_surface"]
              for X in (V, V2))
    if h1 > UNFOLD_MAX_FIT_LOSS * h0:
        return V, {**info, "flipped_after": info["flipped_before"], "moved_vertices": 0, "landmarks_moved": 0,
                   "rejected": f"surface Hausdorff {h0:.4f} -> {h1:.4f}"}
    return V2, info


#: :func:`untangle_result` keeps its result only when the surface-sampled Hausdorff distance grows
#: by at most this factor (issue 12's bound for it: 5 %).
UNTANGLE_MAX_FIT_LOSS = 1.05


def untangle_result(res: RegistrationResult, Vs, Fs, Vt, Ft, src_idx, *, scan_index=None) -> RegistrationResult:
    """The registration ``res`` of the template ``(Vs, Fs)`` onto the scan ``(Vt, Ft)`` with its
    folds opened by :func:`.unfold.untangle` on the scan (landmarks ``src_idx`` pinned), the
    metrics recomputed (:func:`fit_metrics`); ``res`` itself when it has no flipped face, when
    nothing opens, or when the surface Hausdorff distance (5000 samples a side) grows by more than
    :data:`UNTANGLE_MAX_FIT_LOSS`.  ``solver["untangle"]`` says what happened.

    Meant for the final result of an init (the part init's, ``PartsOptions.unfold``), not inside
    :func:`register`: the part init compares several registrations and segments a first one
    (measured on TOSCA cat0->cat2, 12 FPS, parts auto: untangling those changed the pick and
    took the GT mean error 2.66 -> 3.70 %)."""
    from ..closest import SurfaceIndex
    from ..metrics import fit_report
    from .unfold import untangle

    if not res.guard or res.guard.get("flipped_faces", 0) == 0:
        return res
    index = scan_index if scan_index is not None else SurfaceIndex(Vt, Ft)
    box = UnitBox.of(Vt)
    h0 = fit_report(res.V, Fs, Vt, Ft, unit=box, scan_index=index, samples=5000)["hausdorff_surface"]
    V2, info = untangle(Vs, res.V, Fs, (Vt, Ft), fixed=src_idx, index=index,
                        max_gap=UNTANGLE_MAX_FIT_LOSS * h0 / box.scale)
    if V2 is res.V:
        return dataclasses.replace(res, solver={**res.solver, "untangle": info})
    h1 = fit_report(V2, Fs, Vt, Ft, unit=box, scan_index=index, samples=5000)["hausdorff_surface"]
    if h1 > UNTANGLE_MAX_FIT_LOSS * h0:
        info = {**info, "flipped_after": info["flipped_before"], "moved_vertices": 0,
                "rejected": f"surface Hausdorff {h0:.4f} -> {h1:.4f}"}
        return dataclasses.replace(res, solver={**res.solver, "untangle": info})
    return dataclasses.replace(res, V=V2, solver={**res.solver, "untangle": info},
                               **fit_metrics(Vs, V2, Fs, Vt, Ft, scan_index=index))


def register(source_V, source_F, target_V, target_F, src_idx, tgt_points, *,
             options: NricpOptions = NricpOptions(), V_init=None, vertex_stiffness=None,
             progress: ProgressFn | None = None, compute_metrics: bool = True,
             scan_index=None) -> RegistrationResult:
    """Register the source mesh onto the target surface; see the module docstring.

    ``src_idx`` (k,) source vertex indices and ``tgt_points`` (k, 3) their positions in target
    coordinates (k >= 3, not collinear).  ``V_init`` (n, 3), in target coordinates with source
    connectivity, replaces the landmark alignment.  ``vertex_stiffness`` (n,) scales the
    stiffness locally.  ``compute_metrics=False`` skips Hausdorff/Chamfer (NaN).
    ``scan_index``: a :class:`~estopmotion.closest.SurfaceIndex` of the target already built
    (else one is built here); the registration (in the unit box) and the fit metrics share it.
    """
    t0 = time.perf_counter()
    options.validate()
    Vs, Fs = check_arrays(source_V, source_F, "source mesh")
    Vt, Ft = check_arrays(target_V, target_F, "target mesh")
    check_registration_size(len(Fs), len(Ft))  # before any allocation: never a solver segfault
    # the landmark alignment needs 3 non-collinear pairs; a given V_init replaces it
    src_idx, tgt_points = check_pairs(np.asarray(src_idx).ravel(), np.asarray(tgt_points).reshape(-1, 3), len(Vs),
                                      min_pairs=3 if V_init is None else 0, frame=V_init is None)
    if V_init is None:
        T = initial_alignment(Vs, Vt, Ft, src_idx, tgt_points, rigid_icp_refine=options.rigid_icp,
                              source_F=Fs, normal_threshold_deg=options.normal_threshold_deg)
        V_start = apply_transform(T, Vs)
    else:
        V_start = np.asarray(V_init, dtype=np.float64)
        if V_start.shape != Vs.shape or not np.isfinite(V_start).all():
            raise OptionError(f"V_init must be {Vs.shape} finite positions, got {V_start.shape}")
        T = np.eye(4)
    box = UnitBox.of(Vt)
    if scan_index is None:
        from ..closest import SurfaceIndex

        scan_index = SurfaceIndex(Vt, Ft)  # one AABB of the scan for the registration and the metrics
    Vt_u = box.to_unit(Vt)
    target = _TargetSurface(Vt_u, Ft, index=scan_index.scaled(box.center, box.scale))
    tr: NricpTrace = multires_nricp(box.to_unit(V_start), Fs, Vt_u, Ft, src_idx, box.to_unit(tgt_points),
                           options, vertex_stiffness=vertex_stiffness, progress=progress, target=target)
    V = box.from_unit(tr.V)
    solver = tr.solver
    if options.unfold:  # issue 12: open the folds the last, softest levels left
        V, uinfo = _unfold_checked(Vs, V, Fs, Vt, Ft, src_idx, box, scan_index)
        solver = {**solver, "unfold": uinfo}
    seconds = time.perf_counter() - t0
    V_u = box.to_unit(V) if options.unfold else tr.V  # off: the residual exactly as before
    lres = float(np.linalg.norm(V_u[src_idx] - box.to_unit(tgt_points), axis=1).mean()) if len(src_idx) else 0.0
    metrics = (fit_metrics(Vs, V, Fs, Vt, Ft, scan_index=scan_index) if compute_metrics else
               {"hausdorff": float("nan"), "chamfer": float("nan"), "fit": {}, "guard": {}, "face_distance": None})
    return RegistrationResult(
        V=V, history=[box.from_unit(h) for h in tr.history], energies=list(tr.energies),
        iterations=tr.iterations, seconds=seconds, landmark_residual=lres, alignment=T,
        level_iterations=tr.level_iterations, accepted_fraction=tr.accepted_fraction, solver=solver, **metrics)


def fit_metrics(Vs, V, Fs, Vt, Ft, *, scan_index=None) -> dict:
    """The metrics :func:`register` attaches to its result for the registered positions ``V``
    (template ``(Vs, Fs)``, scan ``(Vt, Ft)``): ``hausdorff`` and ``chamfer`` (symmetric surface
    distances, the scan's unit box), ``fit`` (:func:`estopmotion.metrics.fit_report`), ``guard``
    (:func:`estopmotion.metrics.fold_guard` against the template) and ``face_distance`` (``(m,)``,
    unit box) -- the keyword arguments of :class:`RegistrationResult` of those names, for a result
    whose positions were changed after the NRICP (init ``auto``'s merge)."""
    from ..metrics import fit_report, fold_guard, vertex_distances

    box = UnitBox.of(Vt)
    fit = fit_report(V, Fs, Vt, Ft, unit=box, scan_index=scan_index, vertex_distances=True)
    dv = fit.pop("vertex_distances")
    guard = fold_guard(Vs, V, Fs, scale0=UnitBox.of(Vs).scale, scale=box.scale)
    fd = vertex_distances(V, Fs, Vt, Ft, unit=box, scan_index=scan_index, known=dv)[1]
    return {"hausdorff": fit["hausdorff_surface"], "chamfer": fit["chamfer"], "fit": fit, "guard": guard,
            "face_distance": fd}


def register_meshes(source, target, pairs, **kw):
    """``register`` on :class:`~estopmotion.mesh.Mesh` values and :class:`LandmarkPairs`.

    Returns ``(mesh, result)`` where ``mesh = source.with_vertices(result.V)``: the source's
    vertices (same count and order), faces, UVs and texture, placed on the target.
    """
    from ..closest import SurfaceIndex

    index = kw.pop("scan_index", None) or SurfaceIndex(target.V, target.F)  # one AABB for the check and the fit
    check_fit(pairs, source, target, pairs.path, scan_index=index)  # landmarks made for another scan (issue 17)
    res = register(source.V, source.F, target.V, target.F, pairs.source_vertex, pairs.target_point,
                   scan_index=index, **kw)
    return source.with_vertices(res.V), res
