"""Stage ``align``: every registered pose in the FIRST pose's frame.

Scans of a turntable are rigidly offset from each other, so played one after another the
character would jump.  Every registered pose is moved by the similarity (or rigid) fit
(:func:`estopmotion.transforms.similarity_fit`) of all its vertices onto the first registered
pose (same connectivity: every vertex is a correspondence).  Outputs are in the first scan's
coordinates and units.  Not cached (milliseconds).
"""
from __future__ import annotations

import time

import numpy as np

from ..transforms import similarity_fit
from .stage import RunContext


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


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``aligned`` (per pose (n, 3)) and ``fits`` (scale, R, t, rms per pose)."""
    mode = ctx.inputs.project.interpolate.align
    t0 = time.perf_counter()
    aligned, fits = align_poses([r["V"] for r in products["registered"]], mode)
    ctx.timings["align"] = time.perf_counter() - t0
    ctx.cached["align"] = False
    if mode != "none":
        worst = max(fits, key=lambda f: f["rms"])
        if abs(worst["scale"] - 1.0) > 0.05:
            ctx.warnings.append(f"a pose was rescaled by {worst['scale']:.3f} to match the first pose's size")
    return {"aligned": aligned, "fits": fits}
