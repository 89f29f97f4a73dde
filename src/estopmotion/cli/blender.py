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
