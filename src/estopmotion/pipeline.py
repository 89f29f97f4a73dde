"""Character -> Animation: the E-StopMotion pipeline (thesis Figure 3-3, section 3.2-3.3).

Stages, in order (each a pure function of arrays living in its own module; this module
only wires them, caches their results and never prints):

1. ``clean`` (optional, ``[clean]``): :func:`estopmotion.cleanup.clean_mesh` on the template
   and/or the scans.  Landmarks follow a cleaned template by nearest vertex.
2. ``register``: the template onto every key pose, :func:`estopmotion.register.register_meshes`
   (non-rigid ICP, thesis 5.2), or with ``[register] init = "deform"``
   :func:`estopmotion.clayreg.deform_then_register` (virtual clay first, thesis Algorithm 3).
3. ``align``: scans of a turntable are rigidly offset from each other, so played one after
   another the character would jump.  Every registered pose is expressed in the FIRST pose's
   frame by the similarity (or rigid) Procrustes fit of all its vertices onto the first
   registered pose (same connectivity, so every vertex is a correspondence).  Outputs are in
   the first scan's coordinates and units.
4. ``interpolate``: in-betweens between consecutive key poses,
   :func:`estopmotion.interpolate.interpolate_sequence` (ARAP by default, thesis 3.2.7).
5. ``export``: GLB / OBJ sequence / USD, previews and ``report.html`` (:func:`write_outputs`).

Cache: every stage result is stored under ``DIR/.cache/`` keyed by a SHA-256 of its input
files' bytes, its options and the source code of the stage's modules.  A re-run with the same
inputs reuses them; the export stage records the SHA-256 of every file it wrote and is skipped
when they are all still there unchanged, so a re-run gives byte-identical files.  Cache
entries and outputs are written atomically (:mod:`estopmotion.fileio`): an interrupted run
leaves finished entries and no half-written file, and re-running finishes the job.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import io
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .errors import LandmarkError, OptionError, ProjectError
from .fileio import atomic_path, write_json_atomic
from .landmarks import LandmarkPairs, load_landmarks
from .io import load_mesh
from .mesh import Mesh
from .validate import require
from .progress import ProgressFn
from .project import Project, load_project, stage_options
from .transforms import similarity_fit

CACHE_DIR = ".cache"
MANIFEST = "manifest.json"

# A factory the CLI passes in: label -> context manager yielding a progress callback.
StageProgress = Callable[[str], "contextlib.AbstractContextManager[ProgressFn]"]

# source modules whose code goes into each stage's cache key
_STAGE_CODE = {
    "clean": ["estopmotion.cleanup", "estopmotion.mesh", "estopmotion.validate"],
    "register": ["estopmotion.register", "estopmotion.clayreg", "estopmotion.pipeline", "estopmotion.deform", "estopmotion.stiffness",
                 "estopmotion.closest", "estopmotion.landmarks", "estopmotion.metrics"],
    "interpolate": ["estopmotion.interpolate", "estopmotion.pipeline"],
    "export": ["estopmotion.export", "estopmotion.mesh", "estopmotion.io"],
}


# ----------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class PoseResult:
    """The template registered onto one key pose, and how well it fits."""

    name: str
    scan: str
    V: np.ndarray  # (n, 3) registered template, in the pose scan's coordinates
    V_aligned: np.ndarray  # (n, 3) the same in the first pose's frame (what is animated)
    alignment: dict  # {"scale", "R", "t", "rms"} of the Procrustes fit onto the first pose
    hausdorff: float | None
    chamfer: float | None
    landmark_residual: float | None
    energies: list  # per iteration (thesis Figures 5-5/5-6)
    iterations: int | None
    seconds: float
    scan_vertices: int
    scan_faces: int


@dataclass(frozen=True)
class Animation:
    """A reconstructed character: every frame has the template's connectivity."""

    name: str
    template: Mesh
    frames: np.ndarray  # (k, n, 3)
    key_index: np.ndarray  # frame index of each key pose
    times: np.ndarray  # (k,) animation parameter of each frame
    poses: tuple[PoseResult, ...]
    stats: list  # per-frame distortion statistics from the interpolation stage
    method: str
    timings: dict  # stage -> seconds (as measured when the stage ran; cached entries keep theirs)
    cached: dict  # stage -> True when reused from the cache in this run
    align: str
    clean_reports: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class Inputs:
    """Everything a run needs, read and validated (nothing written yet)."""

    project: Project
    template: Mesh
    scans: tuple[Mesh, ...]
    pairs: tuple[LandmarkPairs | None, ...]
    options: dict  # section -> options object (or None when that stage is not installed)
    digests: dict  # file path -> sha256 of its bytes


# ----------------------------------------------------------------------------------------
# validation


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_digest(path: Path) -> str:
    return _sha(Path(path).read_bytes())


LANDMARK_MIN_CORRELATION = 0.5


def _check_landmarks_fit(pairs: LandmarkPairs, template: Mesh, scan: Mesh, path: Path) -> None:
    """Catch a landmark file made for another mesh whose indices happen to be in range.

    Two checks: target points must lie on this scan (within 5% of its size), and the
    landmark layout must resemble the template's: the correlation between the pairwise
    distances of the template's landmark vertices and those of their targets (invariant to
    rigid motion and scale).  Measured on the demo: 0.99-1.0 for the real files, 0.90 when
    half of the body is folded by 90 degrees, -0.04-0.09 for another pose's file, and below
    0.31 for 99 % of random vertex choices; so a limit of 0.5 rejects wrong files and keeps
    strongly articulated poses.  Needs at least 5 pairs (10 distances).
    """
    from scipy.spatial.distance import pdist

    from .closest import SurfaceIndex

    diag = float(np.linalg.norm(scan.V.max(0) - scan.V.min(0)))
    d = SurfaceIndex(scan.V, scan.F).query(pairs.target_point).distances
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
    da = pdist(template.V[pairs.source_vertex])
    db = pdist(pairs.target_point)
    if da.std() == 0 or db.std() == 0:
        return
    r = float(np.corrcoef(da, db)[0, 1])
    if r < LANDMARK_MIN_CORRELATION:
        raise LandmarkError(
            f"the landmarks do not match {Path(scan.path).name}: the distances between them on the template and "
            f"on the scan are unrelated (correlation {r:.2f}, expected > {LANDMARK_MIN_CORRELATION}); "
            "is this landmark file for another scan?",
            path,
        )


def prepare(project: Project | str | Path) -> Inputs:
    """Read and check every input of a project before any work is done.

    Raises :class:`ProjectError`, :class:`MeshError` or :class:`LandmarkError` naming the file
    and the problem: unreadable/empty/NaN meshes, a template that is not a closed 2-manifold
    (unless it will be cleaned), landmark indices out of range or landmarks for another
    scan, invalid stage options.  Writes nothing.
    """
    if not isinstance(project, Project):
        project = load_project(project)
    options = stage_options(project)
    template = load_mesh(project.template)
    if not (project.clean is not None and project.clean_template):
        require(template, manifold=True)
    scans = []
    pairs = []
    for pose in project.poses:
        scan = load_mesh(pose.scan)
        scans.append(scan)
        if pose.landmarks is None:
            raise ProjectError(
                f"pose '{pose.name}' has no landmarks: add landmarks = \"template_to_{pose.scan.stem}.landmarks.json\" "
                "(at least 3 template -> scan pairs; see docs/tutorial.md)", str(project.path))
        lp = load_landmarks(pose.landmarks, template.n_vertices, scan.V)
        _check_landmarks_fit(lp, template, scan, pose.landmarks)
        pairs.append(lp)
    reg = _optional_module("estopmotion.register")
    if reg is None or not hasattr(reg, "register_meshes"):
        raise ProjectError("the registration stage (estopmotion.register) is not installed", str(project.path))
    if project.register_init == "deform":
        clay = _optional_module("estopmotion.clayreg")
        deform_mod = _optional_module("estopmotion.deform")
        if not (clay is not None and hasattr(clay, "deform_then_register")) and not hasattr(deform_mod, "deform"):
            raise ProjectError("[register] init = \"deform\" needs the virtual-clay stage (estopmotion.deform), "
                               "which is not installed", str(project.path))
        missing = [p.name for p in project.poses if p.landmarks is None]
        if missing:
            raise ProjectError(f"[register] init = \"deform\" needs a landmark file for every pose; "
                               f"'{missing[0]}' has none", str(project.path))
    if project.clean is not None and _optional_module("estopmotion.cleanup") is None:
        raise ProjectError("[clean] needs estopmotion.cleanup, which is not installed", str(project.path))
    digests = {}
    for f in project.input_files():
        digests[str(f)] = file_digest(f)
    mat = template.material
    if mat is not None and mat.texture is not None and Path(mat.texture).exists():
        digests[str(mat.texture)] = file_digest(Path(mat.texture))
    return Inputs(project, template, tuple(scans), tuple(pairs), options, digests)


def _optional_module(name: str):
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


# ----------------------------------------------------------------------------------------
# cache


def _jsonable(o):
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {f.name: _jsonable(getattr(o, f.name)) for f in dataclasses.fields(o)}
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    if isinstance(o, Path):
        return str(o)
    return repr(o)


_CODE_CACHE: dict[str, str] = {}


def code_digest(stage: str) -> str:
    """SHA-256 over the source files of the modules a stage runs (missing modules skipped)."""
    if stage in _CODE_CACHE:
        return _CODE_CACHE[stage]
    h = hashlib.sha256(__version__.encode())
    for name in _STAGE_CODE[stage]:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):  # a module without a spec (e.g. made at run time)
            spec = None
        if spec is None or spec.origin is None or not Path(spec.origin).exists():
            continue
        origin = Path(spec.origin)
        files = sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py" else [origin]
        for f in files:
            h.update(f.name.encode())
            h.update(f.read_bytes())
    _CODE_CACHE[stage] = h.hexdigest()
    return _CODE_CACHE[stage]


def stage_key(stage: str, *parts) -> str:
    h = hashlib.sha256(stage.encode())
    h.update(code_digest(stage).encode())
    h.update(json.dumps(_jsonable(parts), sort_keys=True).encode())
    return h.hexdigest()[:24]


class Cache:
    """``DIR/.cache/<stage>-<key>.npz`` entries, each written atomically."""

    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir) / CACHE_DIR

    def _path(self, stage: str, key: str) -> Path:
        return self.dir / f"{stage}-{key}.npz"

    def load(self, stage: str, key: str) -> dict | None:
        p = self._path(stage, key)
        if not p.exists():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                out = {k: z[k] for k in z.files}
        except Exception:  # a damaged entry is recomputed
            return None
        if "meta" in out:
            out["meta"] = json.loads(str(out["meta"]))
        return out

    def save(self, stage: str, key: str, arrays: dict, meta: dict) -> None:
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(_jsonable(meta))), **arrays)
        with atomic_path(self._path(stage, key)) as tmp:
            tmp.write_bytes(buf.getvalue())


# ----------------------------------------------------------------------------------------
# stages


@contextlib.contextmanager
def _no_progress(label: str) -> Iterator[ProgressFn]:
    yield lambda done, total, message="": None


def _accepts(fn, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _call(fn, *args, progress=None, **kw):
    if progress is not None and _accepts(fn, "progress"):
        kw["progress"] = progress
    return fn(*args, **kw)


def _clean(inputs: Inputs, cache: Cache, bars: StageProgress, timings: dict, cached: dict):
    """Optional cleanup; returns (template, scans, pairs, reports)."""
    proj = inputs.project
    if proj.clean is None:
        return inputs.template, inputs.scans, inputs.pairs, {}
    cleanup = importlib.import_module("estopmotion.cleanup")
    opts = inputs.options.get("clean")
    reports = {}
    todo = []
    if proj.clean_template:
        todo.append(("template", inputs.template, proj.template))
    if proj.clean_scans:
        todo += [(p.name, s, p.scan) for p, s in zip(proj.poses, inputs.scans)]
    done: dict[str, Mesh] = {}
    t_total = 0.0
    all_cached = True
    for role, mesh, path in todo:
        key = stage_key("clean", inputs.digests[str(path)], opts)
        hit = cache.load("clean", key)
        if hit is None:
            all_cached = False
            with bars(f"clean {role}") as cb:
                t0 = time.perf_counter()
                cleaned, rep = _call(cleanup.clean_mesh, mesh, opts, progress=cb)
                sec = time.perf_counter() - t0
            arrays = {"V": cleaned.V, "F": cleaned.F}
            if cleaned.has_uv:
                arrays |= {"UV": cleaned.UV, "FUV": cleaned.FUV}
            rep_d = rep.to_dict() if hasattr(rep, "to_dict") else _jsonable(rep)
            cache.save("clean", key, arrays, {"seconds": sec, "report": rep_d})
            hit = cache.load("clean", key)
        V, F = hit["V"], hit["F"]
        UV, FUV = hit.get("UV"), hit.get("FUV")
        done[role] = Mesh(V, F, UV, FUV, mesh.material if UV is not None else None, path=mesh.path, units=mesh.units)
        reports[role] = hit["meta"].get("report")
        t_total += float(hit["meta"]["seconds"])
    timings["clean"] = t_total
    cached["clean"] = all_cached
    template = done.get("template", inputs.template)
    scans = tuple(done.get(p.name, s) for p, s in zip(proj.poses, inputs.scans))
    pairs = tuple(
        _follow_landmarks(lp, inputs.template, template, s_old, s_new)
        for lp, s_old, s_new in zip(inputs.pairs, inputs.scans, scans)
    )
    return template, scans, pairs, reports


def _follow_landmarks(lp, tmpl_old: Mesh, tmpl_new: Mesh, scan_old: Mesh, scan_new: Mesh):
    """Landmarks of the raw meshes on the cleaned ones: nearest vertex by position."""
    if lp is None:
        return None
    from scipy.spatial import cKDTree

    src = lp.source_vertex
    if tmpl_new is not tmpl_old:
        src = cKDTree(tmpl_new.V).query(tmpl_old.V[lp.source_vertex])[1].astype(np.int64)
    tv = lp.target_vertex
    if scan_new is not scan_old:
        tv = np.where(tv >= 0, cKDTree(scan_new.V).query(lp.target_point)[1], -1).astype(np.int64)
    return LandmarkPairs(source_vertex=src, target_point=lp.target_point, target_vertex=tv, path=lp.path)


def _result_field(res, name, default=None):
    v = getattr(res, name, default)
    return default if v is None else v


def _register_all(inputs, template, scans, pairs, cache, bars, timings, cached):
    proj = inputs.project
    reg_opts = inputs.options.get("register")
    deform_opts = inputs.options.get("deform")
    key_base = [stage_key("clean", inputs.digests[str(proj.template)], inputs.options.get("clean"))
                if proj.clean is not None and proj.clean_template else inputs.digests[str(proj.template)]]
    results = []
    keys = []
    t_total = 0.0
    all_cached = True
    for i, (pose, scan, lp) in enumerate(zip(proj.poses, scans, pairs)):
        scan_key = inputs.digests[str(pose.scan)]
        if proj.clean is not None and proj.clean_scans:
            scan_key = stage_key("clean", scan_key, inputs.options.get("clean"))
        lm_key = inputs.digests[str(pose.landmarks)] if pose.landmarks is not None else None
        key = stage_key("register", key_base, scan_key, lm_key, proj.register_init, reg_opts,
                        deform_opts if proj.register_init == "deform" else None)
        keys.append(key)
        hit = cache.load("register", key)
        if hit is None:
            all_cached = False
            with bars(f"register {pose.name} ({i + 1}/{len(proj.poses)})") as cb:
                t0 = time.perf_counter()
                mesh, res = _register_one(proj, template, scan, lp, reg_opts, deform_opts, cb)
                sec = time.perf_counter() - t0
            meta = {
                "seconds": sec,
                "hausdorff": _result_field(res, "hausdorff"),
                "chamfer": _result_field(res, "chamfer"),
                "landmark_residual": _result_field(res, "landmark_residual"),
                "energies": _result_field(res, "energies", []),
                "iterations": _result_field(res, "iterations"),
            }
            cache.save("register", key, {"V": mesh.V}, meta)
            hit = cache.load("register", key)
        results.append(hit)
        t_total += float(hit["meta"]["seconds"])
    timings["register"] = t_total
    cached["register"] = all_cached
    return results, keys


def _register_one(proj, template, scan, lp, reg_opts, deform_opts, cb):
    if proj.register_init == "deform":
        clayreg = importlib.import_module("estopmotion.clayreg")
        kw = {}
        if deform_opts is not None:
            kw["deform_options"] = deform_opts
        if reg_opts is not None:
            kw["register_options"] = reg_opts
        return _call(clayreg.deform_then_register, template, scan, lp, progress=cb, **kw)
    register = importlib.import_module("estopmotion.register")
    kw = {"options": reg_opts} if reg_opts is not None else {}
    return _call(register.register_meshes, template, scan, lp, progress=cb, **kw)


def align_poses(Vs: list[np.ndarray], mode: str) -> tuple[list[np.ndarray], list[dict]]:
    """Express every pose in the first pose's frame (``mode``: similarity, rigid or none)."""
    out, fits = [], []
    for V in Vs:
        if mode == "none" or V is Vs[0]:
            out.append(V)
            fits.append({"scale": 1.0, "R": np.eye(3).tolist(), "t": [0.0, 0.0, 0.0], "rms": 0.0})
            continue
        s, R, t = similarity_fit(V, Vs[0], scale=(mode == "similarity"))
        W = s * V @ R.T + t
        rms = float(np.sqrt(((W - Vs[0]) ** 2).sum(1).mean()))
        out.append(W)
        fits.append({"scale": s, "R": R.tolist(), "t": t.tolist(), "rms": rms})
    return out, fits


def _interpolate(inputs, template, keys_V, reg_keys, cache, bars, timings, cached):
    st = inputs.project.interpolate
    key = stage_key("interpolate", reg_keys, st, _sha(template.F.tobytes()))
    hit = cache.load("interpolate", key)
    if hit is None:
        with bars("interpolate") as cb:
            t0 = time.perf_counter()
            if len(keys_V) == 1 or st.frames == 0 and len(keys_V) >= 1:
                frames = np.stack(keys_V)
                times = np.arange(len(keys_V), dtype=float)
                key_index = np.arange(len(keys_V))
                stats = [{} for _ in keys_V]
                method = st.method
            else:
                interp = importlib.import_module("estopmotion.interpolate")
                res = _call(interp.interpolate_sequence, list(keys_V), template.F, st.frames,
                            method=st.method, easing=st.easing, progress=cb)
                frames, times, key_index = res.frames, np.asarray(res.times), np.asarray(res.key_index)
                stats, method = list(res.stats), res.method
            sec = time.perf_counter() - t0
        cache.save("interpolate", key, {"frames": frames, "times": times, "key_index": key_index},
                   {"seconds": sec, "stats": stats, "method": method})
        hit = cache.load("interpolate", key)
        cached["interpolate"] = False
    else:
        cached["interpolate"] = True
    timings["interpolate"] = float(hit["meta"]["seconds"])
    return hit, key


def reconstruct(
    project: Project | Inputs | str | Path,
    out_dir: str | Path,
    *,
    progress: StageProgress | None = None,
) -> Animation:
    """Run clean (optional), register, align and interpolate, reusing ``out_dir/.cache``.

    Validation (:func:`prepare`) happens first; nothing is written into ``out_dir`` when it
    fails.  Returns the :class:`Animation`; :func:`write_outputs` writes the files.
    """
    inputs = project if isinstance(project, Inputs) else prepare(project)
    bars = progress or _no_progress
    cache = Cache(Path(out_dir))
    timings: dict = {}
    cached: dict = {}
    template, scans, pairs, clean_reports = _clean(inputs, cache, bars, timings, cached)
    reg, reg_keys = _register_all(inputs, template, scans, pairs, cache, bars, timings, cached)
    proj = inputs.project
    t0 = time.perf_counter()
    Vs = [r["V"] for r in reg]
    aligned, fits = align_poses(Vs, proj.interpolate.align)
    timings["align"] = time.perf_counter() - t0
    cached["align"] = False
    hit, _ = _interpolate(inputs, template, aligned, reg_keys, cache, bars, timings, cached)
    poses = []
    for pose, scan, r, Va, fit in zip(proj.poses, scans, reg, aligned, fits):
        m = r["meta"]
        poses.append(PoseResult(
            name=pose.name, scan=str(pose.scan), V=r["V"], V_aligned=Va, alignment=fit,
            hausdorff=m.get("hausdorff"), chamfer=m.get("chamfer"), landmark_residual=m.get("landmark_residual"),
            energies=m.get("energies") or [], iterations=m.get("iterations"), seconds=float(m["seconds"]),
            scan_vertices=scan.n_vertices, scan_faces=scan.n_faces,
        ))
    warnings = []
    if proj.interpolate.align != "none":
        worst = max(fits, key=lambda f: f["rms"])
        if abs(worst["scale"] - 1.0) > 0.05:
            warnings.append(f"a pose was rescaled by {worst['scale']:.3f} to match the first pose's size")
    return Animation(
        name=proj.name, template=template, frames=hit["frames"], key_index=hit["key_index"], times=hit["times"],
        poses=tuple(poses), stats=hit["meta"]["stats"], method=hit["meta"]["method"], timings=timings,
        cached=cached, align=proj.interpolate.align, clean_reports=clean_reports, warnings=tuple(warnings),
    )


# ----------------------------------------------------------------------------------------
# outputs


def _export_key(inputs: Inputs, anim: Animation) -> str:
    h = hashlib.sha256(anim.frames.tobytes())
    h.update(anim.template.F.tobytes())
    if anim.template.has_uv:
        h.update(anim.template.UV.tobytes())
        h.update(anim.template.FUV.tobytes())
    return stage_key("export", h.hexdigest(), inputs.project.export, sorted(inputs.digests.values()),
                     anim.timings.get("register"), anim.timings.get("interpolate"))


def _files_ok(out: Path, files: dict) -> bool:
    try:
        return all((out / f).is_file() and file_digest(out / f) == d for f, d in files.items())
    except OSError:
        return False


def _export_step(step: str, anim: Animation, out: Path, ex, name: str, frame_names: list[str], state: dict,
                 inputs: Inputs) -> tuple[list[Path], dict]:
    """Run one export step; returns (files written, extra info for the manifest)."""
    info: dict = {}
    if step == "glb":
        from .export.gltf import write_glb

        s = write_glb(anim.template, anim.frames, out / f"{name}.glb", fps=ex.fps, hold=ex.hold,
                      smooth=ex.smooth, frame_names=frame_names, name=name)
        return [s.path], info
    if step == "obj":
        from .export.obj import write_obj_sequence

        seq = write_obj_sequence(anim.template, anim.frames, out / "obj", stem=name)
        files = list(seq.files) + ([seq.mtl] if seq.mtl else [])
        files += sorted(p for p in (out / "obj").iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        return files, info
    if step == "usd":
        from .export.usd import usd_available, write_usd

        if not usd_available():
            info["warning"] = "USD skipped: usd-core is not installed (pip install 'estopmotion[usd]')"
            return [], info
        u = write_usd(anim.template, anim.frames, out / f"{name}.usd", fps=ex.fps, hold=ex.hold, name=name)
        return [u.path] + ([u.texture] if u.texture else []), info
    if step == "preview":
        from .export.preview import texture_face_colors, write_previews

        pv = write_previews(anim.template.F, anim.frames, anim.key_index, out, fps=ex.fps, hold=ex.hold,
                            turntable=ex.turntable, labels=frame_names,
                            face_colors=texture_face_colors(anim.template))
        info["images"] = {k: str(v.relative_to(out)) for k, v in pv.items()}
        return list(pv.values()), info
    if step == "report":
        from .export.report import write_report

        images = state.get("preview", {}).get("images", {})
        warnings = list(anim.warnings) + [st["warning"] for st in state.values() if st.get("warning")]
        rp = write_report(anim, out / "report.html", images=images, base=out, settings=ex,
                          project=inputs.project, warnings=warnings)
        return [rp], info
    raise ValueError(step)


def write_outputs(inputs: Inputs, anim: Animation, out_dir: str | Path, *, progress: StageProgress | None = None) -> dict:
    """Write the exports, previews and report into ``out_dir``; returns the manifest.

    ``out_dir/manifest.json`` lists every file of every export step with its SHA-256 and is
    rewritten after each step.  A step whose files are all still there unchanged (same
    export key: same frames, template and settings) is skipped, and the report is rebuilt
    only when it is missing or another step ran; so a re-run gives byte-identical files and
    an interrupted export resumes where it stopped.
    """
    out = Path(out_dir)
    bars = progress or _no_progress
    ex = inputs.project.export
    key = _export_key(inputs, anim)
    man_path = out / MANIFEST
    state: dict = {}
    if man_path.exists():
        try:
            old = json.loads(man_path.read_text())
            if old.get("key") == key and isinstance(old.get("steps"), dict):
                state = old["steps"]
        except (OSError, ValueError):
            state = {}
    name = _safe(anim.name)
    frame_names = _frame_names(anim)
    steps = list(ex.formats) + (["preview", "report"] if ex.preview else ["report"])
    state = {k: v for k, v in state.items() if k in steps}
    ran_any = False

    def manifest(complete: bool) -> dict:
        files: dict = {}
        for st in steps:
            files.update(state.get(st, {}).get("files", {}))
        return {
            "format": "estopmotion.manifest/1", "key": key, "complete": complete, "character": anim.name,
            "frames": int(len(anim.frames)), "key_frames": [int(i) for i in anim.key_index],
            "fps": ex.fps, "hold": ex.hold, "files": files, "steps": state,
            "warnings": [st["warning"] for st in state.values() if st.get("warning")],
        }

    with bars("export") as cb:
        for i, step in enumerate(steps):
            cb(i, len(steps), step)
            st = state.get(step)
            fresh = st is not None and _files_ok(out, st.get("files", {}))
            if fresh and step == "usd" and st.get("warning"):  # skipped before: retry once usd-core is there
                from .export.usd import usd_available

                fresh = not usd_available()
            if fresh and (step != "report" or not ran_any):
                continue
            if step == "report":
                anim.timings["export"] = sum(float(state[s]["seconds"]) for s in steps if s in state and s != "report")
            t0 = time.perf_counter()
            written, info = _export_step(step, anim, out, ex, name, frame_names, state, inputs)
            ran_any = True
            state[step] = {
                "files": {str(Path(p).relative_to(out)): file_digest(p) for p in dict.fromkeys(written)},
                "seconds": time.perf_counter() - t0, **info,
            }
            write_json_atomic(man_path, manifest(False))
        cb(len(steps), len(steps), "done")
    anim.cached["export"] = not ran_any
    anim.timings["export"] = sum(float(state[s]["seconds"]) for s in steps if s in state and s != "report")
    result = manifest(True)
    if ran_any or not man_path.exists():
        write_json_atomic(man_path, result)
    return result


def _safe(name: str) -> str:
    s = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
    return s or "character"


def _frame_names(anim: Animation) -> list[str]:
    keys = {int(k): p.name for k, p in zip(anim.key_index, anim.poses)}
    return [f"{i:04d}_{keys[i]}" if i in keys else f"{i:04d}" for i in range(len(anim.frames))]


def run(
    project: Project | str | Path,
    out_dir: str | Path,
    *,
    progress: StageProgress | None = None,
) -> tuple[Animation, dict]:
    """Validate, reconstruct and write everything; returns ``(animation, manifest)``."""
    inputs = prepare(project)
    anim = reconstruct(inputs, out_dir, progress=progress)
    manifest = write_outputs(inputs, anim, out_dir, progress=progress)
    return anim, manifest


def check_out_dir(out_dir: Path) -> None:
    """Refuse an output path that is a file (checked before any work)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError("output path exists and is not a directory", str(out_dir))
