"""Where the stages meet: the extension tables, the cache's keys and integrity, one run per OUT.

Facts checked: every package source file is part of every stage key (so no edit can reuse a
stale result); a damaged cache entry is recomputed with a note, never used; a second run
into a busy OUT fails with one line; a killed run's lock and temporary files are cleaned
up; a new export format / init / stage is one function plus one table entry.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estopmotion import export, inits, pipeline
from estopmotion.cli import main
from estopmotion.demo import demo_dir
from estopmotion.errors import OptionError

SRC = Path(pipeline.__file__).resolve().parents[2]  # .../src
FOUNDATION = ["mesh", "geometry", "closest", "metrics", "landmarks", "sparse", "errors", "fileio", "progress",
              "transforms", "coarse", "animation"]


def _small_project(dest: Path, formats: str = '["glb"]') -> Path:
    """The demo with the fast init, one in-between and few exports (a few seconds per run)."""
    shutil.copytree(demo_dir(), dest)
    toml = dest / "character.toml"
    text = toml.read_text().replace('init = "deform"', 'init = "rigid"').replace("frames = 6", "frames = 1")
    toml.write_text(text.replace('formats = ["glb", "obj", "usd"]', f"formats = {formats}\npreview = false"))
    return toml


def _env(pythonpath: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(pythonpath)}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("wiring")
    toml = _small_project(root / "p")
    anim, manifest = pipeline.run(toml, root / "out")
    return toml, root / "out", anim, manifest


# ----------------------------------------------------------------------------------------
# cache keys


_KEYS = "import estopmotion, estopmotion.pipeline as p; print(estopmotion.__file__); " \
        "print(' '.join(p.stage_key(s.name, 'same', {'options': 1}) for s in p.STAGES))"


def _keys_in(root: Path) -> list[str]:
    r = subprocess.run([sys.executable, "-c", _KEYS], env=_env(root), capture_output=True, text=True, check=True)
    where, keys = r.stdout.strip().splitlines()
    assert Path(where).resolve().is_relative_to(root.resolve()), where  # the copy, not the installed package
    return keys.split()


def test_every_source_file_is_in_every_stage_key(tmp_path):
    """Stale results are impossible: one changed byte in any module changes every stage's key."""
    root = tmp_path / "src"
    shutil.copytree(SRC / "estopmotion", root / "estopmotion", ignore=shutil.ignore_patterns("__pycache__", "data"))
    base = _keys_in(root)
    assert len(set(base)) == len(pipeline.STAGES)  # the stage name is part of the key
    assert _keys_in(root) == base  # deterministic
    edits = [f"{m}.py" for m in FOUNDATION] + ["register/nricp.py", "deform/thinshell.py", "export/gltf.py"]
    for rel in edits:
        f = root / "estopmotion" / rel
        original = f.read_bytes()
        f.write_bytes(original + b"\n# one byte more\n")
        changed = _keys_in(root)
        f.write_bytes(original)
        assert all(a != b for a, b in zip(base, changed)), rel


def test_options_and_inputs_change_the_key():
    assert pipeline.stage_key("register", "a", {"gamma": 1.0}) != pipeline.stage_key("register", "a", {"gamma": 2.0})
    assert pipeline.stage_key("register", "a") != pipeline.stage_key("register", "b")


# ----------------------------------------------------------------------------------------
# cache integrity


def _entry(out: Path, stage: str, i: int = 0) -> Path:
    return sorted((out / pipeline.CACHE_DIR).glob(f"{stage}-*.npz"))[i]


def _rerun_after(small_run, tmp_path, damage) -> tuple:
    toml, out0, anim0, _ = small_run
    out = tmp_path / "out"
    shutil.copytree(out0, out)
    damaged = damage(out)
    anim, manifest = pipeline.run(toml, out)
    return anim0, anim, damaged


def _damage_note(anim, entry: Path) -> bool:
    return any(entry.name in w and "damaged; recomputed" in w for w in anim.warnings)


@pytest.mark.parametrize("how", ["zeroed", "truncated"])
def test_damaged_register_entry_is_recomputed(small_run, tmp_path, how):
    def damage(out):
        e = _entry(out, "register", 1)
        data = e.read_bytes()
        e.write_bytes(bytes(len(data)) if how == "zeroed" else data[: len(data) // 2])
        return e

    anim0, anim, e = _rerun_after(small_run, tmp_path, damage)
    assert _damage_note(anim, e), anim.warnings
    assert np.allclose(anim.frames, anim0.frames, atol=1e-9)
    assert not anim.cached["register"]


def test_rescaled_interpolate_entry_is_recomputed(small_run, tmp_path):
    """A valid npz with wrong content (frames scaled by 2) is caught by its SHA-256, not used."""
    def damage(out):
        e = _entry(out, "interpolate")
        with np.load(e) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["frames"] = arrays["frames"] * 2.0
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        e.write_bytes(buf.getvalue())
        return e

    anim0, anim, e = _rerun_after(small_run, tmp_path, damage)
    assert _damage_note(anim, e)
    assert np.allclose(anim.frames, anim0.frames, atol=1e-9)
    assert not anim.cached["interpolate"] and anim.cached["register"]


def test_entries_carry_their_sha256(small_run):
    _, out, _, _ = small_run
    for e in (out / pipeline.CACHE_DIR).glob("*.npz"):
        assert e.name.split(".")[-2] == hashlib.sha256(e.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------
# one run per OUT


_HOLD = "import sys, time; from estopmotion.pipeline import out_lock\n" \
        "with out_lock(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)\n"


def test_a_busy_out_is_refused_with_one_line(tmp_path, capsys):
    toml = _small_project(tmp_path / "p")
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], env=_env(SRC), stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code = main(["reconstruct", str(toml), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1, err
        assert f"is in use by PID {holder.pid} (another estopmotion run)" in err[0]
        assert "choose another --out" in err[0]
    finally:
        holder.kill()
        holder.wait()


def test_stale_lock_is_taken_over_and_leftovers_removed(small_run, tmp_path):
    toml, out0, anim0, _ = small_run
    out = tmp_path / "out"
    shutil.copytree(out0, out)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (out / pipeline.LOCK_FILE).write_text(dead.stdout)
    leftovers = [out / ".blub.k2j3.part.glb", out / pipeline.CACHE_DIR / ".register-abc.x1.part.npz",
                 out / ".obj.q8w.part"]
    leftovers[0].write_bytes(b"half a glb")
    leftovers[1].write_bytes(b"half an entry")
    leftovers[2].mkdir()
    (leftovers[2] / "blub_0000.obj").write_text("v 0 0 0\n")
    anim, manifest = pipeline.run(toml, out)
    assert not [p for p in leftovers if p.exists()]
    assert not (out / pipeline.LOCK_FILE).exists()  # released at the end
    assert np.array_equal(anim.frames, anim0.frames)


def test_lock_is_reentrant_within_a_process_and_released(tmp_path):
    out = tmp_path / "out"
    with pipeline.out_lock(out):
        with pipeline.out_lock(out):
            assert (out / pipeline.LOCK_FILE).read_text().split()[0] == str(os.getpid())
        assert (out / pipeline.LOCK_FILE).exists()
    assert not (out / pipeline.LOCK_FILE).exists()


@pytest.mark.slow
def test_two_runs_racing_into_one_out(tmp_path):
    """Never two runs at once: each waits its turn or fails with the line; the files match the manifest."""
    toml = _small_project(tmp_path / "p")
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "from estopmotion.cli import entry; entry()", "reconstruct", str(toml), "--out",
           str(out), "--quiet"]
    procs = [subprocess.Popen(cmd, env=_env(SRC), stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(c for c, _ in results)
    assert codes in ([0, 0], [0, 2]), results
    for c, err in results:
        if c == 2:
            assert "is in use by PID" in err and "another estopmotion run" in err, err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"]
    for f, digest in manifest["files"].items():
        assert hashlib.sha256((out / f).read_bytes()).hexdigest() == digest, f
    assert not (out / pipeline.LOCK_FILE).exists()


# ----------------------------------------------------------------------------------------
# tables


def test_a_new_export_format_is_one_function_and_one_entry(small_run, tmp_path, monkeypatch):
    """Register a dummy format in the table; write_outputs runs it and lists its files."""
    toml, out0, anim, _ = small_run
    mod = type(sys)("estopmotion_test_dummy_format")

    def write(animation, out_dir, settings):
        p = Path(out_dir) / f"{animation.safe_name}.dummy.json"
        p.write_text(json.dumps({"frames": len(animation.frames), "fps": settings.fps}))
        return [p]

    mod.write = write
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setitem(export.WRITERS, "dummy", export.ExportFormat("dummy", f"{mod.__name__}:write", "test format"))
    toml.write_text(toml.read_text().replace('formats = ["glb"]', 'formats = ["glb", "dummy"]'))
    try:
        inputs = pipeline.prepare(toml)  # project.py accepts the new name from the table
        out = tmp_path / "out"
        shutil.copytree(out0, out)
        manifest = pipeline.write_outputs(inputs, anim, out)
    finally:
        toml.write_text(toml.read_text().replace('formats = ["glb", "dummy"]', 'formats = ["glb"]'))
    assert "blub.dummy.json" in manifest["files"]
    assert json.loads((out / "blub.dummy.json").read_text()) == {"frames": len(anim.frames), "fps": 12.0}


def test_missing_optional_dependency_skips_then_retries(small_run, tmp_path, monkeypatch):
    """A step skipped for a missing dependency is retried once it is installed (generic, not USD-only)."""
    toml, out0, anim, _ = small_run
    mod = type(sys)("estopmotion_test_optional_format")

    def write(animation, out_dir, settings):
        (Path(out_dir) / "opt.txt").write_text("x")
        return [Path(out_dir) / "opt.txt"]

    mod.write = write
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    fmt = export.ExportFormat("opt", f"{mod.__name__}:write", "needs a package", requires="no_such_pkg_xyz",
                              package="no-such-pkg", extra="opt")
    monkeypatch.setitem(export.WRITERS, "opt", fmt)
    out = tmp_path / "out"
    shutil.copytree(out0, out)
    inputs = pipeline.prepare(toml)
    inputs = dataclasses.replace(inputs, project=dataclasses.replace(
        inputs.project, export=dataclasses.replace(inputs.project.export, formats=("glb", "opt"))))
    m1 = pipeline.write_outputs(inputs, anim, out)
    assert "OPT skipped: no-such-pkg is not installed (pip install 'estopmotion[opt]')" in m1["warnings"]
    assert "opt.txt" not in m1["files"]
    monkeypatch.setitem(export.WRITERS, "opt", dataclasses.replace(fmt, requires="json"))  # "installed" now
    m2 = pipeline.write_outputs(inputs, anim, out)
    assert "opt.txt" in m2["files"] and not m2["warnings"]


def test_a_new_init_is_one_function_and_one_entry(small_run, tmp_path, monkeypatch):
    toml, _, anim0, _ = small_run
    mod = type(sys)("estopmotion_test_dummy_init")
    calls = []

    def run(source, target, pairs, options, progress):
        calls.append(sorted(options))
        return inits.INITS["rigid"].load()(source, target, pairs, options, progress)

    mod.run = run
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setitem(inits.INITS, "dummy", inits.Init("dummy", f"{mod.__name__}:run", "test init"))
    toml.write_text(toml.read_text().replace('init = "rigid"', 'init = "dummy"'))
    try:
        anim = pipeline.reconstruct(toml, tmp_path / "out")
    finally:
        toml.write_text(toml.read_text().replace('init = "dummy"', 'init = "rigid"'))
    assert calls == [["register"]] * 3
    assert np.allclose(anim.frames, anim0.frames, atol=1e-9)


def test_init_aliases_and_names():
    assert inits.get_init("procrustes") is inits.INITS["rigid"]
    assert inits.names()[0] == "rigid" and {"rigid", "deform", "parts", "auto"} <= set(inits.names())
    with pytest.raises(OptionError, match="choose one of rigid, deform"):
        inits.get_init("parts_by_magic")


def test_a_new_stage_is_one_function_and_one_entry(small_run, tmp_path, monkeypatch):
    toml, _, _, _ = small_run
    mod = type(sys)("estopmotion_test_dummy_stage")
    mod.run = lambda ctx, products: {"frame_count": len(products["interpolation"]["frames"])}
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    runmod = sys.modules["estopmotion.pipeline.run"]
    monkeypatch.setattr(runmod, "STAGES", list(runmod.STAGES))
    runmod.add_stage(pipeline.Stage("count_frames", f"{mod.__name__}:run", "test stage", key="none",
                                    extras=("frame_count",)), after="interpolate")
    assert [s.name for s in runmod.STAGES] == ["clean", "register", "align", "analyse", "interpolate", "count_frames",
                                               "export"]
    anim = pipeline.reconstruct(toml, tmp_path / "out")
    assert anim.extras["frame_count"] == len(anim.frames) and len(anim.frames) == 5


def test_project_and_cli_read_the_tables():
    from estopmotion import project

    assert project.EXPORT_FORMATS == export.format_names() == ("glb", "obj", "usd")
    assert project.REGISTER_INITS == inits.names()
    assert export.export_steps(("glb",), True) == ["glb", "preview", "report"]


def test_project_export_settings_is_the_animation_module_type():
    from estopmotion.animation import ExportSettings
    from estopmotion.project import ExportSettings as FromProject

    assert FromProject is ExportSettings and pipeline.Animation.__module__ == "estopmotion.animation"
