"""OBJ sequence: one file per frame sharing one MTL file and one texture.

Every frame keeps the template's vertex order, UVs (``vt``) and faces, so tools that load
numbered OBJ files (Blender's "Stop-motion OBJ" add-on, Houdini's File SOP with ``$F``,
Maya's import of sequences) see one connectivity.  Each frame carries its own vertex normals
(``vn``, ``s 1``), so it imports smooth-shaded.  Written through
:func:`estopmotion.io.save_mesh` (atomic per file); the sequence directory as a whole is
assembled in a temporary directory and moved into place when complete, so an interrupted
export leaves either the previous sequence or none.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings
from ..errors import OptionError
from ..fileio import atomic_dir
from ..io import save_mesh, texture_file_name, write_material
from ..mesh import Mesh


@dataclass(frozen=True)
class ObjSequence:
    directory: Path
    files: tuple[Path, ...]
    mtl: Path | None
    textured: bool


def frame_file_name(stem: str, i: int, digits: int = 4) -> str:
    return f"{stem}_{i:0{digits}d}.obj"


def _check_frames(template: Mesh, frames) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[1:] != template.V.shape:
        raise OptionError(f"frames have shape {frames.shape}, expected (k, {template.n_vertices}, 3)", template.path)
    if not np.isfinite(frames).all():
        raise OptionError("frames contain NaN or infinite coordinates", template.path)
    return frames


def write_obj_frames(
    template: Mesh,
    frames,
    directory: str | Path,
    *,
    stem: str = "frame",
    mtl_name: str | None = None,
    normals: bool = True,
) -> ObjSequence:
    """Write ``{stem}_0000.obj`` ... and the shared MTL/texture into an existing ``directory``.

    ``normals`` (default) writes each frame's own vertex normals (``vn``) and ``s 1``, so
    every frame imports smooth-shaded.

    The files of :func:`write_obj_sequence` without its whole-directory replacement: for a
    caller that assembles a directory of its own (``estopmotion interpolate`` adds
    ``frames.npy`` and ``metrics.json`` inside one atomic directory).
    """
    frames = _check_frames(template, frames)
    directory = Path(directory)
    has_mat = template.material is not None or template.has_uv
    mtl = mtl_name or f"{stem}.mtl"
    digits = max(4, len(str(len(frames) - 1)))
    names = [frame_file_name(stem, i, digits) for i in range(len(frames))]
    if has_mat:
        write_material(template, directory, mtl)
    for name, Vi in zip(names, frames):
        save_mesh(template.with_vertices(Vi), directory / name, mtl_name=mtl if has_mat else None,
                  write_material=False, normals=normals)
    return ObjSequence(
        directory=directory,
        files=tuple(directory / n for n in names),
        mtl=directory / mtl if has_mat else None,
        textured=template.has_uv,
    )


def write_obj_sequence(
    template: Mesh,
    frames,
    directory: str | Path,
    *,
    stem: str = "frame",
    mtl_name: str | None = None,
    normals: bool = True,
) -> ObjSequence:
    """Write ``directory/{stem}_0000.obj`` ... one per frame, plus one shared MTL/texture.

    Args:
        template: connectivity, UVs and material shared by all frames.
        frames: ``(k, n, 3)`` positions per frame in the template's vertex order.
        directory: created (or replaced as a whole once the new sequence is complete).
        mtl_name: shared material file name (default ``{stem}.mtl``); only written when the
            template has a material or UVs.
        normals: write per-frame vertex normals and ``s 1`` (smooth shading on import).
    """
    frames = _check_frames(template, frames)  # before anything is created
    directory = Path(directory)
    with atomic_dir(directory, patterns=sequence_files(template, stem, mtl_name)) as tmp:
        seq = write_obj_frames(template, frames, tmp, stem=stem, mtl_name=mtl_name, normals=normals)
    return ObjSequence(directory=directory, files=tuple(directory / f.name for f in seq.files),
                       mtl=directory / seq.mtl.name if seq.mtl else None, textured=seq.textured)


def sequence_files(template: Mesh, stem: str, mtl_name: str | None = None) -> list[str]:
    """The file names (fnmatch patterns) a sequence of ``stem`` puts in its folder: frames, MTL, texture."""
    mtl = mtl_name or f"{stem}.mtl"
    tex = texture_file_name(template, Path(mtl).stem)
    return [f"{stem}_*.obj", mtl] + ([tex] if tex else [])


def planned(name: str, template: Mesh, settings: ExportSettings) -> list[str]:
    """What :func:`write` writes: the folder ``obj/`` (replaced as a whole) and the names in it."""
    return ["obj/"] + [f"obj/{f}" for f in sequence_files(template, name)]


def write(animation: Animation, out_dir: str | Path, settings: ExportSettings) -> list[Path]:
    """Export step ``obj``: ``OUT/obj/<name>_0000.obj`` ..., the MTL and the texture."""
    out = Path(out_dir) / "obj"
    seq = write_obj_sequence(animation.template, animation.frames, out, stem=animation.safe_name)
    files = list(seq.files) + ([seq.mtl] if seq.mtl else [])
    return files + sorted(p for p in out.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
