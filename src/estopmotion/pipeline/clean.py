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
    todo = []
    if proj.clean_template:
        todo.append(("template", inputs.template, proj.template))
    if proj.clean_scans:
        todo += [(p.name, s, p.scan) for p, s in zip(proj.poses, inputs.scans)]
    done: dict[str, Mesh] = {}
    reports, t_total, all_cached = {}, 0.0, True
    for role, mesh, path in todo:
        done[role], reports[role], sec, was_cached = clean_one(ctx, role, mesh, path, opts)
        all_cached = all_cached and was_cached
        t_total += sec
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


def clean_one(ctx: RunContext, role: str, mesh: Mesh, path, opts) -> tuple[Mesh, dict | None, float, bool]:
    """One mesh through :func:`~estopmotion.cleanup.clean_mesh`, cached under its file's SHA-256 and ``opts``.

    Returns ``(cleaned mesh, report dict, seconds the cleaning took, reused from the cache)``.
    One batch task (:mod:`.batch`) calls this for one pose's scan.
    """
    key = ctx.key("clean", ctx.inputs.digests[str(path)], opts)
    hit = ctx.cache.load("clean", key)
    was_cached = hit is not None
    if hit is None:
        from ..cleanup import clean_mesh

        with ctx.bars(f"clean {role}") as cb:
            t0 = time.perf_counter()
            cleaned, rep = clean_mesh(mesh, opts, progress=cb)
            sec = time.perf_counter() - t0
        arrays = {"V": cleaned.V, "F": cleaned.F}
        if cleaned.has_uv:
            arrays |= {"UV": cleaned.UV, "FUV": cleaned.FUV}
        hit = ctx.cache.save("clean", key, arrays, {"seconds": sec, "report": rep.to_dict()})
    UV, FUV = hit.get("UV"), hit.get("FUV")
    out = Mesh(hit["V"], hit["F"], UV, FUV, mesh.material if UV is not None else None, path=mesh.path,
               units=mesh.units)
    return out, hit["meta"].get("report"), float(hit["meta"]["seconds"]), was_cached


def pose_products(ctx: RunContext, i: int) -> dict:
    """What :mod:`.register` needs for pose ``i`` alone: the (cleaned) template and scan, their keys, the pairs.

    The same meshes and keys as :func:`run` gives for that pose (a batch task registers one
    pose without cleaning the others).
    """
    inputs, proj = ctx.inputs, ctx.inputs.project
    opts = inputs.options.get("clean")
    pose, scan, lp = proj.poses[i], inputs.scans[i], inputs.pairs[i]
    tkey, skey = inputs.digests[str(proj.template)], inputs.digests[str(pose.scan)]
    template, new_scan = inputs.template, scan
    if proj.clean is not None and proj.clean_template:
        template = clean_one(ctx, "template", inputs.template, proj.template, opts)[0]
        tkey = ctx.key("clean", tkey, opts)
    if proj.clean is not None and proj.clean_scans:
        new_scan = clean_one(ctx, pose.name, scan, pose.scan, opts)[0]
        skey = ctx.key("clean", skey, opts)
    if proj.clean is not None:
        lp = follow_landmarks(lp, inputs.template, template, scan, new_scan)
    return {"template": template, "template_key": tkey, "scan": new_scan, "scan_key": skey, "pair": lp}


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
