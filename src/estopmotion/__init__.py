"""E-StopMotion: scanned plasticine key poses in, one-connectivity animation out.

Stages (see docs/architecture.md): mesh I/O and validation -> cleanup -> registration
(NRICP) -> optional virtual-clay deformation -> interpolation (ARAP) -> export.

The Python API (docs/api.md): :func:`register`, :func:`deform`, :func:`interpolate`,
:func:`clean`, :func:`reconstruct` and :func:`load_mesh` take meshes (Mesh, trimesh.Trimesh,
``(V, F)`` arrays or paths) and landmark pairs, and return results with numpy arrays.  They
live in :mod:`estopmotion.api`, imported on first use (``import estopmotion`` stays fast).
"""
import importlib
import sys
import types

__version__ = "0.1.0"

from .errors import EStopMotionError, LandmarkError, MeshError, OptionError, OutputError, ProjectError  # noqa: F401

#: Names resolved on first use (PEP 562), as "module" strings like the package's other tables:
#: `import estopmotion.cli` must not pay for numpy and SciPy before a command needs them
#: (`estopmotion --version` 0.17 s -> 0.06 s; docs/benchmarks.md, "Start-up").
_LAZY = {**dict.fromkeys(("register", "deform", "interpolate", "clean", "reconstruct", "Result", "as_mesh",
                          "as_landmarks"), "estopmotion.api"),
         "Mesh": "estopmotion.mesh", "load_mesh": "estopmotion.io", "save_mesh": "estopmotion.io"}

__all__ = ["register", "deform", "interpolate", "clean", "reconstruct", "load_mesh", "save_mesh", "Mesh", "Result",
           "as_mesh", "as_landmarks", "EStopMotionError", "MeshError", "LandmarkError", "OptionError",
           "ProjectError", "OutputError", "__version__"]


def __getattr__(name: str):
    target = _LAZY.get(name)
    if target is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(target), name)
    globals()[name] = value
    return value


class _Package(types.ModuleType):
    """``estopmotion.register`` / ``.deform`` / ``.interpolate`` are the API functions, although
    subpackages of those names exist: importing a submodule normally sets the package attribute
    of its name to the module; here that one assignment is skipped (the module stays reachable
    as ``sys.modules["estopmotion.register"]``, which every ``from .register import X`` uses)."""

    def __setattr__(self, name, value):
        if name in _LAZY and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
