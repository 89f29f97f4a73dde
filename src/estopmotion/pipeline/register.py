"""Stage ``register``: the template onto every key pose through the project's init (:mod:`estopmotion.inits`).

Key per pose: the (cleaned) template's and scan's keys, the landmark file's SHA-256, the
init's name and the options of the sections it uses.  With ``[register] landmarks = "carry"``
a pose without a landmark file gets pairs carried from its neighbour's registration
(:mod:`.carry`; forward from the labelled pose, then backward); its key holds the neighbour's
key instead of a file digest, and a pose whose carried pairs look unreliable is named in the
run's warnings (report.html).
"""
from __future__ import annotations

import time

from ..inits import get_init
from .stage import RunContext

#: landmark vertices carried when no pose has a landmark file (only the template is labelled)
CARRY_VERTICES = 15


def _order(products: dict, carry: bool) -> list[tuple[int, int | None]]:
    """``(pose, neighbour it is carried from or None)`` in processing order."""
    n = len(products["pairs"])
    anchors = [i for i, (lp, k) in enumerate(zip(products["pairs"], products["scan_keys"]))
               if lp is not None or k == products["template_key"] or not carry]
    order, done = [(i, None) for i in anchors], set(anchors)
    while len(done) < n:
        for i in range(n):  # forward: pose i from pose i - 1
            if i not in done and i - 1 in done:
                order.append((i, i - 1))
                done.add(i)
        for i in reversed(range(n)):  # then backward: pose i from pose i + 1
            if i not in done and i + 1 in done:
                order.append((i, i + 1))
                done.add(i)
    return order


def _carried_vertices(products: dict):
    for lp in products["pairs"]:
        if lp is not None:
            return lp.source_vertex
    from ..landmarks import farthest_point_sample

    return farthest_point_sample(products["template"].V, CARRY_VERTICES)


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``registered`` (per pose: ``V`` and ``meta``) and ``register_keys``."""
    inputs, proj = ctx.inputs, ctx.inputs.project
    init = get_init(proj.register_init, str(proj.path))
    options = {sec: inputs.options.get(sec) for sec in init.sections}
    carry = getattr(proj, "register_landmarks", "given") == "carry"
    runner = None
    n = len(proj.poses)
    results, keys, t_total, all_cached = [None] * n, [None] * n, 0.0, True
    for i, src in _order(products, carry):
        pose, scan, lp, scan_key = proj.poses[i], products["scans"][i], products["pairs"][i], products["scan_keys"][i]
        if lp is None and scan_key == products["template_key"]:  # the template itself is this pose
            keys[i] = ctx.key("register", [products["template_key"]], scan_key, "identity")
            results[i] = {"V": products["template"].V.copy(),
                          "meta": {"seconds": 0.0, "hausdorff": 0.0, "chamfer": 0.0, "landmark_residual": None,
                                   "energies": [], "iterations": 0}}
            continue
        if src is not None:  # carried from pose src
            lm_key = ["carry", keys[src], [int(v) for v in _carried_vertices(products)]]
        else:
            lm_key = inputs.digests[str(pose.landmarks)] if pose.landmarks is not None else None
        key = ctx.key("register", [products["template_key"]], scan_key, lm_key, init.name,
                      [options[s] for s in init.sections])
        keys[i] = key
        hit = ctx.cache.load("register", key)
        if hit is None:
            all_cached = False
            runner = runner or init.load()
            with ctx.bars(f"register {pose.name} ({i + 1}/{n})") as cb:
                t0 = time.perf_counter()
                carried = None
                if src is not None:
                    from .carry import carry_landmarks

                    previous = products["template"].with_vertices(results[src]["V"])
                    lp, carried = carry_landmarks(previous, scan, _carried_vertices(products),
                                                  inputs.options.get("register"))
                mesh, res = runner(products["template"], scan, lp, options, cb)
                sec = time.perf_counter() - t0
            meta = {"seconds": sec, "hausdorff": res.hausdorff, "chamfer": res.chamfer,
                    "landmark_residual": res.landmark_residual, "energies": res.energies or [],
                    "iterations": res.iterations, "fit": res.fit, "guard": res.guard,
                    "init_choice": res.solver.get("auto")}
            if carried is not None:
                meta["carried"] = {**carried.to_dict(), "from": proj.poses[src].name,
                                   "describe": carried.describe()}
            arrays = {"V": mesh.V} if res.face_distance is None else {"V": mesh.V, "face_distance": res.face_distance}
            hit = ctx.cache.save("register", key, arrays, meta)
        c = hit["meta"].get("carried")
        if c is not None and c.get("unreliable"):
            ctx.warnings.append(f"pose '{pose.name}': landmarks carried from pose '{c['from']}' look unreliable "
                                f"({c['describe']}); check them (estopmotion pick) or give this pose a landmark file")
        results[i] = hit
        t_total += float(hit["meta"]["seconds"])
    ctx.timings["register"] = t_total
    ctx.cached["register"] = all_cached
    return {"registered": results, "register_keys": keys}
