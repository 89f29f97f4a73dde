"""`estopmotion register`: place the template (SOURCE) onto a key-pose scan (TARGET)."""
from __future__ import annotations

from pathlib import Path

import click

from .. import inits
from ..errors import OptionError
from ..inits import INITS
from ..io import WRITE_FORMATS, save_mesh
from ..register import NricpOptions
from ._common import (PATH, check_output_path, check_outputs, default_help, given, load_checked, progress_bar,
                      quiet_option, write_report)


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


def _init_help() -> str:
    lines = "; ".join(f"{name}: {init.description}" for name, init in INITS.items())
    old = [f"{a} (= {name})" for name, init in INITS.items() for a in init.aliases]
    return lines + (f"; old spellings {', '.join(old)}" if old else "")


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
              help=default_help("Landmark weight kept at the end (0: thesis, landmarks released; 100: pinned).",
                                NricpOptions, "final_landmark_weight"))
@click.option("--stiffness-schedule", type=str, default=None,
              help=default_help("Decreasing stiffness per outer step, comma-separated.", NricpOptions, "stiffness",
                                lambda v: ",".join(f"{x:g}" for x in v)))
@click.option("--gamma", type=float, default=None,
              help=default_help("Translation weight in G = diag(1,1,1,gamma).", NricpOptions, "gamma"))
@click.option("--normal-threshold", type=float, default=None,
              help=default_help("Reject correspondences whose normals differ by more degrees than this.",
                                NricpOptions, "normal_threshold_deg"))
@click.option("--reverse-weight", type=float, default=None,
              help=default_help("Weight of the target -> template pull (0: Amberg's algorithm alone, ~30 % faster).",
                                NricpOptions, "reverse_weight"))
@click.option("--rigid-icp", is_flag=True, default=None, help="Refine the landmark alignment by similarity ICP first.")
@click.option("--reject-crossing", is_flag=True, default=None,
              help="Also reject correspondences whose segment crosses the template (slower).")
@click.option("--unfold", is_flag=True, default=None,
              help="Open faces the registration flipped: relax them on the scan (keeps the fit).")
@click.option("--init", "init", type=click.Choice(inits.names(aliases=True)), default=None,
              help=f"How the template is brought onto TARGET (default: {inits.names()[0]}). {_init_help()}.")
@click.option("--parts", "parts", type=str, default=None,
              help="With --init parts: the template's parts file (estopmotion segment) or 'auto' (default: auto, "
                   "parts found by motion from a first registration).")
@click.option("--scan-parts", "scan_parts", type=PATH, default=None,
              help="With --init parts: TARGET's parts file, its parts named like the template's; correspondences "
                   "landing on another part are rejected.")
@click.option("--fit-map", "fit_map", type=PATH, default=None,
              help="PNG: the registered template coloured by its distance to TARGET, front and back.")
@quiet_option
def register(source: Path, target: Path, landmarks: Path, out: Path, report_path: Path | None,
             final_landmark_weight: float | None, stiffness_schedule: str | None, gamma: float | None,
             normal_threshold: float | None, reverse_weight: float | None, rigid_icp: bool | None,
             reject_crossing: bool | None, unfold: bool | None, init: str | None, parts: str | None, scan_parts: Path | None, fit_map: Path | None,
             quiet: bool) -> int:
    """Register SOURCE (the template) onto TARGET (a scan) with landmark-guided NRICP.

    OUT has exactly SOURCE's vertices (count and order), faces, UVs and texture, placed on
    TARGET in TARGET's coordinates and units.  The alignment is a similarity from the
    landmarks (any rotation, scale or offset between the files is fine), then optimal-step
    non-rigid ICP (Amberg et al. 2007, thesis Algorithm 2) with a decreasing stiffness;
    with --init deform the template is first deformed like clay toward the landmarks.
    """
    from ..landmarks import check_fit, load_landmarks

    entry = inits.get_init(init or inits.names()[0])
    check_output_path(out, WRITE_FORMATS)
    if report_path is not None and report_path.suffix.lower() != ".json":
        raise OptionError("the report must be a .json file", str(report_path))
    if fit_map is not None and fit_map.suffix.lower() != ".png":
        raise OptionError("the fit map must be a .png file", str(fit_map))
    if (parts is not None or scan_parts is not None) and entry.name != "parts":
        raise OptionError(f"{'--parts' if parts is not None else '--scan-parts'} is for --init parts")
    parts_file = Path(parts) if parts not in (None, "auto") else None
    check_outputs([out, report_path, fit_map], [source, target, landmarks, parts_file, scan_parts])  # before any work; inputs never overwritten
    opts = NricpOptions(**given(stiffness=_schedule(stiffness_schedule), final_landmark_weight=final_landmark_weight,
                                gamma=gamma, normal_threshold_deg=normal_threshold, reverse_weight=reverse_weight,
                                rigid_icp=rigid_icp, reject_crossing=reject_crossing, unfold=unfold))
    opts.validate()
    src = load_checked(source, manifold=True)
    tgt = load_checked(target)
    pairs = load_landmarks(landmarks, src.n_vertices, tgt.V)
    check_fit(pairs, src, tgt, landmarks)  # a file for another scan whose indices happen to be in range
    if not entry.available():
        raise OptionError(f"--init {entry.name} is not available ({entry.runner.split(':')[0]} does not import)")
    options = {"register": opts}
    if entry.name == "parts":
        from ..inits.parts import PartsOptions, check_part_landmarks
        from ..segment import load_parts

        options["parts"] = PartsOptions(parts=str(parts_file) if parts_file else "auto",
                                        scan_parts=None if scan_parts is None else str(scan_parts))
        if parts_file is not None:  # before any work: a file for another mesh, a part without landmarks
            tparts = load_parts(parts_file, src.n_vertices, src.F)
            check_part_landmarks(tparts, pairs, str(parts_file))
            if scan_parts is not None:
                from ..inits.parts import scan_face_parts

                scan_face_parts(tparts, load_parts(scan_parts, tgt.n_vertices, tgt.F), tgt.F, str(scan_parts))
        elif scan_parts is not None:
            raise OptionError("--scan-parts needs --parts PARTS.json (the template's parts, named like the scan's)")
    from ..threads import pipeline_threads

    # one BLAS thread, as reconstruct runs it: the same bytes on any machine (see ..threads)
    with progress_bar("register", quiet) as cb, pipeline_threads():
        mesh, res = entry.load()(src, tgt, pairs, options, cb)
    save_mesh(mesh.with_vertices(mesh.V, path=str(out)), out)
    if fit_map is not None:
        from ..export.fitmap import write_fit_map

        write_fit_map(fit_map, mesh.V, mesh.F, tgt.V, tgt.F, title=f"{source.name} on {target.name}")
    write_report(report_path, {"source": str(source), "target": str(target), "landmarks": str(landmarks),
                               "output": str(out), "init": entry.name, **res.report()})
    if not quiet:
        click.echo(f"{out}: {mesh.n_vertices} vertices on {target.name}; Hausdorff {res.hausdorff:.4f}, "
                   f"Chamfer {res.chamfer:.5f}, landmark residual {res.landmark_residual:.5f} (target unit box); "
                   f"{res.iterations} iterations in {res.seconds:.2f} s")
        if res.fit:
            click.echo(f"{out}: {res.summary()}")
    return 0
