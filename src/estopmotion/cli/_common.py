"""Helpers shared by the subcommands: loading with clear errors, progress, reports."""
from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path

from typing import TYPE_CHECKING

import click

from ..errors import OptionError

if TYPE_CHECKING:
    from ..mesh import Mesh

# Every library import below is inside the function that needs it: this module is loaded by
# every command, including `--help` and the error paths (start-up, docs/benchmarks.md).

# Reusable click types: existence is checked by our loader so the message names the file.
PATH = click.Path(path_type=Path)  # no click-side checks: the loaders name the file and the problem
OUT_DIR = click.Path(file_okay=False, path_type=Path)

quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress output (for scripts).")


def library_default(cls, name: str):
    """The default of field ``name`` of the options dataclass ``cls`` (what --help shows)."""
    import dataclasses

    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def default_help(text: str, cls, name: str, shown=None) -> str:
    """``text`` plus ``(default: X)`` read from ``cls`` (``shown`` formats the value)."""
    value = library_default(cls, name)
    return f"{text} (default: {shown(value) if shown else value})"


def given(**options) -> dict:
    """The options the user gave: click options default to None (or False for flags) and
    only what was given overrides the library's options dataclass."""
    return {k: v for k, v in options.items() if v is not None and v is not False}


def load_checked(path: Path, *, closed: bool = False, manifold: bool = False) -> Mesh:
    """Load a mesh and enforce a stage's requirements (raises MeshError naming the file)."""
    from ..io import load_mesh
    from ..validate import require

    mesh = load_mesh(path)
    if closed or manifold:
        require(mesh, closed=closed, manifold=manifold)
    return mesh


def check_output_path(out: Path, allowed: tuple[str, ...]) -> None:
    """Reject an output path with a suffix we cannot write, before any work is done."""
    if out.suffix.lower() not in allowed:
        raise OptionError(f"cannot write '{out.suffix or '(no suffix)'}' files (use one of {', '.join(allowed)})", str(out))


def check_outputs(files=(), inputs=(), folders: dict | None = None) -> None:
    """Every output of a command checked before any work (issue 17; docs/guarantees.md).

    ``files``: output files (None entries skipped): each not a folder, not a link, in a
    writable location, and not one of ``inputs`` (symlinks and hard links resolved).
    ``folders``: output folders replaced as a whole, mapped to the file-name patterns their
    writer produces: each ours or empty (:func:`~estopmotion.fileio.check_replaceable_dir`),
    writable, and holding no input.  Raises :class:`~estopmotion.errors.OutputError`.
    """
    import os

    from ..fileio import check_not_inputs, check_output_file, check_replaceable_dir, check_writable

    files = [Path(f) for f in files if f is not None]
    inputs = [Path(i) for i in inputs if i is not None]
    folders = {Path(k): v for k, v in (folders or {}).items() if k is not None}
    check_not_inputs(files + list(folders), inputs)
    seen = {}
    for f in files:
        key = os.path.realpath(f)
        if key in seen:
            raise OptionError(f"is given twice as an output (also as {str(seen[key])!r}); give each output its own name",
                              str(f))
        seen[key] = f
        check_output_file(f)
    for d, patterns in folders.items():
        check_replaceable_dir(d, patterns)
        check_writable(d)
        root = os.path.realpath(d) + os.sep
        inside = [i for i in inputs if os.path.realpath(i).startswith(root)]
        if inside:
            raise OptionError(f"would be replaced as a whole but holds the input {str(inside[0])!r}", str(d))


def write_report(path: Path | None, data: dict) -> None:
    if path is not None:
        from ..fileio import write_json_atomic

        write_json_atomic(path, data)


@contextlib.contextmanager
def progress_bar(label: str, quiet: bool = False) -> Iterator:
    """Yield a ``progress(done, total, message)`` callback rendered with rich on stderr."""
    if quiet or not sys.stderr.isatty():
        last = {"msg": None}

        def cb(done: int, total: int, message: str = "") -> None:
            if quiet:
                return
            # non-interactive: one line per distinct message, no bar redraws
            if message and message != last["msg"]:
                click.echo(f"{label}: {message}", err=True)
                last["msg"] = message

        yield cb
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[msg]}"), TimeElapsedColumn(),
        transient=False, console=Console(stderr=True), redirect_stdout=False,
    ) as prog:
        task = prog.add_task(label, total=1, msg="")

        def cb(done: int, total: int, message: str = "") -> None:
            prog.update(task, completed=done, total=max(total, 1), msg=message)

        yield cb
