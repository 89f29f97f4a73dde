"""`estopmotion analyse`: thesis 2.2's character analysis of a project or of two meshes."""
from __future__ import annotations

import json
from pathlib import Path

import click

from ..errors import MeshError, OptionError
from ._common import OUT_DIR, PATH, check_outputs, progress_bar, quiet_option

#: Largest size ratio of two meshes (landmark similarity scale, or cube root of the volume
#: ratio) before they count as being in different units (as the pipeline's scale check).
MAX_SCALE_RATIO = 1.2


def _closed(mesh, path) -> None:
    from ..validate import require

    try:
        require(mesh, closed=True, manifold=True)
    except MeshError as exc:
        raise MeshError(f"{exc.problem}; the analysis needs the volume it encloses: run 'estopmotion clean' on it "
                        "first", str(path)) from None


def _check_units(src, tgt, source: Path, target: Path, pairs) -> None:
    from ..geometry import signed_volume
    from ..transforms import decompose_similarity, similarity_transform

    if src.units and tgt.units and src.units != tgt.units:
        raise OptionError(f"is in {tgt.units!r} but {source.name} is in {src.units!r}: convert one scan to the "
                          "other's units first", str(target))
    if pairs is not None:
        s = decompose_similarity(similarity_transform(src.V[pairs.source_vertex], pairs.target_point))[0]
        how = "landmark similarity scale"
    else:
        s = abs(signed_volume(tgt.V, tgt.F) / signed_volume(src.V, src.F)) ** (1 / 3)
        how = "cube root of the volume ratio"
    if not (1 / MAX_SCALE_RATIO <= s <= MAX_SCALE_RATIO):
        raise OptionError(f"is {s:.3g}x the size of {source.name} ({how}): were they scanned in different units?  "
                          "Rescale one scan to the other's units first", str(target))


def _text_table(head: list[str], rows: list[list[str]]) -> str:
    w = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = lambda r: "  ".join(str(x).ljust(n) for x, n in zip(r, w)).rstrip()  # noqa: E731
    return "\n".join([line(head), line(["-" * n for n in w])] + [line(r) for r in rows])


def human(d: dict) -> str:
    """The human-readable form of an analysis dict."""
    from ..export.analysis_section import motion_rows, part_rows, score_lines, transition_rows

    out = [f"analysis of {len(d['meshes'])} poses: {', '.join(d['meshes'])}", "", "transitions (overlap = "
           "volume(source & target) / volume(source) after alignment; small >= 0.8, intermediate >= 0.4):",
           _text_table(*transition_rows(d))]
    head, rows = motion_rows(d)
    if rows:
        out += ["", "per-part motion (residuals over the part's RMS radius; ratios pose 1 / pose 0):",
                _text_table(head, rows)]
    sal = d["salient_points"]
    per = ", ".join(f"{n}: {v['salient_points']}" for n, v in d["parts"].items())
    out += ["", f"salient points on the first pose: {sal['count']} ({per})"]
    head, rows = part_rows(d)
    if rows:
        out += ["", "parts scored by equation (2.1):", _text_table(head, rows)]
    out += [""] + score_lines(d)
    if d.get("notes"):
        out += [""] + [f"note: {n}" for n in d["notes"]]
    return "\n".join(out)


def _parts(path: Path | None, mesh):
    if path is None:
        return None
    from ..pipeline.analyse import load_parts

    return load_parts(path, mesh)


@click.command()
@click.argument("inputs", nargs=-1, type=PATH)
@click.option("--landmarks", "landmarks", type=PATH, default=None,
              help="SOURCE TARGET only: landmark pairs source vertex -> target (else principal axes + ICP).")
@click.option("--out", "out", type=PATH, default=None, help="Write the analysis as JSON (estopmotion.analysis/1).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of the tables.")
@click.option("--out-dir", "out_dir", type=OUT_DIR, default=None,
              help="A project only: the output folder of a reconstruct; its cached registration is reused (missing "
                   "poses are registered and cached there), so parts' motion is measured on one connectivity.")
@click.option("--parts", "parts_file", type=PATH, default=None,
              help="Parts file (estopmotion.parts/1: {\"parts\": {name: [vertex ids]}}) of the template / SOURCE; "
                   "default: the project's [analyse] parts, else the whole character as one part.")
@click.option("--grid", type=int, default=None, help="Cells along the longest side for per-part volumes (default 48).")
@quiet_option
def analyse(inputs: tuple[Path, ...], landmarks: Path | None, out: Path | None, as_json: bool, out_dir: Path | None,
            parts_file: Path | None, grid: int | None, quiet: bool) -> int:
    """Classify a character (thesis 2.2): overlap per pose pair, animation class per part, C1/C2/C3.

    INPUTS is a character.toml (its poses in order) or SOURCE TARGET (two closed meshes).
    Overlaps are exact mesh booleans after global alignment; per-part motion needs one
    connectivity (registered poses: give --out-dir of a reconstruct, or two registered
    meshes).  Prints tables (or --json); --out writes the JSON.
    """
    if not inputs:
        raise OptionError("give a character.toml, or SOURCE TARGET (two meshes)")
    if len(inputs) > 2:
        raise OptionError(f"{len(inputs)} inputs given: give a character.toml, or SOURCE TARGET (two meshes)")
    project = inputs[0] if len(inputs) == 1 and inputs[0].suffix.lower() == ".toml" else None
    if project is None and len(inputs) == 1:
        raise OptionError("one pose only: the analysis compares poses; give SOURCE TARGET or a character.toml with "
                          "at least two poses", str(inputs[0]))
    if project is None and any(p.suffix.lower() == ".toml" for p in inputs):
        raise OptionError("a project is analysed on its own: estopmotion analyse character.toml")
    if project is not None and landmarks is not None:
        raise OptionError("--landmarks is for SOURCE TARGET; a project's poses bring their own", str(landmarks))
    if project is None and out_dir is not None:
        raise OptionError("--out-dir is for a project (the folder of its reconstruct)", str(out_dir))
    if out is not None and out.suffix.lower() != ".json":
        raise OptionError("the analysis is written as a .json file", str(out))
    if grid is not None and not 4 <= grid <= 256:
        raise OptionError(f"--grid {grid}: give 4..256 cells along the longest side (recommended 48)")
    ins = list(inputs) + [p for p in (landmarks, parts_file) if p is not None]
    if project is not None and out is not None:  # the project's scans and landmark files are inputs too
        from ..project import load_project

        ins += load_project(project, check_options=False).input_files()
    check_outputs([out], ins)
    if project is not None:
        d = _analyse_project(project, out_dir, parts_file, grid, quiet)
    else:
        d = _analyse_pair(inputs[0], inputs[1], landmarks, parts_file, grid)
    from ..fileio import write_json_atomic
    from ..pipeline.cache import jsonable

    d = jsonable(d)
    if out is not None:
        write_json_atomic(out, d)
    if as_json:
        click.echo(json.dumps(d, indent=1))
    elif not quiet:
        click.echo(human(d))
        if out is not None:
            click.echo(f"wrote {out}")
    return 0


def _analyse_pair(source: Path, target: Path, landmarks: Path | None, parts_file: Path | None, grid: int | None) -> dict:
    from ..analysis import analyse as run_analysis
    from ..io import load_mesh
    from ..landmarks import check_fit, load_landmarks

    src, tgt = load_mesh(source), load_mesh(target)
    _closed(src, source)
    _closed(tgt, target)
    pairs = None
    if landmarks is not None:
        pairs = load_landmarks(landmarks, src.n_vertices, tgt.V)
        check_fit(pairs, src, tgt, landmarks)
    _check_units(src, tgt, source, target, pairs)
    shared = src.same_connectivity(tgt)
    if parts_file is not None and not shared:
        raise OptionError("parts need one connectivity (SOURCE and TARGET with the same vertices and faces, e.g. "
                          "the template and its registration): register SOURCE onto TARGET first", str(parts_file))
    parts = _parts(parts_file, src)
    a = run_analysis([src, tgt], [(0, 1) if pairs is None else (0, 1, pairs)], parts,
                     **({"grid": grid} if grid else {}), name=source.stem)
    d = a.to_dict()
    if not shared:
        d["notes"].append("SOURCE and TARGET have different connectivity: whole-mesh overlap only (register SOURCE "
                          "onto TARGET and analyse SOURCE against the result to measure motion and classes)")
    return d


def _analyse_project(project: Path, out_dir: Path | None, parts_file: Path | None, grid: int | None,
                     quiet: bool) -> dict:
    from .. import pipeline
    from ..pipeline.analyse import analyse_registered, analyse_scans, parts_path, registered_products, registration_noise

    inputs = pipeline.prepare(project)  # every check before any work
    proj = inputs.project
    if len(proj.poses) < 2:
        raise OptionError(f"one pose only ({proj.poses[0].name}): the analysis compares consecutive key poses; add "
                          "another [[poses]]", str(proj.path))
    names = [p.name for p in proj.poses]
    grid = grid or proj.analyse.grid
    ppath = parts_file or parts_path(proj)
    if out_dir is not None:
        pipeline.check_out_dir(out_dir)
        pipeline.check_outputs(inputs, out_dir)
        if ppath is not None:
            _parts(ppath, inputs.template)  # fits the template: checked before registering
        products = registered_products(inputs, out_dir, lambda s: progress_bar(s, quiet))
        tpl = products["template"]
        a = analyse_registered(tpl, list(products["aligned"]), names, parts=_parts(ppath, tpl),
                               align=proj.interpolate.align, grid=grid, name=proj.name,
                               noise=registration_noise(products))
        d = a.to_dict()
        d["registration"] = str(out_dir)
        return d
    for pose, scan in zip(proj.poses, inputs.scans):
        _closed(scan, pose.scan)
    a = analyse_scans(inputs.template, inputs.scans, inputs.pairs, names, grid=grid, name=proj.name)
    d = a.to_dict()
    if any(t["motions"] is None for t in d["transitions"]):
        d["notes"].append("no registration given (--out-dir of a reconstruct): the scans do not share one "
                          "connectivity, so only whole-mesh overlaps are measured (no per-part motion, classes or "
                          "score)")
    if ppath is not None:
        d["notes"].append(f"parts file {ppath} not used: parts need the registered poses (--out-dir)")
    return d
