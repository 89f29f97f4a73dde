"""The Python API: every stage as one function on meshes, arrays and landmark pairs.

``import estopmotion as esm`` then ``esm.register(template, scan, pairs)``, ``esm.deform``,
``esm.interpolate``, ``esm.clean``, ``esm.reconstruct`` and ``esm.load_mesh`` (see
docs/api.md).  The package's ``__init__`` imports this module on first use, so
``import estopmotion`` stays light.

What each function accepts:

* a mesh: a :class:`~estopmotion.mesh.Mesh`, a ``trimesh.Trimesh`` (vertices and faces as
  they are, never merged or reordered; its per-vertex UVs and texture when it has them), a
  ``(V, F)`` pair of arrays, or a file path (read with :func:`~estopmotion.io.load_mesh`);
* landmarks: a landmark file path (``estopmotion.landmarks/1``), a
  :class:`~estopmotion.landmarks.LandmarkPairs`, or a list of ``(source_vertex, target)``
  pairs where ``target`` is a target vertex index or a 3-D point in the target's coordinates;
* options: the stage's options dataclass, or its fields as keywords
  (``esm.register(a, b, pairs, gamma=1.0)``).

What each returns: a :class:`Result` with ``.mesh``, ``.V`` and ``.F`` (numpy arrays, in the
target's coordinates and units), ``.report`` (the numbers the CLI's ``--report`` writes) and
``.details`` (the stage's own result object).  Bad input raises the package's typed errors
(:class:`~estopmotion.errors.MeshError`, :class:`~estopmotion.errors.LandmarkError`,
:class:`~estopmotion.errors.OptionError`, :class:`~estopmotion.errors.ProjectError`), whose
message names the argument or file and what is wrong.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import LandmarkError, MeshError, OptionError
from .io import load_mesh
from .landmarks import LandmarkPairs, load_landmarks, resolve_landmarks
from .mesh import Material, Mesh
from .validate import check_basic

__all__ = ["Result", "as_mesh", "as_landmarks", "load_mesh", "register", "deform", "interpolate", "clean",
           "reconstruct"]


@dataclass(frozen=True)
class Result:
    """What an API call returns.

    Attributes:
        mesh: the result as a :class:`Mesh` (the input's faces, UVs and texture); for
            :func:`interpolate` and :func:`reconstruct` the first frame.
        V: ``(n, 3)`` vertex positions, or ``(k, n, 3)`` frames for :func:`interpolate` and
            :func:`reconstruct`.
        report: the numbers of the run (JSON-ready dict).
        details: the stage's own result (``RegistrationResult``, ``DeformResult``,
            ``InterpolationResult``, ``CleanReport``, ``Animation``).
        files: what was written (:func:`reconstruct` only), relative to the output folder.
    """

    mesh: Mesh
    V: np.ndarray
    report: dict
    details: object = None
    files: dict = field(default_factory=dict)

    @property
    def F(self) -> np.ndarray:
        """``(m, 3)`` faces (the input's)."""
        return self.mesh.F

    @property
    def frames(self) -> np.ndarray:
        """``(k, n, 3)``: the frames of an animation (one frame for a single mesh)."""
        return self.V if self.V.ndim == 3 else self.V[None]


# ----------------------------------------------------------------------------------------
# inputs


def as_mesh(value, what: str = "mesh") -> Mesh:
    """``value`` (Mesh, trimesh.Trimesh, ``(V, F)`` arrays or a file path) as a checked :class:`Mesh`.

    ``what`` names the argument in error messages (``"template"``, ``"scan"``).  Raises
    :class:`MeshError` for anything else, or for arrays of the wrong shape, non-finite
    coordinates, face indices out of range, or no faces.
    """
    if isinstance(value, Mesh):
        mesh = value
    elif isinstance(value, (str, Path)):
        return load_mesh(value)
    elif type(value).__module__.startswith("trimesh") and hasattr(value, "faces") and hasattr(value, "vertices"):
        mesh = _from_trimesh(value, what)
    elif isinstance(value, (tuple, list)) and len(value) == 2:
        mesh = _from_arrays(value[0], value[1], what)
    else:
        raise MeshError(f"{what} must be a Mesh, a trimesh.Trimesh, a (V, F) pair of arrays or a file path, "
                        f"got {type(value).__name__}", what)
    check_basic(mesh if mesh.path else dataclasses.replace(mesh, path=what))
    return mesh


def _from_arrays(V, F, what: str) -> Mesh:
    try:
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{what}: V and F must be numeric arrays ({exc})", what) from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"V must have shape (n, 3), got {V.shape}", what)
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and not np.issubdtype(F.dtype, np.integer)):
        raise MeshError(f"F must be an (m, 3) array of integer vertex indices, got shape {F.shape} of {F.dtype}", what)
    return Mesh(V, F.astype(np.int64), path=what)


def _from_trimesh(tm, what: str) -> Mesh:
    """A trimesh's own vertices and faces; its per-vertex UVs become per-corner UVs (``FUV = F``)."""
    mesh = _from_arrays(tm.vertices, tm.faces, what)
    visual = getattr(tm, "visual", None)
    uv = getattr(visual, "uv", None)
    if uv is None or len(uv) != mesh.n_vertices:
        return mesh
    mat = getattr(visual, "material", None)
    image = getattr(mat, "image", None) or getattr(mat, "baseColorTexture", None)
    material = Material(name=str(getattr(mat, "name", None) or "material0"), image=image) if image is not None else None
    return Mesh(mesh.V, mesh.F, np.asarray(uv, dtype=np.float64), mesh.F.copy(), material, path=what)


def as_landmarks(value, source: Mesh, target_V: np.ndarray) -> LandmarkPairs:
    """Landmarks (file path, :class:`LandmarkPairs` or ``[(source_vertex, target), ...]``) resolved
    against ``source`` and the target positions ``target_V``.

    A pair's ``target`` is a target vertex index (an integer) or a point (three numbers) in
    the target's coordinates.  All the file format's checks apply: at least three pairs,
    indices in range, no source vertex twice, finite, non-collinear targets
    (:func:`~estopmotion.landmarks.resolve_landmarks`); raises :class:`LandmarkError`.
    """
    if isinstance(value, LandmarkPairs):
        return resolve_landmarks(_raw_pairs(list(zip(value.source_vertex.tolist(), value.target_point.tolist()))),
                                 source.n_vertices, target_V, value.path)
    if isinstance(value, (str, Path)):
        return load_landmarks(value, source.n_vertices, target_V)
    if isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
        return resolve_landmarks(_raw_pairs(value), source.n_vertices, target_V, "landmarks")
    raise LandmarkError(f"landmarks must be a file path or a list of (source_vertex, target_vertex_or_point) "
                        f"pairs, got {type(value).__name__}", "landmarks")


def _raw_pairs(pairs) -> list[dict]:
    """``[(i, j_or_point), ...]`` as the file format's pair dicts."""
    out = []
    for n, p in enumerate(pairs):
        if not isinstance(p, (tuple, list, np.ndarray)) or len(p) != 2:
            raise LandmarkError(f"pair {n} must be (source_vertex, target_vertex_or_point), got {p!r}", "landmarks")
        s, t = p
        if isinstance(s, np.integer):
            s = int(s)
        if isinstance(t, (int, np.integer)) and not isinstance(t, bool):
            out.append({"source_vertex": s, "target_vertex": int(t)})
        else:
            out.append({"source_vertex": s, "target_point": t.tolist() if isinstance(t, np.ndarray) else t})
    return out


def _options(cls, options, kw: dict, where: str):
    """``options`` (an instance of ``cls`` or None) with the keyword overrides ``kw`` applied, validated."""
    if options is not None and not isinstance(options, cls):
        raise OptionError(f"options must be a {cls.__name__}, got {type(options).__name__}", where)
    base = options or cls()
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(kw) - names)
    if unknown:
        raise OptionError(f"unknown option(s) {', '.join(unknown)} (the options of {cls.__name__} are "
                          f"{', '.join(sorted(names))})", where)
    try:
        opts = dataclasses.replace(base, **kw)
    except (TypeError, ValueError) as exc:
        raise OptionError(str(exc), where) from None
    if hasattr(opts, "validate"):
        opts.validate()
    return opts


# ----------------------------------------------------------------------------------------
# the stages


def register(template, scan, landmarks, *, init: str = "rigid", options=None, progress=None, **option_kw) -> Result:
    """Register ``template`` onto ``scan`` (thesis Alg. 2; ``init="deform"``: virtual clay first, Alg. 3).

    Returns the template's vertices (count and order), faces, UVs and texture placed on the
    scan, in the scan's coordinates and units; ``report`` holds ``hausdorff``, ``chamfer``
    and ``landmark_residual`` (fractions of the scan's longest bounding-box side),
    ``iterations``, ``seconds`` and the energy per iteration.  Options:
    :class:`~estopmotion.register.NricpOptions` (``options=`` or its fields as keywords).
    """
    from . import inits
    from .landmarks import check_fit
    from .register import NricpOptions
    from .validate import require

    entry = inits.get_init(init, "init")
    opts = _options(NricpOptions, options, option_kw, "register")
    src, tgt = as_mesh(template, "template"), as_mesh(scan, "scan")
    require(src, manifold=True)  # NRICP's stiffness term needs the template's edges (as the CLI)
    pairs = as_landmarks(landmarks, src, tgt.V)
    check_fit(pairs, src, tgt, pairs.path)
    mesh, res = entry.load()(src, tgt, pairs, {"register": opts}, progress)
    return Result(mesh=mesh, V=mesh.V, report={"init": entry.name, **res.report()}, details=res)


def deform(template, landmarks, target=None, *, options=None, progress=None, **option_kw) -> Result:
    """Deform ``template`` like virtual clay so its landmark vertices reach their targets (thesis 4.4).

    Without ``target`` the landmark targets are points in the template's coordinates (pairs
    ``(vertex, [x, y, z])``) and so is the result; with ``target`` they are the target's
    vertices or points, brought into the template's frame by the similarity of the pairs for
    the deformation, and the result is in the target's coordinates.  ``report`` holds
    ``volume_change`` (relative), ``landmark_residual`` (template units) and per-step numbers.
    Options: :class:`~estopmotion.deform.DeformOptions`.
    """
    from .deform import DeformOptions
    from .deform import deform as run_deform
    from .landmarks import check_fit
    from .transforms import LandmarkFrame, landmark_frame

    opts = _options(DeformOptions, options, option_kw, "deform")
    src = as_mesh(template, "template")
    tgt = as_mesh(target, "target") if target is not None else None
    pairs = as_landmarks(landmarks, src, tgt.V if tgt is not None else src.V)
    if tgt is not None:
        check_fit(pairs, src, tgt, pairs.path)
        frame = landmark_frame(src.V[pairs.source_vertex], pairs.target_point)
    else:
        frame = LandmarkFrame(T=np.eye(4), targets=pairs.target_point)
    res = run_deform(src.V, src.F, pairs.source_vertex, frame.targets, options=opts, progress=progress)
    V = frame.to_target(res.V)
    last = res.steps[-1] if res.steps else None
    report = {"seconds": res.seconds, "steps": res.steps_done,
              "volume_change": float(last.volume_change) if last else 0.0,
              "landmark_residual": float(last.landmark_residual) if last else 0.0,
              "per_step": [dataclasses.asdict(s) for s in res.steps]}
    return Result(mesh=src.with_vertices(V), V=V, report=report, details=res)


def interpolate(keys, *, frames: int = 6, method: str = "arap", easing: str = "linear", keep_volume: bool = True,
                progress=None) -> Result:
    """In-betweens through the key poses ``keys`` (thesis 3.3: ARAP, or ``method="linear"``).

    ``keys``: two or more meshes with one connectivity (Mesh, trimesh, ``(V, F)``, paths),
    or a ``(k, n, 3)`` array after a first mesh that gives the faces (``[mesh, V1, V2]``).
    ``frames`` in-betweens between consecutive keys; ``keep_volume`` keeps every
    in-between's enclosed volume on the line between its keys' (closed meshes).  ``V`` is
    ``(n_frames, n, 3)``; ``report`` has ``key_index``, ``times`` and per-frame distortion.
    """
    from .interpolate import interpolate_sequence

    keys = list(keys)
    if len(keys) < 2:
        raise OptionError(f"interpolate needs at least 2 key poses, got {len(keys)}", "keys")
    first = as_mesh(keys[0], "keys[0]")
    Vs = [first.V]
    for i, k in enumerate(keys[1:], 1):
        if isinstance(k, np.ndarray) and k.ndim == 2:
            V = np.asarray(k, dtype=np.float64)
        else:
            m = as_mesh(k, f"keys[{i}]")
            if not np.array_equal(m.F, first.F):
                raise MeshError(f"key {i} has other faces than key 0 ({m.n_faces} vs {first.n_faces}): every key pose "
                                "must share the template's connectivity (register it first)", f"keys[{i}]")
            V = m.V
        if V.shape != first.V.shape or not np.isfinite(V).all():
            raise MeshError(f"key {i} has {V.shape} finite positions, expected {first.V.shape}", f"keys[{i}]")
        Vs.append(V)
    res = interpolate_sequence(Vs, first.F, frames, method=method, easing=easing, progress=progress,
                               keep_volume=keep_volume)
    report = {"method": res.method, "easing": res.easing, "frames": len(res.frames),
              "key_index": [int(i) for i in res.key_index], "times": [float(t) for t in res.times],
              "stats": res.stats, "seconds": res.seconds_setup + res.seconds_frames}
    return Result(mesh=first.with_vertices(res.frames[0]), V=res.frames, report=report, details=res)


def clean(scan, *, options=None, progress=None, **option_kw) -> Result:
    """Clean ``scan`` into a closed, 2-manifold, outward, remeshed surface (``estopmotion clean``).

    ``report`` is :meth:`CleanReport.to_dict` (steps with counts, Hausdorff distance to the
    input, self-intersections).  Options: :class:`~estopmotion.cleanup.CleanOptions`
    (e.g. ``faces=5000``).
    """
    from .cleanup import CleanOptions, clean_mesh

    opts = _options(CleanOptions, options, option_kw, "clean")
    mesh, rep = clean_mesh(as_mesh(scan, "scan"), opts, progress)
    return Result(mesh=mesh, V=mesh.V, report=rep.to_dict(), details=rep)


def reconstruct(project, out, *, write: bool = True, progress=None) -> Result:
    """Run a character project (``character.toml``) into the folder ``out``, like ``estopmotion reconstruct``.

    ``V`` is the animation's ``(k, n, 3)`` frames (the first pose's frame); ``report`` holds
    per pose ``hausdorff``, ``chamfer``, ``landmark_residual`` and ``iterations``, the
    frame count and the timings; ``files`` what was written (``write=False`` writes nothing
    but the stage cache).  ``details`` is the :class:`~estopmotion.animation.Animation`.
    """
    from . import pipeline

    if write:
        anim, manifest = pipeline.run(project, out, progress=progress)
    else:
        anim, manifest = pipeline.reconstruct(project, out, progress=progress), {}
    report = {
        "name": anim.name, "frames": int(len(anim.frames)), "key_index": [int(k) for k in anim.key_index],
        "poses": [{"name": p.name, "hausdorff": p.hausdorff, "chamfer": p.chamfer,
                   "landmark_residual": p.landmark_residual, "iterations": p.iterations, "seconds": p.seconds}
                  for p in anim.poses],
        "timings": dict(anim.timings), "warnings": list(anim.warnings),
    }
    return Result(mesh=anim.template.with_vertices(anim.frames[0]), V=anim.frames, report=report, details=anim,
                  files=manifest)
