"""What a batch worker imports before its first task (``--workers N``: the forkserver's preload).

A LocalCluster's workers are forked from one server process that has imported these once
(:func:`estopmotion.pipeline.batch.dask_client`), instead of each worker importing them
again on its first task: with 2 workers on 2 cores that second import of the registration
and export stack cost about 2 s of CPU per batch (measured: docs/benchmarks.md, "Batch").
Every import is optional: what is not installed is simply not preloaded.
"""
from __future__ import annotations

import importlib
import time

MODULES = (
    "estopmotion.pipeline.batch", "estopmotion.pipeline.clean", "estopmotion.pipeline.register",
    "estopmotion.pipeline.interpolate", "estopmotion.pipeline.export", "estopmotion.metrics",
    "estopmotion.register", "estopmotion.deform", "estopmotion.interpolate", "estopmotion.inits",
    "estopmotion.export.gltf", "estopmotion.export.obj", "estopmotion.export.usd", "estopmotion.export.preview",
    "estopmotion.export.report",
    "scipy.sparse.linalg", "scipy.spatial", "sksparse.cholmod", "cholespy", "igl", "trimesh", "threadpoolctl",
    "pygltflib", "PIL.Image", "PIL.ImageDraw", "PIL.ImageFont", "imageio.v2", "imageio_ffmpeg",
    "matplotlib.figure", "matplotlib.backends.backend_agg", "pxr.Usd", "pxr.UsdGeom", "pxr.UsdShade",
)


def preload() -> list[str]:
    """Import :data:`MODULES`; returns the ones that imported."""
    done = []
    for name in MODULES:
        try:
            importlib.import_module(name)
        except Exception:  # noqa: BLE001 - an optional library missing or broken: the task will say so
            continue
        done.append(name)
    return done


_t0 = time.perf_counter()
preload()
#: Wall seconds the preload took (in the forkserver; a forked worker inherits the value), and when it ended.
SECONDS = time.perf_counter() - _t0
DONE = time.time()
