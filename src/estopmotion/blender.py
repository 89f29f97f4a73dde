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


#: the interpreter with ``bpy`` (Blender as a Python module) when none is given
BPY_ENV = "ESTOPMOTION_BPY_PYTHON"

_BLEND_SCRIPT = r"""
import sys
import bpy
zip_path, source, out = sys.argv[-3:]
bpy.ops.wm.read_factory_settings(use_empty=True)
if bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                            enable_on_install=True) != {"FINISHED"}:
    sys.exit("the add-on could not be installed")
if bpy.ops.import_scene.estopmotion(filepath=source) != {"FINISHED"}:
    sys.exit(f"{source}: the add-on could not import it")
bpy.ops.wm.save_as_mainfile(filepath=out, compress=True)
"""


def bpy_python(given: str | None = None) -> str:
    """The bpy interpreter: ``given``, else ``$ESTOPMOTION_BPY_PYTHON``; :class:`OptionError` if neither runs."""
    import os
    import shutil

    from .errors import OptionError

    exe = given or os.environ.get(BPY_ENV)
    if not exe:
        raise OptionError(f"no Blender Python configured: give --bpy PYTHON or set {BPY_ENV} to a Python with "
                          "bpy (its own venv: python3.11 -m venv V && V/bin/pip install bpy==5.0.1 'numpy<2')")
    found = shutil.which(exe)
    if found is None:
        raise OptionError("is not an executable Python (the interpreter with bpy)", exe)
    return found


def write_blend(source: str | Path, out: str | Path, *, python: str | None = None, timeout: float = 900) -> Path:
    """Import ``source`` (GLB, USD or output folder) with the add-on in Blender and save ``out`` (.blend).

    Runs in the bpy interpreter (:func:`bpy_python`; bpy needs numpy < 2, so never this
    process) with a temporary Blender user folder, so the user's own Blender configuration is
    not touched; the .blend is written next to ``out`` and renamed (atomic).  Raises
    :class:`OutputError` with Blender's last message when it fails.
    """
    import os
    import subprocess
    import tempfile

    from .errors import OutputError

    exe = bpy_python(python)
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="estopmotion-blend-") as tmp:
        zip_path = build_addon(tmp)
        script = Path(tmp) / "blend.py"
        script.write_text(_BLEND_SCRIPT, encoding="utf-8")
        env = {**os.environ, "BLENDER_USER_RESOURCES": str(Path(tmp) / "user")}
        with atomic_path(out) as dest:
            try:
                r = subprocess.run([exe, str(script), str(zip_path), str(Path(source).resolve()), str(dest.resolve())],
                                   capture_output=True, text=True, timeout=timeout, env=env)
            except subprocess.TimeoutExpired:
                raise OutputError(f"Blender did not finish within {timeout:g} s", str(out)) from None
            if r.returncode != 0 or not dest.is_file():
                last = (r.stderr.strip().splitlines() or r.stdout.strip().splitlines() or ["no output"])[-1]
                raise OutputError(f"Blender could not write it: {last}", str(out))
    return out
