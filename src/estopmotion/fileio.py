"""Safe output: nothing is ever half-written, and nothing of the user's is ever lost.

Writers produce a temporary sibling file and ``os.replace`` it onto the destination only
after it is complete, so an interrupted run (Ctrl-C, crash) leaves the previous file (or no
file) behind, never a truncated one.  Temporary names contain ``.part`` so a later run can
recognise and remove what a killed run left (:func:`remove_leftovers`).

The guards below are what every entry point calls before any work (see docs/guarantees.md):

- :func:`check_replaceable_dir`: a folder is replaced as a whole only when it is missing,
  empty, carries E-StopMotion's marker file (:data:`MARKER`, written into every folder
  :func:`atomic_dir` makes), or holds only files the writer itself produces (``patterns``:
  outputs of releases before the marker existed).  Never through a symbolic link.
- :func:`check_not_inputs`: no output path may be an input of the same run (symlinks and hard
  links resolved).
- :func:`check_output_file` / :func:`check_writable`: an output file name that is a folder, a
  link, in a read-only or missing location, or on a nearly full disk is one error line before
  any work, not an ``OSError`` after minutes of it.

Inputs are read through :func:`check_input_path`, :func:`read_input_bytes` and
:func:`decode_text`, so that every loader reports a missing, unreadable, binary or
non-UTF-8 file the same way, naming it.

Every problem is an :class:`~estopmotion.errors.OutputError` naming the path and what to do.
"""
from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import OutputError

#: Written into every folder :func:`atomic_dir` creates: "E-StopMotion wrote this folder and
#: may replace it".  A folder without it (and not empty) is the user's and is never replaced.
MARKER = ".estopmotion-output"
#: Free space an output location needs before a run starts, unless the caller knows better.
MIN_FREE_BYTES = 64 * 2**20


@contextlib.contextmanager
def atomic_path(dest: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``dest``; rename it onto ``dest`` on success.

    The temporary file keeps ``dest``'s suffix (writers such as trimesh pick the format from
    it).  On any exception the temporary file is removed and ``dest`` is untouched.  An
    ``OSError`` while making, writing or renaming it (read-only folder, full disk, a folder
    in the way) becomes an :class:`OutputError` naming ``dest``.
    """
    dest = Path(dest)
    if dest.is_dir() and not dest.is_symlink():
        raise OutputError("is a folder; give a file name", str(dest))
    suffix = dest.suffix if suffix is None else suffix
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=f".part{suffix}", dir=dest.parent)
    except OSError as exc:
        raise OutputError(f"cannot write here: {_reason(exc)}", str(dest)) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _chmod_default(tmp_path, 0o666)  # mkstemp makes 0600; outputs get the usual umask mode
        os.replace(tmp_path, dest)
    except OSError as exc:
        raise OutputError(f"cannot write: {_reason(exc)}", str(dest)) from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(dest: str | os.PathLike, *, patterns: Iterable[str] = (), mark: bool = True) -> Iterator[Path]:
    """Yield a temporary directory next to ``dest``; move it into place on success.

    An existing ``dest`` is replaced only once the new content is complete, and only when
    :func:`check_replaceable_dir` allows it (``patterns``: file names this writer produces).
    The new folder gets the :data:`MARKER` file unless ``mark=False`` (a folder of source
    data such as the demo character, which its generator recognises by ``patterns``).
    """
    dest = Path(dest)
    check_replaceable_dir(dest, patterns)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent))
    except OSError as exc:
        raise OutputError(f"cannot write here: {_reason(exc)}", str(dest)) from None
    try:
        yield tmp
        if mark:
            (tmp / MARKER).write_text('{"format": "estopmotion.output/1"}\n', encoding="utf-8")
        _chmod_default(tmp, 0o777)
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".old.part", dir=dest.parent))
            os.replace(dest, old / dest.name)
            os.replace(tmp, dest)
            shutil.rmtree(old)
        else:
            os.replace(tmp, dest)
    except OSError as exc:
        raise OutputError(f"cannot write: {_reason(exc)}", str(dest)) from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def check_replaceable_dir(dest: str | os.PathLike, patterns: Iterable[str] = ()) -> None:
    """Raise :class:`OutputError` unless the folder ``dest`` may be replaced as a whole.

    Allowed: ``dest`` missing, an empty folder, a folder with :data:`MARKER`, or a folder whose
    every entry is a file matching one of ``patterns`` (fnmatch globs of what the writer
    writes, e.g. ``frame_*.obj``).  Refused: a symbolic link, a file, anything else.
    """
    dest = Path(dest)
    if dest.is_symlink():
        raise OutputError("is a symbolic link; E-StopMotion never writes through links (remove the link "
                          "or choose another folder)", str(dest))
    if not dest.exists():
        return
    if not dest.is_dir():
        raise OutputError("exists and is not a folder", str(dest))
    try:
        entries = sorted(os.listdir(dest))
    except OSError as exc:
        raise OutputError(f"cannot read the folder: {_reason(exc)}", str(dest)) from None
    if not entries or MARKER in entries:
        return
    pats = tuple(patterns)
    foreign = [e for e in entries
               if not (pats and any(fnmatch.fnmatchcase(e, p) for p in pats) and (dest / e).is_file()
                       and not (dest / e).is_symlink())]
    if foreign:
        raise OutputError(
            f"holds {len(foreign)} file(s) E-StopMotion did not write (first: {foreign[0]!r}); it would be "
            "replaced as a whole, so choose a new or empty folder, or move those files away", str(dest))


def _identity(path: Path) -> tuple:
    """What makes two paths the same file: (device, inode) when it exists, else its real path."""
    try:
        st = path.stat()
        return ("inode", st.st_dev, st.st_ino)
    except OSError:
        return ("path", os.path.realpath(path))


def check_not_inputs(outputs: Iterable[str | os.PathLike], inputs: Iterable[str | os.PathLike]) -> None:
    """Raise :class:`OutputError` when an output path is (or links to) one of the run's inputs.

    Compares resolved paths and, for files that exist, device and inode (hard links too).  An
    output *folder* must not contain an input either when it will be replaced as a whole;
    pass such folders' input checks through :func:`check_replaceable_dir`.
    """
    ins = {}
    for i in inputs:
        ip = Path(i)
        ins[_identity(ip)] = ip
        ins[("path", os.path.realpath(ip))] = ip
    for o in outputs:
        op = Path(o)
        for ident in (_identity(op), ("path", os.path.realpath(op))):
            if ident in ins:
                raise OutputError(f"would overwrite the input {str(ins[ident])!r}; choose another output name "
                                  "(E-StopMotion never modifies its inputs)", str(op))


def _existing_ancestor(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(location: str | os.PathLike, *, need_bytes: int = MIN_FREE_BYTES) -> None:
    """Raise :class:`OutputError` unless files can be made in ``location`` (a folder, made if missing).

    Checks, before any work: the nearest existing ancestor is a folder, is writable (and not on
    a read-only file system) and has at least ``need_bytes`` free.
    """
    loc = Path(location)
    base = _existing_ancestor(loc)
    if not base.is_dir():
        raise OutputError(f"cannot make a folder here: {str(base)!r} is a file", str(loc))
    try:
        st = os.statvfs(base)
        read_only = bool(st.f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        read_only = False
    if read_only:
        raise OutputError("is on a read-only file system; choose another output location", str(loc))
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write into {str(base)!r}: permission denied; choose another output location",
                          str(loc))
    try:
        free = shutil.disk_usage(base).free
    except OSError:
        return
    if free < need_bytes:
        raise OutputError(f"only {free / 2**20:.1f} MB free where about {need_bytes / 2**20:.0f} MB are needed; "
                          "free some space or choose another output location", str(loc))


def check_output_file(path: str | os.PathLike, *, need_bytes: int = MIN_FREE_BYTES) -> None:
    """One output file: not a folder, not a link, and its folder writable (:func:`check_writable`)."""
    p = Path(path)
    if p.is_dir() and not p.is_symlink():
        raise OutputError("is a folder; give a file name (for example "
                          f"{str(p / ('result' + (p.suffix or '.obj')))!r})", str(p))
    if p.is_symlink():
        raise OutputError("is a symbolic link; E-StopMotion never writes through links (remove the link "
                          "or choose another name)", str(p))
    check_writable(p.parent, need_bytes=need_bytes)


def remove_leftovers(folder: str | os.PathLike) -> list[Path]:
    """Remove what killed runs left in ``folder``: hidden ``.*.part*`` files and folders of the
    atomic writers above (and ``.*.old`` folders of releases before 0.2).  Returns what was
    removed.  Nothing else is touched; a folder behind a link is not looked into."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir() or folder.is_symlink():
        return removed
    for e in folder.iterdir():
        if e.name.startswith(".") and (".part" in e.name or e.name.endswith(".old")):
            with contextlib.suppress(OSError):
                if e.is_dir() and not e.is_symlink():
                    shutil.rmtree(e)
                else:
                    e.unlink()
                removed.append(e)
    return removed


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


def read_json(path: str | os.PathLike, error: type[Exception], what: str, expected: str = ""):
    """The JSON value of the text file ``path`` (a ``what``: "landmark file", "parts file").

    Every problem is ``error(problem, path)``: missing or unreadable, binary or not UTF-8 (a BOM is
    fine), not valid JSON (with the line), or nested too deeply to be one (``expected``, e.g.
    ``{"format": ..., "pairs": [...]}``, is named then).
    """
    path = Path(path)
    check_input_path(path, error, what)
    kind = what.replace(" file", "") + " JSON"
    text = decode_text(read_input_bytes(path, error), path, kind, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"not valid JSON: {exc.msg} at line {exc.lineno}", path) from None
    except RecursionError:
        hint = f" (expected {expected})" if expected else ""
        raise error(f"not a {what}: JSON nested too deeply{hint}", path) from None
