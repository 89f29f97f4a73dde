"""Cheap checks of a file's first bytes before a third-party parser sees it.

trimesh answers garbage with messages about its own internals (a missing optional module, a
bare ``KeyError``); these checks turn the common cases (binary data in a text format, a
missing header, an STL of the wrong size) into messages an artist can act on.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..fileio import UTF8_BOM, read_input_bytes

# formats whose first bytes these checks understand, and what a reader calls them
_TEXT_NAMES = {".off": "OFF", ".gltf": "glTF"}


def has_bom(path: Path) -> bool:
    """True when the file starts with a UTF-8 byte-order mark."""
    return read_input_bytes(path, MeshError, limit=len(UTF8_BOM)) == UTF8_BOM


def check_text_header(path: Path, suffix: str) -> None:
    """OFF and glTF are text: reject binary garbage and a missing header before trimesh."""
    head = read_input_bytes(path, MeshError, limit=4096)
    if head.startswith(UTF8_BOM):
        head = head[len(UTF8_BOM):]
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not just a multi-byte character cut at the end
            raise MeshError(f"not a{'n' if suffix == '.off' else ''} {_TEXT_NAMES[suffix]} file: binary content, "
                            "expected text", path) from None
        text = head[: exc.start].decode("utf-8")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    first = lines[0].lstrip() if lines else ""
    if suffix == ".off" and not (first.split() or [""])[0].upper().endswith("OFF"):
        raise MeshError("not an OFF file: the first line must be 'OFF'", path)
    if suffix == ".gltf" and not first.startswith("{"):
        raise MeshError("not a glTF file: expected a JSON object", path)


def check_stl(path: Path) -> None:
    """Reject a file that is neither binary STL (size = 84 + 50 * count) nor ASCII STL.

    trimesh falls back to guessing a text encoding for anything that is not binary STL and
    fails with an unrelated message (a missing optional module).
    """
    head = read_input_bytes(path, MeshError, limit=512)
    size = path.stat().st_size
    if size >= 84:
        count = int(np.frombuffer(head[80:84], dtype="<u4")[0]) if len(head) >= 84 else -1
        if size == 84 + 50 * count:
            return
    if head.startswith(UTF8_BOM):
        head = head[len(UTF8_BOM):]
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        text = ""
    if not text.lstrip().lower().startswith("solid"):
        raise MeshError(
            f"not an STL file: neither binary STL ({size} bytes does not match its triangle count) "
            "nor ASCII STL (starting with 'solid')", path)


