"""``prepare``: read and check every input of a project before any work is done or any file written."""
from __future__ import annotations

import importlib.util
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..animation import MAX_STEM_BYTES, file_stem
from ..errors import OptionError, OutputError, ProjectError
from ..export import WRITERS, export_steps
from ..fileio import check_not_inputs, check_replaceable_dir, check_writable
from ..inits import get_init
from ..landmarks import LandmarkPairs, check_fit, load_landmarks
from ..limits import check_frames, check_registration_size
from ..io import load_mesh
from ..mesh import Mesh
from ..validate import require
from ..project import Project, load_project, stage_options
from ..transforms import decompose_similarity, similarity_transform
from .cache import CACHE_DIR, file_digest

MANIFEST = "manifest.json"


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
        # every stage after registration needs a closed 2-manifold (volumes, ARAP's tetrahedra)
        _require_closed_template(template, project)
    t_digest = file_digest(project.template)
    scans, pairs = [], []
    for pose in project.poses:
        scan = load_mesh(pose.scan)
        scans.append(scan)
        check_registration_size(template.n_faces, scan.n_faces, template=str(project.template), scan=str(pose.scan))
        if pose.landmarks is None and _is_template(pose.scan, t_digest, project):
            pairs.append(None)  # the template itself: registered exactly as it is, no landmarks needed
            continue
        if pose.landmarks is None:
            if project.register_landmarks == "carry":
                pairs.append(None)  # carried from a neighbouring pose (estopmotion.pipeline.carry)
                continue
            if init.needs_landmarks:
                raise ProjectError(
                    f"pose '{pose.name}' has no landmarks: add landmarks = \"template_to_{pose.scan.stem}.landmarks.json\" "
                    "(at least 3 template -> scan pairs; see docs/tutorial.md)", str(project.path))
            pairs.append(None)
            continue
        lp = load_landmarks(pose.landmarks, template.n_vertices, scan.V)
        check_fit(lp, template, scan, pose.landmarks)
        pairs.append(lp)
    if project.register_landmarks == "carry":
        _check_carry_anchor(project, pairs, t_digest)
    _check_scales(project, template, pairs)
    _check_parts(project, template, pairs, options.get("parts"), scans)
    if project.analyse.enabled is not False:  # the parts file fits the template (checked now, not after registration)
        from .analyse import check_parts

        check_parts(project, template)
    n_frames = (len(project.poses) - 1) * (project.interpolate.frames + 1) + 1
    check_frames(n_frames, template.n_vertices, str(project.path))  # [interpolate] frames = 100000 ran on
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


#: Largest ratio between two poses' landmark similarity scales before the scans count as being in
#: different units (a pose scanned in centimetres is 100x; clay squashed to 0.85 of its height
#: keeps its volume and scales by ~1.0): issue 17 asked for "more than ~20 %".
MAX_SCALE_RATIO = 1.2


def _check_parts(project: Project, template: Mesh, pairs, popt, scans) -> None:
    """Init ``parts`` with a parts file: the file fits the template, every part has a landmark in every pose,
    and every pose's ``scan_parts`` file fits its scan and names only the template's parts."""
    if popt is None or popt.parts == "auto":
        return
    from ..inits.parts import check_part_landmarks
    from ..segment import load_parts

    if project.clean is not None and project.clean_template:
        raise ProjectError("[register] parts labels the template's vertices as written, and [clean] would change "
                           "them: set [clean] template = false, or parts = \"auto\"", str(project.path))
    parts = load_parts(popt.parts, template.n_vertices, template.F)
    for pose, lp, scan in zip(project.poses, pairs, scans):
        if lp is not None:
            check_part_landmarks(parts, lp, str(pose.landmarks))
        if pose.scan_parts is not None:  # the scan's parts file fits its scan and names the template's parts
            from ..inits.parts import scan_face_parts

            scan_face_parts(parts, load_parts(pose.scan_parts, scan.n_vertices, scan.F), scan.F, str(pose.scan_parts))


def _require_closed_template(template: Mesh, project: Project) -> None:
    from ..errors import MeshError

    try:
        require(template, closed=True)
    except MeshError as exc:
        if _open_only_at_seams(template):
            raise MeshError("is open only where its vertices are split at UV seams (glTF/GLB keeps one vertex per "
                            "UV, so the surface would tear there when it deforms): export the template as OBJ, "
                            "which keeps one vertex per position, or add a [clean] section", exc.path) from None
        raise MeshError(f"{exc.problem}; the template must be a closed 2-manifold: run 'estopmotion clean' on it, or "
                        "add a [clean] section to the project", exc.path) from None


def _open_only_at_seams(mesh: Mesh) -> bool:
    """True when welding vertices at identical positions closes every boundary edge (a UV-seam split)."""
    from ..geometry import edge_topology

    _, first, inverse = np.unique(mesh.V, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(mesh.V):
        return False
    welded = inverse.ravel()[mesh.F]
    ok = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) & (welded[:, 0] != welded[:, 2])
    return bool(ok.all() and (edge_topology(welded).edge_face_count == 2).all())


def _check_carry_anchor(project: Project, pairs: list, template_digest: str) -> None:
    """``[register] landmarks = "carry"`` needs one pose with landmarks (or the template itself as a pose)."""
    if any(lp is not None for lp in pairs) or any(_is_template(p.scan, template_digest, project) for p in project.poses):
        return
    raise ProjectError('[register] landmarks = "carry" needs landmarks for at least one pose (the others are carried '
                       'from it): add landmarks = "..." to one [[poses]] (estopmotion landmarks suggest or pick)',
                       str(project.path))


def _is_template(scan: Path, template_digest: str, project: Project) -> bool:
    """A pose whose scan is the template file itself (or the same bytes), cleaned the same way."""
    same_cleaning = project.clean is None or project.clean_template == project.clean_scans
    return same_cleaning and (Path(scan) == Path(project.template) or file_digest(scan) == template_digest)


def _check_scales(project: Project, template: Mesh, pairs: list) -> None:
    """Refuse poses whose scale differs by more than :data:`MAX_SCALE_RATIO` unless ``align = "similarity"``.

    Each pose's scale is the uniform scale of the landmark similarity template -> scan
    (:func:`estopmotion.transforms.similarity_transform`); a pose without landmarks (the
    template itself) has scale 1.
    """
    if project.interpolate.align == "similarity":
        return  # every pose is rescaled onto the first; the report warns about the factor
    scales = []
    for pose, lp in zip(project.poses, pairs):
        if lp is None:
            scales.append((1.0, pose))
            continue
        s, _, _ = decompose_similarity(similarity_transform(template.V[lp.source_vertex], lp.target_point))
        scales.append((s, pose))
    lo, hi = min(scales, key=lambda t: t[0]), max(scales, key=lambda t: t[0])
    ratio = hi[0] / lo[0]
    if ratio > MAX_SCALE_RATIO:
        raise ProjectError(
            f"pose '{hi[1].name}' is {ratio:.3g}x the size of pose '{lo[1].name}' (landmark similarity scales "
            f"{hi[0]:.4g} and {lo[0]:.4g}): were they scanned in different units?  Rescale the scans to one unit, or "
            'set [interpolate] align = "similarity" to scale every pose onto the first', str(hi[1].scan))


def check_out_dir(out_dir: str | Path) -> None:
    """Refuse an output path that is a file (checked before any work)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError("output path exists and is not a directory", str(out_dir))


def _manifest_files(out: Path) -> set[str] | None:
    """Files ``OUT/manifest.json`` lists (what an earlier run wrote); None when there is no manifest."""
    p = out / MANIFEST
    if not p.exists():
        return None
    try:
        man = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise OutputError("is damaged (not readable JSON), so which files in this folder E-StopMotion wrote is "
                          "unknown: remove it and the outputs it listed, or choose another --out folder", str(p)) from None
    if not (isinstance(man, dict) and str(man.get("format", "")).startswith("estopmotion.manifest/")):
        raise OutputError("exists and is not an E-StopMotion manifest; choose another --out folder", str(p))
    return set(man.get("files") or {})


def planned_outputs(inputs: Inputs) -> list[str]:
    """Paths relative to OUT that the export will write (folders replaced whole end with ``/``)."""
    proj, ex = inputs.project, inputs.project.export
    name = file_stem(proj.name)
    planned = []
    for step in export_steps(ex.formats, ex.preview):
        planned += WRITERS[step].outputs(name, inputs.template, ex)
    return planned + [MANIFEST]


def check_outputs(inputs: Inputs, out_dir: str | Path) -> None:
    """Before any work: nothing the run writes may be an input, a user's file, or behind a link.

    Checks (issue 17; docs/guarantees.md): OUT is a folder (or missing) on a writable file
    system with free space; the character name makes file names that fit; ``OUT/.cache`` is
    not a link; every planned file is not an input (symlinks and hard links resolved), not a
    folder, not a link, and, when it exists, was written by an earlier run (listed in
    ``OUT/manifest.json``); every folder replaced as a whole (``obj/``) is ours or empty
    (:func:`~estopmotion.fileio.check_replaceable_dir`) and holds no input.  Raises
    :class:`OutputError` / :class:`ProjectError` naming the path and what to do.
    """
    out = Path(out_dir)
    check_out_dir(out)
    proj = inputs.project
    stem = file_stem(proj.name)
    if len(stem.encode("utf-8")) > MAX_STEM_BYTES:
        raise ProjectError(f"[character] name is {len(stem.encode('utf-8'))} bytes long; output file names are made "
                           f"from it and must stay under {MAX_STEM_BYTES}: give a shorter name", str(proj.path))
    check_writable(out)
    cache = out / CACHE_DIR
    if cache.is_symlink() or (cache.exists() and not cache.is_dir()):
        raise OutputError("is a symbolic link or a file; E-StopMotion keeps its cache only in a real folder inside "
                          "--out (remove it)", str(cache))
    planned = planned_outputs(inputs)
    folders = [p for p in planned if p.endswith("/")]
    files = [p for p in planned if not p.endswith("/") and not any(p.startswith(f) for f in folders)]
    input_files = list(inputs.digests)
    # the template's texture where an export would put its copy is used in place (never rewritten)
    tex = inputs.template.material.texture if inputs.template.material is not None else None
    in_place = {f for f in files if tex is not None and (out / f).exists() and (out / f).samefile(tex)}
    files = [f for f in files if f not in in_place]
    check_not_inputs([out / f for f in files], input_files)
    ours = _manifest_files(out)
    for f in files:
        p = out / f
        if p.is_symlink():
            raise OutputError("is a symbolic link; E-StopMotion never writes through links (remove it)", str(p))
        if p.is_dir():
            raise OutputError(f"is a folder where the export writes the file {f}; move it away", str(p))
        if p.exists() and f != MANIFEST and (ours is None or f not in ours):
            raise OutputError("exists and was not written by E-StopMotion (it is not in manifest.json); "
                              "move it away or choose another --out folder", str(p))
    for d in folders:
        folder = out / d.rstrip("/")
        check_replaceable_dir(folder, [p[len(d):] for p in planned if p.startswith(d) and p != d])
        root = os.path.realpath(folder) + os.sep
        inside = [i for i in input_files if os.path.realpath(i).startswith(root)]
        if inside:
            raise OutputError(f"would be replaced as a whole but holds the input {inside[0]!r}; choose another "
                              "--out folder", str(folder))
