"""The Mesh value, loading and saving, and validation.

Vertex identity is the file's own: an OBJ's vertices are its ``v`` lines in order and are
never split along UV or normal seams (trimesh's default loader does split them).  UVs are
kept per face corner (``UV`` + ``FUV``), so any mesh with the template's connectivity can be
written back textured with :meth:`Mesh.with_vertices`.

Read: OBJ (own parser), PLY, STL, OFF, GLB/glTF (through trimesh).  Write: OBJ (+ MTL and
texture), PLY, GLB.  Every write is atomic (see :mod:`estopmotion.fileio`).
"""
from __future__ import annotations

import dataclasses
import io
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MeshError, first_few
from .fileio import atomic_path

READ_FORMATS = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
WRITE_FORMATS = (".obj", ".ply", ".glb")


@dataclass(frozen=True, eq=False)
class Material:
    """A single diffuse material: colour and an optional texture image file."""

    name: str = "material0"
    diffuse: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: Path | None = None  # absolute path of the image file, if it exists on disk
    image: object | None = field(default=None, repr=False)  # PIL image when only in memory


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh with optional per-corner texture coordinates.

    Attributes:
        V: ``(n, 3) float64`` vertex positions, in the coordinates and units of the file
            (after the file's own node transform, see ``transform``).
        F: ``(m, 3) int64`` triangles, counter-clockwise seen from outside.
        UV: ``(k, 2) float64`` texture coordinates, or None.
        FUV: ``(m, 3) int64`` index into ``UV`` per face corner, or None.
        material: the diffuse material and texture, or None.
        path: the file the mesh came from, for error messages.
        transform: ``4x4`` matrix that was applied to the file's raw coordinates to obtain
            ``V`` (identity except for glTF node transforms).
        units: the unit the file declares (glTF: ``"m"``), or None when the format has none.
    """

    V: np.ndarray
    F: np.ndarray
    UV: np.ndarray | None = None
    FUV: np.ndarray | None = None
    material: Material | None = None
    path: str | None = None
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    units: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "V", np.ascontiguousarray(self.V, dtype=np.float64))
        object.__setattr__(self, "F", np.ascontiguousarray(self.F, dtype=np.int64))
        if self.UV is not None:
            object.__setattr__(self, "UV", np.ascontiguousarray(self.UV, dtype=np.float64))
            object.__setattr__(self, "FUV", np.ascontiguousarray(self.FUV, dtype=np.int64))

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.F.shape[0])

    @property
    def has_uv(self) -> bool:
        return self.UV is not None and self.FUV is not None

    @property
    def name(self) -> str:
        return self.path if self.path else "<mesh>"

    def with_vertices(self, V: np.ndarray, path: str | None = None) -> "Mesh":
        """The same connectivity, UVs and material with new vertex positions."""
        V = np.asarray(V, dtype=np.float64)
        if V.shape != self.V.shape:
            raise MeshError(f"new vertices have shape {V.shape}, expected {self.V.shape}", self.path)
        return dataclasses.replace(self, V=V, path=path if path is not None else self.path)

    def same_connectivity(self, other: "Mesh") -> bool:
        return self.V.shape == other.V.shape and np.array_equal(self.F, other.F)

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` with exactly these vertices and faces (no processing)."""
        import trimesh

        return trimesh.Trimesh(self.V, self.F, process=False, validate=False)


# ----------------------------------------------------------------------------------------
# loading


def load_mesh(path: str | Path, *, validate: bool = True) -> Mesh:
    """Read a mesh file; raise :class:`MeshError` naming the file and the problem.

    With ``validate`` (the default) the basic invariants are enforced: at least one face,
    finite coordinates and face indices in range (see :func:`check_basic`).  Stage-specific
    requirements (closed, manifold, non-degenerate) are checked by :func:`require`.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError("file not found", path)
    if path.is_dir():
        raise MeshError("is a directory, not a mesh file", path)
    suffix = path.suffix.lower()
    if suffix not in READ_FORMATS:
        raise MeshError(
            f"unknown mesh format '{path.suffix or '(no suffix)'}' (readable: {', '.join(READ_FORMATS)})", path
        )
    try:
        with open(path, "rb") as fh:
            head = fh.read(1)
    except OSError as exc:
        raise MeshError(f"cannot read file: {exc.strerror or exc}", path) from None
    if not head:
        raise MeshError("file is empty", path)
    try:
        if suffix == ".obj":
            mesh = _read_obj(path)
        else:
            if suffix == ".stl":
                _check_stl(path)
            elif suffix in (".off", ".gltf"):
                _check_text_header(path, suffix)
            mesh = _read_with_trimesh(path, suffix)
    except MeshError:
        raise
    except Exception as exc:  # any parser failure becomes one clear line
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, ModuleNotFoundError):  # trimesh guessing a text encoding
            msg = "not a valid file of this format (unreadable text)"
        elif isinstance(exc, FileNotFoundError):  # a file the mesh refers to (glTF buffer, image)
            msg = f"a file it refers to is missing: {exc.filename or msg}"
        elif isinstance(exc, (KeyError, IndexError)):  # bare key/index is meaningless alone
            msg = f"malformed content ({type(exc).__name__} {msg})"
        raise MeshError(f"cannot parse {suffix[1:].upper()} file: {msg}", path) from None
    if validate:
        check_basic(mesh)
    return mesh


def _parse_index(tok: str, count: int, path: Path, what: str) -> int:
    i = int(tok)
    if i > 0:
        return i - 1
    if i < 0:
        return count + i
    raise MeshError(f"OBJ {what} index 0 is invalid (OBJ indices start at 1)", path)


def _read_obj(path: Path) -> Mesh:
    text = path.read_text(encoding="utf-8", errors="replace")
    parsed = _parse_obj_fast(text)
    if parsed is None:  # anything irregular: the line parser (and its precise errors)
        parsed = _parse_obj_lines(text, path)
    V, UV, F, FUV, mtllib, usemtl = parsed
    if UV is None or not len(F) or FUV is None or FUV.min() < 0 or FUV.max() >= len(UV):
        UV = FUV = None  # no or broken texture indices: keep the geometry, drop the UVs
    material = _read_mtl(path.parent / mtllib, usemtl) if mtllib else None
    return Mesh(V, F, UV, FUV, material, path=str(path))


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
                    vi.append(_parse_index(s[0], len(verts), path, "vertex"))
                    if len(s) > 1 and s[1]:
                        ti.append(_parse_index(s[1], len(uvs), path, "texture"))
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


def _read_mtl(mtl_path: Path, wanted: str | None) -> Material | None:
    """Read the material named ``wanted`` (or the first) from an MTL file; None if absent."""
    if not mtl_path.exists():
        return None
    mats: dict[str, dict] = {}
    current = None
    for line in mtl_path.read_text(encoding="utf-8", errors="replace").splitlines():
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
            cand = (folder / name.replace("\\", "/")).resolve()
            if cand.is_file():
                return cand
    return None


def _check_text_header(path: Path, suffix: str) -> None:
    """OFF and glTF are text: reject binary garbage and a missing header before trimesh."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not just a multi-byte character cut at the end
            raise MeshError(f"not a{'n OFF' if suffix == '.off' else ' glTF'} file: binary content, "
                            "expected text", path) from None
        text = head[: exc.start].decode("utf-8")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    first = lines[0].lstrip() if lines else ""
    if suffix == ".off" and not (first.split() or [""])[0].upper().endswith("OFF"):
        raise MeshError("not an OFF file: the first line must be 'OFF'", path)
    if suffix == ".gltf" and not first.startswith("{"):
        raise MeshError("not a glTF file: expected a JSON object", path)


def _check_stl(path: Path) -> None:
    """Reject a file that is neither binary STL (size = 84 + 50 * count) nor ASCII STL.

    trimesh falls back to guessing a text encoding for anything that is not binary STL and
    fails with an unrelated message (a missing optional module).
    """
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(512)
    if size >= 84:
        count = int(np.frombuffer(head[80:84], dtype="<u4")[0]) if len(head) >= 84 else -1
        if size == 84 + 50 * count:
            return
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        text = ""
    if not text.lstrip().lower().startswith("solid"):
        raise MeshError(
            f"not an STL file: neither binary STL ({size} bytes does not match its triangle count) "
            "nor ASCII STL (starting with 'solid')", path)


def _read_with_trimesh(path: Path, suffix: str) -> Mesh:
    import trimesh

    loaded = trimesh.load(str(path), process=False, force="scene" if suffix in (".glb", ".gltf") else None)
    transform = np.eye(4)
    units = None
    if isinstance(loaded, trimesh.Scene):
        units = "m"  # glTF 2.0 specifies metres
        items = []
        for node in loaded.graph.nodes_geometry:
            T, gname = loaded.graph[node]
            geom = loaded.geometry[gname]
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                items.append((T, geom))
        if not items:
            raise MeshError("contains no triangles", path)
        if len(items) == 1:
            transform, tm = items[0]
            tm = tm.copy()
            tm.apply_transform(transform)
        else:
            parts = []
            for T, geom in items:
                g = geom.copy()
                g.apply_transform(T)
                parts.append(g)
            tm = trimesh.util.concatenate(parts)
    else:
        tm = loaded
    if not isinstance(tm, trimesh.Trimesh):
        raise MeshError(f"contains no triangle surface (got {type(tm).__name__})", path)
    if suffix == ".stl":
        tm.merge_vertices()  # STL stores a triangle soup: vertex identity is position
    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    UV = FUV = None
    material = None
    vis = getattr(tm, "visual", None)
    if vis is not None and getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None:
        uv = np.asarray(vis.uv, dtype=np.float64)
        if len(uv) == len(V):
            UV, FUV = uv[:, :2].copy(), F.copy()
        mat = getattr(vis, "material", None)
        img = getattr(mat, "image", None) if mat is not None else None
        if img is None and mat is not None:
            img = getattr(mat, "baseColorTexture", None)
        if mat is not None:
            material = Material(name=getattr(mat, "name", None) or "material0", image=img)
    return Mesh(V, F, UV, FUV, material, path=str(path), transform=transform, units=units)


# ----------------------------------------------------------------------------------------
# validation


def _count(n: int, singular: str, plural: str) -> str:
    return f"{n} {singular if n == 1 else plural}"


def check_basic(mesh: Mesh) -> None:
    """Raise :class:`MeshError` unless the mesh has faces, finite coordinates, indices in range."""
    p = mesh.path
    if mesh.V.ndim != 2 or mesh.V.shape[1] != 3:
        raise MeshError(f"vertices have shape {mesh.V.shape}, expected (n, 3)", p)
    if mesh.F.ndim != 2 or mesh.F.shape[1] != 3:
        raise MeshError(f"faces have shape {mesh.F.shape}, expected (m, 3)", p)
    if len(mesh.V) == 0:
        raise MeshError("mesh has no vertices", p)
    if len(mesh.F) == 0:
        raise MeshError("mesh has no faces", p)
    bad = np.flatnonzero(~np.isfinite(mesh.V).all(axis=1))
    if len(bad):
        raise MeshError(f"{_count(len(bad), 'vertex has', 'vertices have')} NaN or infinite coordinates, first {first_few(bad)}", p)
    out = np.flatnonzero(((mesh.F < 0) | (mesh.F >= len(mesh.V))).any(axis=1))
    if len(out):
        raise MeshError(
            f"{_count(len(out), 'face indexes', 'faces index')} vertices out of range 0..{len(mesh.V) - 1}, "
            f"first {first_few(out)}", p
        )


def check_arrays(V, F, name: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`check_basic` for bare arrays: returns contiguous ``(V float64, F int64)``.

    ``name`` (e.g. ``"key 1"``, ``"target mesh"``) stands where a file name would in the error.
    """
    m = Mesh(V, F, path=name)
    check_basic(m)
    return m.V, m.F


def degenerate_faces(V: np.ndarray, F: np.ndarray, rel_area: float = 1e-12) -> np.ndarray:
    """Indices of faces with a repeated vertex or area below ``rel_area * diag^2``."""
    from .geometry import face_areas

    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    diag = float(np.linalg.norm(V.max(0) - V.min(0))) if len(V) else 0.0
    small = face_areas(V, F) <= rel_area * diag * diag
    return np.flatnonzero(rep | small)


def require(
    mesh: Mesh,
    *,
    closed: bool = False,
    manifold: bool = False,
    non_degenerate: bool = False,
    single_component: bool = False,
) -> None:
    """Raise :class:`MeshError` if the mesh violates any requirement a stage states.

    ``closed`` implies ``manifold``: every edge must have exactly two faces.
    """
    from . import geometry as g

    check_basic(mesh)
    p = mesh.path
    if non_degenerate:
        deg = degenerate_faces(mesh.V, mesh.F)
        if len(deg):
            raise MeshError(f"{_count(len(deg), 'degenerate (zero-area) face', 'degenerate (zero-area) faces')}, first {first_few(deg)}", p)
    if manifold or closed:
        topo = g.edge_topology(mesh.F)
        nm = np.flatnonzero(topo.edge_face_count > 2)
        if len(nm):
            pairs = [tuple(e) for e in topo.edges[nm[:5]].tolist()]
            raise MeshError(f"{_count(len(nm), 'non-manifold edge', 'non-manifold edges')} (more than two faces), first {first_few(pairs)}", p)
        nmv = g.nonmanifold_vertices(mesh.F, len(mesh.V))
        if len(nmv):
            raise MeshError(f"{_count(len(nmv), 'non-manifold vertex', 'non-manifold vertices')} (bow-tie), first {first_few(nmv)}", p)
    if closed:
        topo = g.edge_topology(mesh.F)
        bnd = np.flatnonzero(topo.edge_face_count == 1)
        if len(bnd):
            loops = g.boundary_loops(mesh.F)
            raise MeshError(
                f"surface is not closed: {len(bnd)} boundary edges in {len(loops)} holes "
                f"(first edges {first_few([tuple(e) for e in topo.edges[bnd[:5]].tolist()])}); "
                "run 'estopmotion clean' first",
                p,
            )
    if single_component:
        n = g.connected_components(mesh.F, len(mesh.V))[0]
        if n > 1:
            raise MeshError(f"mesh has {n} separate components, expected one", p)


# ----------------------------------------------------------------------------------------
# saving


def save_mesh(mesh: Mesh, path: str | Path, *, mtl_name: str | None = None, write_material: bool = True) -> Path:
    """Write ``mesh`` to ``path`` (format from the suffix), atomically.

    OBJ: writes ``v``/``vt``/``f`` with the mesh's own vertex order, plus an MTL file and a
    copy of the texture next to it (``write_material=False`` references ``mtl_name``
    without writing it, for frame sequences that share one MTL).  PLY: positions (double)
    and faces.
    GLB: via trimesh; vertices are split at UV seams there, as glTF requires.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_FORMATS:
        raise MeshError(f"cannot write format '{path.suffix}' (writable: {', '.join(WRITE_FORMATS)})", path)
    if suffix == ".obj":
        _write_obj(mesh, path, mtl_name=mtl_name, with_material=write_material)
    elif suffix == ".ply":
        with atomic_path(path) as tmp:
            tmp.write_bytes(_ply_bytes(mesh))
    else:
        with atomic_path(path) as tmp:
            tmp.write_bytes(_glb_bytes(mesh))
    return path


def _ply_bytes(mesh: Mesh) -> bytes:
    """Binary little-endian PLY with ``double`` coordinates (trimesh writes ``float``, which
    loses precision on a round trip) and ``int`` triangle lists."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by estopmotion\n"
        f"element vertex {mesh.n_vertices}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {mesh.n_faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    faces = np.zeros(mesh.n_faces, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = mesh.F
    return header + mesh.V.astype("<f8").tobytes() + faces.tobytes()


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


def write_material(mesh: Mesh, directory: Path, mtl_name: str) -> None:
    """Write ``directory/mtl_name`` and copy the texture beside it (atomic, idempotent)."""
    mat = mesh.material or Material()
    lines = [f"newmtl {mat.name}", "Ka 0 0 0", "Kd {:.6g} {:.6g} {:.6g}".format(*mat.diffuse), "Ks 0 0 0", "d 1", "illum 1"]
    tex_name = None
    if mat.texture is not None and Path(mat.texture).exists():
        tex_name = Path(mat.texture).name
        dest = directory / tex_name
        if not dest.exists() or not dest.samefile(mat.texture):
            with atomic_path(dest) as tmp:
                shutil.copyfile(mat.texture, tmp)
    elif mat.image is not None:
        tex_name = f"{Path(mtl_name).stem}_texture.png"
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


def _write_obj(mesh: Mesh, path: Path, *, mtl_name: str | None, with_material: bool) -> None:
    has_mat = mesh.material is not None
    mtl_name = mtl_name or (f"{path.stem}.mtl" if has_mat else None)
    buf = io.StringIO()
    buf.write("# written by estopmotion\n")
    if mtl_name:
        buf.write(f"mtllib {mtl_name}\n")
    buf.write(_rows("v %.10g %.10g %.10g\n", mesh.V))
    if mesh.has_uv:
        buf.write(_rows("vt %.8g %.8g\n", mesh.UV))
    if mtl_name:
        buf.write(f"usemtl {(mesh.material or Material()).name}\n")
    if mesh.has_uv:
        corners = np.empty((mesh.n_faces, 6), dtype=np.int64)
        corners[:, 0::2] = mesh.F + 1
        corners[:, 1::2] = mesh.FUV + 1
        buf.write(_rows("f %d/%d %d/%d %d/%d\n", corners))
    else:
        buf.write(_rows("f %d %d %d\n", mesh.F + 1))
    if mtl_name and with_material:  # (the flag must not shadow write_material())
        write_material(mesh, path.parent, mtl_name)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def split_at_seams(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Per-vertex UV layout for formats that need it (glTF, PLY with UVs).

    Returns ``(V2, F2, UV2, vmap)`` where every distinct (vertex, uv) corner pair becomes a
    vertex and ``vmap[i]`` is the original vertex of new vertex ``i``.  Without UVs the mesh
    is returned as is with the identity map.
    """
    if not mesh.has_uv:
        return mesh.V, mesh.F, None, np.arange(mesh.n_vertices)
    k = np.int64(max(len(mesh.UV), 1))
    keys = mesh.F.ravel().astype(np.int64) * k + mesh.FUV.ravel()  # (vertex, uv) as one int64:
    uniq, inv = np.unique(keys, return_inverse=True)  # same order as rows, ~10x faster
    vmap, uv_of = uniq // k, uniq % k
    return mesh.V[vmap], inv.reshape(-1, 3).astype(np.int64), mesh.UV[uv_of], vmap


def _glb_bytes(mesh: Mesh) -> bytes:
    import trimesh

    V2, F2, UV2, _ = split_at_seams(mesh)
    tm = trimesh.Trimesh(V2, F2, process=False, validate=False)
    img = texture_image(mesh)
    if UV2 is not None:
        mat = trimesh.visual.material.PBRMaterial(baseColorTexture=img, metallicFactor=0.0, roughnessFactor=1.0)
        tm.visual = trimesh.visual.TextureVisuals(uv=UV2, material=mat)
    return trimesh.exchange.gltf.export_glb(trimesh.Scene(tm))


def diagnose(mesh: Mesh) -> dict:
    """What later stages would reject, as counts (used by ``estopmotion check``).

    Keys: vertices, faces, unreferenced_vertices, duplicate_faces, degenerate_faces,
    boundary_edges, holes, nonmanifold_edges, nonmanifold_vertices, components, genus
    (closed single component only, else None), volume, inverted (closed with negative
    volume), inconsistent_winding (interior edges traversed the same way by both faces),
    and ``problems``: a list of one-line descriptions.
    """
    from . import geometry as g

    V, F = mesh.V, mesh.F
    topo = g.edge_topology(F)
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    S = np.sort(F, axis=1)
    S = S[np.lexsort((S[:, 2], S[:, 1], S[:, 0]))]  # rows sorted: duplicates are neighbours
    dup = int((S[1:] == S[:-1]).all(axis=1).sum()) if len(S) else 0
    deg = degenerate_faces(V, F)
    nbnd = int((topo.edge_face_count == 1).sum())
    nnm = int((topo.edge_face_count > 2).sum())
    nmv = g.nonmanifold_vertices(F, len(V)) if nnm == 0 else np.array([], dtype=np.int64)
    ncomp, _ = g.connected_components(F, len(V))
    # winding: on an interior edge the two faces must traverse it in opposite directions
    inner = topo.interior
    f0, f1 = topo.edge_faces[inner, 0], topo.edge_faces[inner, 1]
    a = topo.edges[inner, 0]
    b = topo.edges[inner, 1]

    def forward(f):
        k = np.argmax(F[f] == a[:, None], axis=1)
        return F[f, (k + 1) % 3] == b

    bad_wind = int((forward(f0) == forward(f1)).sum())
    closed = nbnd == 0 and nnm == 0
    vol = g.signed_volume(V, F) if closed else None
    genus = None
    if closed and ncomp == 1 and len(nmv) == 0:
        chi = int(used.sum()) - len(topo.edges) + len(F)
        genus = (2 - chi) // 2
    holes = len(g.boundary_loops(F)) if nbnd else 0
    d = {
        "vertices": len(V), "faces": len(F), "unreferenced_vertices": int((~used).sum()),
        "duplicate_faces": int(dup), "degenerate_faces": int(len(deg)), "boundary_edges": nbnd,
        "holes": holes, "nonmanifold_edges": nnm, "nonmanifold_vertices": int(len(nmv)),
        "components": int(ncomp), "genus": genus, "volume": vol,
        "inverted": bool(vol is not None and vol < 0 and bad_wind == 0),
        "inconsistent_winding": bad_wind,
    }
    probs = []
    if nbnd:
        probs.append(f"open boundary: {nbnd} boundary edges in {holes} holes")
    if nnm:
        probs.append(f"{nnm} non-manifold edges")
    if len(nmv):
        probs.append(f"{len(nmv)} non-manifold vertices")
    if ncomp > 1:
        probs.append(f"{ncomp} separate components")
    if len(deg):
        probs.append(f"{len(deg)} degenerate faces")
    if dup:
        probs.append(f"{dup} duplicate faces")
    if bad_wind:
        probs.append(f"{bad_wind} edges with inconsistent winding")
    if d["inverted"]:
        probs.append("normals point inwards (negative volume)")
    d["problems"] = probs
    return d
