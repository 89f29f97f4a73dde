"""`estopmotion interpolate`: in-between frames through key poses with one connectivity."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..errors import MeshError, OptionError
from ..interpolate import EASINGS, METHODS
from ..project import InterpolateSettings
from ._common import OUT_DIR, PATH, check_outputs, default_help, given, load_checked, progress_bar, quiet_option


#: What interpolate writes into --out (an older folder of these may be replaced).
INTERPOLATION_FILES = ("frame_*.obj", "frames.mtl", "frames_texture.png", "frames.npy", "metrics.json")


def _check_one_connectivity(keys, meshes) -> None:
    """All keys must share one connectivity; the error names the odd one out.

    The odd key is the one whose (vertex count, faces) fewer keys share, so a bad first key is
    named as the bad one; with two keys that differ the message names both.
    """
    sigs = [(m.n_vertices, m.n_faces, m.F.tobytes()) for m in meshes]
    if len(set(sigs)) == 1:
        return
    counts = {s: sigs.count(s) for s in sigs}
    major = max(counts, key=lambda s: (counts[s], -sigs.index(s)))
    odd = next(i for i, s in enumerate(sigs) if s != major)
    ref = sigs.index(major)
    if counts[major] == 1:  # no majority (e.g. two keys): the later key against the first
        odd, ref = 1, 0
    m, r = meshes[odd], meshes[ref]
    if (m.n_vertices, m.n_faces) != (r.n_vertices, r.n_faces):
        what = f"{m.n_vertices} vertices / {m.n_faces} faces, expected {r.n_vertices} / {r.n_faces}"
    else:
        bad = int(np.flatnonzero((m.F != r.F).any(axis=1))[0])
        what = f"face {bad} is {m.F[bad].tolist()}, expected {r.F[bad].tolist()}"
    shared = f", as {counts[major]} of the {len(keys)} keys have it" if counts[major] > 1 else ""
    raise MeshError(f"connectivity differs from {keys[ref]}{shared}: {what} (register the scans onto one template "
                    "first)", str(keys[odd]))


@click.command()
@click.argument("keys", nargs=-1, type=PATH, metavar="KEY0 KEY1 [KEY2 ...]")
@click.option("--frames", "-n", "frames", type=int, default=None,
              help=default_help("In-betweens between each consecutive pair of keys.", InterpolateSettings, "frames"))
@click.option("--method", type=click.Choice(METHODS), default=None,
              help=default_help("ARAP (rotation-aware, keeps limbs' shape) or linear (baseline).",
                                InterpolateSettings, "method"))
@click.option("--keep-volume/--free-volume", "keep_volume", default=None,
              help=default_help("Offset every in-between so its enclosed volume lies between its keys' (closed meshes).",
                                InterpolateSettings, "keep_volume"))
@click.option("--easing", type=click.Choice(EASINGS), default=None,
              help=default_help("Timing within each pair: uniform, or ease-in/ease-out (smoothstep).",
                                InterpolateSettings, "easing"))
@click.option("--out", "out", type=OUT_DIR, required=True, help="Output directory (replaced as a whole).")
@quiet_option
def interpolate(keys: tuple[Path, ...], frames: int | None, method: str | None, keep_volume: bool | None,
                easing: str | None, out: Path, quiet: bool) -> int:
    """Interpolate in-betweens through the key poses KEY0 KEY1 ... (same connectivity).

    Writes OUT/frame_0000.obj ... in animation order (keys included, FRAMES in-betweens
    between each consecutive pair; textured when KEY0 has UVs, one shared frames.mtl),
    OUT/frames.npy (all frames as one (n_frames, n_vertices, 3) array) and OUT/metrics.json
    with per-frame mean and standard deviation of the relative area and volume distortion
    against KEY0 (thesis eq. 3.6) and the enclosed volume.  OUT is written atomically: an
    error or interruption leaves no partial output.
    """
    from ..export.obj import write_obj_frames
    from ..fileio import atomic_dir, write_json_atomic
    from ..interpolate import interpolate_sequence

    st = InterpolateSettings(**{k: v for k, v in dict(frames=frames, method=method, easing=easing,
                                                      keep_volume=keep_volume).items() if v is not None})
    frames, method, easing = st.frames, st.method, st.easing
    if len(keys) < 2:
        raise OptionError(f"need at least two key poses to interpolate, got {len(keys)}"
                          + (f" ({keys[0]})" if keys else ""))
    if frames < 0:
        raise OptionError(f"--frames must be 0 or more, got {frames}")
    check_outputs(inputs=keys, folders={out: INTERPOLATION_FILES})
    meshes = [load_checked(k) for k in keys]
    _check_one_connectivity(keys, meshes)
    m0 = meshes[0]
    with progress_bar("interpolate", quiet) as cb:
        res = interpolate_sequence([m.V for m in meshes], m0.F, frames, method=method, easing=easing, progress=cb,
                                   keep_volume=st.keep_volume)
    key_of = {int(f): i for i, f in enumerate(res.key_index)}
    records = []
    with atomic_dir(out, patterns=INTERPOLATION_FILES) as tmp:
        seq = write_obj_frames(m0, res.frames, tmp, stem="frame", mtl_name="frames.mtl")
        for i, f in enumerate(seq.files):
            rec = {"frame": i, "file": f.name, "time": float(res.times[i]),
                   "key": str(keys[key_of[i]]) if i in key_of else None}
            rec.update(res.stats[i])
            records.append(rec)
        np.save(tmp / "frames.npy", res.frames)
        write_json_atomic(tmp / "metrics.json", {
            "format": "estopmotion.interpolation/1",
            "method": method,
            "easing": easing,
            "keep_volume": st.keep_volume,
            "frames_between": frames,
            "keys": [str(k) for k in keys],
            "key_frames": res.key_index.tolist(),
            "vertices": m0.n_vertices,
            "faces": m0.n_faces,
            "distortion": "relative to KEY0 per face, d = current / initial - 1 (thesis eq. 3.6); "
                          "volume: enclosed volume of the closed mesh (null if open)",
            "seconds_setup": res.seconds_setup,
            "seconds_frames": res.seconds_frames,
            "frames": records,
        })
    if not quiet:
        worst = max(abs(r["area_mean"]) for r in records)
        click.echo(f"wrote {len(records)} frames ({method}, {easing}) to {out}; "
                   f"worst mean area distortion {worst:.2e}", err=True)
    return 0
