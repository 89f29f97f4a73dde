"""Output safety (issue 17): nothing of the user's is ever replaced, overwritten or written through a link.

Unit tests of the guards in :mod:`estopmotion.fileio`; the commands that use them are tested
end to end further down (every failure the outside audit found).
"""
from __future__ import annotations

import os

import pytest

from estopmotion.errors import OutputError
from estopmotion.fileio import (MARKER, atomic_dir, atomic_path, check_not_inputs, check_output_file,
                                check_replaceable_dir, check_writable, remove_leftovers)


def _user_folder(tmp_path, name="scans"):
    d = tmp_path / name
    d.mkdir()
    (d / "pose_0.obj").write_text("v 0 0 0\n")
    (d / "notes.txt").write_text("my notes\n")
    return d


def test_a_folder_of_user_files_is_never_replaced(tmp_path):
    d = _user_folder(tmp_path)
    with pytest.raises(OutputError, match="did not write"):
        with atomic_dir(d) as tmp:
            (tmp / "frame_0000.obj").write_text("v 1 1 1\n")
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt", "pose_0.obj"]
    assert not [p for p in tmp_path.iterdir() if ".part" in p.name]


def test_a_folder_we_wrote_is_replaced_and_marked(tmp_path):
    d = tmp_path / "out"
    with atomic_dir(d) as tmp:
        (tmp / "a.obj").write_text("1")
    assert (d / MARKER).is_file()
    with atomic_dir(d) as tmp:
        (tmp / "b.obj").write_text("2")
    assert sorted(p.name for p in d.iterdir()) == sorted([MARKER, "b.obj"])
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no .old / .part left


def test_outputs_of_older_releases_are_recognised_by_their_names(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(3):
        (d / f"frame_{i:04d}.obj").write_text("v 0 0 0\n")
    check_replaceable_dir(d, ["frame_*.obj", "frames.npy"])
    (d / "mine.blend").write_text("x")
    with pytest.raises(OutputError, match="mine.blend"):
        check_replaceable_dir(d, ["frame_*.obj", "frames.npy"])


def test_empty_and_missing_folders_are_fine(tmp_path):
    check_replaceable_dir(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    check_replaceable_dir(tmp_path / "empty")


def test_symlinked_folder_is_refused_and_its_target_untouched(tmp_path):
    real = _user_folder(tmp_path, "real")
    link = tmp_path / "obj"
    link.symlink_to(real, target_is_directory=True)
    with pytest.raises(OutputError, match="symbolic link"):
        with atomic_dir(link) as tmp:
            (tmp / "x.obj").write_text("1")
    assert link.is_symlink() and sorted(p.name for p in real.iterdir()) == ["notes.txt", "pose_0.obj"]
    # even a marked folder behind a link is refused: we never write through links
    (real / MARKER).write_text("{}")
    with pytest.raises(OutputError, match="symbolic link"):
        check_replaceable_dir(link)


def test_output_equal_to_an_input_is_refused(tmp_path):
    lm = tmp_path / "pose.landmarks.json"
    lm.write_text("{}")
    with pytest.raises(OutputError, match="would overwrite the input"):
        check_not_inputs([tmp_path / "report.json", lm], [tmp_path / "a.obj", lm])
    # through a symlink and through a hard link
    sl = tmp_path / "link.json"
    sl.symlink_to(lm)
    with pytest.raises(OutputError, match="input"):
        check_not_inputs([sl], [lm])
    hl = tmp_path / "hard.json"
    os.link(lm, hl)
    with pytest.raises(OutputError, match="input"):
        check_not_inputs([hl], [lm])
    # a relative spelling of the same path
    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        with pytest.raises(OutputError):
            check_not_inputs(["./pose.landmarks.json"], [lm])
    finally:
        os.chdir(cwd)
    check_not_inputs([tmp_path / "new.json"], [lm])  # distinct: fine


def test_output_file_that_is_a_folder_or_link_is_refused(tmp_path):
    (tmp_path / "dir.obj").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        check_output_file(tmp_path / "dir.obj")
    with pytest.raises(OutputError, match="is a folder"):
        with atomic_path(tmp_path / "dir.obj") as tmp:
            tmp.write_text("x")
    (tmp_path / "t.obj").write_text("x")
    (tmp_path / "l.obj").symlink_to(tmp_path / "t.obj")
    with pytest.raises(OutputError, match="symbolic link"):
        check_output_file(tmp_path / "l.obj")


def test_unwritable_location_is_one_error_before_any_work(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permission bits
            pytest.skip("running as root: permission bits do not stop writes (read-only mounts are tested below)")
        with pytest.raises(OutputError, match="permission denied"):
            check_writable(ro / "out")
    finally:
        ro.chmod(0o700)


def test_read_only_bind_mount_is_detected(tmp_path):
    """A read-only bind mount (root only): the check says so before any work."""
    import subprocess

    if os.geteuid() != 0:
        pytest.skip("bind mounts need root")
    src, mnt = tmp_path / "src", tmp_path / "mnt"
    src.mkdir()
    mnt.mkdir()
    if subprocess.call(["mount", "--bind", "-o", "ro", str(src), str(mnt)], stderr=subprocess.DEVNULL) != 0:
        pytest.skip("mount --bind is not allowed in this sandbox")
    try:
        with pytest.raises(OutputError, match="read-only"):
            check_writable(mnt / "out")
        with pytest.raises(OutputError, match="cannot write"):
            with atomic_path(mnt / "x.obj") as tmp:
                tmp.write_text("x")
    finally:
        subprocess.call(["umount", str(mnt)])


def test_full_disk_is_detected_up_front(tmp_path):
    with pytest.raises(OutputError, match="MB free"):
        check_writable(tmp_path, need_bytes=2**62)


def test_leftovers_of_killed_runs_are_removed_and_nothing_else(tmp_path):
    (tmp_path / ".blub.abc.part.glb").write_text("half")
    (tmp_path / ".obj.xyz.part").mkdir()
    (tmp_path / ".obj.q.old.part").mkdir()
    (tmp_path / "keep.part.txt").write_text("user file: not hidden")
    (tmp_path / ".hidden").write_text("user's")
    removed = remove_leftovers(tmp_path)
    assert len(removed) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden", "keep.part.txt"]


# ----------------------------------------------------------------------------------------
# the audit's data-loss cases, through the real commands

import hashlib  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from conftest import icosphere, one_error  # noqa: E402
from estopmotion.cli import main  # noqa: E402
from estopmotion.demo import demo_dir  # noqa: E402
from estopmotion.landmarks import farthest_point_sample, save_landmarks  # noqa: E402
from estopmotion.mesh import Mesh, save_mesh  # noqa: E402


def _digests(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()}


def _demo_project(root: Path, *, scans_dir: str = "", frames: int = 1) -> Path:
    """The demo character copied to ``root``; its scans (and landmarks) optionally in a subfolder."""
    shutil.copytree(demo_dir(), root)
    toml = root / "character.toml"
    text = toml.read_text().replace("frames = 6", f"frames = {frames}")
    if scans_dir:
        (root / scans_dir).mkdir()
        for i in range(3):
            (root / f"pose_{i}.obj").rename(root / scans_dir / f"pose_{i}.obj")
            text = text.replace(f'scan = "pose_{i}.obj"', f'scan = "{scans_dir}/pose_{i}.obj"')
    toml.write_text(text)
    return toml


def test_reconstruct_never_replaces_the_users_folder_of_scans(tmp_path, capsys):
    """Audit: `reconstruct fish/character.toml --out fish` with the scans in fish/obj/ deleted all of them."""
    fish = tmp_path / "fish"
    toml = _demo_project(fish, scans_dir="obj")
    before = _digests(fish)
    code = main(["reconstruct", str(toml), "--out", str(fish), "-q"])
    assert code == 2
    one_error(capsys, "obj")
    assert _digests(fish) == before  # nothing deleted, nothing written, not even a cache


def test_reconstruct_never_overwrites_a_file_it_did_not_write(tmp_path, capsys):
    """A user's report.html in OUT (not in OUT/manifest.json) is not ours to replace."""
    fish = tmp_path / "fish"
    toml = _demo_project(fish)
    (fish / "report.html").write_text("<p>my notes</p>")
    before = _digests(fish)
    code = main(["reconstruct", str(toml), "--out", str(fish), "-q"])
    assert code == 2
    one_error(capsys, "report.html")
    assert _digests(fish) == before


def test_glb_template_in_out_is_an_input_not_an_output(tmp_path, capsys):
    """The template fish.glb in OUT with [character] name = "fish": OUT/fish.glb would be the template."""
    fish = tmp_path / "fish"
    toml = _demo_project(fish)
    from estopmotion.mesh import load_mesh

    obj = load_mesh(fish / "template.obj")
    save_mesh(Mesh(obj.V, obj.F), fish / "fish.glb")  # untextured: no UV seams, the same vertices in order
    text = toml.read_text().replace('name = "blub"', 'name = "fish"').replace(
        'template = "template.obj"', 'template = "fish.glb"')
    toml.write_text(text)
    before = _digests(fish)
    code = main(["reconstruct", str(toml), "--out", str(fish), "-q"])
    assert code == 2
    one_error(capsys, "fish.glb", "input")
    assert _digests(fish) == before


@pytest.mark.parametrize("link", [".cache", "obj"])
def test_symlinked_cache_or_export_folder_is_refused(tmp_path, capsys, link):
    """Audit: OUT/.cache as a link wrote the cache into the linked folder; a linked OUT/obj broke every run."""
    toml = _demo_project(tmp_path / "proj")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "precious.txt").write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    (out / link).symlink_to(elsewhere, target_is_directory=True)
    code = main(["reconstruct", str(toml), "--out", str(out), "-q"])
    assert code == 2
    one_error(capsys, link, "symbolic link")
    assert sorted(p.name for p in elsewhere.iterdir()) == ["precious.txt"]
    assert not [p for p in out.iterdir() if p.name != link]


def test_interpolate_never_replaces_a_folder_of_user_files(tmp_path, capsys):
    """Audit: `interpolate --out DIR` deleted two unrelated files in DIR."""
    V, F = icosphere(2)
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    save_mesh(Mesh(V, F), a)
    save_mesh(Mesh(V * 1.1, F), b)
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("x")
    (d / "pose.blend").write_text("y")
    code = main(["interpolate", str(a), str(b), "--frames", "2", "--out", str(d), "-q"])
    assert code == 2
    one_error(capsys, "mine", "did not write")
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt", "pose.blend"]
    # its own output folder is replaced on a re-run, and an old-style folder without the marker too
    out = tmp_path / "frames"
    assert main(["interpolate", str(a), str(b), "--frames", "2", "--out", str(out), "-q"]) == 0
    assert main(["interpolate", str(a), str(b), "--frames", "1", "--out", str(out), "-q"]) == 0
    assert len(list(out.glob("frame_*.obj"))) == 3
    (out / MARKER).unlink()
    assert main(["interpolate", str(a), str(b), "--frames", "2", "--out", str(out), "-q"]) == 0


@pytest.fixture()
def reg_files(tmp_path):
    V, F = icosphere(3)
    src, tgt = tmp_path / "src.obj", tmp_path / "tgt.obj"
    save_mesh(Mesh(V, F), src)
    save_mesh(Mesh(V * [1.2, 1.0, 0.9], F), tgt)
    idx = farthest_point_sample(V, 8)
    lm = tmp_path / "pairs.landmarks.json"
    save_landmarks(lm, idx, target_vertex=idx)
    return src, tgt, lm


@pytest.mark.parametrize("command", ["register", "deform"])
def test_report_or_out_onto_an_input_is_refused(reg_files, tmp_path, capsys, command):
    """Audit: `register ... --landmarks L.json --report L.json` overwrote the landmark file."""
    src, tgt, lm = reg_files
    head = [command, str(src), str(tgt)] if command == "register" else [command, str(src), "--target", str(tgt)]
    (tmp_path / "alias.json").symlink_to(lm)
    before = _digests(tmp_path)
    for extra in (["--out", str(tmp_path / "o.obj"), "--report", str(lm)],
                  ["--out", str(tmp_path / "o.obj"), "--report", str(tmp_path / "alias.json")],
                  ["--out", str(src)], ["--out", str(tgt)]):
        code = main(head + ["--landmarks", str(lm), "-q"] + extra)
        assert code == 2
        one_error(capsys, "input")
        assert _digests(tmp_path) == before


@pytest.mark.parametrize("command", ["register", "deform"])
def test_out_or_report_that_is_a_folder_is_one_error_line(reg_files, tmp_path, capsys, command):
    """Audit: `register --out DIR` / `--report DIR` raised IsADirectoryError after the work."""
    src, tgt, lm = reg_files
    (tmp_path / "d.obj").mkdir()
    (tmp_path / "r.json").mkdir()
    head = [command, str(src), str(tgt)] if command == "register" else [command, str(src), "--target", str(tgt)]
    assert main(head + ["--landmarks", str(lm), "--out", str(tmp_path / "d.obj"), "-q"]) == 2
    one_error(capsys, "is a folder")
    assert main(head + ["--landmarks", str(lm), "--out", str(tmp_path / "x.obj"), "--report",
                        str(tmp_path / "r.json"), "-q"]) == 2
    one_error(capsys, "is a folder")
    assert not (tmp_path / "x.obj").exists()


def test_read_only_output_location_fails_before_any_work(reg_files, tmp_path, capsys):
    """Audit: read-only and full locations failed with exit 1 'internal error: OSError' after the work."""
    if os.geteuid() != 0:
        pytest.skip("bind mounts need root")
    src, tgt, lm = reg_files
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.call(["mount", "--bind", "-o", "ro", str(ro), str(ro)], stderr=subprocess.DEVNULL) != 0:
        pytest.skip("mount --bind is not allowed in this sandbox")
    try:
        import time

        t0 = time.perf_counter()
        assert main(["register", str(src), str(tgt), "--landmarks", str(lm), "--out", str(ro / "o.obj"), "-q"]) == 2
        one_error(capsys, "read-only")
        toml = _demo_project(tmp_path / "proj")
        assert main(["reconstruct", str(toml), "--out", str(ro / "out"), "-q"]) == 2
        one_error(capsys, "read-only")
        assert time.perf_counter() - t0 < 20  # refused up front, not after registering
    finally:
        subprocess.call(["umount", str(ro)])


def test_a_300_character_name_is_refused_before_any_work(tmp_path, capsys):
    """Audit: OSError 'File name too long' after registration and interpolation had run."""
    toml = _demo_project(tmp_path / "proj")
    toml.write_text(toml.read_text().replace('name = "blub"', f'name = "{"b" * 300}"'))
    out = tmp_path / "out"
    assert main(["reconstruct", str(toml), "--out", str(out), "-q"]) == 2
    one_error(capsys, "name")
    assert not out.exists()


def test_interpolate_names_the_bad_key_even_when_it_comes_first(tmp_path, capsys):
    """Audit: `interpolate` named the good key when the first key was the bad one."""
    V, F = icosphere(2)
    good = [tmp_path / f"k{i}.obj" for i in range(3)]
    for i, g in enumerate(good):
        save_mesh(Mesh(V * (1 + 0.1 * i), F), g)
    bad = tmp_path / "bad.obj"
    V3, F3 = icosphere(3)
    save_mesh(Mesh(V3, F3), bad)
    assert main(["interpolate", str(bad), *map(str, good[1:]), "--out", str(tmp_path / "o"), "-q"]) == 2
    line = one_error(capsys, "connectivity differs", "2 of the 3 keys")
    assert line.startswith(f"error: {bad}:")


def test_a_damaged_manifest_is_one_line_saying_what_to_do(tmp_path, capsys):
    toml = _demo_project(tmp_path / "proj")
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_bytes(b"\0" * 64)
    assert main(["reconstruct", str(toml), "--out", str(out), "-q"]) == 2
    one_error(capsys, "manifest.json", "damaged")


def test_an_obj_folder_of_an_older_release_is_still_replaced(tmp_path):
    """Outputs written before the marker existed are recognised by their names, up front and at export."""
    toml = _demo_project(tmp_path / "proj")
    toml.write_text(toml.read_text().replace('formats = ["glb", "obj", "usd"]', 'formats = ["obj"]')
                    .replace("preview = true", "preview = false") + "")
    out = tmp_path / "out"
    assert main(["reconstruct", str(toml), "--out", str(out), "-q"]) == 0
    (out / "obj" / MARKER).unlink()
    toml.write_text(toml.read_text().replace("frames = 1", "frames = 2"))
    assert main(["reconstruct", str(toml), "--out", str(out), "-q"]) == 0
    assert len(list((out / "obj").glob("blub_*.obj"))) == 7 and (out / "obj" / MARKER).is_file()
