"""E-StopMotion: scanned plasticine key poses in, one-connectivity animation out.

Stages (see docs/architecture.md): mesh I/O and validation -> cleanup -> registration
(NRICP) -> optional virtual-clay deformation -> interpolation (ARAP) -> export.
"""
__version__ = "0.1.0"

from .errors import EStopMotionError, LandmarkError, MeshError, OptionError, ProjectError  # noqa: F401

# Imported on first use (PEP 562): `import estopmotion.cli` must not pay for numpy and SciPy
# before a command needs them (`estopmotion --version` 0.17 s -> 0.06 s; docs/benchmarks.md, "Start-up").
_LAZY = {"Mesh": ".mesh", "load_mesh": ".io", "save_mesh": ".io"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'estopmotion' has no attribute {name!r}")
