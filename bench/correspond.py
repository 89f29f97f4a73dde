"""Benchmark of issue 14's automatic correspondences: suggested pairs, carried landmarks, the dense term.

Run from the repository root::

    .venv/bin/python bench/correspond.py                 # all three parts
    .venv/bin/python bench/correspond.py --parts a,c     # suggestions and the dense term only

Parts (ground truth from the shared data, never copied into the repo; see bench/register.py):

* ``a`` suggestions (``estopmotion landmarks suggest``): share of suggested pairs whose target
  is within 2 % of the scan's bbox diagonal of the true point (target >= 80 %), and the
  ground-truth error of registration from the suggested pairs alone against registration from
  the same number of farthest-point template vertices with their true targets (the benchmark's
  stand-in for hand-picked pairs; target: within 1.5x).
* ``b`` carried landmarks (``[register] landmarks = "carry"``): the first pose labelled with
  true pairs (15 farthest-point vertices), every later pose registered from pairs carried from
  the previous registration, against registration from true pairs at every pose (target:
  final GT error within 10 % for every pose).
* ``c`` dense term (``NricpOptions.dense_weight``): GT error with and without the term, the
  same landmarks (target: at least 25 % lower with it).

Cases: the demo character (poses 0-2, ``*.gt.npy``), TOSCA 5k remeshes (``.vts``), pcow
(pose 1 -> 25) and cheburashka (01 -> 07) with the template resampled to ~3.5k faces and the
target remeshed (bench/register.py's ``case_pair``); sequences: the demo 0 -> 1 -> 2, pcow
1 -> 25 -> 50 -> 75 -> 100 and cheburashka 01 -> 03 -> ... -> 11, scans remeshed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "bench"))

import register as rb  # noqa: E402  (bench/register.py: cases and helpers)

from estopmotion.correspond import SuggestOptions, suggest_pairs  # noqa: E402
from estopmotion.io import load_mesh  # noqa: E402
from estopmotion.landmarks import LandmarkPairs, farthest_point_sample as fps  # noqa: E402
from estopmotion.mesh import Mesh  # noqa: E402
from estopmotion.metrics import correspondence_error  # noqa: E402
from estopmotion.register import NricpOptions, register  # noqa: E402

DEMO = REPO / "src" / "estopmotion" / "data" / "demo"
CHEB = "cragl-hyperspectral-skinning/cheburashka/cheburashka-{:02d}.obj"
PCOW = "cragl-hyperspectral-skinning/pcow/{}.obj"
COUNT = 15


def case_demo(k: int) -> dict:
    from estopmotion.landmarks import load_landmarks

    t, s = load_mesh(DEMO / "template.obj"), load_mesh(DEMO / f"pose_{k}.obj")
    gt = np.load(DEMO / f"pose_{k}.gt.npy")
    hand = load_landmarks(DEMO / f"template_to_pose_{k}.landmarks.json", len(t.V), s.V)  # the bundled hand-made file
    return dict(Vs=t.V, Fs=t.F, Vt=s.V, Ft=s.F, gt_idx=np.arange(len(t.V)), gt=gt, hand=hand)


PAIR_CASES = {
    "demo-0": lambda: case_demo(0),
    "demo-1": lambda: case_demo(1),
    "demo-2": lambda: case_demo(2),
    "tosca-horse": lambda: rb.case_tosca("horse", "horse0", "horse7"),
    "tosca-cat": lambda: rb.case_tosca("cat", "cat0", "cat2"),
    "tosca-centaur": lambda: rb.case_tosca("centaur", "centaur0", "centaur2"),
    "tosca-wolf": lambda: rb.case_tosca("wolf", "wolf0", "wolf1"),
    "pcow-1-25": lambda: rb.case_pair(PCOW.format(1), PCOW.format(25), 3500),
    "cheburashka-01-07": lambda: rb.case_pair(CHEB.format(1), CHEB.format(7), 3500),
}


def gt_full(c: dict) -> tuple[np.ndarray, np.ndarray]:
    """(has truth (n,), truth (n, 3)) per template vertex."""
    n = len(c["Vs"])
    has = np.zeros(n, bool)
    has[c["gt_idx"]] = True
    G = np.full((n, 3), np.nan)
    G[c["gt_idx"]] = c["gt"]
    return has, G


def gt_error(c: dict, V: np.ndarray) -> float:
    return correspondence_error(V[c["gt_idx"]], c["gt"])["mean"]


def fps_pairs(c: dict, k: int):
    has, G = gt_full(c)
    cand = np.flatnonzero(has)
    li = cand[fps(c["Vs"][cand], k)]
    return li, G[li]


def part_a(names, fill: bool = True, fill_method: str | None = None, dense_weight: float = 0.0,
           stability: float | None = None) -> None:
    extra = {"fill_method": fill_method} if fill_method else {}
    if stability:
        extra["stability"] = stability
    dw = f" | suggested pairs + dense_weight={dense_weight:g} % | ratio to hand-made (else FPS) |" if dense_weight else " |"
    print(f"\n### (a) suggested pairs (fill-up by dense matches: {fill}, {fill_method or 'default'}, "
          f"stability {stability})\n")
    print("| case | pairs (salient + dense) | within 2 % diag (salient only) | median error % diag | seconds | "
          "GT error from suggested pairs % | from 15 FPS true pairs % | ratio | from hand-made pairs % | ratio" + dw)
    print("|" + "---|" * (12 if dense_weight else 10))
    for name in names:
        c = PAIR_CASES[name]()
        diag = float(np.linalg.norm(c["Vt"].max(0) - c["Vt"].min(0)))
        t0 = time.perf_counter()
        sg = suggest_pairs(c["Vs"], c["Fs"], c["Vt"], c["Ft"], SuggestOptions(count=COUNT, fill=fill, **extra))
        sec = time.perf_counter() - t0
        has, G = gt_full(c)
        ok = has[sg.source_vertex]
        e = np.linalg.norm(sg.target_point[ok] - G[sg.source_vertex[ok]], axis=1) / diag
        n_sal = sum(k == "salient" for k in sg.kind)
        sal = (np.array(sg.kind) == "salient")[ok]
        r_s = register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], sg.source_vertex, sg.target_point, compute_metrics=False)
        li, lt = fps_pairs(c, COUNT)
        r_t = register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], li, lt, compute_metrics=False)
        es, et = gt_error(c, r_s.V), gt_error(c, r_t.V)
        hand, eh = "- | - |", et
        if "hand" in c:  # the demo ships hand-made pairs: the target's own baseline
            h = c["hand"]
            eh = gt_error(c, register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], h.source_vertex, h.target_point,
                                      compute_metrics=False).V)
            hand = f"{100 * eh:.2f} | {es / eh:.2f}x |"
        if dense_weight:  # the same pairs, the ZoomOut map of them as the NRICP dense term
            ed = gt_error(c, register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], sg.source_vertex, sg.target_point,
                                      options=NricpOptions(dense_weight=dense_weight), compute_metrics=False).V)
            hand += f" {100 * ed:.2f} | {ed / eh:.2f}x |"
        print(f"| {name} | {len(sg)} ({n_sal} + {len(sg) - n_sal}) | {100 * np.mean(e < 0.02):.0f} % "
              f"({100 * np.mean(e[sal] < 0.02):.0f} %; {int(ok.sum())} with truth) | {100 * np.median(e):.2f} | {sec:.1f} | {100 * es:.2f} | "
              f"{100 * et:.2f} | {es / et:.2f}x | {hand}", flush=True)


def _remeshed_sequence(paths: list[str], faces: int) -> tuple[Mesh, list[Mesh], list[np.ndarray]]:
    """Template = first file; scans = every file isotropically remeshed; truth = vertex i of each file."""
    meshes = [load_mesh(rb.DATA / p) for p in paths]
    t = meshes[0]
    scans, gts = [], []
    for m in meshes:
        V, F = rb._remesh(m.V, m.F, faces)
        scans.append(Mesh(V, F))
        gts.append(m.V)
    return Mesh(t.V, t.F), scans, gts


def _demo_sequence():
    t = load_mesh(DEMO / "template.obj")
    scans = [load_mesh(DEMO / f"pose_{k}.obj") for k in range(3)]
    return t, scans, [np.load(DEMO / f"pose_{k}.gt.npy") for k in range(3)]


SEQUENCES = {
    "demo": _demo_sequence,
    "pcow": lambda: _remeshed_sequence([PCOW.format(k) for k in (1, 25, 50, 75, 100)], 6000),
    "cheburashka": lambda: _remeshed_sequence([CHEB.format(k) for k in (1, 3, 5, 7, 9, 11)], 8000),
}


def part_b(names) -> None:
    from estopmotion.pipeline.carry import carry_landmarks

    print("\n### (b) carried landmarks\n")
    print("| sequence | pose | carried-pair error mean / max % diag | reliability (max projection %, layout r) | "
          "GT error carried % | GT error true pairs % | ratio |")
    print("|" + "---|" * 7)
    for name in names:
        t, scans, gts = SEQUENCES[name]()
        li = fps(t.V, COUNT)
        prev = None
        for k, (scan, gt) in enumerate(zip(scans, gts)):
            diag = float(np.linalg.norm(gt.max(0) - gt.min(0)))
            true = LandmarkPairs(li, gt[li], np.full(len(li), -1))
            r_t = register(t.V, t.F, scan.V, scan.F, li, gt[li], compute_metrics=False)
            et = float(np.linalg.norm(r_t.V - gt, axis=1).mean() / diag)
            if k == 0:
                prev = t.with_vertices(r_t.V)
                print(f"| {name} | {k} (labelled) | - | - | {100 * et:.2f} | {100 * et:.2f} | 1 |", flush=True)
                continue
            lp, rep = carry_landmarks(prev, scan, li)
            ce = np.linalg.norm(lp.target_point - true.target_point, axis=1) / diag
            r_c = register(t.V, t.F, scan.V, scan.F, lp.source_vertex, lp.target_point, compute_metrics=False)
            ec = float(np.linalg.norm(r_c.V - gt, axis=1).mean() / diag)
            flag = " UNRELIABLE" if rep.unreliable else ""
            print(f"| {name} | {k} | {100 * ce.mean():.2f} / {100 * ce.max():.2f} | {100 * rep.max_projection:.2f}, "
                  f"{rep.layout_correlation:.3f}{flag} | {100 * ec:.2f} | {100 * et:.2f} | {ec / et:.2f}x |",
                  flush=True)
            prev = t.with_vertices(r_c.V)


def part_c(names, counts=(6, 20), weights=(1.0,)) -> None:
    print("\n### (c) dense correspondences as an NRICP term\n")
    print("| case | landmarks | GT error without % | " + " | ".join(f"with dense_weight={w:g} %" for w in weights)
          + " | change | seconds without / with |")
    print("|" + "---|" * (5 + len(weights)))
    for name in names:
        c = PAIR_CASES[name]()
        for k in counts:
            li, lt = fps_pairs(c, k)
            t0 = time.perf_counter()
            r0 = register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], li, lt, compute_metrics=False)
            s0 = time.perf_counter() - t0
            e0 = gt_error(c, r0.V)
            cells, s1 = [], 0.0
            for w in weights:
                t0 = time.perf_counter()
                r1 = register(c["Vs"], c["Fs"], c["Vt"], c["Ft"], li, lt, options=NricpOptions(dense_weight=w),
                              compute_metrics=False)
                s1 = time.perf_counter() - t0
                cells.append(gt_error(c, r1.V))
            print(f"| {name} | {k} | {100 * e0:.2f} | " + " | ".join(f"{100 * e:.2f}" for e in cells)
                  + f" | {100 * (cells[0] / e0 - 1):+.0f} % | {s0:.1f} / {s1:.1f} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="a,b,c")
    ap.add_argument("--cases", default=None, help="comma-separated pair cases for parts a and c")
    ap.add_argument("--sequences", default=None, help="comma-separated sequences for part b")
    ap.add_argument("--weights", default="1", help="dense weights for part c, comma-separated")
    ap.add_argument("--no-fill", action="store_true", help="part a without the dense fill-up")
    ap.add_argument("--fill-method", default=None, help="part a's fill-up: zoomout (default) or geodesic")
    ap.add_argument("--suggest-dense", type=float, default=0.0,
                    help="part a: also register from the suggested pairs with this dense_weight")
    ap.add_argument("--stability", type=float, default=None,
                    help="part a: SuggestOptions.stability (the leave-one-out test of the fill-up; default off)")
    args = ap.parse_args(argv)
    print(rb.machine())
    print(f"uptime: {os.popen('uptime').read().strip()}")
    cases = args.cases.split(",") if args.cases else list(PAIR_CASES)
    parts = args.parts.split(",")
    if "a" in parts:
        part_a(cases, fill=not args.no_fill, fill_method=args.fill_method, dense_weight=args.suggest_dense,
               stability=args.stability)
    if "b" in parts:
        part_b(args.sequences.split(",") if args.sequences else list(SEQUENCES))
    if "c" in parts:
        part_c(cases, weights=tuple(float(w) for w in args.weights.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
