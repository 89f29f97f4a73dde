"""The Blender add-on (a Blender 4.2+ extension zip) and how to build it.

The add-on's own source ships as package data in ``data/blender_addon/`` (``__init__.py``
runs inside Blender, importing ``bpy``, never this package; ``blender_manifest.toml`` is the
extension manifest).  :func:`build_addon` zips it with the manifest at the zip's root, as
Blender's "Install from Disk" and ``blender --command extension install-file`` expect.
"""
from __future__ import annotations

import tomllib
import zipfile
from pathlib import Path

from .fileio import atomic_path

ADDON_DIR = Path(__file__).resolve().parent / "data" / "blender_addon"
FILES = ("__init__.py", "blender_manifest.toml")


def manifest() -> dict:
    """The extension manifest (``id``, ``version``, ``blender_version_min``, ...)."""
    return tomllib.loads((ADDON_DIR / "blender_manifest.toml").read_text(encoding="utf-8"))


def addon_file_name() -> str:
    """``<id>-<version>.zip``, the name Blender's own ``extension build`` gives the package."""
    m = manifest()
    return f"{m['id']}-{m['version']}.zip"


def build_addon(out_dir: str | Path) -> Path:
    """Write ``out_dir/<id>-<version>.zip`` (atomically) and return its path."""
    out = Path(out_dir) / addon_file_name()
    with atomic_path(out) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
            for name in FILES:
                z.write(ADDON_DIR / name, name)
    return out
