"""`estopmotion init` and `estopmotion reconstruct`: a character project end to end."""
from __future__ import annotations

from pathlib import Path

import click

from ._common import OUT_DIR, PATH, progress_bar, quiet_option


@click.command()
@click.argument("directory", type=click.Path(file_okay=False, path_type=Path))
@click.option("--template", "-t", type=PATH, required=True, help="The template scan (clean, textured if possible).")
@click.option("--poses", "-p", type=PATH, multiple=True, required=True,
              help="Key-pose scans in animation order: --poses P1 P2 P3 ...")
@click.argument("more_poses", nargs=-1, type=PATH, metavar="[P2 P3 ...]")
@click.option("--landmarks", "-l", type=PATH, multiple=True,
              help="Landmark file per pose (template -> pose), repeat once per pose, same order.")
@click.option("--name", default=None, help="Character name (default: the template's file name).")
@click.option("--force", is_flag=True, help="Overwrite an existing character.toml.")
def init(directory: Path, template: Path, poses: tuple[Path, ...], more_poses: tuple[Path, ...],
         landmarks: tuple[Path, ...], name: str | None, force: bool) -> int:
    """Write a commented DIRECTORY/character.toml for a template and its key-pose scans."""
    from ..project import load_project, write_project

    all_poses = [*poses, *more_poses]
    lms = list(landmarks)
    # `--landmarks L1 L2`: the extra files land among the positional poses; route them back
    extra_lm = [p for p in all_poses if p.name.endswith(".json")]
    if extra_lm:
        all_poses = [p for p in all_poses if not p.name.endswith(".json")]
        lms += extra_lm
    dest = write_project(directory, template, all_poses, landmarks=lms or None, name=name, overwrite=force)
    proj = load_project(dest, check_options=False)
    click.echo(f"wrote {dest}: template {proj.template.name}, {len(proj.poses)} key poses")
    missing = [p.name for p in proj.poses if p.landmarks is None]
    if missing:
        click.echo(f"note: no landmark file yet for {', '.join(missing)}: reconstruct needs one per pose "
                   "(6-15 template -> scan pairs work best; see docs/tutorial.md)")
    click.echo(f"next: estopmotion reconstruct {dest} --out {directory / 'out'}")
    return 0


@click.command()
@click.argument("projects", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="PROJECT...")
@click.option("--out", "out", type=OUT_DIR, required=True,
              help="Output folder (created; its .cache/ makes re-runs fast).  Several projects, or a folder of "
                   "projects: each character into OUT/<name>/.")
@click.option("--fresh", is_flag=True, help="Ignore cached stage results and recompute everything.")
@click.option("--workers", type=int, default=None,
              help="Run the poses' clean/register tasks on a local Dask cluster of N processes (127.0.0.1 only; "
                   "default: in this process, one after another).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run the tasks on an existing Dask cluster (inputs and OUT on a filesystem its workers share; "
                   "see docs/batch.md).")
@quiet_option
def reconstruct(projects: tuple[Path, ...], out: Path, fresh: bool, workers: int | None, scheduler: str | None,
                quiet: bool) -> int:
    """Register the template onto every key pose, interpolate, and export GLB/OBJ/USD, previews and a report.

    PROJECT is a character.toml (or a folder holding one); several of them, or a folder of
    project folders, make a batch: every character into OUT/<name>/, a failing one reported
    and the others finished (exit code 2 when any failed).  Everything is validated before
    any work; nothing is written into OUT for a character that fails validation.
    """
    from ..errors import ProjectError

    for p in projects:  # the commonest mistake answered before the pipeline (numpy, SciPy) is even imported
        if not p.exists():
            raise ProjectError("project file not found", str(p))
    from ..pipeline.batch import find_projects

    files = find_projects(list(projects))
    single = len(projects) == 1 and len(files) == 1 and (projects[0].is_file()
                                                        or (projects[0] / "character.toml").is_file())
    if single and workers is None and scheduler is None:
        return run_project(files[0], out, fresh=fresh, quiet=quiet)
    return run_batch_cli(files, out, per_character=not single, fresh=fresh, workers=workers, scheduler=scheduler,
                         quiet=quiet)


def run_batch_cli(files: list[Path], out: Path, *, per_character: bool, fresh: bool, workers: int | None,
                  scheduler: str | None, quiet: bool) -> int:
    """Validate every character, run the batch (one progress bar), then one line per character."""
    from concurrent.futures import ThreadPoolExecutor

    from ..errors import OptionError
    from ..pipeline import batch

    if workers is not None and workers < 1:
        raise OptionError(f"--workers {workers}: give at least 1 worker process")
    if scheduler is not None:
        batch.check_address(scheduler)
    cluster = starting = None
    timeline = batch.Timeline.from_env()  # ESTOPMOTION_TIMELINE: the phases and tasks' clocks (bench/batch.py)
    tl = timeline or batch.Timeline()
    if workers is not None or scheduler is not None:  # the cluster starts while the characters are validated
        cluster = batch.dask_client(workers, scheduler)

        def start():
            client = cluster.__enter__()
            tl.mark("cluster")
            return client
        starting = ThreadPoolExecutor(1).submit(start)
    try:
        jobs = batch.plan(files, out, per_character=per_character)
        tl.mark("planned")
        invalid = [j for j in jobs if not j.ok]
        for job in invalid:  # reported before any work
            click.echo(f"error: {_who(job)}: {job.error}", err=True)
        # a scheduler must answer before any work; a local cluster still starting: the driver starts the tasks
        client = starting if workers is not None else starting.result() if starting is not None else None
        if len(invalid) < len(jobs):
            with progress_bar(f"batch ({len(jobs) - len(invalid)} characters)", quiet) as cb:
                batch.run_batch(jobs, workers=workers, scheduler=scheduler, fresh=fresh, progress=cb, client=client,
                                timeline=timeline)
    finally:
        if starting is not None and starting.exception() is None:
            cluster.__exit__(None, None, None)
        tl.mark("closed")
        tl.write()
    for job in jobs:
        if job.ok and not quiet:
            s = job.summary
            reused = f"; reused from cache: {', '.join(s['reused'])}" if s["reused"] else ""
            click.echo(f"{job.name}: {len(s['poses'])} key poses -> {s['frames']} frames ({s['method']}){reused}; "
                       f"wrote {job.out}/")
            for w in s["warnings"]:
                click.echo(f"  warning: {w}")
        elif not job.ok and job not in invalid:
            click.echo(f"error: {_who(job)}: {job.error}", err=True)
    n_failed = sum(not j.ok for j in jobs)
    if not quiet:
        click.echo(f"batch: {len(jobs) - n_failed} of {len(jobs)} characters done into {out}/"
                   + (f"; {n_failed} failed" if n_failed else ""))
    return 2 if n_failed else 0


def _who(job) -> str:
    return f"character '{job.name}' ({job.source})" if job.name else str(job.source)


def run_project(project: Path, out: Path, *, fresh: bool = False, quiet: bool = False, label: str | None = None) -> int:
    """Shared by `reconstruct` and `demo`: validate, run, summarise."""
    import shutil

    from .. import pipeline

    pipeline.check_out_dir(out)
    inputs = pipeline.prepare(project)  # every check before any work or write
    pipeline.check_outputs(inputs, out)  # and nothing of the user's can be overwritten or deleted

    def bars(stage: str):
        return progress_bar(stage, quiet)

    with pipeline.out_lock(out):  # one run per OUT, from the cache reset to the manifest
        if fresh and (out / pipeline.CACHE_DIR).exists():
            shutil.rmtree(out / pipeline.CACHE_DIR)
        anim = pipeline.reconstruct(inputs, out, progress=bars)
        manifest = pipeline.write_outputs(inputs, anim, out, progress=bars)
    if not quiet:
        proj = inputs.project
        reused = [s for s, c in anim.cached.items() if c]
        click.echo(f"{label or proj.name}: {len(proj.poses)} key poses -> {len(anim.frames)} frames "
                   f"({anim.method}, {proj.export.fps:g} fps, hold {proj.export.hold})"
                   + (f"; reused from cache: {', '.join(reused)}" if reused else ""))
        for p in anim.poses:
            h = "–" if p.hausdorff is None else f"{p.hausdorff:.4g}"
            lr = "–" if p.landmark_residual is None else f"{p.landmark_residual:.4g}"
            click.echo(f"  {p.name}: Hausdorff {h}, landmark residual {lr} (unit box)")
        for w in list(anim.warnings) + list(manifest.get("warnings", [])):
            click.echo(f"  warning: {w}")
        shown = [f for f in manifest["files"] if not f.startswith("obj/")]
        n_obj = sum(1 for f in manifest["files"] if f.startswith("obj/") and f.endswith(".obj"))
        click.echo(f"wrote {out}/: " + ", ".join(shown) + (f", obj/ ({n_obj} frames)" if n_obj else ""))
    return 0
