"""`estopmotion register`: place the template (SOURCE) onto a key-pose scan (TARGET)."""
from __future__ import annotations

from pathlib import Path

import click

from ..errors import OptionError
from ..io import WRITE_FORMATS, save_mesh
from ._common import PATH, check_output_path, load_checked, progress_bar, quiet_option, write_report


def _schedule(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(t) for t in text.replace(";", ",").split(",") if t.strip())
    except ValueError:
        raise OptionError(f"--stiffness-schedule must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise OptionError("--stiffness-schedule is empty")
    return vals


@click.command()
@click.argument("source", type=PATH)
@click.argument("target", type=PATH)
@click.option("--landmarks", "landmarks", type=PATH, required=True,
              help="Landmark pairs (estopmotion.landmarks/1 JSON): source vertex -> target vertex/point.")
@click.option("--out", "out", type=PATH, required=True,
              help="Registered mesh (.obj keeps the source's UVs and texture; .ply, .glb).")
@click.option("--report", "report_path", type=PATH, default=None,
              help="JSON report: hausdorff, chamfer, landmark_residual (target unit box), seconds, energies.")
@click.option("--final-landmark-weight", type=float, default=None,
              help="Landmark weight kept at the end (0: thesis, landmarks released; 100: pinned).")
@click.option("--stiffness-schedule", type=str, default=None,
              help="Decreasing stiffness per outer step, e.g. '50,20,8,3,1.2,0.4' (the default).")
@click.option("--gamma", type=float, default=None, help="Translation weight in G = diag(1,1,1,gamma).")
@click.option("--normal-threshold", type=float, default=None,
              help="Reject correspondences whose normals differ by more degrees than this (default 90).")
@click.option("--reverse-weight", type=float, default=None,
              help="Weight of the target -> template pull (default 1; 0: Amberg's algorithm alone, ~30 % faster).")
@click.option("--rigid-icp", is_flag=True, help="Refine the landmark alignment by similarity ICP first.")
@click.option("--reject-crossing", is_flag=True,
              help="Also reject correspondences whose segment crosses the template (slower).")
@click.option("--init", "init", type=click.Choice(["procrustes", "deform"]), default="procrustes",
              show_default=True, help="Start from the landmark similarity, or deform the template like clay first.")
@quiet_option
def register(source: Path, target: Path, landmarks: Path, out: Path, report_path: Path | None,
             final_landmark_weight: float | None, stiffness_schedule: str | None, gamma: float | None,
             normal_threshold: float | None, reverse_weight: float | None, rigid_icp: bool, reject_crossing: bool, init: str,
             quiet: bool) -> int:
    """Register SOURCE (the template) onto TARGET (a scan) with landmark-guided NRICP.

    OUT has exactly SOURCE's vertices (count and order), faces, UVs and texture, placed on
    TARGET in TARGET's coordinates and units.  The alignment is a similarity from the
    landmarks (any rotation, scale or offset between the files is fine), then optimal-step
    non-rigid ICP (Amberg et al. 2007, thesis Algorithm 2) with a decreasing stiffness.
    """
    from ..landmarks import load_landmarks
    from ..register import NricpOptions, register_meshes

    check_output_path(out, WRITE_FORMATS)
    if report_path is not None and report_path.suffix.lower() != ".json":
        raise OptionError("the report must be a .json file", str(report_path))
    for inp in (source, target):
        if out.resolve() == inp.resolve():
            raise OptionError("--out must not overwrite an input mesh", str(out))
    kw = {}
    sched = _schedule(stiffness_schedule)
    if sched is not None:
        kw["stiffness"] = sched
    if final_landmark_weight is not None:
        kw["final_landmark_weight"] = final_landmark_weight
    if gamma is not None:
        kw["gamma"] = gamma
    if normal_threshold is not None:
        kw["normal_threshold_deg"] = normal_threshold
    if reverse_weight is not None:
        kw["reverse_weight"] = reverse_weight
    opts = NricpOptions(rigid_icp=rigid_icp, reject_crossing=reject_crossing, **kw)
    opts.validate()
    src = load_checked(source, manifold=True)
    tgt = load_checked(target)
    pairs = load_landmarks(landmarks, src.n_vertices, tgt.V)
    with progress_bar("register", quiet) as cb:
        if init == "deform":
            try:
                from ..clayreg import deform_then_register
            except ImportError:
                raise OptionError("--init deform is not available (estopmotion.clayreg is missing)") from None
            mesh, res = deform_then_register(src, tgt, pairs, register_options=opts, progress=cb)
        else:
            mesh, res = register_meshes(src, tgt, pairs, options=opts, progress=cb)
    save_mesh(mesh.with_vertices(mesh.V, path=str(out)), out)
    write_report(report_path, {"source": str(source), "target": str(target), "landmarks": str(landmarks),
                               "output": str(out), "init": init, **res.report()})
    if not quiet:
        click.echo(f"{out}: {mesh.n_vertices} vertices on {target.name}; Hausdorff {res.hausdorff:.4f}, "
                   f"Chamfer {res.chamfer:.5f}, landmark residual {res.landmark_residual:.5f} (target unit box); "
                   f"{res.iterations} iterations in {res.seconds:.2f} s")
    return 0
