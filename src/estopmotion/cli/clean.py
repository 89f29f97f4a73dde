"""`estopmotion clean`: a raw scan in, a watertight, 2-manifold, textured template out."""
from __future__ import annotations

from pathlib import Path

import click

from ..cleanup import CleanOptions
from ..errors import OptionError
from ..io import WRITE_FORMATS, save_mesh
from ._common import (PATH, check_output_path, check_outputs, default_help, given, library_default, load_checked,
                      progress_bar, quiet_option, write_report)


@click.command()
@click.argument("scan", type=PATH)
@click.option("--out", "out", type=PATH, required=True, help="Clean mesh to write (.obj keeps the texture).")
@click.option("--faces", type=int, default=None, help="Target face count (default: about the scan's).")
@click.option("--keep-largest/--keep-all", "keep_largest", default=None,
              help=f"Keep only the largest component or every component above a size "
                   f"(default: {'--keep-largest' if library_default(CleanOptions, 'keep') == 'largest' else '--keep-all'}).")
@click.option("--min-component-faces", type=int, default=None,
              help=default_help("With --keep-all, drop components with fewer faces.", CleanOptions, "min_component_faces"))
@click.option("--no-remesh", is_flag=True, default=None,
              help="Repair only; reduce to --faces by decimation, no isotropic remeshing.")
@click.option("--volume", is_flag=True, default=None,
              help="Rebuild the repaired scan as the boundary of its solid (winding number + marching cubes): "
                   "no self-intersections, fewer handles, a little farther from the scan.")
@click.option("--voxel", type=float, default=None,
              help=default_help("Grid spacing for --volume, as a fraction of the bounding-box diagonal.",
                                CleanOptions, "voxel"))
@click.option("--report", "report_path", type=PATH, default=None, help="Write the step report as JSON.")
@quiet_option
def clean(scan: Path, out: Path, faces: int | None, keep_largest: bool | None, min_component_faces: int | None,
          no_remesh: bool | None, volume: bool | None, voxel: float | None, report_path: Path | None,
          quiet: bool) -> int:
    """Clean SCAN into a closed, 2-manifold, outward, single-component mesh.

    Removes duplicate/unreferenced/degenerate elements and junk components, repairs
    non-manifold edges and vertices, fills holes, orients the faces outwards, resolves
    self-intersections where MeshFix can without changing the shape, remeshes isotropically
    to --faces and carries the scan's texture over.  SCAN is never modified.
    """
    from ..cleanup import clean_mesh

    check_output_path(out, WRITE_FORMATS)
    if report_path is not None and report_path.suffix.lower() != ".json":
        raise OptionError("the report must be a .json file", str(report_path))
    check_outputs([out, report_path], [scan])
    keep = None if keep_largest is None else ("largest" if keep_largest else "all")
    opts = CleanOptions(**given(faces=faces, keep=keep, min_component_faces=min_component_faces,
                                remesh=False if no_remesh else None, method="volume" if volume else None, voxel=voxel))
    opts.validate()
    mesh = load_checked(scan)
    with progress_bar("clean", quiet) as cb:
        result, rep = clean_mesh(mesh, opts, progress=cb)
    save_mesh(result, out)
    data = {"input": str(scan), "output": str(out), **rep.to_dict()}
    write_report(report_path, data)
    if not quiet:
        click.echo(f"{'step':<20}{'faces':>15}{'comps':>9}{'boundary':>12}{'non-mf':>10}{'s':>8}")
        for s in rep.steps:
            click.echo(f"{s.name:<20}{s.before.faces:>7}->{s.after.faces:<7}{s.before.components:>4}->{s.after.components:<4}"
                       f"{s.before.boundary_edges:>6}->{s.after.boundary_edges:<5}{s.before.nonmanifold_edges:>5}->"
                       f"{s.after.nonmanifold_edges:<4}{s.seconds:>8.2f}")
        hd = rep.hausdorff
        click.echo(f"{out}: {result.n_faces} faces (target {rep.target_faces}), genus {rep.diagnosis['genus']}, "
                   f"Hausdorff {100 * hd['max_rel']:.2f} % of the diagonal "
                   f"(input -> clean {100 * hd['kept_to_clean_rel']:.2f} %, clean -> input off the filled holes "
                   f"{100 * hd['clean_to_input_rel']:.2f} %), "
                   f"{'textured' if rep.textured else 'no texture'}, self-intersecting faces {rep.self_intersections}")
    return 0
