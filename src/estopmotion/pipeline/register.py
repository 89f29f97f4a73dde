"""Stage ``register``: the template onto every key pose through the project's init (:mod:`estopmotion.inits`).

Key per pose: the (cleaned) template's and scan's keys, the landmark file's SHA-256, the
init's name and the options of the sections it uses.
"""
from __future__ import annotations

import time

from ..inits import get_init
from .stage import RunContext


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``registered`` (per pose: ``V`` and ``meta``) and ``register_keys``."""
    inputs, proj = ctx.inputs, ctx.inputs.project
    init = get_init(proj.register_init, str(proj.path))
    options = {sec: inputs.options.get(sec) for sec in init.sections}
    runner = None
    results, keys, t_total, all_cached = [], [], 0.0, True
    for i, (pose, scan, lp, scan_key) in enumerate(zip(proj.poses, products["scans"], products["pairs"],
                                                       products["scan_keys"])):
        if lp is None and scan_key == products["template_key"]:  # the template itself is this pose
            keys.append(ctx.key("register", [products["template_key"]], scan_key, "identity"))
            results.append({"V": products["template"].V.copy(),
                            "meta": {"seconds": 0.0, "hausdorff": 0.0, "chamfer": 0.0, "landmark_residual": None,
                                     "energies": [], "iterations": 0}})
            continue
        lm_key = inputs.digests[str(pose.landmarks)] if pose.landmarks is not None else None
        key = ctx.key("register", [products["template_key"]], scan_key, lm_key, init.name,
                      [options[s] for s in init.sections])
        keys.append(key)
        hit = ctx.cache.load("register", key)
        if hit is None:
            all_cached = False
            runner = runner or init.load()
            with ctx.bars(f"register {pose.name} ({i + 1}/{len(proj.poses)})") as cb:
                t0 = time.perf_counter()
                mesh, res = runner(products["template"], scan, lp, options, cb)
                sec = time.perf_counter() - t0
            meta = {"seconds": sec, "hausdorff": res.hausdorff, "chamfer": res.chamfer,
                    "landmark_residual": res.landmark_residual, "energies": res.energies or [],
                    "iterations": res.iterations, "fit": res.fit, "guard": res.guard,
                    "init_choice": res.solver.get("auto")}
            arrays = {"V": mesh.V} if res.face_distance is None else {"V": mesh.V, "face_distance": res.face_distance}
            hit = ctx.cache.save("register", key, arrays, meta)
        results.append(hit)
        t_total += float(hit["meta"]["seconds"])
    ctx.timings["register"] = t_total
    ctx.cached["register"] = all_cached
    return {"registered": results, "register_keys": keys}
