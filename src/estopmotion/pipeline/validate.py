"""``prepare``: read and check every input of a project before any work is done or any file written."""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

from ..errors import OptionError, ProjectError
from ..inits import get_init
from ..landmarks import LandmarkPairs, check_fit, load_landmarks
from ..io import load_mesh
from ..mesh import Mesh
from ..validate import require
from ..project import Project, load_project, stage_options
from .cache import file_digest


@dataclass(frozen=True)
class Inputs:
    """Everything a run needs, read and validated (nothing written yet)."""

    project: Project
    template: Mesh
    scans: tuple[Mesh, ...]
    pairs: tuple[LandmarkPairs | None, ...]
    options: dict  # section -> options object (or None when that stage is not installed)
    digests: dict  # file path -> sha256 of its bytes


def prepare(project: Project | str | Path) -> Inputs:
    """Read and check every input of a project before any work is done.

    Raises :class:`ProjectError`, :class:`MeshError` or :class:`LandmarkError` naming the file
    and the problem: unreadable/empty/NaN meshes, a template that is not a closed 2-manifold
    (unless it will be cleaned), landmark indices out of range or landmarks for another
    scan (:func:`estopmotion.landmarks.check_fit`), a registration init that is not
    installed, invalid stage options.  Writes nothing.
    """
    if not isinstance(project, Project):
        project = load_project(project)
    options = stage_options(project)
    init = get_init(project.register_init, str(project.path))
    template = load_mesh(project.template)
    if not (project.clean is not None and project.clean_template):
        require(template, manifold=True)
    scans, pairs = [], []
    for pose in project.poses:
        scan = load_mesh(pose.scan)
        scans.append(scan)
        if pose.landmarks is None:
            if init.needs_landmarks:
                raise ProjectError(
                    f"pose '{pose.name}' has no landmarks: add landmarks = \"template_to_{pose.scan.stem}.landmarks.json\" "
                    "(at least 3 template -> scan pairs; see docs/tutorial.md)", str(project.path))
            pairs.append(None)
            continue
        lp = load_landmarks(pose.landmarks, template.n_vertices, scan.V)
        check_fit(lp, template, scan, pose.landmarks)
        pairs.append(lp)
    if not init.available():
        raise ProjectError(f"[register] init = \"{init.name}\" needs {init.runner.split(':')[0]}, which is not "
                           "installed (or does not import)", str(project.path))
    if project.clean is not None and importlib.util.find_spec("estopmotion.cleanup") is None:
        raise ProjectError("[clean] needs estopmotion.cleanup, which is not installed", str(project.path))
    digests = {str(f): file_digest(f) for f in project.input_files()}
    mat = template.material
    if mat is not None and mat.texture is not None and Path(mat.texture).exists():
        digests[str(mat.texture)] = file_digest(Path(mat.texture))
    return Inputs(project, template, tuple(scans), tuple(pairs), options, digests)


def check_out_dir(out_dir: str | Path) -> None:
    """Refuse an output path that is a file (checked before any work)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError("output path exists and is not a directory", str(out_dir))
