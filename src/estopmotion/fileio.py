"""Atomic output: nothing is ever half-written or overwritten by a failed run.

Writers produce a temporary sibling file and ``os.replace`` it onto the destination only
after it is complete, so an interrupted run (Ctrl-C, crash) leaves the previous file (or no
file) behind, never a truncated one.

Inputs are read through :func:`check_input_path`, :func:`read_input_bytes` and
:func:`decode_text`, so that every loader reports a missing, unreadable, binary or
non-UTF-8 file the same way, naming it.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(dest: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``dest``; rename it onto ``dest`` on success.

    The temporary file keeps ``dest``'s suffix (writers such as trimesh pick the format from
    it).  On any exception the temporary file is removed and ``dest`` is untouched.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    suffix = dest.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=f".part{suffix}", dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _chmod_default(tmp_path, 0o666)  # mkstemp makes 0600; outputs get the usual umask mode
        os.replace(tmp_path, dest)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(dest: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory next to ``dest``; move it into place on success.

    An existing ``dest`` is replaced only once the new content is complete.
    """
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent))
    try:
        yield tmp
        _chmod_default(tmp, 0o777)
        if dest.exists():
            old = dest.with_name(f".{dest.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(dest, old)
            os.replace(tmp, dest)
            shutil.rmtree(old)
        else:
            os.replace(tmp, dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def _chmod_default(path: Path, base: int) -> None:
    """Give ``path`` the mode a plain ``open()``/``mkdir()`` would (``base & ~umask``)."""
    mask = os.umask(0)
    os.umask(mask)
    with contextlib.suppress(OSError):
        os.chmod(path, base & ~mask)


def write_text_atomic(dest: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``dest`` atomically (UTF-8)."""
    with atomic_path(dest) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(dest: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON to ``dest`` atomically."""
    write_text_atomic(dest, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# ----------------------------------------------------------------------------------------
# reading inputs: one message per way a path can fail, naming the file

UTF8_BOM = b"\xef\xbb\xbf"
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
# control bytes that never occur in text (tab, newline, vertical tab, form feed, carriage
# return and escape are allowed)
_CONTROL = bytes(b for b in range(32) if b not in (9, 10, 11, 12, 13, 27)) + b"\x7f"


def check_input_path(path: Path, error: type[Exception], what: str = "file") -> None:
    """Raise ``error(problem, path)`` unless ``path`` is an existing regular file.

    Distinguishes a missing file (or a dangling symbolic link), a directory, and a path the
    operating system refuses (a symbolic-link loop, no permission, a name too long):
    ``Path.exists`` reports all of those as "missing".
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise error(f"file not found: the symbolic link points to {os.readlink(path)!r}, which does not exist",
                        path) from None
        raise error("file not found", path) from None
    except (OSError, ValueError) as exc:  # ELOOP, EACCES on a parent, ENAMETOOLONG, NUL in the name
        raise error(f"cannot read: {_reason(exc)}", path) from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"is a directory, not a {what}", path)
    if not stat.S_ISREG(st.st_mode):  # /dev/zero or a pipe would be read forever
        raise error(f"is not a regular file (a device, pipe or socket), not a {what}", path)


def read_input_bytes(path: Path, error: type[Exception], limit: int | None = None) -> bytes:
    """The bytes of ``path`` (the first ``limit`` when given); OS errors become ``error``."""
    try:
        with open(path, "rb") as fh:
            return fh.read() if limit is None else fh.read(limit)
    except IsADirectoryError:
        raise error("is a directory, not a file", path) from None
    except (OSError, ValueError) as exc:
        raise error(f"cannot read: {_reason(exc)}", path) from None


def _reason(exc: Exception) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def is_binary(data: bytes) -> bool:
    """True when ``data`` cannot be text: it holds a NUL byte, or more than 1 in 100 bytes of
    its first 64 KiB are control characters (an image or a binary mesh renamed)."""
    if b"\0" in data:
        return True
    head = data[:65536]
    return len(head) > 0 and len(head) - len(head.translate(None, _CONTROL)) > len(head) // 100


def decode_text(data: bytes, path: Path, what: str, error: type[Exception], *, strict: bool = True) -> str:
    """``data`` as text: a UTF-8 byte-order mark is dropped; binary data, UTF-16 and (when
    ``strict``) bytes that are not UTF-8 raise ``error`` naming the file and the fix.

    ``strict=False`` replaces undecodable bytes (a Latin-1 comment in an OBJ should not stop
    a scan from loading: its numbers are ASCII).
    """
    if data.startswith(_UTF16_BOMS):
        raise error(f"is UTF-16 text, so cannot read it as {what}: save it as UTF-8", path)
    if is_binary(data):
        raise error(f"is a binary file, not a text {what} (cannot read it as text)", path)
    if data.startswith(UTF8_BOM):
        data = data[len(UTF8_BOM):]
    try:
        return data.decode("utf-8", errors="strict" if strict else "replace")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise error(f"is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}), so cannot read it as "
                    f"{what}: save it as UTF-8", path) from None
