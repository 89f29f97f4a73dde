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
