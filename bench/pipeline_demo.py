"""Time the whole reconstruction of the bundled demo, stage by stage, and print a table.

    .venv/bin/python bench/pipeline_demo.py [--frames N]

Runs ``estopmotion.pipeline.run`` into a fresh temporary folder (no cache), then a second
time into the same folder (everything reused), and prints per-stage seconds, the export
steps and the output sizes.  Timings on a shared machine are inflated; the ratios matter.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from estopmotion import pipeline
from estopmotion.demo import demo_dir


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=6, help="in-betweens per pair (demo: 6)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        proj = Path(tmp) / "p"
        shutil.copytree(demo_dir(), proj)
        toml = proj / "character.toml"
        toml.write_text(toml.read_text().replace("frames = 6", f"frames = {args.frames}"))
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        anim, man = pipeline.run(toml, out)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        anim2, _ = pipeline.run(toml, out)
        second = time.perf_counter() - t0
        n, m = anim.template.n_vertices, anim.template.n_faces
        print(f"demo: {len(anim.poses)} key poses, template {n} V / {m} F, {len(anim.frames)} frames")
        print(f"{'stage':<14}{'seconds':>10}")
        for st in ("clean", "register", "align", "interpolate", "export"):
            if st in anim.timings:
                print(f"{st:<14}{anim.timings[st]:>10.2f}")
        print(f"{'export step':<14}{'seconds':>10}")
        for st, d in man["steps"].items():
            print(f"  {st:<12}{d['seconds']:>10.2f}")
        print(f"{'total (fresh)':<14}{first:>10.2f}")
        print(f"{'total (cached)':<14}{second:>10.2f}   reused: {', '.join(k for k, v in anim2.cached.items() if v)}")
        print(f"{'file':<28}{'bytes':>12}")
        for f in sorted(man["files"]):
            if not f.startswith("obj/") or f.endswith("0000.obj"):
                print(f"  {f:<26}{(out / f).stat().st_size:>12}")


if __name__ == "__main__":
    main()
