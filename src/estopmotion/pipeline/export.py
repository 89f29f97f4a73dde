"""Stage ``export``: every step of the :data:`estopmotion.export.WRITERS` table into OUT, with a manifest.

``OUT/manifest.json`` lists every file of every step with its SHA-256 and is rewritten after
each step.  A step whose files are all still there unchanged (same export key: same frames,
template and settings) is skipped; a step skipped because its optional dependency was
missing is retried once the dependency is installed; a report step is rebuilt when it is
missing or another step ran.  So a re-run gives byte-identical files and an interrupted
export resumes where it stopped.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

from ..animation import Animation
from ..export import WRITERS, export_steps
from ..fileio import write_json_atomic
from .cache import file_digest
from .stage import RunContext
from .validate import MANIFEST



def export_key(ctx: RunContext, anim: Animation) -> str:
    """Key of one export: frames, faces, UVs, ``[export]``, the input files, the stage timings."""
    h = hashlib.sha256(anim.frames.tobytes())
    h.update(anim.template.F.tobytes())
    if anim.template.has_uv:
        h.update(anim.template.UV.tobytes())
        h.update(anim.template.FUV.tobytes())
    return ctx.key("export", h.hexdigest(), ctx.inputs.project.export, sorted(ctx.inputs.digests.values()),
                   anim.timings.get("register"), anim.timings.get("interpolate"))


def _files_ok(out: Path, files: dict) -> bool:
    try:
        return all((out / f).is_file() and file_digest(out / f) == d for f, d in files.items())
    except OSError:
        return False


def _old_state(path: Path, key: str) -> dict:
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    ok = isinstance(old, dict) and old.get("key") == key and isinstance(old.get("steps"), dict)
    return old["steps"] if ok else {}


def _is_fresh(out: Path, step: str, st: dict | None, ran_any: bool) -> bool:
    fmt = WRITERS[step]
    if st is None or not _files_ok(out, st.get("files", {})):
        return False
    if st.get("missing") and fmt.available():  # skipped for a missing dependency that is there now
        return False
    return not (fmt.kind == "report" and ran_any)


def _export_seconds(state: dict) -> float:
    """Seconds of the finished non-report steps in ``state`` (step -> manifest entry)."""
    return sum(float(st["seconds"]) for s, st in state.items() if WRITERS[s].kind != "report")


def _step_warnings(state: dict) -> list[str]:
    """The warnings (a missing optional dependency) of the steps in ``state``, in its order."""
    return [st["warning"] for st in state.values() if st.get("warning")]


def _write_step(ctx: RunContext, anim: Animation, step: str, done: dict) -> dict:
    """Write one step's files; its manifest entry (files and their SHA-256, seconds, a missing dependency)."""
    out, ex = ctx.out, ctx.inputs.project.export
    fmt = WRITERS[step]
    t0 = time.perf_counter()
    info: dict = {}
    if not fmt.available():
        written, info = [], {"warning": fmt.missing_note(), "missing": fmt.requires}
    else:
        if fmt.kind == "report":
            anim.timings["export"] = _export_seconds(done)
            view = dataclasses.replace(anim, warnings=tuple(anim.warnings) + tuple(_step_warnings(done)))
        else:
            view = anim
        written = fmt.load()(view, out, ex)
    return {"files": {str(Path(p).relative_to(out)): file_digest(p) for p in dict.fromkeys(written)},
            "seconds": time.perf_counter() - t0, **info}


def run_step(ctx: RunContext, anim: Animation, step: str) -> tuple[dict, bool]:
    """One non-report step alone (a batch task, :mod:`.batch`): ``(its manifest entry, whether it ran)``.

    Skipped, as in :func:`run`, when the manifest of a finished export with the same key
    lists its files unchanged.  Writes only the step's own files (never ``manifest.json``):
    :func:`run` takes the entry through ``products["export_steps"]``.
    """
    if WRITERS[step].kind == "report":
        raise ValueError("the report step runs last, in run()")
    old = _old_state(ctx.out / MANIFEST, export_key(ctx, anim)).get(step)
    if _is_fresh(ctx.out, step, old, False):
        return old, False
    return _write_step(ctx, anim, step, {}), True


def unchanged(ctx: RunContext, anim: Animation) -> bool:
    """Whether :func:`run` would write nothing: the manifest of a finished export with the same key
    lists every step's files unchanged (a batch then renders no report parts beforehand)."""
    ex = ctx.inputs.project.export
    old = _old_state(ctx.out / MANIFEST, export_key(ctx, anim))
    return all(_is_fresh(ctx.out, step, old.get(step), False) for step in export_steps(ex.formats, ex.preview))


def run(ctx: RunContext, products: dict) -> dict:
    """Products: ``manifest`` (the dict written to ``OUT/manifest.json``).

    ``products["export_steps"]`` (optional): step -> ``(manifest entry, ran)`` of steps
    :func:`run_step` already did (in other processes); taken when their files verify.
    """
    anim: Animation = products["animation"]
    out, ex = ctx.out, ctx.inputs.project.export
    key = export_key(ctx, anim)
    man_path = out / MANIFEST
    steps = export_steps(ex.formats, ex.preview)
    state = {k: v for k, v in _old_state(man_path, key).items() if k in steps}
    ran_any = False
    for step, (entry, ran) in (products.get("export_steps") or {}).items():
        if step in steps and _files_ok(out, entry.get("files", {})):
            state[step] = entry
            ran_any = ran_any or ran

    def manifest(complete: bool) -> dict:
        files: dict = {}
        for st in steps:
            files.update(state.get(st, {}).get("files", {}))
        return {
            "format": "estopmotion.manifest/1", "key": key, "complete": complete, "character": anim.name,
            "frames": int(len(anim.frames)), "key_frames": [int(i) for i in anim.key_index],
            "fps": ex.fps, "hold": ex.hold, "files": files, "steps": state,
            "warnings": _step_warnings(state),
        }

    with ctx.bars("export") as cb:
        for i, step in enumerate(steps):
            cb(i, len(steps), step)
            if _is_fresh(out, step, state.get(step), ran_any):
                continue
            state[step] = _write_step(ctx, anim, step, {s: state[s] for s in steps if s in state})
            ran_any = True
            write_json_atomic(man_path, manifest(False))
        cb(len(steps), len(steps), "done")
    ctx.cached["export"] = not ran_any
    anim.timings["export"] = _export_seconds({s: state[s] for s in steps if s in state})
    result = manifest(True)
    if ran_any or not man_path.exists():
        write_json_atomic(man_path, result)
    return {"manifest": result}
