"""E-StopMotion: scanned plasticine key poses in, one-connectivity animation out.

Stages (see docs/architecture.md): mesh I/O and validation -> cleanup -> registration
(NRICP) -> optional virtual-clay deformation -> interpolation (ARAP) -> export.
"""
__version__ = "0.1.0"

from .errors import EStopMotionError, LandmarkError, MeshError, OptionError, ProjectError  # noqa: F401
from .mesh import Mesh  # noqa: F401
from .io import load_mesh, save_mesh  # noqa: F401
