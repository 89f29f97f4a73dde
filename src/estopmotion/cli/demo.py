"""`estopmotion demo`: reconstruct the bundled character end to end (the README's main command).

Runs exactly what ``estopmotion reconstruct <demo>/character.toml --out DIR`` runs on the
bundled fish blub (three key poses, see ``estopmotion/data/demo/README.md``) and, because the
demo ships the ground truth of every pose, also reports how far each registered pose lies
from it.
"""
from __future__ import annotations

from pathlib import Path

import click

from ._common import OUT_DIR, quiet_option


@click.command()
@click.option("--out", "out", type=OUT_DIR, default=Path("demo-out"), show_default=True,
              help="Output folder: GLB, OBJ sequence, USD, previews and report.html.")
@click.option("--fresh", is_flag=True, help="Ignore cached stage results and recompute everything.")
@quiet_option
def demo(out: Path, fresh: bool, quiet: bool) -> int:
    """Reconstruct the bundled demo fish (blub, three key poses) into OUT."""
    from ..demo import demo_project
    from .project import run_project

    code = run_project(demo_project(), out, fresh=fresh, quiet=quiet, label="demo 'blub'")
    if code == 0 and not quiet:
        _ground_truth_summary(out)
        click.echo(f"open {out / 'report.html'} in a browser; import {out / 'blub.glb'} into Blender "
                   "(see docs/tutorial.md)")
    return code


def _ground_truth_summary(out: Path) -> None:
    """Registered template vs the demo's ground truth, per pose (fractions of the bbox diagonal)."""
    import numpy as np

    from .. import pipeline
    from ..demo import demo_dir, demo_project

    try:
        inputs = pipeline.prepare(demo_project())
        anim = pipeline.reconstruct(inputs, out)  # all stages come from the cache here
    except Exception:  # the summary is a bonus; the run itself already succeeded
        return
    for pose, pr in zip(inputs.project.poses, anim.poses):
        gt_path = demo_dir() / f"{Path(pose.scan).stem}.gt.npy"
        if not gt_path.exists():
            continue
        gt = np.load(gt_path)
        if gt.shape != pr.V.shape:
            continue
        diag = float(np.linalg.norm(gt.max(0) - gt.min(0)))
        err = np.linalg.norm(pr.V - gt, axis=1) / diag
        click.echo(f"  {pose.name}: distance to ground truth mean {100 * err.mean():.2f} %, "
                   f"max {100 * err.max():.2f} % of the bounding-box diagonal")
