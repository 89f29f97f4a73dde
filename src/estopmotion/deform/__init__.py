"""Virtual clay: thin-shell deformation toward landmarks with local stiffness (thesis 4.4).

``deform(V, F, handles, targets)`` splits the landmark displacements over ``steps`` (thesis: 5),
and at every step recomputes the stiffness map (global constants, or local IDW / Gauss from
the remaining landmark strains, :mod:`estopmotion.stiffness`) and minimises the energy
(4.60)-(4.64) of :mod:`estopmotion.deform.thinshell` by Levenberg-Marquardt.  Internally the
mesh lives in its unit box; every returned pose is in the input's coordinates.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError, OptionError
from ..geometry import UnitBox, boundary_loops, edge_topology, face_areas, vertex_areas
from ..landmarks import check_pairs
from ..limits import check_deform_steps
from ..progress import ProgressFn, report
from ..stiffness import Material, StiffnessOptions, edge_stiffness, vertex_stiffness
from . import thinshell
from .thinshell import VOLUME_MODES, EnergyWeights, ShellModel, minimize, shell_model

STIFFNESS_MODES = ("global", "idw", "gauss")

__all__ = ["DeformOptions", "DeformResult", "StepReport", "ResolutionScale", "deform", "STIFFNESS_MODES", "VOLUME_MODES",
           "OLD_SPELLING", "StiffnessOptions"]


#: The old flat spelling of the local-stiffness options (accepted for one release, see
#: :class:`DeformOptions`): DeformOptions key -> StiffnessOptions field.
OLD_SPELLING = {"propagation": "propagation", "distance": "distance", "stiffness_version": "version",
                "material": "material", "k_min": "k_min", "k_max": "k_max", "weight_exponent": "q",
                "gauss_scale": "gauss_scale"}

@dataclass(frozen=True)
class DeformOptions:
    """Options of the virtual-clay deformation (thesis 4.4.1 and 4.4.2).

    Lengths are in the template's unit box (longest bounding-box side 1); stiffnesses are
    dimensionless.  Measurements behind the defaults: ``docs/benchmarks.md``, section
    "DeformOptions: measurements behind the defaults" ([B] below).

    Attributes:
        steps: the landmark displacements are split over this many steps; 5 (thesis).
        stretch: global stretch stiffness lambda (4.61); 10 (thesis).  With local stiffness
            the per-edge map (values in ``[local.k_min, local.k_max]``) replaces it.
        bend: global bending stiffness mu (4.62); 10 (thesis); replaced likewise.
        volume: volume weight nu (4.63); 1000 (thesis).
        volume_mode: volume term of (4.63): "faces" (per-face tetrahedra about the rest
            centroid), "global" (the whole mesh, Fröhlich & Botsch), "both" (recommended: keeps
            the enclosed volume within 1 %) or "none".
        landmark_factor: landmark weight of (4.64) = this x the largest stiffness; 100 (the
            thesis' 1 hardly moves the landmarks, [B]).
        hard_handles: keep the handles exactly on their per-step targets instead of the soft
            term (4.64); False (the thesis' soft landmarks; True for modelling benchmarks).
        landmark_spread: a soft landmark also pulls the vertices within this many mean edge
            lengths, weight ``(1 - (d / r)^2)^2`` (against the thesis' "spike effects"); 1.5;
            0: the single-vertex term of (4.64).
        landmark_radius: ... but within at least this radius (unit box); 0.045 ([B]).
        keep_volume: the enclosed volume as a hard constraint (a KKT step per Gauss-Newton
            iteration); True; only acts on closed meshes or holes on at most 1 % of the edges.
        stiffness: "global" (lambda, mu everywhere), or local stiffness with "idw" (4.58) or
            "gauss" (4.59) weights (it sets ``local.weights``); "global".
        local: how local stiffness is made: a :class:`estopmotion.stiffness.StiffnessOptions`
            (propagation, distances, version, material, ``k_min``/``k_max``, exponent, Gauss
            scale; its defaults are the recommended values) or a dict of its fields (TOML
            ``[deform.local]``).
        collapse: weight of the one-sided face-area floor (not in the thesis), x the largest
            stiffness; 40; 0 turns it off ([B]).
        collapse_floor: ... active on faces below this fraction of their rest area; 0.25.
        coarse_faces: above twice this many faces (soft landmarks only) the steps run on a
            copy decimated to this many (with ``coarse_scale``: the full template's energy);
            4000 (Sumner's cat, 14.4k faces: 8x faster, the registration from it within
            2-8 % of the full-resolution start's correspondence error, [B]); None, or more
            than half the template's faces (TOML), to stay at full resolution.
        coarse_scale: on the coarse copy, weigh every edge, face and landmark-patch vertex by
            the full-resolution elements it stands for (:class:`ResolutionScale`), so that the
            copy solves the full template's energy; True (False: the copy's own energy).
        coarse_polish: after the coarse steps, at most this many full-resolution
            Levenberg-Marquardt iterations of the last step's energy; 0 (none: on Sumner's
            cat 3 iterations cost 4 s and left the registration from it no better, [B]).
        max_iterations: Levenberg-Marquardt iterations per step; 30.
        tolerance: Levenberg-Marquardt stops below this relative energy decrease; 1e-4 ([B]).
        propagation, distance, stiffness_version, material, k_min, k_max, weight_exponent,
            gauss_scale: the old flat spelling (kept for one release) of ``local.propagation``,
            ``.distance``, ``.version``, ``.material``, ``.k_min``, ``.k_max``, ``.q`` and
            ``.gauss_scale`` (:data:`OLD_SPELLING`).  None: not given.  A given one overrides
            the field of ``local`` and reads back as given (``material`` as a
            :class:`~estopmotion.stiffness.Material`); read ``local`` instead.
    """

    # Design: every local-stiffness concept is declared once, in StiffnessOptions (name,
    # default, validation, docs), and DeformOptions holds one as ``local``.  The old flat
    # keys stay dataclass fields because character.toml tables are passed as keyword
    # arguments and checked against dataclasses.fields (project.build_options); defaulting
    # to None (= not given) they carry no second default, and __post_init__ folds them into
    # ``local``.  They are not rewritten afterwards, so dataclasses.replace(o, local=...)
    # keeps working for options built the new way.
    steps: int = 5
    stretch: float = 10.0
    bend: float = 10.0
    volume: float = 1000.0
    volume_mode: str = "both"
    landmark_factor: float = 100.0
    hard_handles: bool = False
    landmark_spread: float = 1.5
    landmark_radius: float = 0.045
    keep_volume: bool = True
    stiffness: str = "global"
    local: StiffnessOptions = field(default_factory=StiffnessOptions)
    collapse: float = 40.0
    collapse_floor: float = 0.25
    coarse_faces: int | None = 4000
    coarse_scale: bool = True
    coarse_polish: int = 0
    max_iterations: int = 30
    tolerance: float = 1e-4
    # old spelling of local.* (one release; see OLD_SPELLING)
    propagation: str | None = None
    distance: str | None = None
    stiffness_version: int | None = None
    material: Material | str | dict | None = None
    k_min: float | None = None
    k_max: float | None = None
    weight_exponent: float | None = None
    gauss_scale: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "local", self._resolve_local())
        if self.material is not None:  # reads back as a Material, as before
            object.__setattr__(self, "material", self.local.material)
        if not (isinstance(self.steps, (int, np.integer)) and self.steps >= 1):
            raise OptionError(f"steps must be a positive integer, got {self.steps!r}")
        check_deform_steps(int(self.steps))
        if not (np.isfinite(self.collapse_floor) and 0 < self.collapse_floor < 1):
            raise OptionError(f"collapse_floor must lie strictly between 0 and 1, got {self.collapse_floor!r}")
        for name in ("stretch", "bend", "volume", "landmark_factor", "landmark_spread", "landmark_radius",
                     "collapse"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise OptionError(f"{name} must be a non-negative number, got {v!r}")
        if self.stretch <= 0:
            raise OptionError(f"stretch must be positive, got {self.stretch!r}")
        if self.volume_mode not in VOLUME_MODES:
            raise OptionError(f"unknown volume mode {self.volume_mode!r} (use one of {', '.join(VOLUME_MODES)})")
        if self.coarse_faces is not None and not (isinstance(self.coarse_faces, (int, np.integer))
                                                  and self.coarse_faces >= 100):
            raise OptionError(f"coarse_faces must be an integer of at least 100 (or None), got {self.coarse_faces!r}")
        if not (isinstance(self.coarse_polish, (int, np.integer)) and self.coarse_polish >= 0):
            raise OptionError(f"coarse_polish must be a non-negative integer, got {self.coarse_polish!r}")
        if not isinstance(self.coarse_scale, (bool, np.bool_)):
            raise OptionError(f"coarse_scale must be true or false, got {self.coarse_scale!r}")
        if not (isinstance(self.max_iterations, (int, np.integer)) and self.max_iterations >= 1):
            raise OptionError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")

    def _resolve_local(self) -> StiffnessOptions:
        """``local`` (a StiffnessOptions or a dict of its fields) with the old flat keys given
        and ``weights`` from ``stiffness`` applied; validated by StiffnessOptions."""
        if self.stiffness not in STIFFNESS_MODES:
            raise OptionError(f"unknown stiffness {self.stiffness!r} (use one of {', '.join(STIFFNESS_MODES)})")
        local = self.local
        if isinstance(local, dict):
            names = {f.name for f in dataclasses.fields(StiffnessOptions)}
            unknown = sorted(set(local) - names)
            if unknown:
                raise OptionError(f"unknown local stiffness option(s) {', '.join(unknown)} (use {', '.join(sorted(names))})")
            local = StiffnessOptions(**local)
        elif not isinstance(local, StiffnessOptions):
            raise OptionError(f"local must be StiffnessOptions or a dict of its fields, got {local!r}")
        changes = {new: getattr(self, old) for old, new in OLD_SPELLING.items() if getattr(self, old) is not None}
        if self.stiffness != "global":
            changes["weights"] = self.stiffness
        return dataclasses.replace(local, **changes) if changes else local

    def stiffness_options(self) -> StiffnessOptions:
        """``local`` (the accessor from before ``local`` existed)."""
        return self.local

    @property
    def max_stiffness(self) -> float:
        """The largest stiffness: ``max(stretch, bend)`` (global) or ``local.k_max``."""
        return max(self.stretch, self.bend) if self.stiffness == "global" else self.local.k_max


@dataclass(frozen=True)
class StepReport:
    """What one deformation step did (lengths in the input's units)."""

    step: int
    iterations: int
    factorisations: int
    energies: list
    terms: dict
    volume_change: float  # (v - V0) / V0 of the whole mesh after the step
    landmark_residual: float  # largest distance of a handle to its final target
    step_residual: float  # largest distance of a handle to this step's target
    min_area_ratio: float  # smallest face area / rest area
    collapsed_faces: int  # faces whose area fell below 1 % of the rest area
    folded_edges: int  # hinges that folded over (|angle| > 150 deg where the rest was < 90 deg)
    seconds: float


@dataclass(frozen=True)
class DeformResult:
    """Final pose, the in-between poses and per-step diagnostics.

    ``history[k]`` is the pose after step ``k + 1`` (``history[-1]`` is ``V``); ``stiffness[k]``
    the vertex stiffness used in that step (constant ``max(stretch, bend)`` for global);
    ``energies[k]`` the energy after each Levenberg-Marquardt iteration of that step.
    """

    V: np.ndarray
    history: list
    energies: list
    stiffness: list
    volume_change: list
    steps: list = field(default_factory=list)
    seconds: float = 0.0
    stopped_early: bool = False

    @property
    def steps_done(self) -> int:
        return len(self.history)


def _cap_volume(X: np.ndarray, loops: list, origin: np.ndarray) -> float:
    """Signed volume (about ``origin``) of fan caps closing the boundary loops."""
    total = 0.0
    for lp in loops:
        c = X[lp].mean(axis=0)
        a, b = X[np.roll(lp, -1)] - origin, X[lp] - origin  # reversed boundary direction
        total += float(np.einsum("ij,ij->i", np.broadcast_to(c - origin, a.shape), np.cross(a, b)).sum() / 6.0)
    return total


def _biharmonic_spread(X0: np.ndarray, F: np.ndarray, h: np.ndarray):
    """``u_h -> u`` (n, 3): handle displacements extended by the rest-pose biharmonic field.

    Used as the first guess of every step with hard handles, so that Gauss-Newton does not
    start from handles that jumped away from their neighbours.  Factorised once.
    """
    import scipy.sparse as sp

    from ..geometry import cotangent_laplacian, mass_matrix
    from ..sparse import SPDFactor

    n = len(X0)
    L = -cotangent_laplacian(X0, F)
    Mi = sp.diags(1.0 / np.maximum(mass_matrix(X0, F).diagonal(), 1e-300))
    Q = (L.T @ Mi @ L).tocsr()
    free = np.setdiff1d(np.arange(n), h)
    if len(free) == 0:
        return None
    Qff = Q[free][:, free]
    Qfh = Q[free][:, h]
    fac = SPDFactor(Qff + sp.identity(len(free)) * 1e-10 * float(np.abs(Qff.diagonal()).max()))

    def spread(u_h: np.ndarray) -> np.ndarray:
        u = np.zeros((n, 3))
        u[h] = u_h
        u[free] = fac.solve(-(Qfh @ u_h))
        return u

    return spread


def _step_goals(X0: np.ndarray, F: np.ndarray, h: np.ndarray, T: np.ndarray):
    """``alpha -> (k, 3)``: the handles' targets a fraction ``alpha`` of the way to ``T``.

    The thesis splits each landmark's displacement into equal straight parts, which is right
    for isolated landmarks but crushes a handle *region* that turns: a fifth of the straight
    way of the survey bar's 135 deg twisted end shrinks the end by a third, and halfway along
    the cylinder's 120 deg bend the straight chord brings the end to half the tube's length
    from the pivot; Levenberg-Marquardt then collapses faces (bar 12k faces: 29 collapsed
    faces after the first step, 30 iterations in every step, 93 s).  So every edge-connected
    group of handles (3+ vertices, not collinear) follows the best rigid motion of the group
    (Kabsch) along its screw (:func:`estopmotion.transforms.screw_motion`), plus the
    straight share of what the rigid motion leaves over; groups that only translate, and
    single landmarks, travel straight as in the thesis.  ``alpha = 1`` gives ``T`` exactly.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components as cc

    from ..geometry import vertex_adjacency
    from ..transforms import apply_transform, screw_motion, similarity_transform

    P0 = X0[h]
    ncomp, lab = cc(sp.csr_matrix(vertex_adjacency(F, len(X0))[h][:, h]), directed=False)
    groups = []
    for g in range(ncomp):
        idx = np.flatnonzero(lab == g)
        if len(idx) < 3:
            continue
        sv = np.linalg.svd(P0[idx] - P0[idx].mean(axis=0), compute_uv=False)
        if sv[1] <= 1e-6 * max(sv[0], 1e-300):  # collinear: the turn about the line is not fixed
            continue
        M = similarity_transform(P0[idx], T[idx], scale=False)
        if np.abs(M[:3, :3] - np.eye(3)).max() < 1e-9:
            continue  # a translation: straight, as below
        groups.append((idx, screw_motion(M), T[idx] - apply_transform(M, P0[idx])))

    def goal(alpha: float) -> np.ndarray:
        G = P0 + alpha * (T - P0)
        for idx, motion, rest in groups:
            G[idx] = apply_transform(motion(alpha), P0[idx]) + alpha * rest
        return G

    return goal


def _landmark_radius(options: DeformOptions, model: ShellModel) -> float:
    """Radius (unit box) of the patch a soft landmark pulls: ``landmark_spread`` mean edge
    lengths, at least ``landmark_radius``; 0 for the single-vertex term."""
    radius = options.landmark_spread * float(model.L.mean())
    return max(radius, options.landmark_radius) if radius > 0 else 0.0


def _step_weights(options: DeformOptions, model: ShellModel, X: np.ndarray, h: np.ndarray, goal: np.ndarray,
                  region: np.ndarray, falloff: np.ndarray, volume_mode: str,
                  scale: "ResolutionScale | None" = None) -> tuple[EnergyWeights, np.ndarray]:
    """One step's :class:`EnergyWeights` and vertex stiffness ``(n,)``: global constants or the
    local map from the handles' remaining strain toward ``goal`` (4.51 / 4.56, propagated by
    4.57-4.59); the landmark weight (4.64) ``landmark_factor x`` the largest stiffness on the
    pulled ``region``; ``scale`` multiplies each element's weight (a decimated copy)."""
    E = len(model.edges)
    if options.stiffness == "global":
        k_v = np.full(model.n, options.max_stiffness)
        ks, kb = np.full(E, options.stretch), np.full(E, options.bend)
    else:
        elong = np.linalg.norm(goal - X[h], axis=1)
        k_v = vertex_stiffness(X, model.F, h, elong, options.local)
        ks = kb = edge_stiffness(k_v, model.edges)
    landmark = options.landmark_factor * options.max_stiffness * falloff
    collapse = options.collapse * options.max_stiffness
    nu_faces = None
    if scale is not None:
        ks, landmark, collapse = ks * scale.edge, landmark * scale.vertex[region], collapse * scale.face
        nu_faces = np.full(len(model.F), scale.volume_faces)
    w = EnergyWeights(k_stretch=ks, k_bend=kb, nu=options.volume, landmark=landmark, volume_mode=volume_mode,
                      collapse=collapse, collapse_floor=options.collapse_floor, nu_faces=nu_faces)
    return w, k_v


@dataclass(frozen=True)
class ResolutionScale:
    """Per-element factors that make the thin-shell energy of a decimated copy approximate the
    full template's, so that the copy solves the same continuous problem.

    The terms of (4.61)-(4.64) are sums over elements, and the discrete sums scale with the
    resolution differently: bending (4.62) with the ``L_e^2 / A_e`` normalisation tends to
    a surface integral of the squared curvature change (Grinspun et al. 2003) and needs no
    factor, the global volume neither; stretch (4.61) is a sum of squared strains over edges,
    the face-area floor one over faces and the soft landmarks (4.64) one over the vertices of
    each pulled patch, so each counts the elements per unit area and a coarse copy with ``1 / k``
    of the faces would weigh them ``k`` times less against bending (the reason the unscaled copy
    ended further from the target: 0.113 -> 0.165, docs/benchmarks.md).  Each coarse element
    gets the number of full-resolution elements its area stands for: ``edge`` = fine edges x
    the edge's share of the area (a third of each adjacent face) / total area, ``face`` and
    ``vertex`` likewise with the fine face and vertex counts.  The per-face volume residual
    (4.63) is itself proportional to the face area, its sum to ``1 / faces``: ``volume_faces``
    = coarse / fine faces (uniform, not per face: it would blow up on the decimation's
    slivers).  ``radius``: the full template's landmark patch radius.
    """

    edge: np.ndarray
    face: np.ndarray
    vertex: np.ndarray
    volume_faces: float
    radius: float

    @classmethod
    def of(cls, Vc: np.ndarray, Fc: np.ndarray, n_fine: int, faces_fine: int, edges_fine: int,
           radius: float) -> "ResolutionScale":
        area = face_areas(Vc, Fc)
        total = float(area.sum())
        topo = edge_topology(Fc)
        ef = topo.edge_faces
        edge_area = (area[ef[:, 0]] + np.where(ef[:, 1] >= 0, area[np.maximum(ef[:, 1], 0)], 0.0)) / 3.0
        vertex_area = vertex_areas(Vc, Fc)
        return cls(edge=edges_fine * edge_area / total, face=faces_fine * area / total,
                   vertex=n_fine * vertex_area / total, volume_faces=len(Fc) / faces_fine, radius=float(radius))


def _landmark_regions(X: np.ndarray, h: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices within ``radius`` of a landmark: (vertex, owning landmark, falloff weight).

    A vertex near several landmarks belongs to the nearest; landmarks themselves have weight 1.
    """
    if radius <= 0:
        return h, np.arange(len(h)), np.ones(len(h))
    from scipy.spatial import cKDTree

    d, owner = cKDTree(X[h]).query(X, k=1, distance_upper_bound=radius)
    inside = np.isfinite(d)
    inside[h] = True
    d[h] = 0.0
    owner[h] = np.arange(len(h))
    region = np.flatnonzero(inside)
    fall = (1.0 - (d[region] / radius) ** 2) ** 2
    return region, owner[region].astype(np.int64), fall


def _volume_to_keep(counts: np.ndarray) -> bool:
    """Whether a mesh with these faces-per-edge counts has a volume to keep: closed, or with
    small holes (< 1 % of the edges on a boundary), where the volume about the centroid is still
    that of the capped surface up to the holes' caps."""
    return bool((counts <= 2).all() and np.count_nonzero(counts == 1) <= 0.01 * len(counts))


def _shape_checks(model: ShellModel, X: np.ndarray, rest_area: np.ndarray) -> tuple[float, int, int]:
    """(smallest face area / rest area, faces below 1 % of their rest area, hinges folded over:
    ``|angle| > 150 deg`` where the rest angle was below 90 deg) of the pose ``X``."""
    ar = face_areas(X, model.F) / np.where(rest_area > 0, rest_area, 1.0)
    th = thinshell.dihedral(X, model.hinges)
    folded = int(np.count_nonzero((np.abs(th) > np.radians(150.0)) & (np.abs(model.Theta) < np.pi / 2)))
    return float(ar.min()), int(np.count_nonzero(ar < 0.01)), folded


def _deform_coarse(V, F, h, t, options, progress, stop) -> "DeformResult":
    """:func:`deform` of a big template on its decimated copy (``options.coarse_faces``).

    The clay steps run on the coarse copy (:class:`estopmotion.coarse.CoarseProxy`, landmarks
    on their nearest coarse vertices), with the per-element weights of :class:`ResolutionScale`
    (``coarse_scale``) so that the copy minimises the full template's energy; every step's
    pose is carried back to full resolution (with ``coarse_scale``: a closed 2-manifold copy,
    offsets turning with its faces, torn spots refilled by :func:`_heal`; else the copy's
    displacement field) and (closed meshes, ``keep_volume``) its enclosed volume restored by
    the smallest move along the volume gradient.  The last pose is then finished at full resolution by at most
    ``coarse_polish`` Levenberg-Marquardt iterations of the last step's energy
    (:func:`_polish`): the coarse-to-fine of multigrid, whose coarse level removes the
    smooth, large part of the motion that costs the full-resolution solver its iterations.
    The step reports describe the full-resolution poses (volume, areas, folds, landmark
    residual); iterations, energies and factorisations are the coarse solver's (plus the
    polish's in the last step).
    """
    import dataclasses

    from ..coarse import CoarseProxy

    t_start = time.perf_counter()
    proxy = CoarseProxy.of(V, F, int(options.coarse_faces), method="manifold" if options.coarse_scale else "fast")
    lc, tc, _ = proxy.landmarks(h, t)
    box = UnitBox.of(V)
    X0 = box.to_unit(V)
    model = shell_model(X0, F)
    rest_area = face_areas(X0, F)
    keep = options.keep_volume and _volume_to_keep(edge_topology(F).edge_face_count) and model.V != 0
    scale = None
    if options.coarse_scale:
        scale = ResolutionScale.of(UnitBox.of(proxy.Vc).to_unit(proxy.Vc), proxy.Fc, len(V), len(F),
                                   len(model.edges), _landmark_radius(options, model))
    full: dict[int, np.ndarray] = {}

    def to_full(step: int, Pc: np.ndarray) -> np.ndarray:
        if step not in full:
            X = box.to_unit(proxy.to_full(Pc, turn=options.coarse_scale))
            if options.coarse_scale:
                X = _heal(model, X0, X)
            if keep:
                thinshell.restore_volume(model, X, model.V, 1e-5)
            full[step] = X
        return full[step]

    def coarse_stop(step: int, Pc: np.ndarray) -> bool:
        return stop(step, box.from_unit(to_full(step, Pc)))

    def prog(done, total, msg):
        report(progress, done, total, f"{msg} (on a {len(proxy.Fc)}-face copy)")

    rc = deform(proxy.Vc, proxy.Fc, lc, tc, options=dataclasses.replace(options, coarse_faces=None), progress=prog,
                stop=coarse_stop if stop is not None else None, _scale=scale)
    T = box.to_unit(t)
    goals = _step_goals(X0, F, h, T)
    history, steps, vol = [], [], []
    last = len(rc.history)
    for k, (Pc, sr) in enumerate(zip(rc.history, rc.steps)):
        X = to_full(k + 1, Pc)
        if k + 1 == last and options.coarse_polish > 0:
            X, info = _polish(model, X0, X, h, T, options, last, keep)
            sr = dataclasses.replace(sr, iterations=sr.iterations + info.iterations,
                                     factorisations=sr.factorisations + info.factorisations,
                                     energies=list(sr.energies) + list(info.energies), terms=info.terms)
        dv = float(thinshell.tet_volumes(X, F, model.origin).sum() - model.V) / model.V if model.V != 0 else 0.0
        min_ratio, collapsed, folded = _shape_checks(model, X, rest_area)
        res = float(box.length_from_unit(np.linalg.norm(X[h] - T, axis=1).max()))
        step_res = float(box.length_from_unit(np.linalg.norm(X[h] - goals((k + 1) / options.steps), axis=1).max()))
        history.append(box.from_unit(X))
        vol.append(dv)
        steps.append(dataclasses.replace(sr, volume_change=dv, landmark_residual=res, step_residual=step_res,
                                         min_area_ratio=min_ratio, collapsed_faces=collapsed, folded_edges=folded))
    stiff = [proxy.values_to_full(k) for k in rc.stiffness]
    return DeformResult(V=history[-1], history=history, energies=[s.energies for s in steps], stiffness=stiff,
                        volume_change=vol, steps=steps, seconds=time.perf_counter() - t_start,
                        stopped_early=rc.stopped_early)


def _torn(model: ShellModel, X: np.ndarray, stretch: float = 2.0) -> np.ndarray:
    """Vertices of the pose ``X`` on an edge stretched beyond ``stretch`` times its rest length
    (or shrunk below its inverse) or on a hinge folded over (:func:`_shape_checks`' test)."""
    E = model.edges
    ratio = np.linalg.norm(X[E[:, 1]] - X[E[:, 0]], axis=1) / np.maximum(model.L, 1e-300)
    torn = E[(ratio > stretch) | (ratio < 1.0 / stretch)].ravel()
    th = thinshell.dihedral(X, model.hinges)
    folded = (np.abs(th) > np.radians(150.0)) & (np.abs(model.Theta) < np.pi / 2)
    return np.unique(np.concatenate([torn, model.hinges[folded].ravel()]))


def _heal(model: ShellModel, X0: np.ndarray, X: np.ndarray, passes: int = 3) -> np.ndarray:
    """The carried-back pose ``X`` with its torn spots (:func:`_torn`) and one ring around them
    refilled by the biharmonic extension of the displacement around them (rest-pose cotangent
    operator, :func:`_biharmonic_spread`); at most ``passes`` rounds.

    A full-resolution vertex follows the copy's face it is embedded in; where two parts touch
    at rest (the lying cat's paws on its chest) it may be embedded in the other part's face
    and is then torn away with it when the parts separate: Sumner's cat on a 4000-face copy,
    91 edges stretched beyond 1.5 times (up to 119 times) and 35 folded hinges, where the
    full-resolution solution keeps every edge within 0.75-1.38 of its length and folds none.
    Refilling those few hundred vertices costs ~0.2 s and leaves neither."""
    import scipy.sparse as sp

    from ..geometry import vertex_adjacency

    adj = None
    for _ in range(passes):
        bad = _torn(model, X)
        if len(bad) == 0:
            break
        if adj is None:
            adj = sp.csr_matrix(vertex_adjacency(model.F, model.n))
        region = np.zeros(model.n, dtype=bool)
        region[bad] = True
        region |= (adj @ region.astype(np.float64)) > 0
        keep = np.flatnonzero(~region)
        spread = _biharmonic_spread(X0, model.F, keep)
        if spread is None:
            break
        X = X0 + spread((X - X0)[keep])
    return X


def _polish(model: ShellModel, X0: np.ndarray, X: np.ndarray, h: np.ndarray, T: np.ndarray, options: DeformOptions,
            step: int, keep: bool):
    """At most ``options.coarse_polish`` full-resolution Levenberg-Marquardt iterations of step
    ``step``'s energy from the carried-back pose ``X`` (unit box): the stiffness map, the
    landmark patches and their goals as :func:`deform` would set them for that step."""
    goal = _step_goals(X0, model.F, h, T)(step / options.steps)
    region, owner, falloff = _landmark_regions(X0, h, _landmark_radius(options, model))
    w, _ = _step_weights(options, model, X, h, goal, region, falloff, options.volume_mode)
    region_goal = X[region] + (goal - X[h])[owner]
    return minimize(model, X, w, region, region_goal, max_iterations=int(options.coarse_polish),
                    tolerance=options.tolerance, keep_volume=keep)


def _check_inputs(V, F, handles, targets):
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
        raise MeshError(f"expected (n, 3) vertices with n >= 4, got shape {V.shape}")
    if not np.isfinite(V).all():
        raise MeshError("vertex coordinates contain NaN or infinity")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.min() < 0 or F.max() >= len(V):
        raise MeshError("faces must be an (m, 3) array of valid vertex indices")
    h, t = check_pairs(handles, targets, len(V), min_pairs=1, frame=False)  # one handle may suffice
    return V, F, h, t


def deform(
    V: np.ndarray,
    F: np.ndarray,
    handle_idx: np.ndarray,
    handle_targets: np.ndarray,
    *,
    options: DeformOptions = DeformOptions(),
    progress: ProgressFn | None = None,
    stop: Callable[[int, np.ndarray], bool] | None = None,
    _scale: "ResolutionScale | None" = None,
) -> DeformResult:
    """Deform ``(V, F)`` like clay so that vertices ``handle_idx`` travel to ``handle_targets``.

    The displacement ``t - p0`` of every handle is split into ``options.steps`` equal parts;
    step ``s`` pulls the handles toward ``p0 + s / K (t - p0)``, except that a connected handle
    region that turns is turned ``s / K`` of the way along its screw (:func:`_step_goals`).
    Before each step the stiffness
    map is recomputed from the current pose (for local stiffness: each landmark's remaining
    displacement in this step is its strain, eq. 4.56 / 4.51, propagated by 4.57-4.59 /
    Algorithm 1 over geodesic distances on the current surface).  ``stop(step, V_step)`` may end
    the sequence early (deform-then-register uses it for the Hausdorff test of Algorithm 3).

    ``V`` and the targets are in the same (the source's) frame; the result too.  ``_scale``
    (internal, :func:`_deform_coarse`): the per-element weights that make a decimated copy's
    energy the full template's.
    """
    t_start = time.perf_counter()
    V, F, h, t = _check_inputs(V, F, handle_idx, handle_targets)
    if options.coarse_faces is not None and not options.hard_handles and len(F) > 2 * int(options.coarse_faces):
        return _deform_coarse(V, F, h, t, options, progress, stop)
    box = UnitBox.of(V)
    X0 = box.to_unit(V)
    T = box.to_unit(t)
    model: ShellModel = shell_model(X0, F)
    rest_area = face_areas(X0, F)
    counts = edge_topology(F).edge_face_count
    closed = _volume_to_keep(counts)
    # open meshes whose whole boundary is held by hard handles (the survey bar's open, fixed
    # end): the volume closed by caps over the boundary loops is kept, the caps following the
    # handles
    loops = boundary_loops(F) if (counts == 1).any() else []
    capped = bool(loops) and options.hard_handles and bool(np.isin(np.concatenate(loops), h).all())
    volume_mode = options.volume_mode
    if capped:
        closed = False
        if volume_mode in ("global", "both"):
            volume_mode = "faces"  # the global term is replaced by the capped hard constraint
        V_capped0 = model.V + _cap_volume(X0, loops, model.origin)
    K = int(options.steps)
    goals = _step_goals(X0, F, h, T)
    radius = _landmark_radius(options, model) if _scale is None else _scale.radius
    region, owner, falloff = _landmark_regions(X0, h, radius)
    if options.hard_handles:
        region, owner, falloff = h, np.arange(len(h)), np.ones(len(h))

    warm = _biharmonic_spread(X0, F, h) if options.hard_handles else None
    X = X0.copy()
    history, energies, stiff, vol, steps = [], [], [], [], []
    gn_cache: dict = {}  # the Gauss-Newton sparsity pattern and its symbolic factorisation, shared by all steps
    stopped = False
    for s in range(1, K + 1):
        t_step = time.perf_counter()
        report(progress, s - 1, K, f"step {s}/{K}: stiffness")
        goal = goals(s / K)
        w, k_v = _step_weights(options, model, X, h, goal, region, falloff, volume_mode, _scale)
        report(progress, s - 1, K, f"step {s}/{K}: minimising")
        vtarget = None
        if capped:
            Xg = X.copy()
            Xg[h] = goal
            vtarget = V_capped0 - _cap_volume(Xg, loops, model.origin)
        region_goal = X[region] + (goal - X[h])[owner]
        if warm is not None:  # smooth first guess: the handles' step displacement spread biharmonically
            X = X + warm(goal - X[h])
        X, info = minimize(model, X, w, region, region_goal, hard=options.hard_handles, max_iterations=options.max_iterations, cache=gn_cache,
                           tolerance=options.tolerance, keep_volume=options.keep_volume and (closed or capped),
                           volume_target=vtarget)
        # diagnostics
        vt = float(thinshell.tet_volumes(X, F, model.origin).sum())
        if capped:
            vt += _cap_volume(X, loops, model.origin)
            dv = (vt - V_capped0) / V_capped0 if V_capped0 != 0 else 0.0
        else:
            dv = (vt - model.V) / model.V if model.V != 0 else 0.0
        min_ratio, collapsed, folded = _shape_checks(model, X, rest_area)
        Vs = box.from_unit(X)
        pose_res = float(box.length_from_unit(np.linalg.norm(X[h] - T, axis=1).max()))
        step_res = float(box.length_from_unit(np.linalg.norm(X[h] - goal, axis=1).max()))
        history.append(Vs)
        energies.append(info.energies)
        stiff.append(k_v)
        vol.append(dv)
        steps.append(StepReport(step=s, iterations=info.iterations, factorisations=info.factorisations, energies=info.energies, terms=info.terms,
                                volume_change=dv, landmark_residual=pose_res, step_residual=step_res,
                                min_area_ratio=min_ratio, collapsed_faces=collapsed,
                                folded_edges=folded, seconds=time.perf_counter() - t_step))
        report(progress, s, K, f"step {s}/{K}: volume {100 * dv:+.2f} %, landmarks within {pose_res:.3g}")
        if stop is not None and s < K and stop(s, Vs):
            stopped = True
            break
    return DeformResult(V=history[-1], history=history, energies=energies, stiffness=stiff, volume_change=vol,
                        steps=steps, seconds=time.perf_counter() - t_start, stopped_early=stopped)
