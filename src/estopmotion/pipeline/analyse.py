"""Stage ``analyse`` (on unless ``[analyse] enabled = false``): thesis 2.2's character analysis in the pipeline.

Runs :func:`estopmotion.analysis.analyse` on the registered, aligned key poses (products of
``register`` and ``align``): they share the template's connectivity, so every part's motion is
measured (:mod:`estopmotion.analysis.motion`) and each part's overlap too.  Parts come from a
parts file (``[analyse] parts``, else a ``parts`` key of ``[register]`` when the parts stage
puts one there), else the whole character is one part.  It costs ~0.4 s on the demo, so it
runs by default; a problem then becomes a warning of the run (``enabled = true``: an error).  The global alignment of a transition
is the fit of all vertices (every vertex is a correspondence), rigid unless ``[interpolate]
align = "similarity"`` -- the alignment the animation itself uses.

Key: the register keys, the align mode, ``[analyse]`` and the parts file's SHA-256.  The
product ``analysis`` (the JSON-ready :meth:`Analysis.to_dict`) goes into
:attr:`Animation.extras <estopmotion.animation.Animation.extras>` for report.html
(:mod:`estopmotion.export.analysis_section`).

The module also serves ``estopmotion analyse``: :func:`analyse_registered` (after the
stages through ``align``, :func:`registered_products`) and :func:`analyse_scans` (the raw
scans, whole-mesh overlaps only, aligned by the landmark pairs composed through the template).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..errors import EStopMotionError, ProjectError
from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from .cache import file_digest
from .stage import RunContext

#: Fewest template landmarks two poses must share for their composed landmark alignment.
MIN_SHARED_LANDMARKS = 3


def parts_path(project) -> Path | None:
    """The project's parts file: ``[analyse] parts``, else ``[register] parts`` (a file, not ``"auto"``)."""
    st = getattr(project, "analyse", None)
    if st is not None and st.parts is not None:
        return Path(st.parts)
    reg = getattr(project, "register_parts", None)
    return reg if isinstance(reg, Path) else None


def load_parts(path: str | Path, template: Mesh) -> dict:
    """``{name: vertex indices}`` of an ``estopmotion.parts/1`` file (:func:`estopmotion.segment.load_parts`,
    the one parts format and loader), validated against the template's vertices and faces."""
    from ..segment import load_parts as read_parts

    parts = read_parts(path, template.n_vertices, template.F)
    return {name: np.flatnonzero(parts.labels == i) for i, name in enumerate(parts.names)}


def check_parts(project, template: Mesh) -> None:
    """Before any work: the project's parts file (if any) exists and fits the template."""
    p = parts_path(project)
    if p is None:
        return
    if not p.is_file():
        raise ProjectError(f"[analyse] parts file {str(p)!r} does not exist", str(project.path))
    load_parts(p, template)


def _all_vertices(V0: np.ndarray, V1: np.ndarray) -> LandmarkPairs:
    n = len(V0)
    return LandmarkPairs(np.arange(n, dtype=np.int64), np.ascontiguousarray(V1, dtype=np.float64),
                         np.arange(n, dtype=np.int64), None)


def registration_noise(products: dict) -> list[float]:
    """Per registered pose, how finely its scan fixes the vertices along the surface, in the
    aligned frame: :func:`~estopmotion.analysis.motion.sampling_resolution` of the scan times
    the ``align`` scale; 0 for a pose that is the template itself (kept identity pose)."""
    from ..analysis.motion import sampling_resolution

    tpl = products["template"]
    out = []
    for scan, r, fit in zip(products["scans"], products["registered"], products["fits"]):
        same = np.shape(r["V"]) == tpl.V.shape and np.array_equal(r["V"], tpl.V)
        out.append(0.0 if same else sampling_resolution(scan.V, scan.F) * float(fit["scale"]))
    return out


def analyse_registered(template: Mesh, poses: list[np.ndarray], names: list[str], *, parts: dict | None = None,
                       align: str = "rigid", grid: int | None = None, name: str = "character", noise=None):
    """:func:`~estopmotion.analysis.analyse` on registered poses (one connectivity).

    ``poses``: ``(n, 3)`` vertex arrays (the ``align`` stage's output) in animation order;
    transitions are consecutive, globally aligned by the fit of all vertices (similarity
    when ``align == "similarity"``, else rigid).  ``noise``: per pose, the correspondence
    uncertainty (:func:`registration_noise`), which raises the motion tolerances.
    """
    from ..analysis import analyse
    from ..analysis.character import GRID

    ms = [template.with_vertices(V, path=n) for V, n in zip(poses, names)]
    pairs = [(i, i + 1, _all_vertices(ms[i].V, ms[i + 1].V)) for i in range(len(ms) - 1)]
    return analyse(ms, pairs, parts, scale=(align == "similarity"), grid=grid or GRID, name=name, noise=noise)


def _scan_vertex_map(lp: LandmarkPairs | None, template: Mesh, scan: Mesh) -> dict | None:
    """Template vertex -> scan vertex through a pose's landmarks (identity for the template itself)."""
    if lp is None:
        return None
    from scipy.spatial import cKDTree

    tv = np.asarray(lp.target_vertex)
    if (tv < 0).any():
        tv = np.where(tv >= 0, tv, cKDTree(scan.V).query(lp.target_point)[1])
    return dict(zip(lp.source_vertex.tolist(), tv.tolist()))


def composed_pairs(template: Mesh, scans, pairs, i: int, j: int) -> LandmarkPairs | None:
    """Landmarks scan ``i`` -> scan ``j`` composed through the template (pairs sharing a template vertex).

    None when they share fewer than :data:`MIN_SHARED_LANDMARKS` template vertices.
    """
    mi = _scan_vertex_map(pairs[i], template, scans[i])
    src_ids = np.arange(template.n_vertices) if mi is None else np.array(sorted(mi))
    if pairs[j] is None:
        tgt = {int(v): template.V[v] for v in src_ids}
    else:
        tgt = dict(zip(pairs[j].source_vertex.tolist(), pairs[j].target_point))
    common = [int(v) for v in src_ids if int(v) in tgt]
    if len(common) < MIN_SHARED_LANDMARKS:
        return None
    sv = np.array(common if mi is None else [mi[v] for v in common], dtype=np.int64)
    P = np.array([tgt[v] for v in common], dtype=np.float64)
    return LandmarkPairs(sv, P, np.full(len(sv), -1, dtype=np.int64), None)


def analyse_scans(template: Mesh, scans, pairs, names: list[str], *, grid: int | None = None,
                  name: str = "character"):
    """Whole-mesh analysis of the (closed) scans themselves: no shared connectivity, so no
    per-part motion and no score unless classes are given; the notes say so."""
    from ..analysis import analyse
    from ..analysis.character import GRID

    ms = [s.with_vertices(s.V, path=n) for s, n in zip(scans, names)]
    todo = [(i, i + 1, composed_pairs(template, scans, pairs, i, i + 1)) for i in range(len(ms) - 1)]
    todo = [(i, j) if lp is None else (i, j, lp) for i, j, lp in todo]
    return analyse(ms, todo, None, grid=grid or GRID, name=name)


def registered_products(inputs, out_dir: str | Path, progress=None) -> dict:
    """The products of the ``reconstruct`` stages through ``align`` (reusing ``out_dir/.cache``).

    Registration results cached by a previous ``reconstruct`` into ``out_dir`` are reused;
    missing ones are computed and cached there.  Holds ``out_dir``'s lock.
    """
    from .cache import Cache, out_lock
    from .run import STAGES
    from .stage import no_progress
    from .validate import check_outputs

    out = Path(out_dir)
    check_outputs(inputs, out)
    products: dict = {}
    with out_lock(out):
        ctx = RunContext(inputs, out, Cache(out), progress or no_progress)
        for stage in STAGES:
            if stage.phase != "reconstruct" or stage.name == "analyse":
                continue
            products.update(stage.load()(ctx, products))
            if stage.name == "align":
                break
    return products


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``analysis`` (the JSON-ready dict; ``{}`` when ``[analyse]`` is not enabled)."""
    proj = ctx.inputs.project
    st = getattr(proj, "analyse", None)
    if st is None or st.enabled is False:
        return {}
    template = products["template"]
    ppath = parts_path(proj)
    parts = load_parts(ppath, template) if ppath is not None else None
    key = ctx.key("analyse", products["register_keys"], proj.interpolate.align, st,
                  None if ppath is None else file_digest(ppath), [p.name for p in proj.poses])
    hit = ctx.cache.load("analyse", key)
    ctx.cached["analyse"] = hit is not None
    if hit is None:
        if len(products["aligned"]) < 2:
            ctx.warnings.append("analyse: one key pose only; the analysis compares consecutive poses")
            return {}
        with ctx.bars("analyse") as cb:
            cb(0, 1, "overlaps, motions, salient points")
            t0 = time.perf_counter()
            try:
                a = analyse_registered(template, list(products["aligned"]), [p.name for p in proj.poses],
                                       parts=parts, align=proj.interpolate.align, grid=st.grid, name=proj.name,
                                       noise=registration_noise(products))
            except EStopMotionError as exc:
                if st.enabled is None:  # on by default: a problem of the analysis does not stop the animation
                    ctx.warnings.append(f"analyse: {exc} (set [analyse] enabled = false to skip it)")
                    return {}
                raise ProjectError(f"[analyse] {exc.problem}", str(ppath or proj.path)) from None
            sec = time.perf_counter() - t0
            cb(1, 1, "done")
        d = a.to_dict()
        d["seconds"] = sec
        d["parts_file"] = None if ppath is None else str(ppath)
        hit = ctx.cache.save("analyse", key, {}, {"seconds": sec, "analysis": d})
    ctx.timings["analyse"] = float(hit["meta"]["seconds"])
    d = dict(hit["meta"]["analysis"])
    # what [register] init = "auto" picked per pose and why (inits/auto.py), for the report
    d["init_choices"] = {p.name: r["meta"].get("init_choice") for p, r in zip(proj.poses, products["registered"])
                         if r["meta"].get("init_choice")}
    return {"analysis": d}
