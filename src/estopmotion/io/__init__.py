"""Mesh files: one table of formats, and ``load_mesh`` / ``save_mesh`` that dispatch on it.

Read: OBJ (own parser, :mod:`.obj`), PLY, STL, OFF, GLB/glTF (through trimesh,
:mod:`.trimesh_formats`).  Write: OBJ (+ MTL and texture, :mod:`.obj`), PLY (:mod:`.ply`),
GLB (:mod:`.glb`).  Every write is atomic (see :mod:`estopmotion.fileio`).  ``FORMATS`` is
the only list of formats: the CLI's choices (``WRITE_FORMATS``) are read from it.

Every problem with an input is a :class:`~estopmotion.errors.MeshError` naming the file:
missing, a directory, unreadable (permissions, a symbolic-link loop), empty, binary data in
a text format, or whatever the parser or :func:`~estopmotion.validate.check_basic` rejects.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import MeshError
from ..fileio import check_input_path, read_input_bytes
from ..mesh import Mesh
from ..validate import FileFaces, check_basic, register_locator
from . import glb, obj, ply, trimesh_formats
from .glb import split_at_seams  # noqa: F401  (re-exported: part of the I/O API)
from .obj import texture_file_name, texture_image, write_material  # noqa: F401


@dataclass(frozen=True)
class Format:
    """One mesh file format: its suffix, its name in messages, its reader and writer.

    ``read(path) -> Mesh`` and ``write(mesh, path, **options)`` (None where unsupported);
    ``material`` is True when the writer also writes a material file and texture beside the
    mesh (and so takes ``mtl_name`` and ``with_material``).  ``locate(mesh)`` gives the
    file's own face/line/vertex numbering for error messages (see
    :func:`estopmotion.validate.register_locator`), where the format has one users see.
    """

    suffix: str
    name: str
    read: Callable[[Path], Mesh] | None = None
    write: Callable[..., None] | None = None
    material: bool = False
    locate: Callable[[Mesh], FileFaces | None] | None = None


FORMATS: dict[str, Format] = {f.suffix: f for f in (
    Format(".obj", "OBJ", obj.read_obj, obj.write_obj, material=True, locate=obj.locate_faces),
    Format(".ply", "PLY", trimesh_formats.read_ply, ply.write_ply),
    Format(".stl", "STL", trimesh_formats.read_stl),
    Format(".off", "OFF", trimesh_formats.read_text_header_format),
    Format(".glb", "GLB", trimesh_formats.read_glb, glb.write_glb),
    Format(".gltf", "glTF", trimesh_formats.read_text_header_format),
)}
READ_FORMATS = tuple(s for s, f in FORMATS.items() if f.read is not None)
WRITE_FORMATS = tuple(s for s, f in FORMATS.items() if f.write is not None)
for _f in FORMATS.values():
    if _f.locate is not None:
        register_locator(_f.suffix, _f.locate)


def load_mesh(path: str | Path, *, validate: bool = True) -> Mesh:
    """Read a mesh file; raise :class:`MeshError` naming the file and the problem.

    With ``validate`` (the default) the basic invariants are enforced: at least one face,
    finite coordinates and face indices in range (see :func:`~estopmotion.validate.check_basic`).
    Stage-specific requirements (closed, manifold, non-degenerate) are checked by
    :func:`~estopmotion.validate.require`.
    """
    path = Path(path)
    check_input_path(path, MeshError, "mesh file")
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None or fmt.read is None:
        raise MeshError(
            f"unknown mesh format '{path.suffix or '(no suffix)'}' (readable: {', '.join(READ_FORMATS)})", path
        )
    if not read_input_bytes(path, MeshError, limit=1):
        raise MeshError("file is empty", path)
    try:
        mesh = fmt.read(path)
    except MeshError:
        raise
    except Exception as exc:  # any parser failure becomes one clear line
        raise MeshError(f"cannot parse {fmt.suffix[1:].upper()} file: {_reason(exc)}",
                        path) from None
    if validate:
        check_basic(mesh)
    return mesh


def _reason(exc: Exception) -> str:
    """A parser exception as one line a user can read."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if isinstance(exc, ModuleNotFoundError):  # trimesh guessing a text encoding
        return "not a valid file of this format (unreadable text)"
    if isinstance(exc, FileNotFoundError):  # a file the mesh refers to (glTF buffer, image)
        return f"a file it refers to is missing: {exc.filename or msg}"
    if isinstance(exc, (KeyError, IndexError)):  # bare key/index is meaningless alone
        return f"malformed content ({type(exc).__name__} {msg})"
    if isinstance(exc, UnicodeDecodeError):
        return (f"bytes that are not text where the format needs text (0x{exc.object[exc.start]:02x} at byte "
                f"{exc.start} of a header or line): binary data, or text that is not UTF-8")
    if isinstance(exc, ValueError):  # numpy's words for the usual ways a file is cut or edited
        if "read to its end" in msg:
            return "a number is malformed or a value is missing"
        if "inhomogeneous" in msg or "with a sequence" in msg:
            return "rows have different numbers of values (a line cut short or with extra values)"
        if "cannot reshape" in msg:
            return f"the values do not match the counts the file declares (cut short or edited): {msg}"
        if "invalid literal" in msg:
            return f"a count or index is not an integer ({msg})"
    if isinstance(exc, RecursionError):
        return "nested too deeply"
    if isinstance(exc, MemoryError):
        return "declares more data than fits in memory"
    return msg


def save_mesh(mesh: Mesh, path: str | Path, *, mtl_name: str | None = None, write_material: bool = True,
              normals: bool = False) -> Path:
    """Write ``mesh`` to ``path`` (format from the suffix), atomically.

    OBJ: writes ``v``/``vt``/``f`` with the mesh's own vertex order, plus an MTL file and a
    copy of the texture next to it (``write_material=False`` references ``mtl_name``
    without writing it, for frame sequences that share one MTL); ``normals=True`` adds ``vn``
    per vertex and ``s 1`` (smooth shading; OBJ only).  PLY: positions (double)
    and faces.  GLB: via trimesh; vertices are split at UV seams there, as glTF requires.
    """
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None or fmt.write is None:
        raise MeshError(f"cannot write format '{path.suffix}' (writable: {', '.join(WRITE_FORMATS)})", path)
    options = {"mtl_name": mtl_name, "with_material": write_material} if fmt.material else {}
    if normals:
        if fmt.suffix != ".obj":
            raise MeshError(f"normals=True is for OBJ files, not '{path.suffix}'", path)
        options["normals"] = True
    fmt.write(mesh, path, **options)
    return path
