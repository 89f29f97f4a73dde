"""`estopmotion deform`: deform SOURCE like clay so its landmarks reach their targets."""
from __future__ import annotations

from pathlib import Path

import click

from ..deform import STIFFNESS_MODES, VOLUME_MODES, DeformOptions
from ..errors import OptionError
from ..io import WRITE_FORMATS, save_mesh
from ..stiffness import DISTANCES, MATERIALS, PROPAGATIONS, StiffnessOptions, material_preset
from ._common import (OUT_DIR, PATH, check_output_path, check_outputs, default_help, given, load_checked,
                      progress_bar, quiet_option, write_report)


def _d(text: str, name: str, shown=None) -> str:
    return default_help(text, DeformOptions, name, shown)


def _s(text: str, name: str, shown=None) -> str:
    """Help of a local-stiffness flag: its default lives in StiffnessOptions (DeformOptions.local)."""
    return default_help(text, StiffnessOptions, name, shown)


def _material_name(material) -> str:
    """The preset name of a :class:`~estopmotion.stiffness.Material` (``custom`` when none matches)."""
    return next((n for n, m in MATERIALS.items() if m == material), "custom")


#: What --save-steps writes into its folder (an older folder of these may be replaced).
STEP_FILES = ("step_*.obj", "step_*.mtl", "*_texture.png")


@click.command()
@click.argument("source", type=PATH)
@click.option("--landmarks", "landmarks", type=PATH, required=True,
              help="Landmark pairs (estopmotion.landmarks/1): source vertex -> target vertex/point.")
@click.option("--target", "target", type=PATH, default=None,
              help="Scan the landmark targets refer to (target_vertex indices, its coordinates).")
@click.option("--out", "out", type=PATH, required=True, help="Deformed mesh (.obj keeps UVs and texture; .ply, .glb).")
@click.option("--report", "report_path", type=PATH, default=None, help="JSON report: per-step volume, residuals, time.")
@click.option("--stiffness", type=click.Choice(STIFFNESS_MODES), default=None,
              help=_d("Global lambda/mu, or local stiffness with inverse-distance (4.58) / Gaussian (4.59) weights.",
                      "stiffness"))
@click.option("--propagation", type=click.Choice(PROPAGATIONS), default=None,
              help=_s("Local stiffness from all landmarks (Shepard, 4.57) or only nearby ones (Algorithm 1).",
                      "propagation"))
@click.option("--distance", type=click.Choice(DISTANCES), default=None,
              help=_s("Distances used to propagate the local stiffness.", "distance"))
@click.option("--material", type=click.Choice(tuple(MATERIALS)), default=None,
              help=_s("Ludwik constants (E, sigma0, alpha, m) of the local stiffness.", "material", _material_name))
@click.option("--steps", type=int, default=None, help=_d("Split the landmark displacements over K steps.", "steps"))
@click.option("--stretch", type=float, default=None, help=_d("Global stretch stiffness lambda.", "stretch"))
@click.option("--bend", type=float, default=None, help=_d("Global bend stiffness mu.", "bend"))
@click.option("--volume", type=float, default=None, help=_d("Volume weight nu.", "volume"))
@click.option("--volume-mode", type=click.Choice(VOLUME_MODES), default=None,
              help=_d("Per-face tetrahedra (4.63), whole-mesh volume, or both.", "volume_mode"))
@click.option("--free-volume", is_flag=True, default=None, help="Do not hold the enclosed volume fixed (closed meshes).")
@click.option("--landmark-factor", type=float, default=None,
              help=_d("Landmark weight = factor x max stiffness (4.64).", "landmark_factor"))
@click.option("--hard-handles", is_flag=True, default=None, help="Put the landmark vertices exactly on their targets.")
@click.option("--save-steps", "save_steps", type=OUT_DIR, default=None,
              help="Write every pose to DIR/step_0000.obj (the start) ... step_000K.obj.")
@quiet_option
def deform(source: Path, landmarks: Path, target: Path | None, out: Path, report_path: Path | None,
           stiffness: str | None, propagation: str | None, distance: str | None, material: str | None,
           steps: int | None, stretch: float | None, bend: float | None, volume: float | None,
           volume_mode: str | None, free_volume: bool | None, landmark_factor: float | None,
           hard_handles: bool | None, save_steps: Path | None, quiet: bool) -> int:
    """Deform SOURCE like virtual clay so its landmark vertices travel to their targets.

    A thin-shell energy (stretch, bend, per-face volume, landmarks; thesis 4.60-4.64) is
    minimised over K steps, each pulling the landmarks a K-th of the way (a connected group of
    landmarks that turns is turned a K-th of the way, rigidly), with global or local
    (IDW / Gauss) stiffness recomputed at every step.

    Without --target the landmark targets are points in SOURCE's coordinates and OUT is in
    SOURCE's coordinates.  With --target they refer to TARGET (its vertices or points), are
    brought into SOURCE's frame by the similarity of the landmark pairs for the deformation,
    and OUT (and --save-steps) is written in TARGET's coordinates and units.  OUT always keeps
    SOURCE's vertices (count and order), faces, UVs and texture.
    """
    import dataclasses

    import numpy as np

    from ..deform import deform as run_deform
    from ..fileio import atomic_dir
    from ..landmarks import check_fit, load_landmarks

    check_output_path(out, WRITE_FORMATS)
    if report_path is not None and report_path.suffix.lower() != ".json":
        raise OptionError("the report must be a .json file", str(report_path))
    check_outputs([out, report_path], [source, target, landmarks],
                  {save_steps: STEP_FILES} if save_steps else None)
    if steps is not None and steps < 1:
        raise OptionError(f"--steps must be at least 1, got {steps}")
    opts = DeformOptions(**given(steps=steps, stretch=stretch, bend=bend, volume=volume, volume_mode=volume_mode,
                                 keep_volume=False if free_volume else None, landmark_factor=landmark_factor,
                                 hard_handles=hard_handles, stiffness=stiffness, propagation=propagation,
                                 distance=distance, material=material_preset(material) if material else None))
    src = load_checked(source, manifold=True)
    tgt = load_checked(target) if target is not None else None
    pairs = load_landmarks(landmarks, src.n_vertices, tgt.V if tgt is not None else src.V)
    if tgt is not None:  # a file for another scan whose indices happen to be in range
        check_fit(pairs, src, tgt, landmarks)
    idx = pairs.source_vertex
    from ..transforms import LandmarkFrame, landmark_frame

    # with --target the clay deforms in SOURCE's frame and is written in TARGET's
    frame = (landmark_frame(src.V[idx], pairs.target_point) if tgt is not None
             else LandmarkFrame(T=np.eye(4), targets=pairs.target_point))
    goals, to_out = frame.targets, frame.to_target

    with progress_bar("deform", quiet) as cb:
        res = run_deform(src.V, src.F, idx, goals, options=opts, progress=cb)
    if save_steps is not None:
        with atomic_dir(save_steps, patterns=STEP_FILES) as tmp:
            for k, V in enumerate([src.V] + list(res.history)):
                save_mesh(src.with_vertices(to_out(V)), tmp / f"step_{k:04d}.obj")
    save_mesh(src.with_vertices(to_out(res.V), path=str(out)), out)
    write_report(report_path, {
        "source": str(source), "target": str(target) if target else None, "landmarks": str(landmarks),
        "output": str(out), "frame": "target" if target else "source",
        # every option of the run (the flags and the library defaults), so that it can be repeated
        "options": {**{k: v for k, v in dataclasses.asdict(opts).items() if k != "material"},
                    "material": _material_name(opts.local.material),
                    "material_constants": dataclasses.asdict(opts.local.material)},
        "seconds": res.seconds,
        "steps": [{"step": s.step, "iterations": s.iterations, "volume_change": s.volume_change,
                   "landmark_residual": s.landmark_residual, "min_area_ratio": s.min_area_ratio,
                   "collapsed_faces": s.collapsed_faces, "folded_edges": s.folded_edges, "seconds": s.seconds,
                   "energy": s.energies[-1]}
                  for s in res.steps],
        "units": "landmark_residual in SOURCE's units; volume_change relative to SOURCE's volume",
    })
    if not quiet:
        last = res.steps[-1]
        click.echo(f"{out}: {res.steps_done} steps in {res.seconds:.2f} s; volume {100 * last.volume_change:+.2f} %, "
                   f"landmarks within {last.landmark_residual:.4g} (source units)")
    return 0
