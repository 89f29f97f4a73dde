"""`estopmotion interpolate`: in-between frames through key poses with one connectivity."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from ..errors import MeshError, OptionError
from ..interpolate import EASINGS, METHODS
from ..project import InterpolateSettings
from ._common import OUT_DIR, PATH, default_help, given, load_checked, progress_bar, quiet_option


@click.command()
@click.argument("keys", nargs=-1, type=PATH, metavar="KEY0 KEY1 [KEY2 ...]")
@click.option("--frames", "-n", "frames", type=int, default=None,
              help=default_help("In-betweens between each consecutive pair of keys.", InterpolateSettings, "frames"))
@click.option("--method", type=click.Choice(METHODS), default=None,
              help=default_help("ARAP (rotation-aware, keeps limbs' shape) or linear (baseline).",
                                InterpolateSettings, "method"))
@click.option("--easing", type=click.Choice(EASINGS), default=None,
              help=default_help("Timing within each pair: uniform, or ease-in/ease-out (smoothstep).",
                                InterpolateSettings, "easing"))
@click.option("--out", "out", type=OUT_DIR, required=True, help="Output directory (replaced as a whole).")
@quiet_option
def interpolate(keys: tuple[Path, ...], frames: int | None, method: str | None, easing: str | None, out: Path,
                quiet: bool) -> int:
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

    st = InterpolateSettings(**given(frames=frames, method=method, easing=easing))
    frames, method, easing = st.frames, st.method, st.easing
    if len(keys) < 2:
        raise OptionError(f"need at least two key poses to interpolate, got {len(keys)}"
                          + (f" ({keys[0]})" if keys else ""))
    if frames < 0:
        raise OptionError(f"--frames must be 0 or more, got {frames}")
    if out.exists() and not out.is_dir():
        raise OptionError("output exists and is not a directory", str(out))
    meshes = [load_checked(k) for k in keys]
    m0 = meshes[0]
    for path, m in zip(keys[1:], meshes[1:]):
        if m.n_vertices != m0.n_vertices or m.n_faces != m0.n_faces:
            raise MeshError(f"connectivity differs from {keys[0]}: {m.n_vertices} vertices / {m.n_faces} faces, "
                            f"expected {m0.n_vertices} / {m0.n_faces} (register the scans onto one template first)",
                            str(path))
        if not np.array_equal(m.F, m0.F):
            bad = int(np.flatnonzero((m.F != m0.F).any(axis=1))[0])
            raise MeshError(f"connectivity differs from {keys[0]}: face {bad} is {m.F[bad].tolist()}, "
                            f"expected {m0.F[bad].tolist()} (register the scans onto one template first)", str(path))
    with progress_bar("interpolate", quiet) as cb:
        res = interpolate_sequence([m.V for m in meshes], m0.F, frames, method=method, easing=easing, progress=cb)
    key_of = {int(f): i for i, f in enumerate(res.key_index)}
    records = []
    with atomic_dir(out) as tmp:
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
