"""Batch benchmark: a cast of three characters, `reconstruct --workers 2` against serial, same bytes.

Run from the repository root::

    .venv/bin/python bench/batch.py               # demo + pcow + cheburashka, serial then --workers 2
    .venv/bin/python bench/batch.py --workers 2,1 # other worker counts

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


def run_cli(projects: list[Path], out: Path, workers: int | None) -> float:
    cmd = [sys.executable, "-m", "estopmotion.cli", "reconstruct", *map(str, projects), "--out", str(out), "--quiet"]
    if workers:
        cmd += ["--workers", str(workers)]
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", default="2", help="comma-separated worker counts to compare with serial")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each configuration (best time kept)")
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
        for rep in range(args.repeat):
            for w in configs:
                out = root / f"out-{w or 'serial'}-{rep}"
                times.setdefault(w, []).append(run_cli(projects, out, w))
                outs[w] = out
        ref = results(outs[None])
        print("\n| run | wall time s (best of %d) | speed-up vs serial | results identical to serial |" % args.repeat)
        print("| --- | ---: | ---: | --- |")
        base = min(times[None])
        for w in configs:
            same = "yes" if results(outs[w]) == ref else "NO"
            label = "serial (in-process)" if w is None else f"--workers {w}"
            print(f"| {label} | {min(times[w]):.1f} | {base / min(times[w]):.2f}x | {same} |")
        print(f"\nuptime after: {os.popen('uptime').read().strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
