"""Stage execution: the ordered :data:`STAGES` table, :func:`reconstruct`, :func:`write_outputs`, :func:`run`.

A new stage is one module with ``run(ctx, products) -> dict`` plus one :class:`Stage` entry
here (:func:`add_stage` inserts one at run time, e.g. in a test).
"""
from __future__ import annotations

from pathlib import Path

from ..animation import Animation, PoseResult
from ..project import Project
from .cache import Cache, out_lock
from .stage import RunContext, Stage, StageProgress, no_progress
from .threads import pipeline_threads
from .validate import Inputs, check_outputs, prepare

STAGES: list[Stage] = [
    Stage("clean", "estopmotion.pipeline.clean:run", "optional cleanup of template and scans ([clean])",
          key="each mesh file's SHA-256, [clean]"),
    Stage("register", "estopmotion.pipeline.register:run", "the template onto every key pose ([register] init)",
          key="template and scan keys, landmark file SHA-256, init name, options of the init's sections"),
    Stage("align", "estopmotion.pipeline.align:run", "every pose into the first pose's frame",
          key="not cached"),
    Stage("analyse", "estopmotion.pipeline.analyse:run", "thesis 2.2 character analysis (on unless [analyse] enabled = false)",
          key="register keys, align mode, [analyse], parts file SHA-256", extras=("analysis",)),
    Stage("interpolate", "estopmotion.pipeline.interpolate:run", "in-betweens between the key poses",
          key="register keys, [interpolate], faces"),
    Stage("export", "estopmotion.pipeline.export:run", "GLB/OBJ/USD, previews, report and manifest.json",
          key="frames, faces, UVs, [export], input digests (per-step file hashes in the manifest)",
          phase="output"),
]


def add_stage(stage: Stage, *, after: str) -> None:
    """Insert ``stage`` into :data:`STAGES` after the stage named ``after``."""
    names = [s.name for s in STAGES]
    if stage.name in names:
        raise ValueError(f"stage {stage.name!r} is already in the table")
    STAGES.insert(names.index(after) + 1, stage)


def _run_phase(ctx: RunContext, phase: str, products: dict, *, extras: bool = True) -> dict:
    """Run every stage of ``phase`` in order; ``extras=False``: not those whose products only feed
    :attr:`Animation.extras` (``analyse``: the report's, no other stage reads them)."""
    for stage in STAGES:
        if stage.phase == phase and (extras or not stage.extras):
            products.update(stage.load()(ctx, products))
    return products


def _animation(ctx: RunContext, products: dict) -> Animation:
    proj = ctx.inputs.project
    interp = products["interpolation"]
    poses = []
    for pose, scan, lp, r, Va, fit in zip(proj.poses, products["scans"], products["pairs"], products["registered"],
                                          products["aligned"], products["fits"]):
        m = r["meta"]
        poses.append(PoseResult(
            name=pose.name, scan=str(pose.scan), V=r["V"], V_aligned=Va, alignment=fit,
            hausdorff=m.get("hausdorff"), chamfer=m.get("chamfer"), landmark_residual=m.get("landmark_residual"),
            energies=m.get("energies") or [], iterations=m.get("iterations"), seconds=float(m["seconds"]),
            scan_vertices=scan.n_vertices, scan_faces=scan.n_faces,
            landmarks=None if pose.landmarks is None else str(pose.landmarks),
            landmark_pairs=None if lp is None else len(lp), fit=m.get("fit") or {}, guard=m.get("guard") or {},
            face_distance=r.get("face_distance"),
        ))
    warnings = list(ctx.cache.notes) + list(ctx.warnings)
    return Animation(
        name=proj.name, template=products["template"], frames=interp["frames"], key_index=interp["key_index"],
        times=interp["times"], poses=tuple(poses), stats=interp["meta"]["stats"], method=interp["meta"]["method"],
        timings=ctx.timings, cached=ctx.cached, align=proj.interpolate.align,
        clean_reports=products["clean_reports"], warnings=tuple(dict.fromkeys(warnings)),
        template_path=str(proj.template),
        extras={k: products[k] for st in STAGES if st.phase == "reconstruct" for k in st.extras if k in products},
    )


def reconstruct(project: Project | Inputs | str | Path, out_dir: str | Path, *,
                progress: StageProgress | None = None) -> Animation:
    """Run the ``reconstruct`` stages (clean, register, align, interpolate), reusing ``out_dir/.cache``.

    Validation (:func:`prepare`) happens first; nothing is written into ``out_dir`` when it
    fails.  Holds ``out_dir``'s lock while it runs.  Returns the :class:`Animation`;
    :func:`write_outputs` writes the files.
    """
    inputs = project if isinstance(project, Inputs) else prepare(project)
    out = Path(out_dir)
    check_outputs(inputs, out)  # nothing of the user's can be lost: checked before any work or write
    with out_lock(out):
        return reconstruct_held(inputs, out, progress=progress)


def reconstruct_held(inputs: Inputs, out_dir: str | Path, *, progress: StageProgress | None = None,
                     extras: bool = True) -> Animation:
    """:func:`reconstruct` for a caller that already checked ``out_dir`` and holds its lock.

    A batch (:mod:`.batch`) holds every character's lock in its driver while the tasks run
    in worker processes, which call this.  ``extras=False``: without the stages whose products
    only feed :attr:`Animation.extras` (``analyse``), so an export step other than the report
    runs beside them (its files do not read them).
    """
    out = Path(out_dir)
    ctx = RunContext(inputs, out, Cache(out), progress or no_progress)
    with pipeline_threads():  # the same bytes whatever the core count (see .threads)
        return _animation(ctx, _run_phase(ctx, "reconstruct", {}, extras=extras))


def run_stage_held(inputs: Inputs, out_dir: str | Path, stage: str) -> bool:
    """Fill ``out_dir/.cache`` for the reconstruct stage ``stage`` alone (a batch task, :mod:`.batch`).

    Runs the stages before it (their results come from the cache) except those with
    ``extras``, whose products only feed :attr:`Animation.extras` (the report), so that
    ``analyse`` and ``interpolate`` run side by side in two processes.  Returns whether
    ``stage`` was reused from the cache.  The caller holds ``out_dir``'s lock.
    """
    names = [st.name for st in STAGES if st.phase == "reconstruct"]
    if stage not in names:
        raise ValueError(f"no reconstruct stage {stage!r}")
    ctx = RunContext(inputs, Path(out_dir), Cache(out_dir))
    products: dict = {}
    with pipeline_threads():
        for st in STAGES:
            if st.phase == "reconstruct" and (st.name == stage or not st.extras):
                products.update(st.load()(ctx, products))
            if st.name == stage:
                break
    return bool(ctx.cached.get(stage))


def write_outputs(inputs: Inputs, anim: Animation, out_dir: str | Path, *,
                  progress: StageProgress | None = None) -> dict:
    """Run the ``output`` stages (export) into ``out_dir``; returns the manifest (see :mod:`.export`)."""
    out = Path(out_dir)
    check_outputs(inputs, out)
    with out_lock(out):
        return write_outputs_held(inputs, anim, out, progress=progress)


def write_outputs_held(inputs: Inputs, anim: Animation, out_dir: str | Path, *,
                       progress: StageProgress | None = None, export_steps: dict | None = None) -> dict:
    """:func:`write_outputs` for a caller that already checked ``out_dir`` and holds its lock (see :mod:`.batch`).

    ``export_steps``: export steps other processes already wrote (:func:`.export.run_step`).
    """
    out = Path(out_dir)
    ctx = RunContext(inputs, out, Cache(out), progress or no_progress, timings=anim.timings, cached=anim.cached)
    with pipeline_threads():
        return _run_phase(ctx, "output", {"animation": anim, "export_steps": export_steps or {}})["manifest"]


def run(project: Project | str | Path, out_dir: str | Path, *,
        progress: StageProgress | None = None) -> tuple[Animation, dict]:
    """Validate, reconstruct and write everything under one lock; returns ``(animation, manifest)``."""
    inputs = prepare(project)
    check_outputs(inputs, out_dir)
    with out_lock(out_dir):
        anim = reconstruct(inputs, out_dir, progress=progress)
        return anim, write_outputs(inputs, anim, out_dir, progress=progress)
