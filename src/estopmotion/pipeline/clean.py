"""Stage ``clean`` (optional, ``[clean]``): :func:`estopmotion.cleanup.clean_mesh` on the template and/or scans.

Landmarks follow a cleaned mesh by nearest vertex.  Key per mesh: the file's SHA-256 and
the ``[clean]`` options.
"""
from __future__ import annotations

import time

import numpy as np

from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from .stage import RunContext


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``template``, ``scans``, ``pairs``, ``clean_reports``, ``template_key``, ``scan_keys``."""
    inputs, proj = ctx.inputs, ctx.inputs.project
    opts = inputs.options.get("clean")
    tkey = inputs.digests[str(proj.template)]
    skeys = [inputs.digests[str(p.scan)] for p in proj.poses]
    if proj.clean is None:
        return {"template": inputs.template, "scans": inputs.scans, "pairs": inputs.pairs, "clean_reports": {},
                "template_key": tkey, "scan_keys": skeys}
    from ..cleanup import clean_mesh

    todo = []
    if proj.clean_template:
        todo.append(("template", inputs.template, proj.template))
    if proj.clean_scans:
        todo += [(p.name, s, p.scan) for p, s in zip(proj.poses, inputs.scans)]
    done: dict[str, Mesh] = {}
    reports, t_total, all_cached = {}, 0.0, True
    for role, mesh, path in todo:
        key = ctx.key("clean", inputs.digests[str(path)], opts)
        hit = ctx.cache.load("clean", key)
        if hit is None:
            all_cached = False
            with ctx.bars(f"clean {role}") as cb:
                t0 = time.perf_counter()
                cleaned, rep = clean_mesh(mesh, opts, progress=cb)
                sec = time.perf_counter() - t0
            arrays = {"V": cleaned.V, "F": cleaned.F}
            if cleaned.has_uv:
                arrays |= {"UV": cleaned.UV, "FUV": cleaned.FUV}
            hit = ctx.cache.save("clean", key, arrays, {"seconds": sec, "report": rep.to_dict()})
        UV, FUV = hit.get("UV"), hit.get("FUV")
        done[role] = Mesh(hit["V"], hit["F"], UV, FUV, mesh.material if UV is not None else None, path=mesh.path,
                          units=mesh.units)
        reports[role] = hit["meta"].get("report")
        t_total += float(hit["meta"]["seconds"])
    ctx.timings["clean"] = t_total
    ctx.cached["clean"] = all_cached
    template = done.get("template", inputs.template)
    scans = tuple(done.get(p.name, s) for p, s in zip(proj.poses, inputs.scans))
    pairs = tuple(follow_landmarks(lp, inputs.template, template, s_old, s_new)
                  for lp, s_old, s_new in zip(inputs.pairs, inputs.scans, scans))
    if proj.clean_template:
        tkey = ctx.key("clean", tkey, opts)
    if proj.clean_scans:
        skeys = [ctx.key("clean", k, opts) for k in skeys]
    return {"template": template, "scans": scans, "pairs": pairs, "clean_reports": reports,
            "template_key": tkey, "scan_keys": skeys}


def follow_landmarks(lp: LandmarkPairs | None, tmpl_old: Mesh, tmpl_new: Mesh, scan_old: Mesh,
                     scan_new: Mesh) -> LandmarkPairs | None:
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
