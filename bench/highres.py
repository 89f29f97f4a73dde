"""High-resolution scan benchmark (issue 16, item 4): a ~1M-face scan onto a ~20k-face template
through the whole pipeline (load -> clean -> register -> align -> analyse -> interpolate -> export).

    .venv/bin/python bench/highres.py                   # 1M-face scan, 20k-face template
    .venv/bin/python bench/highres.py --scan-faces 200000 --profile register

The case is built from shared data in a temporary folder (nothing is written into the repo):

* the elastic cow (``cragl-hyperspectral-skinning/pcow``), pose 1 -> pose ``POSE`` (25): a
  real non-rigid deformation with the same connectivity in both poses, so vertex i <-> i is
  ground truth;
* the "scan" of each key pose (``--poses``, default 25; 25,50 exercises the interpolation) is
  that pose midpoint-subdivided (which keeps it on pose 25's surface) and then
  decimated to ``--scan-faces`` with fast_simplification, written as binary PLY;
* the template file is pose 1 subdivided to about 23k faces; the pipeline's ``[clean]``
  (template only, ``faces = --template-faces``) cleans and remeshes it, as a user would;
* landmarks: ``N_LANDMARKS`` farthest-point samples on the template file, each with its
  ground-truth position on pose 25 as target point (the pipeline carries them to the cleaned
  template by nearest vertex).

Per stage: wall seconds and peak RSS (VmHWM, reset before each stage through
/proc/self/clear_refs, so a stage's peak includes everything still alive in the process).
The ground-truth error of the registered template: each cleaned-template vertex's position on
pose 1 (closest point, barycentric) carried to pose 25, against where the registration put it.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "bench"))
DATA = REPO.parent / "shared" / "data"

from register import _resample, peak_mb, peak_reset  # noqa: E402

from estopmotion import pipeline  # noqa: E402
from estopmotion.closest import SurfaceIndex  # noqa: E402
from estopmotion.io import load_mesh, save_mesh  # noqa: E402
from estopmotion.landmarks import farthest_point_sample, save_landmarks  # noqa: E402
from estopmotion.mesh import Mesh  # noqa: E402
from estopmotion.metrics import surface_distance_report  # noqa: E402
import importlib  # noqa: E402

run_mod = importlib.import_module("estopmotion.pipeline.run")  # the module (the package exports a run function)

POSE = os.environ.get("PCOW_POSE", "25")
N_LANDMARKS = int(os.environ.get("N_LANDMARKS", "20"))
PCOW = DATA / "cragl-hyperspectral-skinning/pcow"


def build_case(folder: Path, scan_faces: int, template_faces: int, frames: int, poses: list[str]) -> dict:
    """Write template.obj, one scan_<pose>.ply and landmark file per pose and character.toml into ``folder``."""
    a = load_mesh(PCOW / "1.obj")
    Vt, Ft = _resample(a.V, a.F, int(template_faces * 1.15))  # raw template, a bit over budget
    save_mesh(Mesh(Vt, Ft), folder / "template.obj")
    li = farthest_point_sample(Vt, N_LANDMARKS)
    cp = SurfaceIndex(a.V, a.F).query(Vt[li])
    entries, bs = [], []
    for pose in poses:
        b = load_mesh(PCOW / f"{pose}.obj")
        Vs, Fs = _resample(b.V, b.F, scan_faces)
        save_mesh(Mesh(Vs, Fs), folder / f"scan_{pose}.ply")
        lt = (b.V[a.F[cp.faces]] * cp.barycentric[:, :, None]).sum(axis=1)
        save_landmarks(folder / f"lm_{pose}.landmarks.json", li, target_point=lt)
        entries.append(f'[[poses]]\nname = "pose{pose}"\nscan = "scan_{pose}.ply"\nlandmarks = "lm_{pose}.landmarks.json"\n')
        bs.append(b)
    poses_toml = "\n".join(entries)
    (folder / "character.toml").write_text(f"""[character]
name = "pcow"
template = "template.obj"

{poses_toml}
[clean]
template = true
scans = false
faces = {template_faces}

[interpolate]
frames = {frames}

[export]
formats = ["glb", "obj", "usd"]
""")
    return {"a": a, "b": bs[0], "bs": bs, "scan_faces": len(Fs), "scan_vertices": len(Vs), "raw_template_faces": len(Ft)}


class StageMeter:
    """Wraps :func:`estopmotion.pipeline.run._run_phase` to time and peak-measure every stage."""

    def __init__(self, profile: str | None):
        self.rows: list[tuple[str, float, float]] = []
        self.profile, self.stats = profile, None
        self._orig = run_mod._run_phase

    def measure(self, name: str, fn, *args):
        peak_reset()
        prof = cProfile.Profile() if name == self.profile else None
        t0 = time.perf_counter()
        if prof:
            prof.enable()
        out = fn(*args)
        if prof:
            prof.disable()
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(30)
            self.stats = s.getvalue()
        self.rows.append((name, time.perf_counter() - t0, peak_mb()))
        return out

    def __enter__(self):
        def phase(ctx, ph, products):
            for stage in run_mod.STAGES:
                if stage.phase == ph:
                    products.update(self.measure(stage.name, stage.load(), ctx, products))
            return products

        run_mod._run_phase = phase
        return self

    def __exit__(self, *exc):
        run_mod._run_phase = self._orig


def gt_error(case: dict, T: Mesh, V: np.ndarray, i: int = 0) -> dict:
    """Ground-truth and surface errors of the registered (cleaned) template ``T`` at ``V`` against pose ``i``."""
    a, b = case["a"], case["bs"][i]
    cp = SurfaceIndex(a.V, a.F).query(T.V)
    gt = (b.V[a.F[cp.faces]] * cp.barycentric[:, :, None]).sum(axis=1)
    diag = float(np.linalg.norm(b.V.max(0) - b.V.min(0)))
    err = np.linalg.norm(V - gt, axis=1) / diag
    rep = surface_distance_report(V, T.F, b.V, b.F)
    return {"gt_mean": float(err.mean()), "gt_p95": float(np.quantile(err, 0.95)), "gt_max": float(err.max()),
            "hausdorff": rep["hausdorff"], "report": rep, "diag": diag}  # hausdorff: unit box of the scan


def run_once(toml: Path, out: Path, profile: str | None):
    meter = StageMeter(profile)
    t0 = time.perf_counter()
    with meter:
        inputs = meter.measure("load + validate", pipeline.prepare, toml)
        pipeline.check_outputs(inputs, out)
        anim = pipeline.reconstruct(inputs, out)
        pipeline.write_outputs(inputs, anim, out)
    return inputs, anim, meter, time.perf_counter() - t0


def compare_index(case: dict, inputs, anim, repeats: int) -> str:
    """The registration with one shared AABB of the scan against one per consumer, alternating, in this process.

    "separate" reproduces the code before the sharing: check_fit, the NRICP target (unit box)
    and the fit metrics each build their own index of the scan.
    """
    import estopmotion.closest as closest
    reg = importlib.import_module("estopmotion.register")  # the package (its attribute register is the function)
    from estopmotion.pipeline.clean import follow_landmarks

    scan = inputs.scans[0]
    pairs = follow_landmarks(inputs.pairs[0], inputs.template, anim.template, scan, scan)
    builds = {"n": 0}
    init = closest.SurfaceIndex.__init__

    def counting(self, V, F):
        builds["n"] += len(F) > 100_000
        init(self, V, F)

    def separate_scaled(self, center, scale):
        return closest.SurfaceIndex((self.V - center) * scale, self.F)

    shared_scaled, shared_fit = closest.SurfaceIndex.scaled, reg.check_fit
    closest.SurfaceIndex.__init__ = counting
    from estopmotion.pipeline.threads import pipeline_threads

    rows, last = {"shared": [], "separate": []}, {}
    try:
        for _ in range(repeats):
            for mode in ("separate", "shared"):
                if mode == "separate":
                    closest.SurfaceIndex.scaled = separate_scaled
                    reg.check_fit = lambda *a, scan_index=None, **k: shared_fit(*a, **k)
                builds["n"] = 0
                peak_reset()
                t0 = time.perf_counter()
                with pipeline_threads():  # as the pipeline runs it
                    mesh, res = reg.register_meshes(anim.template, scan, pairs)
                sec, mb = time.perf_counter() - t0, peak_mb()
                rows[mode].append((sec, mb, builds["n"], res.hausdorff, gt_error(case, anim.template, mesh.V)["gt_mean"]))
                last[mode] = mesh.V
                closest.SurfaceIndex.scaled, reg.check_fit = shared_scaled, shared_fit
    finally:
        closest.SurfaceIndex.__init__ = init
        closest.SurfaceIndex.scaled, reg.check_fit = shared_scaled, shared_fit
    lines = ["| scan AABB | register_meshes s (min of %d) | peak RSS MB | scan AABB builds | Hausdorff | GT error mean |" % repeats,
             "|---|---:|---:|---:|---:|---:|"]
    for mode, r in rows.items():
        best = min(r)
        lines.append(f"| {mode} | {best[0]:.2f} | {max(x[1] for x in r):.0f} | {best[2]} | {best[3]:.5f} | {best[4]:.5f} |")
    diag = float(np.linalg.norm(scan.V.max(0) - scan.V.min(0)))
    lines.append(f"\nlargest vertex difference shared vs separate: "
                 f"{np.abs(last['shared'] - last['separate']).max() / diag:.2e} of the scan diagonal")
    return "\n".join(lines)


def table(meter: StageMeter, total: float) -> str:
    lines = ["| stage | seconds | peak RSS (MB) |", "|---|---:|---:|"]
    lines += [f"| {n} | {s:.2f} | {m:.0f} |" for n, s, m in meter.rows]
    lines.append(f"| **total** | **{total:.2f}** | **{max(m for _, _, m in meter.rows):.0f}** |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scan-faces", type=int, default=1_000_000)
    ap.add_argument("--template-faces", type=int, default=20_000)
    ap.add_argument("--poses", default=POSE, help="pcow poses as key poses, comma-separated (1, 25, 50, 100)")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--compare-index", type=int, default=0, metavar="N",
                    help="also time the registration N times with a shared / separate scan AABB")
    ap.add_argument("--profile", default=None, help="cProfile this stage (e.g. register)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "p"
        folder.mkdir()
        t0 = time.perf_counter()
        poses = args.poses.split(",")
        case = build_case(folder, args.scan_faces, args.template_faces, args.frames, poses)
        print(f"case built in {time.perf_counter() - t0:.1f} s: scan {case['scan_faces']} F / "
              f"{case['scan_vertices']} V each (pcow poses {', '.join(poses)}), raw template {case['raw_template_faces']} F "
              f"(pcow pose 1), {N_LANDMARKS} landmarks; scan PLY {os.path.getsize(folder / f'scan_{poses[0]}.ply') / 1e6:.0f} MB each")
        inputs, anim, meter, total = run_once(folder / "character.toml", Path(tmp) / "out", args.profile)
        print(f"\ntemplate after [clean]: {anim.template.n_faces} F / {anim.template.n_vertices} V\n")
        print(table(meter, total))
        for i, pose in enumerate(anim.poses):
            e = gt_error(case, anim.template, pose.V, i)
            print(f"\n{pose.name} registration: GT error mean {e['gt_mean']:.5f}, p95 {e['gt_p95']:.5f}, max {e['gt_max']:.5f} "
              f"(fraction of the diagonal {e['diag']:.3f}); Hausdorff {e['hausdorff']:.5f} (unit box of the scan)")
        if args.compare_index:
            print("\n" + compare_index(case, inputs, anim, args.compare_index))
        if meter.stats:
            print(f"\n## cProfile of {args.profile}\n")
            print(meter.stats)


if __name__ == "__main__":
    main()
