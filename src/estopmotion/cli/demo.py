"""`estopmotion demo`: the bundled character (first version: load, validate, summarise).

Later the body runs the whole reconstruction into ``--out``; for now it checks that the
bundled data are what the pipeline needs and prints what is there.
"""
from __future__ import annotations

from pathlib import Path

import click

from ._common import OUT_DIR, quiet_option, write_report


@click.command()
@click.option("--out", "out", type=OUT_DIR, default=None,
              help="Folder for the demo output (now: a demo-summary.json).")
@quiet_option
def demo(out: Path | None, quiet: bool) -> int:
    """Load and validate the bundled demo fish (blub, three key poses) and summarise it."""
    from ..demo import load_demo
    from ..geometry import signed_volume

    ch = load_demo(validate=True)
    t = ch.template
    vol_t = signed_volume(t.V, t.F)
    summary = {
        "character": ch.config["character"].get("name", "demo"),
        "project": str(ch.project_file),
        "template": {"vertices": t.n_vertices, "faces": t.n_faces, "volume": vol_t,
                     "textured": t.has_uv, "texture": str(t.material.texture) if t.material else None},
        "poses": [],
    }
    for name, scan, lm in zip(ch.pose_names, ch.poses, ch.landmarks):
        vol = signed_volume(scan.V, scan.F)
        summary["poses"].append({"name": name, "scan": Path(scan.path).name, "vertices": scan.n_vertices,
                                 "faces": scan.n_faces, "landmarks": len(lm), "volume": vol,
                                 "volume_change": vol / vol_t - 1.0})
    if out is not None:
        write_report(out / "demo-summary.json", summary)
    if not quiet:
        click.echo(f"demo character '{summary['character']}' ({ch.project_file})")
        click.echo(f"  template   {t.n_vertices:5d} vertices {t.n_faces:5d} faces  volume {vol_t:.4f}  "
                   f"textured ({Path(t.material.texture).name})")
        for p in summary["poses"]:
            click.echo(f"  {p['name']:18s} {p['vertices']:5d} vertices {p['faces']:5d} faces  volume {p['volume']:.4f} "
                       f"({100 * p['volume_change']:+.2f} %)  {p['landmarks']} landmarks")
        click.echo("  ok: template closed, manifold, textured; scans closed and manifold; landmarks in range")
        if out is not None:
            click.echo(f"  wrote {out / 'demo-summary.json'}")
    return 0
