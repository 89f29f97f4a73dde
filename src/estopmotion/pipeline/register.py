"""Stage ``register``: the template onto every key pose through the project's init (:mod:`estopmotion.inits`).

Key per pose: the (cleaned) template's and scan's keys, the landmark file's SHA-256, the
init's name and the options of the sections it uses.  :func:`register_pose` is one pose
(what a batch task of :mod:`.batch` runs); :func:`run` is every pose in turn.
"""
from __future__ import annotations

import time

from ..inits import get_init
from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from .stage import RunContext


def register_pose(ctx: RunContext, i: int, template: Mesh, template_key: str, scan: Mesh, scan_key: str,
                  lp: LandmarkPairs | None) -> tuple[dict, str, bool]:
    """Pose ``i`` registered (or read from the cache): ``(entry with V and meta, its key, reused)``."""
    inputs, proj = ctx.inputs, ctx.inputs.project
    pose = proj.poses[i]
    if lp is None and scan_key == template_key:  # the template itself is this pose
        key = ctx.key("register", [template_key], scan_key, "identity")
        return ({"V": template.V.copy(), "meta": {"seconds": 0.0, "hausdorff": 0.0, "chamfer": 0.0,
                                                   "landmark_residual": None, "energies": [], "iterations": 0}},
                key, True)
    init = get_init(proj.register_init, str(proj.path))
    options = {sec: inputs.options.get(sec) for sec in init.sections}
    lm_key = inputs.digests[str(pose.landmarks)] if pose.landmarks is not None else None
    key = ctx.key("register", [template_key], scan_key, lm_key, init.name, [options[s] for s in init.sections])
    hit = ctx.cache.load("register", key)
    if hit is not None:
        return hit, key, True
    runner = init.load()
    with ctx.bars(f"register {pose.name} ({i + 1}/{len(proj.poses)})") as cb:
        t0 = time.perf_counter()
        mesh, res = runner(template, scan, lp, options, cb)
        sec = time.perf_counter() - t0
    meta = {"seconds": sec, "hausdorff": res.hausdorff, "chamfer": res.chamfer,
            "landmark_residual": res.landmark_residual, "energies": res.energies or [],
            "iterations": res.iterations}
    return ctx.cache.save("register", key, {"V": mesh.V}, meta), key, False


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``registered`` (per pose: ``V`` and ``meta``) and ``register_keys``."""
    results, keys, t_total, all_cached = [], [], 0.0, True
    for i, (scan, lp, scan_key) in enumerate(zip(products["scans"], products["pairs"], products["scan_keys"])):
        hit, key, reused = register_pose(ctx, i, products["template"], products["template_key"], scan, scan_key, lp)
        results.append(hit)
        keys.append(key)
        all_cached = all_cached and reused
        t_total += float(hit["meta"]["seconds"])
    ctx.timings["register"] = t_total
    ctx.cached["register"] = all_cached
    return {"registered": results, "register_keys": keys}
