"""`estopmotion landmarks ...`: landmark pairs without typing vertex ids (``suggest``)."""
from __future__ import annotations

from pathlib import Path

import click

from ..errors import MeshError
from ._common import PATH, given, load_checked


@click.group()
def landmarks():
    """Landmark pairs between a template and a scan, found automatically."""


@landmarks.command()
@click.argument("template", type=PATH)
@click.argument("scan", type=PATH)
@click.option("--out", "out", type=PATH, required=True,
              help="Landmark file to write (estopmotion.landmarks/1 JSON with a confidence per pair).")
@click.option("--count", type=int, default=None,
              help="Pairs to suggest at most (default: 15; 0: every consistent salient pair).")
@click.option("--seed", type=int, default=None, help="RANSAC seed (default: 0; results are deterministic).")
@click.option("--stability", type=float, default=None,
              help="Fill up only with map matches that move less than this fraction of the scan diagonal when "
                   "any one salient pair is left out (e.g. 0.015): fewer, surer pairs to check; default off.")
def suggest(template: Path, scan: Path, out: Path, count: int | None, seed: int | None,
            stability: float | None) -> int:
    """Suggest landmark pairs TEMPLATE -> SCAN from salient points, written to --out.

    Extremities and curvature features of both meshes are matched by their heat/wave-kernel
    signatures, keeping only pairs consistent with one pose change (geodesic distances kept,
    one similarity up to bending).  Each pair gets a confidence (0..1); check them in
    `estopmotion pick TEMPLATE SCAN --landmarks OUT --out OUT`.
    """
    from ..correspond import SuggestOptions, suggest_pairs
    from ..landmarks import save_landmarks
    from .pick import _check_out

    opts = SuggestOptions(**given(count=count, seed=seed, stability=stability))
    opts.validate()
    _check_out(out, (template, scan))
    tpl = load_checked(template)
    scn = load_checked(scan)
    try:
        sg = suggest_pairs(tpl.V, tpl.F, scn.V, scn.F, opts)
    except MeshError as exc:  # name the file the problem is in
        bad = template if exc.problem.startswith("template") else scan
        raise MeshError(exc.problem, str(bad)) from None
    save_landmarks(out, sg.source_vertex, sg.target_vertex, confidence=sg.confidence)
    n_low = int((sg.confidence < 0.5).sum())
    click.echo(f"{out}: {len(sg)} suggested pairs ({sum(k == 'salient' for k in sg.kind)} salient, "
               f"{sum(k == 'dense' for k in sg.kind)} from dense matches; {n_low} with confidence < 0.5: check them)")
    return 0
