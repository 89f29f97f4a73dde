"""`estopmotion blender-addon`: build the Blender extension that imports an animation at its own timing."""
from __future__ import annotations

from pathlib import Path

import click

from ._common import OUT_DIR, check_outputs, quiet_option


@click.command("blender-addon")
@click.option("--out", "out", type=OUT_DIR, required=True, help="Folder to write the add-on zip into (created).")
@quiet_option
def blender_addon(out: Path, quiet: bool) -> int:
    """Build the Blender 4.2+ extension zip (File > Import > E-StopMotion animation).

    Install it in Blender with Edit > Preferences > Get Extensions > Install from Disk (or
    drag the zip onto Blender).  It imports a GLB written by E-StopMotion, or its output
    folder, at the file's fps with every frame in the scene's range, merges the UV-seam
    vertices, shades smooth, names the object after the character, and offers on ones /
    on twos / smooth in the 3D view's sidebar (N > E-StopMotion).
    """
    from ..blender import addon_file_name, build_addon

    check_outputs([out / addon_file_name()])
    out.mkdir(parents=True, exist_ok=True)
    path = build_addon(out)
    if not quiet:
        click.echo(f"{path}: install with Blender > Edit > Preferences > Get Extensions > Install from Disk")
    return 0


@click.command("blend")
@click.argument("animation", type=click.Path(exists=True, path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The .blend file to write.")
@click.option("--bpy", "bpy", type=str, default=None,
              help="Python with bpy (Blender as a module, in its own venv); default $ESTOPMOTION_BPY_PYTHON.")
@quiet_option
def blend(animation: Path, out: Path, bpy: str | None, quiet: bool) -> int:
    """Save ANIMATION (an output folder, its GLB or USD) as a .blend, imported by the add-on.

    The scene is set up as File > Import > E-StopMotion animation leaves it: the project's fps
    and frame range, seams merged, smooth shading, the object named after the character.
    Needs Blender as a Python module (bpy==5.0.1, which needs numpy<2: install it in its own
    venv and give that venv's python with --bpy or ESTOPMOTION_BPY_PYTHON).
    """
    from ..blender import bpy_python, write_blend
    from ..errors import OptionError

    if out.suffix.lower() != ".blend":
        raise OptionError("the output must be a .blend file", str(out))
    check_outputs([out], [animation])
    exe = bpy_python(bpy)  # before any work: a missing interpreter is one error line
    path = write_blend(animation, out, python=exe)
    if not quiet:
        click.echo(f"{path}: open it in Blender 4.2+")
    return 0
