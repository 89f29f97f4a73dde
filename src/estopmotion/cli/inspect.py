"""`estopmotion info` and `estopmotion check`: look at a mesh before using it."""
from __future__ import annotations

import json
from pathlib import Path

import click

from ..io import load_mesh
from ..validate import diagnose
from ._common import PATH


@click.command()
@click.argument("mesh", type=PATH)
@click.option("--json", "as_json", is_flag=True, help="Print the diagnosis as JSON.")
def check(mesh: Path, as_json: bool) -> int:
    """Report what later stages would reject in MESH; exit 1 if anything.

    Checks open boundaries, non-manifold edges and vertices, components, genus, degenerate
    and duplicate faces, inconsistent winding and inverted normals.
    """
    m = load_mesh(mesh)
    d = diagnose(m)
    d["self_intersecting_faces"] = _self_intersections(m)
    if as_json:
        click.echo(json.dumps({"file": str(mesh), **d}, indent=2))
    else:
        click.echo(f"{mesh}: {d['vertices']} vertices, {d['faces']} faces, {d['components']} component(s)"
                   + (f", genus {d['genus']}" if d["genus"] is not None else ""))
        for p in d["problems"]:
            click.echo(f"  problem: {p}")
        if d["self_intersecting_faces"]:
            click.echo(f"  note: {d['self_intersecting_faces']} self-intersecting faces (later stages accept them; "
                       "'estopmotion clean' removes them where MeshFix keeps the shape)")
        if not d["problems"]:
            click.echo("  ok: closed, 2-manifold, single component, consistently outward")
    return 1 if d["problems"] else 0


def _self_intersections(m) -> int | None:
    """Faces that intersect another face (pymeshlab), or None if it cannot tell."""
    try:
        from ..cleanup import count_self_intersections as count

        return count(m.V, m.F)
    except Exception:  # informational only: never turn a check into a crash
        return None


@click.command()
@click.argument("mesh", type=PATH)
def info(mesh: Path) -> int:
    """Summarise MESH: counts, bounding box, UVs and texture, units."""
    import numpy as np

    m = load_mesh(mesh)
    lo, hi = m.V.min(0), m.V.max(0)
    click.echo(f"{mesh}")
    click.echo(f"  vertices {m.n_vertices}, faces {m.n_faces}")
    click.echo(f"  bounding box min {np.round(lo, 6).tolist()} max {np.round(hi, 6).tolist()}")
    click.echo(f"  units {m.units or 'as in file (format declares none)'}")
    tex = m.material.texture if m.material else None
    click.echo(f"  uv {'yes' if m.has_uv else 'no'}, texture {tex or ('in memory' if m.material and m.material.image else 'none')}")
    return 0
