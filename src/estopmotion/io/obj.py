"""Wavefront OBJ (+ MTL): a vectorised reader with a line-by-line reference, and the writer.

Vertex identity is the file's own: the vertices are the ``v`` lines in order, never split
along UV or normal seams (trimesh's loader splits them).  Polygons are fan-triangulated; UVs
are kept per face corner (``UV`` + ``FUV``).  The material is the first ``usemtl``'s entry of
the first ``mtllib``; its ``map_Kd`` names the texture file.
"""
from __future__ import annotations

import io
import re
import shutil
from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..fileio import atomic_path, decode_text, read_input_bytes
from ..mesh import Material, Mesh
from ..validate import FileFaces


def read_obj(path: Path) -> Mesh:
    """Read an OBJ file and the material its ``mtllib`` names (see the module docstring)."""
    text = decode_text(read_input_bytes(path, MeshError), path, "OBJ", MeshError, strict=False)
    parsed = _parse_obj_fast(text)
    if parsed is None:  # anything irregular: the line parser (and its precise errors)
        parsed = _parse_obj_lines(text, path)
    V, UV, F, FUV, mtllib, usemtl = parsed
    if UV is None or not len(F) or FUV is None or FUV.min() < 0 or FUV.max() >= len(UV):
        UV = FUV = None  # no or broken texture indices: keep the geometry, drop the UVs
    material = _read_mtl(path.parent / mtllib, usemtl, path) if mtllib else None
    return Mesh(V, F, UV, FUV, material, path=str(path))


def _parse_index(tok: str, count: int, path: Path, what: str, lineno: int) -> int:
    i = int(tok)
    if i > 0:
        return i - 1
    if i < 0:
        return count + i
    raise MeshError(f"line {lineno}: OBJ {what} index 0 is invalid (OBJ indices start at 1, "
                    f"or count back from -1)", path)


def locate_faces(mesh: Mesh) -> FileFaces | None:
    """The file's face and line number of every triangle of ``mesh``, read again from
    ``mesh.path`` (error messages only); None unless that file still parses to exactly
    ``mesh``'s faces (a cleaned or edited mesh keeps its source path)."""
    path = Path(mesh.path)
    if path.suffix.lower() != ".obj" or not path.is_file():
        return None
    text = decode_text(read_input_bytes(path, MeshError), path, "OBJ", MeshError, strict=False)
    parsed = _parse_obj_fast(text) or _parse_obj_lines(text, path)
    if parsed[0].shape != mesh.V.shape or not np.array_equal(parsed[2], mesh.F):
        return None
    lines, texts, ntri = [], [], []
    for lineno, line in enumerate(text.splitlines(), 1):  # as _parse_obj_lines counts them
        parts = line.split("#", 1)[0].split() if "#" in line else line.split()
        if parts and parts[0] == "f":
            lines.append(lineno)
            texts.append(" ".join(parts))
            ntri.append(max(len(parts) - 3, 0))
    ntri = np.asarray(ntri, dtype=np.int64)
    if int(ntri.sum()) != mesh.n_faces:
        return None
    face = np.repeat(np.arange(1, len(ntri) + 1), ntri)
    return FileFaces(face=face, line=np.asarray(lines, dtype=np.int64)[face - 1], text=texts, vertex_base=1)


_SENTINEL = -1.2345678901234567e300  # row separator for bulk parsing (see _rows_of_numbers)


def _rows_of_numbers(rows: list[str], width: int) -> np.ndarray | None:
    """Parse rows of whitespace-separated numbers that all have the same count ``>= width``
    and return the first ``width`` columns; None if the rows are irregular or not numeric.

    The rows are parsed in one call with a sentinel between them; the sentinel positions
    give every row's length.  A value equal to the sentinel splits its row and so makes the
    rows irregular: never a wrong parse, only the slow path.
    """
    if not rows:
        return np.zeros((0, width))
    sep = f" {_SENTINEL!r} "
    try:
        a = np.fromstring(sep.join(rows) + sep, dtype=np.float64, sep=" ")
    except ValueError:
        return None
    ends = np.flatnonzero(a == _SENTINEL)
    if len(ends) != len(rows):
        return None
    k = int(ends[0])
    if k < width or not (np.diff(ends) == k + 1).all():
        return None
    return a.reshape(len(rows), k + 1)[:, :width].copy()


# byte classes for validating face corners in bulk (see _face_corners)
_INVALID, _DIGIT, _SLASH, _MINUS, _SPACE, _NEWLINE = range(6)
_CLASS = np.zeros(256, dtype=np.uint8)
_CLASS[ord("0"): ord("9") + 1] = _DIGIT
_CLASS[ord("/")] = _SLASH
_CLASS[ord("-")] = _MINUS
_CLASS[ord(" ")] = _SPACE
_CLASS[ord("\n")] = _NEWLINE


def _face_corners(f_rows: list[str]):
    """Corner indices of ``f`` rows (text after ``f ``) when all corners share one form.

    Returns ``(nums, kc, has_uv)``: ``nums`` ``(corners, per)`` raw 1-based/negative OBJ
    indices (``per`` = 1 for ``v``, 2 for ``v/vt`` and ``v//vn``, 3 for ``v/vt/vn``; the
    normal index is dropped by the caller), ``kc`` corners per row; or None when anything is
    irregular.  Validation is vectorised over the bytes: only digits, ``-``, ``/``, spaces
    and newlines; every token has the first token's number of slashes; a slash sits between
    digits (or inside ``//``); a minus starts a number; tokens end in a digit; every row has
    at least three corners; no index is 0.
    """
    joined = "\n".join(f_rows)
    try:
        b = np.frombuffer(joined.encode("ascii"), dtype=np.uint8)
    except UnicodeEncodeError:
        return None
    if len(b) == 0:
        return None
    cls = _CLASS[b]
    if (cls == _INVALID).any():
        return None
    ws = cls >= _SPACE
    st = np.flatnonzero(~ws & np.concatenate([[True], ws[:-1]]))  # token starts
    en = np.flatnonzero(~ws & np.concatenate([ws[1:], [True]]))  # token ends
    if len(st) == 0 or (cls[en] != _DIGIT).any():
        return None
    sp = np.flatnonzero(cls == _SLASH)
    per_tok = np.bincount(np.searchsorted(st, sp, side="right") - 1, minlength=len(st))
    slashes = int(per_tok[0])
    if slashes > 2 or (per_tok != slashes).any():
        return None
    double = joined.count("//")
    if slashes == 2 and double not in (0, len(st)):
        return None
    dbl = slashes == 2 and double > 0
    if len(sp):
        if sp[0] == 0:
            return None
        before, after = cls[sp - 1], cls[sp + 1]  # a slash never ends a token: sp + 1 exists
        ok_before = (before == _DIGIT) | (dbl & (before == _SLASH))
        ok_after = (after == _DIGIT) | (after == _MINUS) | (dbl & (after == _SLASH))
        if not (ok_before & ok_after).all():
            return None
    mp = np.flatnonzero(cls == _MINUS)
    if len(mp):
        if (cls[mp + 1] != _DIGIT).any():  # a minus never ends a token either
            return None
        prev = cls[mp - 1]
        if not (((prev >= _SPACE) | (prev == _SLASH)) | (mp == 0)).all():
            return None
    nl = np.flatnonzero(cls == _NEWLINE)
    kc = np.bincount(np.searchsorted(nl, st), minlength=len(f_rows))  # corners per row
    if kc.min() < 3:
        return None
    per = {0: 1, 1: 2, 2: 2 if dbl else 3}[slashes]
    try:
        nums = np.fromstring(joined.replace("/", " "), dtype=np.int64, sep=" ")
    except ValueError:
        return None
    if nums.size != per * len(st) or (nums == 0).any():
        return None
    return nums.reshape(-1, per), kc, slashes >= 1 and not dbl


def _parse_obj_fast(text: str):
    """Vectorised OBJ parser for the regular case (several times faster than line by line).

    Lines are sorted by tag with list comprehensions, validated and parsed by numpy in bulk
    (:func:`_face_corners`).  Handles polygons (fan-triangulated), negative (relative)
    indices and the ``v``, ``v/vt``, ``v//vn``, ``v/vt/vn`` corner forms (one form per
    file).  Returns None for
    anything irregular (mixed forms, short or non-numeric lines, index 0, comments after
    data) so that :func:`_parse_obj_lines` handles it and reports the exact error.
    """
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    if "\t" in text or "\n " in text or text.startswith(" "):
        return None  # tabs or indented lines: rare, leave them to the line parser
    lines = text.split("\n")
    v_rows = [ln[2:] for ln in lines if ln[:2] == "v "]
    vt_rows = [ln[3:] for ln in lines if ln[:3] == "vt "]
    f_rows = [ln[2:] for ln in lines if ln[:2] == "f "]
    for tag in ("v", "vt", "f"):  # a tag without data: the line parser names the line
        if f"\n{tag}\n" in text or text.startswith(f"{tag}\n") or text.endswith(f"\n{tag}") or text == tag:
            return None
    mtllib = usemtl = None
    if "mtllib" in text:
        mt = re.search(r"^mtllib +([^\n]*\S)", text, re.M)
        mtllib = mt.group(1).strip() if mt else None
    if "usemtl" in text:
        mt = re.search(r"^usemtl +(\S+)", text, re.M)
        usemtl = mt.group(1) if mt else None
    V = _rows_of_numbers(v_rows, 3)
    UV = _rows_of_numbers(vt_rows, 2) if vt_rows else None
    if V is None or (vt_rows and UV is None):
        return None
    if not f_rows:
        return V, UV, np.zeros((0, 3), dtype=np.int64), None, mtllib, usemtl
    corners_ = _face_corners(f_rows)
    if corners_ is None:
        return None
    nums, kc, has_uv = corners_

    def absolute(idx: np.ndarray, prefix: str) -> np.ndarray:
        if (idx > 0).all():
            return idx - 1
        # relative index: count the `prefix` lines (v or vt) before each face line
        is_f = np.array([ln[:2] == "f " for ln in lines])
        is_d = np.array([ln[: len(prefix)] == prefix for ln in lines])
        before = np.cumsum(is_d)[is_f]
        return np.where(idx > 0, idx - 1, np.repeat(before, kc) + idx)

    vi = absolute(nums[:, 0], "v ")
    ti = absolute(nums[:, 1], "vt ") if has_uv else None
    # fan triangulation: face with k corners -> triangles (0, j, j + 1), j = 1 .. k - 2
    ntri = kc - 2
    start = np.concatenate([[0], np.cumsum(kc)[:-1]])
    first_tri = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    face_of_tri = np.repeat(np.arange(len(kc)), ntri)
    j = np.arange(int(ntri.sum())) - first_tri[face_of_tri] + 1
    a = start[face_of_tri]
    corners = np.stack([a, a + j, a + j + 1], axis=1)
    F = vi[corners]
    FUV = ti[corners] if has_uv else None
    return V, UV, F, FUV, mtllib, usemtl


def _parse_obj_lines(text: str, path: Path):
    """Reference OBJ parser, line by line; raises the precise MeshError for any bad line.

    Returns ``(V, UV, F, FUV, mtllib, usemtl)`` with ``FUV`` None unless every face has
    texture indices.
    """
    verts: list[list[str]] = []
    uvs: list[list[str]] = []
    faces: list[int] = []
    fuvs: list[int] = []
    uv_missing = False
    mtllib: str | None = None
    usemtl: str | None = None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        tag = parts[0]
        if tag in ("v", "vt", "f") and "#" in line:  # trailing comment after the data
            parts = line.split("#", 1)[0].split()
        if tag == "v":
            if len(parts) < 4:
                raise MeshError(f"line {lineno}: vertex with fewer than 3 coordinates", path)
            verts.append(parts[1:4])
        elif tag == "vt":
            uvs.append((parts[1:3] + ["0"])[:2])
        elif tag == "f":
            corners = parts[1:]
            if len(corners) < 3:
                raise MeshError(f"line {lineno}: face with fewer than 3 vertices", path)
            vi, ti = [], []
            try:
                for tok in corners:
                    s = tok.split("/")
                    vi.append(_parse_index(s[0], len(verts), path, "vertex", lineno))
                    if len(s) > 1 and s[1]:
                        ti.append(_parse_index(s[1], len(uvs), path, "texture", lineno))
            except ValueError:
                raise MeshError(f"line {lineno}: malformed face '{line.strip()}'", path) from None
            if len(ti) != len(vi):
                uv_missing = True
                ti = [0] * len(vi)
            for k in range(1, len(vi) - 1):  # fan triangulation of polygons
                faces.extend((vi[0], vi[k], vi[k + 1]))
                fuvs.extend((ti[0], ti[k], ti[k + 1]))
        elif tag == "mtllib" and mtllib is None and len(parts) > 1:
            mtllib = line.split(None, 1)[1].strip()
        elif tag == "usemtl" and usemtl is None and len(parts) > 1:
            usemtl = parts[1]
    try:
        V = np.array(verts, dtype=np.float64).reshape(-1, 3)
        UV = np.array(uvs, dtype=np.float64).reshape(-1, 2) if uvs else None
    except ValueError as exc:
        raise MeshError(f"non-numeric coordinate ({exc})", path) from None
    F = np.array(faces, dtype=np.int64).reshape(-1, 3)
    FUV = None if uv_missing or UV is None else np.array(fuvs, dtype=np.int64).reshape(-1, 3)
    return V, UV, F, FUV, mtllib, usemtl


def _read_mtl(mtl_path: Path, wanted: str | None, obj_path: Path) -> Material | None:
    """Read the material named ``wanted`` (or the first) from an MTL file; None if absent.

    A missing MTL file leaves the mesh untextured (scans are often shared without it); one
    that exists but cannot be read is an error naming the OBJ and the MTL file.
    """
    try:
        if not mtl_path.is_file():
            return None
    except (OSError, ValueError):  # a loop or a name the OS refuses: as good as absent
        return None
    try:
        data = mtl_path.read_bytes()
    except OSError as exc:
        raise MeshError(f"cannot read its material file {mtl_path.name!r}: {exc.strerror or exc}", obj_path) from None
    if data.startswith(b"\xef\xbb\xbf"):  # UTF-8 byte-order mark
        data = data[3:]
    mats: dict[str, dict] = {}
    current = None
    for line in data.decode("utf-8", errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "newmtl" and len(parts) > 1:
            current = parts[1]
            mats[current] = {}
        elif current is None:
            continue
        elif parts[0] == "Kd" and len(parts) >= 4:
            try:
                mats[current]["Kd"] = tuple(float(x) for x in parts[1:4])
            except ValueError:
                pass
        elif parts[0] == "map_Kd" and len(parts) > 1:
            mats[current]["map_Kd"] = line.split(None, 1)[1].strip()
    if not mats:
        return None
    name = wanted if wanted in mats else next(iter(mats))
    m = mats[name]
    tex = None
    if "map_Kd" in m:
        tex = _texture_file(mtl_path.parent, m["map_Kd"])
    return Material(name=name, diffuse=m.get("Kd", (0.8, 0.8, 0.8)), texture=tex)


# map_Kd options and how many arguments each takes (MTL specification)
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-bm": 1, "-type": 1}


def _texture_file(folder: Path, spec: str) -> Path | None:
    """The existing image file a ``map_Kd`` value names, or None.

    File names may contain spaces (``map_Kd fuze uv.jpg``) and may be preceded by options
    (``map_Kd -s 1 1 1 tex.png``); ``-o``/``-s``/``-t`` take one to three numbers.
    """
    toks = spec.split()
    i = 0
    while i < len(toks) and toks[i] in _MAP_OPTIONS:
        n = _MAP_OPTIONS[toks[i]]
        i += 1
        taken = 0
        while taken < n and i < len(toks) - 1:
            if n == 3 and taken >= 1:
                try:
                    float(toks[i])
                except ValueError:
                    break
            i += 1
            taken += 1
    for name in (" ".join(toks[i:]), spec, toks[-1] if toks else ""):
        if name:
            try:
                cand = (folder / name.replace("\\", "/")).resolve()
                if cand.is_file():
                    return cand
            except (OSError, RuntimeError, ValueError):  # a link loop or a name the OS refuses
                continue
    return None


def texture_image(mesh: Mesh):
    """The texture as a PIL image (loaded from disk if needed), or None."""
    mat = mesh.material
    if mat is None:
        return None
    if mat.image is not None:
        return mat.image
    if mat.texture is not None and Path(mat.texture).exists():
        from PIL import Image

        return Image.open(mat.texture)
    return None


def texture_file_name(mesh: Mesh, stem: str) -> str | None:
    """The file name an export gives the mesh's texture: the texture file's own name, or
    ``<stem>_texture.png`` for an in-memory image (GLB-embedded); None without a texture."""
    mat = mesh.material
    if mat is None:
        return None
    if mat.texture is not None and Path(mat.texture).exists():
        return Path(mat.texture).name
    return f"{stem}_texture.png" if mat.image is not None else None


def write_material(mesh: Mesh, directory: Path, mtl_name: str) -> None:
    """Write ``directory/mtl_name`` and copy the texture beside it (atomic, idempotent)."""
    mat = mesh.material or Material()
    lines = [f"newmtl {mat.name}", "Ka 0 0 0", "Kd {:.6g} {:.6g} {:.6g}".format(*mat.diffuse), "Ks 0 0 0", "d 1", "illum 1"]
    tex_name = texture_file_name(mesh, Path(mtl_name).stem) if mesh.material is not None else None
    if tex_name is not None and mat.texture is not None and Path(mat.texture).exists():
        dest = directory / tex_name
        if not dest.exists() or not dest.samefile(mat.texture):
            with atomic_path(dest) as tmp:
                shutil.copyfile(mat.texture, tmp)
    elif tex_name is not None:
        with atomic_path(directory / tex_name) as tmp:
            mat.image.save(tmp, format="PNG")
    if tex_name:
        lines.append(f"map_Kd {tex_name}")
    with atomic_path(directory / mtl_name) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def _rows(fmt: str, A: np.ndarray) -> str:
    """``fmt % row`` for every row, in one C-level formatting call (2x faster than savetxt,
    same text)."""
    return (fmt * len(A)) % tuple(A.ravel().tolist()) if len(A) else ""


def write_obj(mesh: Mesh, path: Path, *, mtl_name: str | None = None, with_material: bool = True,
              normals: bool = False) -> None:
    """Write ``v``/``vt``/``f`` in the mesh's own vertex order, atomically, plus the MTL and
    texture copy beside it unless ``with_material`` is False (frames sharing one MTL).

    ``normals=True`` also writes one ``vn`` per vertex (area-weighted unit normals of this
    very pose, :func:`estopmotion.geometry.vertex_normals`), ``s 1`` and faces ``v/vt/vn``,
    so importers shade the mesh smooth (Blender's OBJ importer, Houdini, Maya); the default
    output is unchanged.
    """
    has_mat = mesh.material is not None
    mtl_name = mtl_name or (f"{path.stem}.mtl" if has_mat else None)
    buf = io.StringIO()
    buf.write("# written by estopmotion\n")
    if mtl_name:
        buf.write(f"mtllib {mtl_name}\n")
    buf.write(_rows("v %.10g %.10g %.10g\n", mesh.V))
    if mesh.has_uv:
        buf.write(_rows("vt %.8g %.8g\n", mesh.UV))
    if normals:
        from ..geometry import vertex_normals

        buf.write(_rows("vn %.6f %.6f %.6f\n", vertex_normals(mesh.V, mesh.F)))
    if mtl_name:
        buf.write(f"usemtl {(mesh.material or Material()).name}\n")
    if normals:
        buf.write("s 1\n")
    buf.write(_face_rows(mesh, normals))
    if mtl_name and with_material:  # (the flag must not shadow write_material())
        write_material(mesh, path.parent, mtl_name)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def _face_rows(mesh: Mesh, normals: bool) -> str:
    """The ``f`` lines: ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` (normal index = vertex index)."""
    F = mesh.F + 1
    if mesh.has_uv:
        T = mesh.FUV + 1
        parts, fmt = ((F, T, F), "%d/%d/%d") if normals else ((F, T), "%d/%d")
    else:
        parts, fmt = ((F, F), "%d//%d") if normals else ((F,), "%d")
    corners = np.stack(parts, axis=2).reshape(mesh.n_faces, -1)  # per corner: its indices in order
    return _rows("f " + " ".join([fmt] * 3) + "\n", corners)
