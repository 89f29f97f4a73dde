"""Stage ``interpolate``: in-betweens between consecutive key poses (:func:`estopmotion.interpolate.interpolate_sequence`).

ARAP by default (thesis 3.2.7).  Key: the register keys, ``[interpolate]`` and the faces.
"""
from __future__ import annotations

import time

import numpy as np

from .cache import sha256_bytes
from .stage import RunContext


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``interpolation`` (``frames``, ``times``, ``key_index`` and ``meta``: seconds, stats, method)."""
    st = ctx.inputs.project.interpolate
    keys_V = list(products["aligned"])
    F = products["template"].F
    key = ctx.key("interpolate", products["register_keys"], st, sha256_bytes(F.tobytes()))
    hit = ctx.cache.load("interpolate", key)
    ctx.cached["interpolate"] = hit is not None
    if hit is None:
        with ctx.bars("interpolate") as cb:
            t0 = time.perf_counter()
            if len(keys_V) == 1 or st.frames == 0:
                frames = np.stack(keys_V)
                times = np.arange(len(keys_V), dtype=float)
                key_index = np.arange(len(keys_V))
                stats, method = [{} for _ in keys_V], st.method
            else:
                from ..interpolate import interpolate_sequence

                res = interpolate_sequence(keys_V, F, st.frames, method=st.method, easing=st.easing, progress=cb,
                                           keep_volume=st.keep_volume)
                frames, times, key_index = res.frames, np.asarray(res.times), np.asarray(res.key_index)
                stats, method = list(res.stats), res.method
            sec = time.perf_counter() - t0
        hit = ctx.cache.save("interpolate", key, {"frames": frames, "times": times, "key_index": key_index},
                             {"seconds": sec, "stats": stats, "method": method})
    ctx.timings["interpolate"] = float(hit["meta"]["seconds"])
    return {"interpolation": hit, "interpolate_key": key}
