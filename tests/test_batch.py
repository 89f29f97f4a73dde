"""A whole cast at once: `reconstruct A B ... --out DIR`, in-process, killed and resumed, on a real LocalCluster.

Tiny characters: the bundled demo fish cut to two key poses (rigid start, no in-betweens,
GLB + OBJ, no previews), twice under other names, plus a broken one.  The facts checked: the
broken character is one ``error:`` line naming its file and exit code 2 while the others
are written; a SIGKILLed batch resumes and ends with the same bytes as an uninterrupted
one; a LocalCluster of 2 worker processes on 127.0.0.1 writes the same bytes as the serial
run; a scheduler that does not answer is one error line within seconds.

"The same bytes": every exported file except ``report.html`` and ``manifest.json``, which
record how long each stage took, and every cached clean / register / interpolate array.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from estopmotion.cli import main
from estopmotion.demo import demo_dir

SRC = Path(__file__).resolve().parents[1] / "src"
TIMED = {"report.html", "manifest.json"}


def _character(root: Path, name: str, poses: tuple[int, ...]) -> Path:
    """The demo fish as character ``name`` with the key poses ``poses`` (indices into the demo's three)."""
    d = root / name
    shutil.copytree(demo_dir(), d)
    lines = ["[character]", f'name = "{name}"', 'template = "template.obj"', ""]
    for i in poses:
        lines += ["[[poses]]", f'name = "pose{i}"', f'scan = "pose_{i}.obj"',
                  f'landmarks = "template_to_pose_{i}.landmarks.json"', ""]
    lines += ["[register]", 'init = "rigid"', "", "[interpolate]", "frames = 0", "",
              "[export]", 'formats = ["glb", "obj"]', "preview = false", ""]
    (d / "character.toml").write_text("\n".join(lines))
    return d / "character.toml"


def _results(out: Path) -> dict:
    """SHA-256 of every exported file but the timed ones, and of every cached array."""
    got = {}
    for p in sorted(out.rglob("*")):
        if not p.is_file() or p.name in TIMED or p.name.endswith(".lock"):
            continue
        rel = str(p.relative_to(out))
        if ".cache" in p.parts:
            stem = p.name.split(".")[0]  # stage-key (the file name's digest covers the timed meta too)
            with np.load(p) as z:
                got[str(p.parent.relative_to(out) / stem)] = {k: hashlib.sha256(z[k].tobytes()).hexdigest()
                                                              for k in z.files if k != "meta"}
        else:
            got[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return got


@pytest.fixture(scope="module")
def cast(tmp_path_factory):
    root = tmp_path_factory.mktemp("cast")
    a = _character(root, "fish_a", (0, 2))
    b = _character(root, "fish_b", (1, 0))
    broken = _character(root, "broken", (0, 1))
    broken.write_text(broken.read_text().replace("pose_1.obj", "no_such_scan.obj"))
    return root, a, b, broken


@pytest.fixture(scope="module")
def serial(cast, tmp_path_factory):
    root, a, b, broken = cast
    out = tmp_path_factory.mktemp("serial")
    proc = subprocess.run([sys.executable, "-m", "estopmotion.cli", "reconstruct", str(a), str(broken), str(b),
                           "--out", str(out)], capture_output=True, text=True, env=_env(), timeout=300)
    return proc, out


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_a_broken_character_is_one_error_line_and_the_others_finish(serial, cast):
    proc, out = serial
    _, a, b, broken = cast
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and str(broken) in errors[0] and "no_such_scan.obj" in errors[0]
    assert "Traceback" not in proc.stderr
    assert not (out / "broken").exists()  # validated before any work: nothing written for it
    for name, n_poses in (("fish_a", 2), ("fish_b", 2)):
        assert (out / name / f"{name}.glb").is_file()
        assert len(list((out / name / "obj").glob("*.obj"))) == n_poses  # frames = 0: the key poses only
        assert len(list((out / name / ".cache").glob("register-*.npz"))) == n_poses
    assert "2 of 3 characters done" in proc.stdout
    assert "reused from cache" not in proc.stdout  # a fresh batch computed everything itself


def test_a_folder_of_projects_reruns_from_the_cache_with_the_same_bytes(serial, cast, tmp_path):
    proc, out = serial
    root, *_ = cast
    before = _results(out)
    code = main(["reconstruct", str(root), "--out", str(out), "--quiet"])  # the folder: all three again
    assert code == 2
    assert _results(out) == before


def test_a_killed_batch_resumes_and_ends_with_the_same_bytes(serial, cast, tmp_path):
    _, a, b, _ = cast
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "estopmotion.cli", "reconstruct", str(a), str(b), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("*/.cache/register-*.npz")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)  # mid-batch: one pose registered, the rest not
    proc.wait()
    n_done = len(list(out.glob("*/.cache/register-*.npz")))
    assert 1 <= n_done < 4
    assert subprocess.run(cmd, env=_env(), timeout=300).returncode == 0
    assert not [p for p in out.rglob("*") if ".part" in p.name]
    want = {k: v for k, v in _results(serial[1]).items() if not k.startswith("broken")}
    assert _results(out) == want


def test_a_local_cluster_of_two_processes_gives_the_serial_bytes(serial, cast, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    import json

    _, a, b, _ = cast
    out = tmp_path / "cluster"
    monkeypatch.setenv("ESTOPMOTION_TIMELINE", str(tmp_path / "timeline.json"))
    code = main(["reconstruct", str(a), str(b), "--out", str(out), "--workers", "2", "--quiet"])
    assert code == 0
    want = {k: v for k, v in _results(serial[1]).items() if not k.startswith("broken")}
    assert _results(out) == want
    for name in ("fish_a", "fish_b"):  # the export steps written by other tasks are in the manifest
        files = json.loads((out / name / "manifest.json").read_text())["files"]
        assert files.keys() == json.loads((serial[1] / name / "manifest.json").read_text())["files"].keys()
    tl = json.loads((tmp_path / "timeline.json").read_text())
    assert {"planned", "cluster", "submitted", "tasks done", "closed"} <= tl["marks"].keys()
    assert {"0/analyse", "0/interpolate", "0/glb", "0/obj", "0/finish"} <= tl["tasks"].keys()  # the split graph
    assert all(t["start"] <= t["end"] and t["cpu"] >= 0 for t in tl["tasks"].values())
    assert len(tl["workers"]) == 2  # worker processes that import this tree's estopmotion
    assert {w["estopmotion"] for w in tl["workers"].values()} == {str(SRC / "estopmotion")}
    # the workers ran the tasks, and this process (the driver) those before the cluster was up
    assert not {t["pid"] for t in tl["tasks"].values()} - {int(p) for p in tl["workers"]} - {os.getpid()}


def test_the_cluster_graph_splits_each_characters_tail_and_orders_it_by_critical_path(cast):
    from estopmotion.pipeline import batch

    _, a, b, _ = cast
    jobs = batch.plan([a, b], cast[0] / "plan-out")
    tasks = batch.graph(jobs, 1, split=True)
    assert [t.id for t in tasks if t.job == 0] == ["0/pose0", "0/pose1", "0/analyse", "0/interpolate", "0/glb",
                                                   "0/obj", "0/report-registration", "0/report-interpolation",
                                                   "0/finish"]
    deps = {t.id: set(t.deps) for t in tasks}
    assert deps["0/analyse"] == deps["0/interpolate"] == {"0/pose0", "0/pose1"}
    # beside analyse: the files and the report's figures do not read the analysis
    assert deps["0/glb"] == deps["0/report-registration"] == deps["0/report-interpolation"] == {"0/interpolate"}
    assert deps["0/finish"] == {"0/pose0", "0/pose1", "0/analyse", "0/interpolate", "0/glb", "0/obj",
                                "0/report-registration", "0/report-interpolation"}
    prio = batch.priorities(tasks)
    assert all(prio[d] > prio[t] for t, ds in deps.items() for d in ds)  # a task before everything after it
    assert not (cast[0] / "plan-out").exists()


def test_a_report_from_figures_rendered_elsewhere_is_the_report_rendered_in_place(serial, cast, tmp_path):
    from estopmotion.export import report
    from estopmotion.pipeline import batch
    from estopmotion.pipeline.run import reconstruct_held

    _, a, _, _ = cast
    job = batch.plan([a], serial[1])[0]
    anim = reconstruct_held(job.inputs, job.out)
    ex = job.inputs.project.export
    report.write_report(anim, tmp_path / "in_place.html", base=job.out, settings=ex)
    names = [n for _, ns in batch.REPORT_TASKS for n in ns]
    assert sorted(names) == sorted(report.PARTS)  # the tasks render every part once
    anim.extras[report.PARTS_KEY] = {n: report.part(n, anim, job.out, ex) for n in names}
    assert anim.extras[report.PARTS_KEY]["fit"] and anim.extras[report.PARTS_KEY]["distortion"]
    report.write_report(anim, tmp_path / "parts.html", base=job.out, settings=ex)
    assert (tmp_path / "parts.html").read_bytes() == (tmp_path / "in_place.html").read_bytes()


def test_the_local_cluster_is_bound_to_loopback_and_stopped():
    pytest.importorskip("distributed")
    from estopmotion.pipeline.batch import dask_client

    with dask_client(workers=2) as client:
        info = client.scheduler_info()
        addresses = [info["address"], *info["workers"]]
        assert len(info["workers"]) == 2
        assert all(a.startswith("tcp://127.0.0.1:") for a in addresses)
        assert client.submit(os.getpid).result() != os.getpid()  # worker processes, not threads
        # glibc's malloc as in-process, not Dask's MALLOC_TRIM_THRESHOLD_ (13x the page faults, ~20 % CPU)
        environs = client.run(lambda: open("/proc/self/environ", "rb").read()).values()
        assert environs and not any(b"MALLOC_TRIM_THRESHOLD_=" in e for e in environs)
        assert all(b"OPENBLAS_NUM_THREADS=1" in e for e in environs)
    host, port = addresses[0][len("tcp://"):].rsplit(":", 1)
    with pytest.raises(OSError):  # the scheduler is gone with the block
        socket.create_connection((host, int(port)), timeout=1).close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:{port}", "http://localhost", "tcp://127.0.0.1"])
def test_a_scheduler_that_does_not_answer_is_one_error_line(cast, tmp_path, capsys, address):
    pytest.importorskip("distributed")
    _, a, _, _ = cast
    address = address.format(port=_free_port())
    t0 = time.monotonic()
    code = main(["reconstruct", str(a), "--out", str(tmp_path / "o"), "--scheduler", address, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and time.monotonic() - t0 < 15
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and address in lines[0]
    assert not (tmp_path / "o" / "fish_a.glb").exists()


def test_every_blas_runs_one_thread_inside_the_pipeline_and_is_restored_after():
    from threadpoolctl import threadpool_info

    from estopmotion.pipeline.threads import BLAS_THREADS, pipeline_threads

    before = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    with pipeline_threads(share=1):
        inside = threadpool_info()
        assert all(i["num_threads"] == BLAS_THREADS for i in inside if i["user_api"] == "blas")
        assert all(i["num_threads"] == 1 for i in inside)  # share=1: the OpenMP pools too
        assert os.environ["OPENBLAS_NUM_THREADS"] == str(BLAS_THREADS)  # a BLAS loaded now starts at 1
    after = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    assert {k: v for k, v in after.items() if k in before} == before


def test_a_stage_in_another_thread_runs_every_blas_at_one_thread_too():
    """The batch driver runs tasks in a thread while its cluster starts: threadpoolctl lets only one
    thread set a pthreads OpenBLAS's (process-wide) count, so once the main thread had run a stage
    the driver's thread used to run every OpenBLAS at its default (here 2 threads), and CHOLMOD's
    sums came out in another order."""
    import threading

    from threadpoolctl import threadpool_info

    from estopmotion.pipeline.threads import BLAS_THREADS, pipeline_threads

    before = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    with pipeline_threads(share=1):  # the main thread first, as a serial run in the same process
        pass
    seen: list = []

    def stage() -> None:
        with pipeline_threads(share=1):
            seen.extend(threadpool_info())
    th = threading.Thread(target=stage)
    th.start()
    th.join()
    assert seen and all(i["num_threads"] == BLAS_THREADS for i in seen if i["user_api"] == "blas")
    after = {i["filepath"]: i["num_threads"] for i in threadpool_info()}
    assert {k: v for k, v in after.items() if k in before} == before  # and restored for the main thread


def test_the_task_graph_registers_every_pose_before_its_character_finishes(cast):
    from estopmotion.pipeline import batch

    _, a, b, broken = cast
    jobs = batch.plan([a, broken, b], cast[0] / "plan-out")
    assert [j.ok for j in jobs] == [True, False, True]
    tasks = batch.graph(jobs, None)
    ids = [t.id for t in tasks]
    assert ids == ["0/pose0", "0/pose1", "0/finish", "2/pose0", "2/pose1", "2/finish"]  # no [clean]: no template task
    finish = {t.id: t.deps for t in tasks if t.fn is batch.task_finish}
    assert finish == {"0/finish": ("0/pose0", "0/pose1"), "2/finish": ("2/pose0", "2/pose1")}
    assert not (cast[0] / "plan-out").exists()  # validation writes nothing


def test_two_characters_with_one_name_are_refused_before_any_work(cast, tmp_path):
    from estopmotion.pipeline import batch

    root, a, _, _ = cast
    twin = _character(tmp_path, "twin", (0, 2))
    twin.write_text(twin.read_text().replace('name = "twin"', 'name = "fish_a"'))
    jobs = batch.plan(batch.find_projects([a, twin.parent]), tmp_path / "out")
    assert jobs[0].ok and not jobs[1].ok
    assert str(twin) in jobs[1].error and "fish_a" in jobs[1].error and str(a) in jobs[1].error
    assert batch.find_projects([root]) == sorted(root.glob("*/character.toml"))
