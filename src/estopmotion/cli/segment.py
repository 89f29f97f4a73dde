"""``estopmotion segment``: split a template into parts (curvature, plane or motion)."""
from __future__ import annotations

from pathlib import Path

import click

from ..errors import OptionError
from ._common import PATH, check_outputs, load_checked, quiet_option


def _ids(text: str | None) -> list[int]:
    if text is None:
        raise OptionError("--method plane needs --vertices A,B,C (three vertex ids spanning the cutting plane)")
    try:
        return [int(t) for t in text.replace(";", ",").split(",") if t.strip()]
    except ValueError:
        raise OptionError(f"--vertices must be three comma-separated vertex ids, got {text!r}") from None


@click.command()
@click.argument("mesh", type=PATH)
@click.option("--out", "out", type=PATH, required=True, help="Parts file (estopmotion.parts/1 JSON).")
@click.option("--method", type=click.Choice(["curvature", "plane", "motion"]), default="curvature", show_default=True,
              help="curvature: cut along saddles (thesis eq. 5.8); plane: the two sides of the plane through "
                   "--vertices; motion: parts a first registration (--registered) moved on their own.")
@click.option("--vertices", type=str, default=None, help="plane: three vertex ids A,B,C of MESH.")
@click.option("--registered", type=PATH, default=None,
              help="motion: MESH registered onto a scan (same vertices and faces, e.g. 'estopmotion register' output).")
@click.option("--max-parts", type=int, default=None, help="motion: at most this many parts (default 4).")
@click.option("--threshold", type=float, default=None,
              help="curvature: cut where the scale-free Gaussian curvature is below -THRESHOLD (default 1).")
@click.option("--picture", type=PATH, default=None, help="PNG of the parts, front and back.")
@quiet_option
def segment(mesh: Path, out: Path, method: str, vertices: str | None, registered: Path | None,
            max_parts: int | None, threshold: float | None, picture: Path | None, quiet: bool) -> int:
    """Split MESH (a template) into parts and write them as OUT (per-vertex part ids and names).

    The parts file is what 'register --init parts --parts OUT' reads: every part gets its own
    start from the landmarks on it.
    """
    from ..segment import save_parts, segment_curvature, segment_motion, segment_plane

    if out.suffix.lower() != ".json":
        raise OptionError("the parts file must be a .json file", str(out))
    if picture is not None and picture.suffix.lower() != ".png":
        raise OptionError("the picture must be a .png file", str(picture))
    if method == "motion" and registered is None:
        raise OptionError("--method motion needs --registered REG (MESH registered onto a scan)")
    ids = _ids(vertices) if method == "plane" else None
    check_outputs([out, picture], [mesh, registered])
    src = load_checked(mesh)
    if method == "plane":
        parts = segment_plane(src.V, ids, where=str(mesh))
    elif method == "motion":
        reg = load_checked(registered)
        if reg.n_vertices != src.n_vertices or reg.F.shape != src.F.shape or (reg.F != src.F).any():
            raise OptionError(f"has {reg.n_vertices} vertices / {reg.n_faces} faces, {mesh.name} has "
                              f"{src.n_vertices} / {src.n_faces} (or other faces): give MESH registered onto a scan",
                              str(registered))
        parts = segment_motion(src.V, reg.V, src.F, **({"k": max_parts} if max_parts is not None else {}))
    else:
        parts = segment_curvature(src.V, src.F, **({"threshold": threshold} if threshold is not None else {}))
    save_parts(out, parts, src.F)
    if picture is not None:
        from ..export.partmap import write_parts_png

        write_parts_png(picture, src.V, src.F, parts.face_labels(src.F), parts.names,
                        title=f"{mesh.name}: {parts.count} parts ({method})")
    if not quiet:
        sizes = ", ".join(f"{n} {s}" for n, s in zip(parts.names, parts.sizes()))
        click.echo(f"{out}: {parts.count} parts of {mesh.name} ({sizes} vertices)")
    return 0
