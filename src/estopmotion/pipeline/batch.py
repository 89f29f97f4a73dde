"""A whole cast at once: many characters, every pose's clean / register a task, in-process or on Dask.

:func:`plan` validates every character first (:func:`~.validate.prepare` and
:func:`~.validate.check_outputs`, nothing written); a character that fails is reported and
left out, the others go on.  :func:`run_batch` then holds every character's OUT lock in the
driver and runs a small task graph per character:

- ``template``: the template's cleanup, when the project cleans it (the pose tasks need it);
- ``pose i``: pose i's scan cleanup and its registration (the stages' own functions
  :func:`~.clean.pose_products` and :func:`~.register.register_pose`), results into
  ``OUT/.cache`` under the same content-hashed keys a serial run uses;
- ``finish``: the whole pipeline (:func:`~.run.reconstruct_held`, :func:`~.run.write_outputs_held`),
  which now finds every clean / register entry in the cache and does align, interpolate, export.

So a re-run only redoes what is missing or stale, a killed batch resumes from the finished
entries, and the results do not depend on where a task ran.  Executors: in-process, in
order (the default); a :class:`dask.distributed.LocalCluster` of ``workers`` processes bound
to 127.0.0.1 (dashboard off); or an existing Dask scheduler (inputs, OUT and the package on
a filesystem every worker shares).  Each task caps BLAS/OpenMP threads (threadpoolctl) to
its share of the cores so N workers do not oversubscribe the machine.

Tasks never raise: they return ``{"error": line}`` so one broken character (or a bug in one
pose) is reported by name while the others finish.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..animation import file_stem
from ..errors import EStopMotionError, OptionError, ProjectError
from .cache import CACHE_DIR, Cache, out_lock
from .threads import pipeline_threads
from .validate import Inputs, check_out_dir, check_outputs, prepare

PROJECT_FILE = "character.toml"
#: Seconds to wait for a ``--scheduler`` to answer before giving up with one error line.
CONNECT_TIMEOUT = 5.0
_ADDRESS = re.compile(r"^(tcp|tls)://[^\s/]+:\d+/?$")

BatchProgress = Callable[[int, int, str], None]


@dataclass(eq=False)  # compared by identity: a job holds meshes
class Job:
    """One character of a batch: where it came from, where it goes, its inputs or why it failed."""

    source: Path
    out: Path
    name: str = ""
    inputs: Inputs | None = None
    error: str | None = None
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None


def find_projects(paths: list[Path]) -> list[Path]:
    """The project files named by ``paths``: files as given; a folder holding ``character.toml`` is that
    project; any other folder stands for every ``*/character.toml`` and ``*.toml`` directly inside it.

    Raises :class:`ProjectError` for a path that does not exist or a folder with no project.
    """
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise ProjectError("project file not found", str(p))
        if p.is_dir() and not (p / PROJECT_FILE).is_file():
            inside = sorted(p.glob(f"*/{PROJECT_FILE}")) + sorted(p.glob("*.toml"))
            if not inside:
                raise ProjectError(f"is a folder with no {PROJECT_FILE} and no sub-folder holding one", str(p))
            found += inside
        else:
            found.append(p / PROJECT_FILE if p.is_dir() else p)
    return list(dict.fromkeys(found))


def plan(projects: list[Path], out_root: str | Path, *, per_character: bool = True) -> list[Job]:
    """Validate every project before any work; ``per_character``: each into ``out_root/<name>/``.

    Never raises for one character's problem: its :attr:`Job.error` holds the one line that
    names the file.  Two characters with the same output folder: the second fails.
    """
    out_root = Path(out_root)
    check_out_dir(out_root)
    jobs: list[Job] = []
    seen: dict[str, Job] = {}
    for src in projects:
        job = Job(Path(src), out_root)
        jobs.append(job)
        try:
            inputs = prepare(src)
            job.inputs, job.name = inputs, inputs.project.name
            if per_character:
                job.out = out_root / file_stem(inputs.project.name)
            key = os.path.realpath(job.out)
            if key in seen:
                raise ProjectError(f"character '{job.name}' would write into {job.out}, as {seen[key].source} does: "
                                   "give one of them another [character] name", str(src))
            check_outputs(inputs, job.out)
            seen[key] = job
        except EStopMotionError as exc:
            job.error, job.inputs = str(exc), None
    return jobs


# ----------------------------------------------------------------------------------------
# tasks (module-level functions: Dask pickles them by reference)


def _guard(fn: Callable[[], dict]) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        return {**fn(), "seconds": time.perf_counter() - t0, "cpu": time.process_time() - c0}
    except EStopMotionError as exc:
        return {"error": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a bug in one task must not stop the batch
        if os.environ.get("ESTOPMOTION_DEBUG"):
            raise
        return {"error": f"internal error: {type(exc).__name__}: {exc} (set ESTOPMOTION_DEBUG=1 for a traceback)"}


def _ctx(inputs: Inputs, out: str | Path):
    from .stage import RunContext

    return RunContext(inputs, Path(out), Cache(out))


def task_template(inputs: Inputs, out: str, blas: int | None) -> dict:
    """The template's cleanup into ``OUT/.cache`` (only when the project cleans the template)."""
    def work() -> dict:
        from .clean import clean_one

        proj = inputs.project
        with pipeline_threads(blas):
            clean_one(_ctx(inputs, out), "template", inputs.template, proj.template, inputs.options.get("clean"))
        return {"done": f"{proj.name}: template cleaned"}
    return _guard(work)


def task_pose(inputs: Inputs, out: str, i: int, blas: int | None, *after: dict) -> dict:
    """Pose ``i``'s cleanup and registration into ``OUT/.cache`` (the keys of a serial run)."""
    def work() -> dict:
        from .clean import pose_products
        from .register import needs_neighbour, register_pose

        failed = [d for d in after if "error" in d]
        if failed:
            return failed[0]
        with pipeline_threads(blas):
            ctx = _ctx(inputs, out)
            p = pose_products(ctx, i)
            if needs_neighbour(inputs.project, i, p["pair"], p["scan_key"], p["template_key"]):
                # carried landmarks need the neighbour's registration: the finishing task registers it
                return {"done": f"{inputs.project.name}: {inputs.project.poses[i].name} carried (registered last)"}
            _, _, reused = register_pose(ctx, i, p["template"], p["template_key"], p["scan"], p["scan_key"], p["pair"])
        pose = inputs.project.poses[i].name
        return {"done": f"{inputs.project.name}: {pose} registered" + (" (cached)" if reused else "")}
    return _guard(work)


def task_finish(inputs: Inputs, out: str, blas: int | None, *after: dict) -> dict:
    """Align, interpolate and export one character (clean / register come from the cache)."""
    def work() -> dict:
        from .run import reconstruct_held, write_outputs_held

        failed = [d for d in after if "error" in d]
        if failed:
            return failed[0]
        with pipeline_threads(blas):
            anim = reconstruct_held(inputs, out)
            manifest = write_outputs_held(inputs, anim, out)
        return {"done": f"{inputs.project.name}: exported", "frames": int(len(anim.frames)),
                "method": anim.method, "reused": [s for s, c in anim.cached.items() if c],
                "poses": [(p.name, p.hausdorff, p.landmark_residual) for p in anim.poses],
                "warnings": list(anim.warnings) + list(manifest.get("warnings", [])),
                "files": list(manifest["files"])}
    return _guard(work)


@dataclass(frozen=True)
class Task:
    """One node of the batch graph: ``fn(*args, *results of deps)``."""

    id: str
    job: int
    fn: Callable
    args: tuple
    deps: tuple[str, ...] = ()
    label: str = ""


def graph(jobs: list[Job], blas: int | None) -> list[Task]:
    """The tasks of every valid job, each after its dependencies (a topological order)."""
    tasks: list[Task] = []
    for j, job in enumerate(jobs):
        if not job.ok:
            continue
        inp, out, proj = job.inputs, str(job.out), job.inputs.project
        first: tuple[str, ...] = ()
        if proj.clean is not None and proj.clean_template:
            tasks.append(Task(f"{j}/template", j, task_template, (inp, out, blas), label=f"{proj.name}: clean template"))
            first = (f"{j}/template",)
        poses = []
        for i in range(len(proj.poses)):
            tasks.append(Task(f"{j}/pose{i}", j, task_pose, (inp, out, i, blas), first,
                              label=f"{proj.name}: register {proj.poses[i].name}"))
            poses.append(f"{j}/pose{i}")
        tasks.append(Task(f"{j}/finish", j, task_finish, (inp, out, blas), tuple(poses),
                          label=f"{proj.name}: interpolate and export"))
    return tasks


# ----------------------------------------------------------------------------------------
# executors


def _run_inline(tasks: list[Task], progress: BatchProgress) -> dict[str, dict]:
    results: dict[str, dict] = {}
    for k, t in enumerate(tasks):
        progress(k, len(tasks), t.label)
        results[t.id] = t.fn(*t.args, *(results[d] for d in t.deps))
        progress(k + 1, len(tasks), results[t.id].get("done") or results[t.id].get("error", ""))
    return results


def _run_dask(client, tasks: list[Task], progress: BatchProgress) -> dict[str, dict]:
    from dask.distributed import as_completed

    import uuid

    run = uuid.uuid4().hex  # task keys unique on a scheduler other drivers may share
    scattered: dict[int, object] = {}
    futures: dict[str, object] = {}
    for t in tasks:
        if t.job not in scattered:  # one copy of a character's inputs to the cluster, not one per task
            scattered[t.job] = client.scatter(t.args[0], hash=False)
        args = (scattered[t.job], *t.args[1:])
        futures[t.id] = client.submit(t.fn, *args, *(futures[d] for d in t.deps), key=f"estopmotion-{run}-{t.id}",
                                      pure=False, retries=0, priority=1 if t.fn is task_finish else 0)
    # a character's finish (the longest task) runs as soon as its poses are done, before other
    # characters' poses: the longest-first order that leaves the least idle time at the end
    ids = {f.key: tid for tid, f in futures.items()}
    progress(0, len(tasks), "submitted")
    done = 0
    results: dict[str, dict] = {}
    for fut in as_completed(list(futures.values())):
        done += 1
        try:
            res = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker died (KilledWorker) or similar
            res = {"error": f"a Dask worker failed on this task: {type(exc).__name__}: {exc}"}
        results[ids[fut.key]] = res
        progress(done, len(tasks), res.get("done") or res.get("error", ""))
    return results


def check_address(address: str) -> str:
    """A ``--scheduler`` address ``tcp://HOST:PORT`` (or ``tls://``); raises :class:`OptionError`."""
    if not _ADDRESS.match(address):
        raise OptionError(f"--scheduler {address!r} is not a Dask scheduler address: give tcp://HOST:PORT")
    return address


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator:
    """A :class:`dask.distributed.Client`: on a new LocalCluster of ``workers`` processes bound to
    127.0.0.1 with the dashboard off, or on the scheduler at ``scheduler``.

    Raises :class:`OptionError` when dask.distributed is missing or the scheduler does not
    answer within :data:`CONNECT_TIMEOUT` seconds.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise OptionError("--workers/--scheduler need dask.distributed: pip install 'distributed==2026.11.0'") from None
    import logging

    if scheduler is not None:
        check_address(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise OptionError(f"--scheduler {scheduler}: no Dask scheduler answered within {CONNECT_TIMEOUT:g} s "
                              f"({type(exc).__name__}); start one (`dask scheduler`) or check the address") from None
        try:
            yield client
        finally:
            client.close()
        return
    with _forkserver():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@contextlib.contextmanager
def _forkserver() -> Iterator[None]:
    """Start the LocalCluster's workers from a forkserver that preloaded the pipeline (:mod:`._preload`).

    Dask's default starts each worker with ``spawn``: a fresh interpreter that imports the
    registration and export stack again on its first task.  Forked from a server that
    imported it once, the workers share those pages and skip that CPU.  The server starts
    from this process's environment after Dask's nanny set ``OMP_NUM_THREADS=1`` and friends.
    """
    import multiprocessing

    import dask
    from distributed.utils import get_mp_context

    if "forkserver" not in multiprocessing.get_all_start_methods():
        yield
        return
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        get_mp_context()  # dask sets its own preload on the first call; ours replaces it (before the server starts)
        multiprocessing.get_context("forkserver").set_forkserver_preload(["distributed", "estopmotion.pipeline._preload"])
        yield


def blas_threads(workers: int | None) -> int | None:
    """BLAS/OpenMP threads per task: the cores shared out among ``workers`` processes (None: in-process)."""
    if not workers:
        return None
    return max(1, (os.cpu_count() or 1) // workers)


def run_batch(jobs: list[Job], *, workers: int | None = None, scheduler: str | None = None, fresh: bool = False,
              progress: BatchProgress | None = None, client=None) -> list[Job]:
    """Run every valid job (see the module notes); fills :attr:`Job.summary` or :attr:`Job.error`.

    ``workers``: start a LocalCluster of that many processes; ``scheduler``: use that Dask
    scheduler; neither: in this process, in order.  ``fresh``: drop each character's cache
    first.  ``client``: a :class:`dask.distributed.Client` already connected (from
    :func:`dask_client`, e.g. started while the jobs were validated); ``workers`` then only
    sets each task's thread share.  Returns ``jobs``.
    """
    if workers is not None and workers < 1:
        raise OptionError(f"--workers {workers}: give at least 1 worker process")
    if workers is not None and scheduler is not None:
        raise OptionError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    progress = progress or (lambda done, total, message="": None)
    if scheduler is not None:
        check_address(scheduler)
    with contextlib.ExitStack() as stack:
        if client is None and (workers is not None or scheduler is not None):  # connect first: a dead scheduler writes nothing
            client = stack.enter_context(dask_client(workers, scheduler))
        for job in jobs:
            if not job.ok:
                continue
            try:  # one run per OUT; a locked OUT fails that character only
                stack.enter_context(out_lock(job.out))
            except EStopMotionError as exc:
                job.error, job.inputs = str(exc), None
                continue
            if fresh and (job.out / CACHE_DIR).exists():
                shutil.rmtree(job.out / CACHE_DIR)
        if not any(j.ok for j in jobs):
            return jobs
        if client is None:
            results = _run_inline(graph(jobs, None), progress)
        else:
            results = _run_dask(client, graph(jobs, blas_threads(workers) if workers else None), progress)
    for j, job in enumerate(jobs):
        if job.ok:
            res = results.get(f"{j}/finish", {"error": "did not finish"})
            if "error" in res:
                job.error = res["error"]
            else:
                job.summary = res
    return jobs
