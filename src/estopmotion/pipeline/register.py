"""Stage ``register``: the template onto every key pose through the project's init (:mod:`estopmotion.inits`).

Key per pose: the (cleaned) template's and scan's keys, the landmark file's SHA-256, the
init's name and the options of the sections it uses.  :func:`register_pose` is one pose
(what a batch task of :mod:`.batch` runs); :func:`run` is every pose in turn.

With ``[register] landmarks = "carry"`` a pose without a landmark file gets pairs carried from
its neighbour's registration (:mod:`.carry`; forward from the labelled pose, then backward):
its key holds the neighbour's key instead of a file digest, and a pose whose carried pairs
look unreliable is named in the run's warnings (report.html).  Such a pose depends on its
neighbour, so a batch registers it in the character's finishing task (:func:`needs_neighbour`).
"""
from __future__ import annotations

import time

from ..inits import get_init
from ..landmarks import LandmarkPairs
from ..mesh import Mesh
from .stage import RunContext

#: landmark vertices carried when no pose has a landmark file (only the template is labelled)
CARRY_VERTICES = 15


def _carry(proj) -> bool:
    return getattr(proj, "register_landmarks", "given") == "carry"


def needs_neighbour(proj, i: int, lp: LandmarkPairs | None, scan_key: str, template_key: str) -> bool:
    """Pose ``i`` is carried from a neighbour (no landmark file, not the template, carry mode)."""
    return _carry(proj) and lp is None and scan_key != template_key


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


def _carried_vertices(pairs, template: Mesh):
    for lp in pairs:
        if lp is not None:
            return lp.source_vertex
    from ..landmarks import farthest_point_sample

    return farthest_point_sample(template.V, CARRY_VERTICES)


def register_pose(ctx: RunContext, i: int, template: Mesh, template_key: str, scan: Mesh, scan_key: str,
                  lp: LandmarkPairs | None, *, carry_from: tuple[str, Mesh, object] | None = None
                  ) -> tuple[dict, str, bool]:
    """Pose ``i`` registered (or read from the cache): ``(entry with V and meta, its key, reused)``.

    ``carry_from``: ``(neighbour's key, neighbour's registered mesh, carried template vertices)``
    when the pose's pairs are carried from a neighbour (no landmark file).
    """
    inputs, proj = ctx.inputs, ctx.inputs.project
    pose = proj.poses[i]
    if lp is None and scan_key == template_key:  # the template itself is this pose
        key = ctx.key("register", [template_key], scan_key, "identity")
        return ({"V": template.V.copy(), "meta": {"seconds": 0.0, "hausdorff": 0.0, "chamfer": 0.0,
                                                   "landmark_residual": None, "energies": [], "iterations": 0}},
                key, True)
    init = get_init(proj.register_init, str(proj.path))
    options = {sec: inputs.options.get(sec) for sec in init.sections}
    if pose.scan_parts is not None and options.get("parts") is not None:  # this pose's scan parts (init parts)
        import dataclasses

        options["parts"] = dataclasses.replace(options["parts"], scan_parts=str(pose.scan_parts),
                                               digest=options["parts"].digest + ":" + inputs.digests[str(pose.scan_parts)])
    if carry_from is not None:
        lm_key = ["carry", carry_from[0], [int(v) for v in carry_from[2]]]
    else:
        lm_key = inputs.digests[str(pose.landmarks)] if pose.landmarks is not None else None
    key = ctx.key("register", [template_key], scan_key, lm_key, init.name, [options[s] for s in init.sections])
    hit = ctx.cache.load("register", key)
    if hit is not None:
        return hit, key, True
    runner = init.load()
    with ctx.bars(f"register {pose.name} ({i + 1}/{len(proj.poses)})") as cb:
        t0 = time.perf_counter()
        carried = None
        if carry_from is not None:
            from .carry import carry_landmarks

            lp, carried = carry_landmarks(carry_from[1], scan, carry_from[2], inputs.options.get("register"))
        mesh, res = runner(template, scan, lp, options, cb)
        sec = time.perf_counter() - t0
    meta = {"seconds": sec, "hausdorff": res.hausdorff, "chamfer": res.chamfer,
            "landmark_residual": res.landmark_residual, "energies": res.energies or [],
            "iterations": res.iterations, "fit": res.fit, "guard": res.guard,
            "init_choice": res.solver.get("auto")}
    if carried is not None:
        meta["carried"] = {**carried.to_dict(), "describe": carried.describe()}
    arrays = {"V": mesh.V} if res.face_distance is None else {"V": mesh.V, "face_distance": res.face_distance}
    return ctx.cache.save("register", key, arrays, meta), key, False


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``registered`` (per pose: ``V`` and ``meta``) and ``register_keys``."""
    proj = ctx.inputs.project
    template, template_key = products["template"], products["template_key"]
    n = len(proj.poses)
    results, keys, t_total, all_cached = [None] * n, [None] * n, 0.0, True
    carried_vertices = _carried_vertices(products["pairs"], template) if _carry(proj) else None
    for i, src in _order(products, _carry(proj)):
        scan, lp, scan_key = products["scans"][i], products["pairs"][i], products["scan_keys"][i]
        carry_from = None
        if src is not None:
            carry_from = (keys[src], template.with_vertices(results[src]["V"]), carried_vertices)
        hit, key, reused = register_pose(ctx, i, template, template_key, scan, scan_key, lp, carry_from=carry_from)
        c = hit["meta"].get("carried")
        if c is not None and c.get("unreliable"):
            ctx.warnings.append(f"pose '{proj.poses[i].name}': landmarks carried from pose '{proj.poses[src].name}' "
                                f"look unreliable ({c['describe']}); check them (estopmotion pick) or give this pose "
                                "a landmark file")
        results[i], keys[i] = hit, key
        all_cached = all_cached and reused
        t_total += float(hit["meta"]["seconds"])
    ctx.timings["register"] = t_total
    ctx.cached["register"] = all_cached
    return {"registered": results, "register_keys": keys}
