"""Batch benchmark: a cast of three characters, `reconstruct --workers 2` against serial, same bytes.

Run from the repository root::

    .venv/bin/python bench/batch.py               # demo + pcow + cheburashka, serial then --workers 2
    .venv/bin/python bench/batch.py --workers 2,1 # other worker counts
    .venv/bin/python bench/batch.py --repeat 2 --against /tmp/base/src  # interleaved A/B with another checkout

The cast (built in a temporary folder; the meshes come from ``<repo>/../shared/data`` and are
never copied into the repo):

* ``blub``: the bundled demo as shipped (three key poses, virtual-clay start, 6 in-betweens);
* ``pcow``: the elastic cow, pose 1 as shipped (5.8k faces) as the template, poses 25, 50 and
  75 each isotropically remeshed to about as many faces (their own connectivity) as the
  key-pose scans;
* ``cheburashka``: cheburashka-01 as shipped (13.3k faces) as the template, -05, -09 and -11
  remeshed the same way as the scans.

Landmarks as bench/register.py makes them: 20 farthest-point-sampled template vertices with
their ground-truth positions on each pose (the same barycentric spot on the original pose
mesh, whose connectivity is the template's source).  Every run is the real CLI in a fresh
subprocess into a fresh OUT (no cache), so each time includes the start-up, the cluster's
start and every stage; the results are compared file by file (every exported file but
report.html / manifest.json, which record stage timings, and every cached array).
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
DATA = REPO.parent / "shared" / "data"
SKIN = DATA / "cragl-hyperspectral-skinning"

from estopmotion.closest import SurfaceIndex  # noqa: E402
from estopmotion.demo import demo_dir  # noqa: E402
from estopmotion.io import load_mesh, save_mesh  # noqa: E402
from estopmotion.landmarks import farthest_point_sample as fps  # noqa: E402
from estopmotion.mesh import Mesh  # noqa: E402

N_LANDMARKS = 20

_spec = importlib.util.spec_from_file_location("bench_register", REPO / "bench" / "register.py")
bench_register = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_register)


def _landmarks_json(li: np.ndarray, points: np.ndarray) -> str:
    import json

    pairs = [{"source_vertex": int(i), "target_point": [float(x) for x in p]} for i, p in zip(li, points)]
    return json.dumps({"format": "estopmotion.landmarks/1", "pairs": pairs}, indent=1)


def make_character(root: Path, name: str, template_src: str, poses: list[str], template_faces: int | None = None) -> Path:
    """``root/name/character.toml``: template, remeshed poses, ground-truth landmarks per pose."""
    d = root / name
    d.mkdir(parents=True)
    a = load_mesh(SKIN / template_src)
    Vs, Fs = (a.V, a.F) if template_faces is None else bench_register._resample(a.V, a.F, template_faces)
    save_mesh(Mesh(Vs, Fs), d / "template.obj")
    cp = SurfaceIndex(a.V, a.F).query(Vs)
    li = fps(Vs, N_LANDMARKS)
    lines = ["[character]", f'name = "{name}"', 'template = "template.obj"', ""]
    for k, src in enumerate(poses):
        b = load_mesh(SKIN / src)
        gt = (b.V[a.F[cp.faces]] * cp.barycentric[:, :, None]).sum(axis=1)
        Vt, Ft = bench_register._remesh(b.V, b.F, len(Fs))
        save_mesh(Mesh(Vt, Ft), d / f"pose_{k}.obj")
        (d / f"pose_{k}.landmarks.json").write_text(_landmarks_json(li, gt[li]))
        lines += ["[[poses]]", f'name = "{Path(src).stem}"', f'scan = "pose_{k}.obj"',
                  f'landmarks = "pose_{k}.landmarks.json"', ""]
    # the elastic cow squashes and stretches (landmark scales 0.8-1.3): every pose scaled onto the first
    lines += ["[interpolate]", "frames = 6", 'align = "similarity"', "", "[export]", "fps = 12", 'formats = ["glb", "obj", "usd"]', ""]
    (d / "character.toml").write_text("\n".join(lines))
    return d / "character.toml"


def make_cast(root: Path) -> list[Path]:
    import shutil

    shutil.copytree(demo_dir(), root / "blub")
    return [root / "blub" / "character.toml",
            make_character(root, "pcow", "pcow/1.obj", ["pcow/25.obj", "pcow/50.obj", "pcow/75.obj"], None),
            make_character(root, "cheburashka", "cheburashka/cheburashka-01.obj",
                           ["cheburashka/cheburashka-05.obj", "cheburashka/cheburashka-09.obj",
                            "cheburashka/cheburashka-11.obj"])]


def results(out: Path) -> dict:
    """SHA-256 of every exported file but the timed ones, and of every cached array."""
    got = {}
    for p in sorted(out.rglob("*")):
        if not p.is_file() or p.name in ("report.html", "manifest.json") or p.name.endswith(".lock"):
            continue
        if ".cache" in p.parts:
            with np.load(p) as z:
                got[str(p.parent.relative_to(out) / p.name.split(".")[0])] = {
                    k: hashlib.sha256(z[k].tobytes()).hexdigest() for k in z.files if k != "meta"}
        else:
            got[str(p.relative_to(out))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return got


def _machine_busy() -> float:
    """CPU seconds the whole machine has been busy (every process, user + system) since boot,
    from /proc/stat (0 where it is absent): the difference over a run counts the scheduler, nannies
    and driver too, which the tasks' own CPU times leave out."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    except OSError:
        return 0.0
    idle = f[3] + (f[4] if len(f) > 4 else 0)
    return (sum(f[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def run_cli(projects: list[Path], out: Path, workers: int | None, src: Path | None = None) -> tuple[float, dict]:
    """Wall seconds of one CLI run and its timeline (``$ESTOPMOTION_TIMELINE``), with ``launch`` / ``exit`` marks;
    ``src``: run the package from that ``src`` folder (another checkout) instead of this repository's."""
    import json

    cmd = [sys.executable, "-m", "estopmotion.cli", "reconstruct", *map(str, projects), "--out", str(out), "--quiet"]
    if workers:
        cmd += ["--workers", str(workers)]
    tl_path = out.parent / f"{out.name}.timeline.json"
    env = {**os.environ, "PYTHONPATH": str(src or REPO / "src"), "ESTOPMOTION_TIMELINE": str(tl_path)}
    busy0, launch, t0 = _machine_busy(), time.time(), time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    wall = time.perf_counter() - t0
    tl = json.loads(tl_path.read_text())
    tl["marks"] = {"launch": launch, **tl["marks"], "exit": launch + wall}
    tl["machine_cpu"] = _machine_busy() - busy0
    return wall, tl


# ----------------------------------------------------------------------------------------
# where the time goes: the timeline of a run, and the best 2-worker schedule of its tasks


def _short(label: str) -> str:
    return label.replace("interpolate and export", "finish").replace("register ", "")


def gantt(tl: dict, title: str) -> list[str]:
    """Markdown lines: the run's phases, then every task (worker, start, end, wall, CPU), then per-worker idle."""
    m, t = tl["marks"], tl["tasks"]
    z = m["launch"]
    lines = [f"\n#### {title}\n", "| phase | from s | to s | s |", "| --- | ---: | ---: | ---: |"]
    phases = [("interpreter start", "launch", "process"), ("validate every character", "process", "planned"),
              ("cluster start (parallel with validation)", "process", "cluster"),
              ("waiting for the cluster after validation", "planned", "submitted"),
              ("tasks", "submitted", "tasks done"), ("cluster stop, timeline", "tasks done", "closed"),
              ("exit", "closed", "exit")]
    for name, a, b in phases:
        if a in m and b in m:
            lines.append(f"| {name} | {m[a] - z:.2f} | {m[b] - z:.2f} | {m[b] - m[a]:.2f} |")
    pids = sorted({v["pid"] for v in t.values() if "pid" in v}, key=lambda p: min(v["start"] for v in t.values()
                                                                                  if v.get("pid") == p))
    lines += ["", "| task | worker | start s | end s | wall s | CPU s |", "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for tid, v in sorted(t.items(), key=lambda kv: kv[1].get("start", 0)):
        if "start" in v:
            lines.append(f"| {_short(v['label'])} | {pids.index(v['pid'])} | {v['start'] - z:.2f} | {v['end'] - z:.2f} "
                         f"| {v['seconds']:.2f} | {v['cpu']:.2f} |")
    span = m["tasks done"] - m["submitted"]
    for k, p in enumerate(pids):
        busy = sum(v["seconds"] for v in t.values() if v.get("pid") == p)
        cpu = sum(v["cpu"] for v in t.values() if v.get("pid") == p)
        info = tl.get("workers", {}).get(str(p), {})
        pre = info.get("preload_seconds")
        lines.append(f"\nworker {k} (pid {p}): busy {busy:.2f} s ({cpu:.2f} CPU s) of the {span:.2f} s of tasks, idle "
                     f"{span - busy:.2f} s" + (f"; preload in its forkserver {pre:.2f} s" if pre else ""))
    return lines


def _finish_steps(tl: dict) -> list[str]:
    lines = []
    for v in tl["tasks"].values():
        if v.get("steps"):
            parts = ", ".join(f"{k} {s:.2f}" for k, s in v["steps"].items())
            lines.append(f"- {_short(v['label'])} ({v['seconds']:.2f} s): {parts}")
    return lines


def best_schedule(tasks: dict, dur: dict, n: int = 2) -> tuple[float, float, float]:
    """``(lower bound, list-schedule makespan, critical path)`` of ``tasks`` (id -> deps) on ``n`` workers.

    Lower bound: max(total / n, critical path).  List schedule: whenever a worker is free it
    takes the ready task with the longest path to the end (the classic critical-path
    priority, within a few % of optimal for such graphs).
    """
    down: dict = {}

    def tail(tid):  # longest path from tid to the end, tid included
        if tid not in down:
            kids = [k for k, d in tasks.items() if tid in d]
            down[tid] = dur[tid] + max((tail(k) for k in kids), default=0.0)
        return down[tid]
    crit = max(tail(t) for t in tasks)
    free, end, done, running = [0.0] * n, {}, set(), []
    todo = set(tasks)
    while todo:
        w = min(range(n), key=lambda i: free[i])
        now = free[w]
        ready = [t for t in todo if all(d in end and end[d] <= now for d in tasks[t])]
        if not ready:  # wait for the next dependency to finish
            free[w] = min(e for e in end.values() if e > now)
            continue
        t = max(ready, key=tail)
        end[t] = now + dur[t]
        free[w] = end[t]
        todo.discard(t)
    return max(sum(dur.values()) / n, crit), max(end.values()), crit


def ideal(tl_serial: dict, wall_serial: float, runs: dict, n: int = 2) -> list[str]:
    """What ``n`` workers could do with the task durations (wall and CPU) of the serial run and of
    each parallel run (its own, finer task graph), plus the serial run's time outside the tasks,
    against the serial run's own total: the speed-up the task graph allows with no cluster cost."""
    m = tl_serial["marks"]
    outside = wall_serial - (m["tasks done"] - m["submitted"])
    serial_total = {w: sum(v[w] for v in tl_serial["tasks"].values() if "start" in v) for w in ("seconds", "cpu")}
    lines = ["", f"| {n} workers, task times of | sum s | critical path s | lower bound s | "
             f"list schedule s | + the serial run's {outside:.2f} s outside the tasks | speed-up vs serial |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, tl in runs.items():
        t = tl["tasks"]
        deps = {k: v["deps"] for k, v in t.items() if "start" in v}
        for what in ("seconds", "cpu"):
            dur = {k: t[k][what] for k in deps}
            lb, ls, crit = best_schedule(deps, dur, n)
            base = serial_total[what] + outside
            lines.append(f"| {label}, {what if what == 'cpu' else 'wall'} | {sum(dur.values()):.2f} | {crit:.2f} | "
                         f"{lb:.2f} | {ls:.2f} | {ls + outside:.2f} | {base / (ls + outside):.2f}x |")
    return lines


def _against(src: Path, projects: list[Path], root: Path, w: int | None, rep: int) -> tuple[float, bool]:
    """One run of the other tree: ``(wall seconds, same results as that tree's serial run of this repeat)``
    (its cache keys hold its own source digest, so it is compared with itself)."""
    out = root / f"against-{w or 'serial'}-{rep}"
    wall, _ = run_cli(projects, out, w, src)
    ref = root / f"against-serial-{rep}"
    return wall, results(out) == results(ref)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", default="2", help="comma-separated worker counts to compare with serial")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each configuration (best time kept)")
    ap.add_argument("--timelines", help="write every configuration's best timeline (JSON) into this file")
    ap.add_argument("--against", type=Path, help="another checkout's src folder (e.g. `git worktree add /tmp/base "
                    "main`, then /tmp/base/src): every run also with it, interleaved, as an A/B in the same minutes")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        projects = make_cast(root / "cast")
        sizes = []
        for p in projects:
            t = load_mesh(p.parent / "template.obj")
            sizes.append(f"{p.parent.name} ({t.n_faces} faces, {sum(1 for _ in p.parent.glob('pose_*.obj'))} poses)")
        print(f"cast: {', '.join(sizes)}; uptime: {os.popen('uptime').read().strip()}")
        configs = [None] + [int(w) for w in args.workers.split(",")]
        times: dict = {}
        outs: dict = {}
        tls: dict = {}
        other: dict = {}
        for rep in range(args.repeat):
            for w in configs:
                out = root / f"out-{w or 'serial'}-{rep}"
                if args.against and rep % 2:  # the other tree first every second repeat
                    other.setdefault(w, []).append(_against(args.against, projects, root, w, rep))
                wall, tl = run_cli(projects, out, w)
                times.setdefault(w, []).append(wall)
                if wall <= min(times[w]):
                    tls[w] = tl
                outs[w] = out
                if args.against and not rep % 2:
                    other.setdefault(w, []).append(_against(args.against, projects, root, w, rep))
        ref = results(outs[None])
        print("\n| run | wall time s (best of %d) | speed-up vs serial | results identical to serial "
              "| machine CPU s of that run (every process) |" % args.repeat)
        print("| --- | ---: | ---: | --- | ---: |")
        base = min(times[None])
        for w in configs:
            same = "yes" if results(outs[w]) == ref else "NO"
            label = "serial (in-process)" if w is None else f"--workers {w}"
            print(f"| {label} | {min(times[w]):.1f} | {base / min(times[w]):.2f}x | {same} "
                  f"| {tls[w].get('machine_cpu', 0.0):.1f} |")
        if args.against:
            print(f"\n| run | this tree s | {args.against} s | this tree faster by | results identical to its own serial |")
            print("| --- | ---: | ---: | ---: | --- |")
            for w in configs:
                label = "serial (in-process)" if w is None else f"--workers {w}"
                theirs = min(t for t, _ in other[w])
                same = "yes" if all(ok for _, ok in other[w]) else "NO"
                print(f"| {label} | {min(times[w]):.1f} | {theirs:.1f} | {theirs / min(times[w]):.2f}x | {same} |")
            base_o = min(t for t, _ in other[None])
            print("\n" + ", ".join(f"--workers {w}: this tree {base / min(times[w]):.2f}x, the other "
                                   f"{base_o / min(t for t, _ in other[w]):.2f}x its serial" for w in configs[1:]))
        print(f"\nuptime after: {os.popen('uptime').read().strip()}")
        for w in configs:
            label = "serial (in-process)" if w is None else f"--workers {w}"
            print("\n".join(gantt(tls[w], f"{label}: {min(times[w]):.1f} s")))
            print("\n".join(_finish_steps(tls[w])))
        for w in configs[1:]:
            runs = {"serial run": tls[None], f"--workers {w} run": tls[w]}
            print("\n".join(ideal(tls[None], min(times[None]), runs, w)))
        if args.timelines:
            import json

            Path(args.timelines).write_text(json.dumps({str(w): tls[w] for w in configs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
