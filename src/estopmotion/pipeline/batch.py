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
#: Environment variable naming a JSON file the CLI writes the batch's :class:`Timeline` into (bench/batch.py).
TIMELINE_ENV = "ESTOPMOTION_TIMELINE"


@dataclass
class Timeline:
    """When a batch's phases happened and where each task ran: what ``bench/batch.py`` prints as a Gantt table.

    ``marks``: phase name -> epoch seconds (``process``: the driver's start, ``planned``,
    ``cluster``: the cluster answering, ``submitted``, ``tasks done``, ``closed``);
    ``tasks``: task id -> label, deps and the task's own clock (start, end, seconds, CPU
    seconds, pid; see :func:`_guard`); ``workers``: pid -> process start and preload seconds.
    """

    path: Path | None = None
    marks: dict = field(default_factory=dict)
    tasks: dict = field(default_factory=dict)
    workers: dict = field(default_factory=dict)

    @classmethod
    def from_env(cls) -> Timeline | None:
        """A timeline to write into ``$ESTOPMOTION_TIMELINE``, or None when it is not set."""
        path = os.environ.get(TIMELINE_ENV)
        if not path:
            return None
        tl = cls(Path(path))
        tl.marks["process"] = _process_start()
        return tl

    def mark(self, name: str) -> None:
        self.marks[name] = time.time()

    def record(self, tasks: list[Task], results: dict[str, dict]) -> None:
        keep = ("start", "end", "seconds", "cpu", "pid", "steps")
        for t in tasks:
            res = results.get(t.id, {})
            self.tasks[t.id] = {"label": t.label, "deps": list(t.deps), "error": res.get("error"),
                                **{k: res[k] for k in keep if k in res}}

    def write(self) -> None:
        if self.path is not None:
            from ..fileio import write_json_atomic

            write_json_atomic(self.path, {"marks": self.marks, "tasks": self.tasks, "workers": self.workers})


def _process_start() -> float:
    """This process's start (epoch seconds), from psutil when it is there, else now."""
    try:
        import psutil

        return psutil.Process().create_time()
    except Exception:  # noqa: BLE001 - instrumentation only
        return time.time()


def _parent_start() -> float | None:
    try:
        import psutil

        return psutil.Process().parent().create_time()
    except Exception:  # noqa: BLE001 - instrumentation only
        return None


def worker_info() -> dict:
    """Where a worker process stands (run on each worker by :func:`run_batch` for the timeline)."""
    import sys

    pre = sys.modules.get("estopmotion.pipeline._preload")
    return {"pid": os.getpid(), "started": _process_start(), "preload_seconds": getattr(pre, "SECONDS", None),
            "preload_done": getattr(pre, "DONE", None), "forkserver_started": _parent_start(),
            "estopmotion": str(Path(__file__).resolve().parents[1])}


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
    """``fn()`` plus when and where it ran: ``start`` / ``end`` (epoch s), ``seconds``, ``cpu`` (CPU
    seconds of this process and the children it waited for, e.g. ffmpeg: less sensitive to the
    machine's load than wall time), ``pid``."""
    w0, t0, c0 = time.time(), time.perf_counter(), _cpu()

    def clock() -> dict:
        return {"start": w0, "end": time.time(), "seconds": time.perf_counter() - t0, "cpu": _cpu() - c0,
                "pid": os.getpid()}
    try:
        res = fn()
    except EStopMotionError as exc:
        res = {"error": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a bug in one task must not stop the batch
        if os.environ.get("ESTOPMOTION_DEBUG"):
            raise
        res = {"error": f"internal error: {type(exc).__name__}: {exc} (set ESTOPMOTION_DEBUG=1 for a traceback)"}
    return {**res, **clock()}


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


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


def _failed(after: tuple[dict, ...]) -> dict | None:
    return next((d for d in after if "error" in d), None)


def task_pose(inputs: Inputs, out: str, i: int, blas: int | None, *after: dict) -> dict:
    """Pose ``i``'s cleanup and registration into ``OUT/.cache`` (the keys of a serial run)."""
    def work() -> dict:
        from .clean import pose_products
        from .register import needs_neighbour, register_pose

        if (failed := _failed(after)) is not None:
            return failed
        with pipeline_threads(blas):
            ctx = _ctx(inputs, out)
            p = pose_products(ctx, i)
            if needs_neighbour(inputs.project, i, p["pair"], p["scan_key"], p["template_key"]):
                # carried landmarks need the neighbour's registration: a later task registers it
                return {"done": f"{inputs.project.name}: {inputs.project.poses[i].name} carried (registered last)"}
            _, _, reused = register_pose(ctx, i, p["template"], p["template_key"], p["scan"], p["scan_key"], p["pair"])
        pose = inputs.project.poses[i].name
        return {"done": f"{inputs.project.name}: {pose} registered" + (" (cached)" if reused else ""),
                "stage": "register", "reused": reused}
    return _guard(work)


def task_stage(inputs: Inputs, out: str, stage: str, blas: int | None, *after: dict) -> dict:
    """One reconstruct stage of one character (``analyse``, ``interpolate``, or ``register`` for carried
    poses) into ``OUT/.cache``, the stages before it read from the cache (:func:`~.run.run_stage_held`)."""
    def work() -> dict:
        from .run import run_stage_held

        if (failed := _failed(after)) is not None:
            return failed
        with pipeline_threads(blas):
            reused = run_stage_held(inputs, out, stage)
        return {"done": f"{inputs.project.name}: {stage}" + (" (cached)" if reused else ""), "stage": stage,
                "reused": reused}
    return _guard(work)


def task_export(inputs: Inputs, out: str, step: str, blas: int | None, *after: dict) -> dict:
    """One export step (GLB, OBJ, USD, previews: not the report) of one character into OUT, the
    animation read from the cache; its manifest entry goes to the character's ``finish``."""
    def work() -> dict:
        from .export import run_step
        from .run import reconstruct_held

        if (failed := _failed(after)) is not None:
            return failed
        with pipeline_threads(blas):
            anim = reconstruct_held(inputs, out, extras=False)  # GLB/OBJ/USD/previews never read the analysis
            entry, ran = run_step(_ctx(inputs, out), anim, step)
        return {"done": f"{inputs.project.name}: {step} written" + ("" if ran else " (unchanged)"), "step": step,
                "entry": entry, "ran": ran}
    return _guard(work)


def task_report_part(inputs: Inputs, out: str, names: tuple[str, ...], blas: int | None, *after: dict) -> dict:
    """Pieces of one character's report.html (:data:`~estopmotion.export.report.PARTS`: the matplotlib
    figures) rendered beside the other export steps; ``finish`` puts them in place.  No parts
    when the export is unchanged (``finish`` then writes no report; a part it lacks it renders)."""
    def work() -> dict:
        from ..export.report import part
        from .export import unchanged
        from .run import reconstruct_held

        if (failed := _failed(after)) is not None:
            return failed
        with pipeline_threads(blas):
            anim = reconstruct_held(inputs, out, extras=False)  # the figures never read the analysis
            ctx = _ctx(inputs, out)
            if unchanged(ctx, anim):
                return {"done": f"{inputs.project.name}: report unchanged", "parts": {}}
            ex = inputs.project.export
            parts = {n: part(n, anim, Path(out), ex) for n in names}
        return {"done": f"{inputs.project.name}: report {', '.join(names)} rendered", "parts": parts}
    return _guard(work)


def _reused(anim, after: tuple[dict, ...]) -> None:
    """What this batch's own tasks computed is not "reused from the cache" in the finishing task."""
    for d in after:
        if "stage" in d:
            anim.cached[d["stage"]] = bool(anim.cached.get(d["stage"], True) and d["reused"])


def task_finish(inputs: Inputs, out: str, blas: int | None, *after: dict) -> dict:
    """The rest of one character: align, interpolate, export (clean / register and whatever the tasks
    before it wrote come from the cache), report.html and manifest.json last."""
    def work() -> dict:
        from .run import reconstruct_held, write_outputs_held

        if (failed := _failed(after)) is not None:
            return failed
        steps = {d["step"]: (d["entry"], d["ran"]) for d in after if "step" in d}
        parts = {k: v for d in after for k, v in d.get("parts", {}).items()}
        with pipeline_threads(blas):
            anim = reconstruct_held(inputs, out)
            _reused(anim, after)
            if parts:
                from ..export.report import PARTS_KEY

                anim.extras[PARTS_KEY] = parts
            manifest = write_outputs_held(inputs, anim, out, export_steps=steps)
        return {"done": f"{inputs.project.name}: exported", "frames": int(len(anim.frames)),
                "method": anim.method, "reused": [s for s, c in anim.cached.items() if c],
                "poses": [(p.name, p.hausdorff, p.landmark_residual) for p in anim.poses],
                "warnings": list(anim.warnings) + list(manifest.get("warnings", [])),
                "files": list(manifest["files"]),
                "steps": {**{k: float(v) for k, v in anim.timings.items() if k not in ("clean", "register", "export")},
                          **{f"export {k}": float(v.get("seconds", 0.0)) for k, v in manifest["steps"].items()}}}
    return _guard(work)


@dataclass(frozen=True)
class Task:
    """One node of the batch graph: ``fn(*args, *results of deps)``; ``cost``: its estimated CPU seconds."""

    id: str
    job: int
    fn: Callable
    args: tuple
    deps: tuple[str, ...] = ()
    label: str = ""
    cost: float = 0.0


def estimate(kind: str, inputs: Inputs) -> float:
    """Rough CPU seconds of one task of a character, from its size: only their order matters (priorities).

    Fitted on bench/batch.py's cast (docs/benchmarks.md, "Batch scaling"): a pose's
    registration ~0.5 s + 1 s per 10k template faces, ARAP ~0.05 s per frame and 10k faces,
    previews ~0.1 s per frame, the report ~2 s of matplotlib and distortions (the ``report
    registration`` / ``report interpolation`` tasks most of it; ``assemble``: the rest).
    """
    f = inputs.template.n_faces / 1e4
    st = inputs.project.interpolate
    k = (len(inputs.project.poses) - 1) * (st.frames + 1) + 1
    per = {"template": 2.0 * f, "pose": 0.5 + f, "register": 0.1, "analyse": 0.2 + f, "interpolate": 0.05 * k * f,
           "glb": 0.1, "obj": 0.1 + 0.01 * k * f, "usd": 0.1, "preview": 0.3 + 0.1 * k, "report": 2.0 + f}
    parts = {"report registration": 0.4 + 0.4 * f, "report interpolation": 0.6 + 0.03 * k * f}  # the rest assembles
    if kind == "finish":  # everything after the poses in one task
        return sum(v for n, v in per.items() if n not in ("template", "pose", "register"))
    if kind == "assemble":  # the report without the figures other tasks rendered
        return per["report"] - sum(parts.values())
    return parts.get(kind, per.get(kind, 0.1))


def graph(jobs: list[Job], blas: int | None, *, split: bool = False) -> list[Task]:
    """The tasks of every valid job, each after its dependencies (a topological order).

    ``split`` (a cluster): after the poses, ``analyse`` and ``interpolate`` side by side, then
    every export step but the report side by side (after ``interpolate`` only: their files do
    not read the analysis, so they run beside ``analyse``) and the report's figures in two
    tasks (:data:`REPORT_TASKS`), then ``finish`` (report.html from those pieces, manifest),
    so that the two workers share one character's tail instead of one of them doing it alone.
    Without it (in-process) one ``finish`` does all that: no task reads the cache twice.
    """
    tasks: list[Task] = []
    for j, job in enumerate(jobs):
        if not job.ok:
            continue
        inp, out, proj = job.inputs, str(job.out), job.inputs.project

        def add(name: str, fn: Callable, args: tuple, deps: tuple[str, ...], label: str, kind: str) -> str:
            tasks.append(Task(f"{j}/{name}", j, fn, (inp, out, *args, blas), deps, f"{proj.name}: {label}",
                              estimate(kind, inp)))
            return f"{j}/{name}"
        first: tuple[str, ...] = ()
        if proj.clean is not None and proj.clean_template:
            first = (add("template", task_template, (), (), "clean template", "template"),)
        poses = tuple(add(f"pose{i}", task_pose, (i,), first, f"register {p.name}", "pose")
                      for i, p in enumerate(proj.poses))
        if not split:
            add("finish", task_finish, (), poses, "interpolate and export", "finish")
            continue
        registered = poses
        if getattr(proj, "register_landmarks", "given") == "carry":  # carried poses register after their neighbour
            registered = (add("register", task_stage, ("register",), poses, "register carried poses", "register"),)
        stages = tuple(add(st, task_stage, (st,), registered, st, st) for st in ("analyse", "interpolate"))
        steps = tuple(add(step, task_export, (step,), stages[1:], f"write {step}", step)  # beside analyse
                      for step in _export_steps(proj) if step != "report")
        parts = tuple(add(f"report-{kind}", task_report_part, (names,), stages[1:], f"report {kind}", f"report {kind}")
                      for kind, names in REPORT_TASKS)
        add("finish", task_finish, (), poses + stages + steps + parts, "report and manifest", "assemble")
    return tasks


#: The report's heavy parts (:data:`~estopmotion.export.report.PARTS`) as two tasks of about equal
#: CPU (cheburashka 13k faces: ~1.2 and ~1.4 s): the registration's figures (fit maps, energy
#: plot) and the Interpolation section (per-frame distortions, their plots and tables).
REPORT_TASKS = (("registration", ("fit", "energy")), ("interpolation", ("distortion",)))


def _export_steps(proj) -> list[str]:
    from ..export import export_steps

    return list(export_steps(proj.export.formats, proj.export.preview))


def _children(tasks: list[Task]) -> dict[str, list[str]]:
    kids: dict[str, list[str]] = {t.id: [] for t in tasks}
    for t in tasks:
        for d in t.deps:
            kids[d].append(t.id)
    return kids


def priorities(tasks: list[Task]) -> dict[str, int]:
    """Each task's longest estimated path to the end of the batch (ms): the critical-path order a
    free worker should take ready tasks in (the longest chains of work start first)."""
    kids = _children(tasks)
    cost = {t.id: t.cost for t in tasks}
    tail: dict[str, float] = {}
    for t in reversed(tasks):  # a topological order, reversed: every child first
        tail[t.id] = cost[t.id] + max((tail[k] for k in kids[t.id]), default=0.0)
    return {tid: int(1000 * v) for tid, v in tail.items()}


# ----------------------------------------------------------------------------------------
# executors


def _run_inline(tasks: list[Task], progress: BatchProgress) -> dict[str, dict]:
    results: dict[str, dict] = {}
    for k, t in enumerate(tasks):
        progress(k, len(tasks), t.label)
        results[t.id] = t.fn(*t.args, *(results[d] for d in t.deps))
        progress(k + 1, len(tasks), results[t.id].get("done") or results[t.id].get("error", ""))
    return results


def _slots(client) -> int:
    """Task slots of the cluster: its workers' threads (as the client last heard; at least 1)."""
    workers = client.scheduler_info().get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


def _run_dask(client, tasks: list[Task], progress: BatchProgress) -> dict[str, dict]:
    """Run ``tasks`` on the cluster as a list schedule: whenever a slot is free, the ready task with the
    longest estimated path to the end (:func:`priorities`) goes to the scheduler, which gives it to
    the free worker.  The driver holds the rest back, so no worker queues work another one could do.

    ``client`` may be a :class:`concurrent.futures.Future` of the client (a local cluster still
    starting, or failed to start: raised here, before any work): until it is up the driver runs
    the cheapest ready task itself, one at a time in a thread, instead of waiting idle (the same
    functions and cache keys; :func:`~.threads.pipeline_threads` sets the BLAS counts from that
    thread too, so the bytes are the serial run's).
    """
    import queue
    import uuid
    from concurrent.futures import Future, ThreadPoolExecutor

    run = uuid.uuid4().hex  # task keys unique on a scheduler other drivers may share
    prio, kids = priorities(tasks), _children(tasks)
    by_id = {t.id: t for t in tasks}
    waiting = {t.id: set(t.deps) for t in tasks}
    ready = [t.id for t in tasks if not t.deps]
    results: dict[str, dict] = {}
    done_q: queue.Queue = queue.Queue()  # (task id, or None for the starting cluster; finished future)
    starting = client if isinstance(client, Future) else None
    if starting is not None and starting.done():  # up already (or failed: raised here, before any work)
        client, starting = starting.result(), None
    client = None if starting is not None else client
    scattered: dict[int, object] = {}
    on_cluster = 0
    inline = ThreadPoolExecutor(1, thread_name_prefix="estopmotion-driver") if starting is not None else None
    inline_tid: str | None = None  # the task the driver runs itself, if any

    def scatter() -> None:
        jobs = list(dict.fromkeys(t.job for t in tasks))
        # each character's inputs on every worker once (one message), so any worker can take any task
        scattered.update(zip(jobs, client.scatter([next(t.args[0] for t in tasks if t.job == j) for j in jobs],
                                                  hash=False, broadcast=True)))

    def launch() -> None:
        nonlocal on_cluster, inline_tid
        if client is not None:
            while ready and on_cluster < _slots(client):
                tid = max(ready, key=prio.__getitem__)
                ready.remove(tid)
                t = by_id[tid]
                fut = client.submit(t.fn, scattered[t.job], *t.args[1:], *(results[d] for d in t.deps),
                                    key=f"estopmotion-{run}-{tid}", pure=False, retries=0)
                fut.add_done_callback(lambda f, tid=tid: done_q.put((tid, f)))
                on_cluster += 1
        elif inline is not None and inline_tid is None and ready:
            tid = min(ready, key=lambda k: by_id[k].cost)  # the cluster may be up any moment: a short one
            ready.remove(tid)
            t = by_id[tid]
            fut = inline.submit(t.fn, *t.args, *(results[d] for d in t.deps))
            fut.add_done_callback(lambda f, tid=tid: done_q.put((tid, f)))
            inline_tid = tid

    if starting is not None:
        starting.add_done_callback(lambda f: done_q.put((None, f)))
    else:
        scatter()
    progress(0, len(tasks), "submitted")
    try:
        while len(results) < len(tasks):
            launch()
            tid, fut = done_q.get()
            if tid is None:  # the cluster is up (or failed to start: raised here)
                client = fut.result()
                scatter()
                continue
            if tid == inline_tid:
                inline_tid = None
            else:
                on_cluster -= 1
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (KilledWorker) or similar
                res = {"error": f"a Dask worker failed on this task: {type(exc).__name__}: {exc}"}
            results[tid] = res
            for k in kids[tid]:
                waiting[k].discard(tid)
                if not waiting[k]:
                    ready.append(k)
            progress(len(results), len(tasks), res.get("done") or res.get("error", ""))
    finally:
        if inline is not None:
            inline.shutdown(wait=True)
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
    import importlib.util

    if importlib.util.find_spec("distributed") is None:  # found, not imported yet: the forkserver starts first
        raise OptionError("--workers/--scheduler need dask.distributed: pip install 'distributed==2026.11.0'") from None
    import logging

    if scheduler is not None:
        from distributed import Client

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
        from distributed import Client, LocalCluster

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


#: What the forkserver's environment sets before it imports numpy (Dask's nanny sets the same ones
#: for its workers, but only once it starts them, after the forkserver would have started).
FORKSERVER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _forkserver() -> Iterator[None]:
    """Start the LocalCluster's workers from a forkserver that preloaded the pipeline (:mod:`._preload`).

    Dask's default starts each worker with ``spawn``: a fresh interpreter that imports the
    registration and export stack again on its first task.  Forked from a server that
    imported it once, the workers share those pages and skip that CPU.  The server is started
    here, first thing (before this process imports dask.distributed and starts the
    scheduler), so its imports run on the other core while the driver validates the inputs;
    it starts with :data:`FORKSERVER_ENV` (one BLAS / OpenMP thread before numpy loads).

    The workers keep glibc's malloc defaults, as in-process, not Dask's
    ``MALLOC_TRIM_THRESHOLD_=65536``: with it glibc returns freed memory at once and stops
    adapting its mmap threshold, so every array over 128 kB is a fresh mmap; one cheburashka
    pose then took 13x the page faults and ~20 % more CPU (docs/benchmarks.md, "Batch scaling").
    """
    import multiprocessing

    fork = "forkserver" in multiprocessing.get_all_start_methods()
    if fork:
        start_forkserver()
    import dask
    import distributed  # noqa: F401 - its configuration defaults, for the keys below

    config = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}  # unset: see above
    if fork:
        config["distributed.worker.multiprocessing-method"] = "forkserver"
    with dask.config.set(config):
        yield


def start_forkserver() -> None:
    """Start multiprocessing's forkserver now, preloading dask.distributed and :mod:`._preload`
    (Dask's own first ``get_mp_context`` then finds it running and keeps it)."""
    import multiprocessing
    from multiprocessing import forkserver

    multiprocessing.get_context("forkserver").set_forkserver_preload(["distributed", "estopmotion.pipeline._preload"])
    saved = {k: os.environ.get(k) for k in FORKSERVER_ENV}
    os.environ.update(FORKSERVER_ENV)
    try:
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def blas_threads(workers: int | None) -> int | None:
    """BLAS/OpenMP threads per task: the cores shared out among ``workers`` processes (None: in-process)."""
    if not workers:
        return None
    return max(1, (os.cpu_count() or 1) // workers)


def run_batch(jobs: list[Job], *, workers: int | None = None, scheduler: str | None = None, fresh: bool = False,
              progress: BatchProgress | None = None, client=None, timeline: Timeline | None = None) -> list[Job]:
    """Run every valid job (see the module notes); fills :attr:`Job.summary` or :attr:`Job.error`.

    ``workers``: start a LocalCluster of that many processes; ``scheduler``: use that Dask
    scheduler; neither: in this process, in order.  ``fresh``: drop each character's cache
    first.  ``client``: a :class:`dask.distributed.Client` already connected (from
    :func:`dask_client`, e.g. started while the jobs were validated), or a
    :class:`concurrent.futures.Future` of one still starting (a local cluster: this process
    runs tasks until it is up); ``workers`` then only sets each task's thread share.  ``timeline``: filled with the phases and every task's clock.
    Returns ``jobs``.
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
        tl = timeline or Timeline()
        tasks = graph(jobs, None) if client is None else graph(jobs, blas_threads(workers), split=True)
        tl.mark("submitted")
        if client is None:
            results = _run_inline(tasks, progress)
        else:
            results = _run_dask(client, tasks, progress)
            if not hasattr(client, "run"):  # a future of a local cluster's client, resolved by now or soon
                client = client.result()
        tl.mark("tasks done")
        tl.record(tasks, results)
        if client is not None and timeline is not None:
            with contextlib.suppress(Exception):  # instrumentation only
                tl.workers = {str(v["pid"]): v for v in client.run(worker_info).values()}
    for j, job in enumerate(jobs):
        if job.ok:
            res = results.get(f"{j}/finish", {"error": "did not finish"})
            if "error" in res:
                job.error = res["error"]
            else:
                job.summary = res
    return jobs
