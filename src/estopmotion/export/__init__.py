"""Exports of an animation with one connectivity (thesis section 3.3.3, applications).

One table, :data:`WRITERS`, lists every export step; ``project.py`` (the names allowed in
``[export] formats``), the pipeline's export loop and the CLI all read it:

* ``glb`` (:mod:`.gltf`): one GLB with a morph target per frame and a stepped weights
  animation (games, the web, Blender, Unity).
* ``obj`` (:mod:`.obj`): a numbered OBJ sequence sharing one MTL and texture.
* ``usd`` (:mod:`.usd`): USD with time-sampled points (film pipelines; needs ``usd-core``).
* ``preview`` (:mod:`.preview`): contact sheet PNG and playback GIF/MP4 rendered headless.
* ``report`` (:mod:`.report`): a self-contained ``report.html``.

Every writer has one signature, ``write(animation, out_dir, settings) -> list[Path]`` (the
files it wrote), with :class:`~estopmotion.animation.Animation` and
:class:`~estopmotion.animation.ExportSettings`.  Modules are imported on use, so a missing
optional dependency only affects its own format.  A new format is one module with a
``write`` function plus one :class:`ExportFormat` entry here (or :func:`add_format`).
"""
from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass

KINDS = ("format", "preview", "report")


@dataclass(frozen=True)
class ExportFormat:
    """One export step.

    ``writer`` is ``"module:function"`` with the uniform signature
    ``write(animation, out_dir, settings) -> list[Path]``; ``kind`` is ``format`` (chosen in
    ``[export] formats``), ``preview`` (written when ``[export] preview = true``) or
    ``report`` (always, last).  ``requires`` names an optional import (``pxr``) and
    ``package``/``extra`` what to install when it is missing; such a step is skipped with a
    warning, and retried by a later run once the dependency is there.  ``planned`` is
    ``"module:function"`` with ``planned(name, template, settings) -> list[str]``: the paths,
    relative to OUT, the step will write (a folder it replaces as a whole ends with ``/``; the
    names it puts in such a folder follow as ``folder/pattern``), so every output can be
    checked against the inputs and the user's files before any work (issue 17).
    """

    name: str
    writer: str
    description: str
    kind: str = "format"
    requires: str | None = None
    package: str | None = None
    extra: str | None = None
    planned: str | None = None

    def outputs(self, name: str, template, settings) -> list[str]:
        """What :attr:`planned` says this step writes (nothing when it declares nothing)."""
        if self.planned is None:
            return []
        mod, fn = self.planned.split(":")
        return list(getattr(importlib.import_module(mod), fn)(name, template, settings))

    def available(self) -> bool:
        """True when the optional dependency (if any) can be imported."""
        if self.requires is None:
            return True
        try:
            return importlib.util.find_spec(self.requires) is not None
        except (ImportError, ValueError):
            return False

    def missing_note(self) -> str:
        """The warning recorded when the step is skipped for its missing dependency."""
        pip = f"pip install 'estopmotion[{self.extra}]'" if self.extra else f"pip install {self.package or self.requires}"
        return f"{self.name.upper()} skipped: {self.package or self.requires} is not installed ({pip})"

    def load(self) -> Callable:
        """The writer function (imports its module)."""
        mod, fn = self.writer.split(":")
        return getattr(importlib.import_module(mod), fn)


WRITERS: dict[str, ExportFormat] = {}


def add_format(fmt: ExportFormat) -> ExportFormat:
    """Enter ``fmt`` into :data:`WRITERS` (its name must be new; ``kind`` one of :data:`KINDS`)."""
    if fmt.kind not in KINDS:
        raise ValueError(f"export kind {fmt.kind!r} is not one of {KINDS}")
    if fmt.name in WRITERS:
        raise ValueError(f"export step {fmt.name!r} is already in the table")
    WRITERS[fmt.name] = fmt
    return fmt


for _f in (
    ExportFormat("glb", "estopmotion.export.gltf:write", "one GLB, a morph target per frame, stepped weights",
                 planned="estopmotion.export.gltf:planned"),
    ExportFormat("obj", "estopmotion.export.obj:write", "obj/<name>_0000.obj ... sharing one MTL and texture",
                 planned="estopmotion.export.obj:planned"),
    ExportFormat("usd", "estopmotion.export.usd:write", "USD with time-sampled points", requires="pxr",
                 package="usd-core", extra="usd", planned="estopmotion.export.usd:planned"),
    ExportFormat("preview", "estopmotion.export.preview:write", "contact sheet PNG, playback GIF/MP4",
                 kind="preview", planned="estopmotion.export.preview:planned"),
    ExportFormat("report", "estopmotion.export.report:write", "self-contained report.html", kind="report",
                 planned="estopmotion.export.report:planned"),
):
    add_format(_f)


def format_names() -> tuple[str, ...]:
    """Names allowed in ``[export] formats`` (kind ``format``), in table order."""
    return tuple(n for n, f in WRITERS.items() if f.kind == "format")


def export_steps(formats, preview: bool) -> list[str]:
    """The steps of one export in order: the chosen formats, the previews, the reports."""
    steps = [f for f in formats if f in WRITERS]
    if preview:
        steps += [n for n, f in WRITERS.items() if f.kind == "preview"]
    return steps + [n for n, f in WRITERS.items() if f.kind == "report"]


def __getattr__(name: str):
    if name == "FORMATS":  # the names of kind "format", read from the table when asked
        return format_names()
    raise AttributeError(name)


__all__ = ["WRITERS", "ExportFormat", "add_format", "export_steps", "format_names", "FORMATS"]
