"""What every pipeline stage gets: :class:`Stage` (a table entry) and :class:`RunContext`.

A stage is a function ``run(ctx: RunContext, products: dict) -> dict``: it reads what earlier
stages produced from ``products`` and returns its own products (merged in by
:mod:`estopmotion.pipeline.run`).  Cached stages key their entries with
:meth:`RunContext.key`, which covers the package's source (:func:`~.cache.stage_key`).
"""
from __future__ import annotations

import contextlib
import importlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..progress import ProgressFn
from .cache import Cache, stage_key
from .validate import Inputs

# A factory the CLI passes in: label -> context manager yielding a progress callback.
StageProgress = Callable[[str], "contextlib.AbstractContextManager[ProgressFn]"]


@contextlib.contextmanager
def no_progress(label: str) -> Iterator[ProgressFn]:
    """The default :data:`StageProgress`: a callback that ignores every report."""
    yield lambda done, total, message="": None


@dataclass(frozen=True)
class Stage:
    """One entry of :data:`estopmotion.pipeline.run.STAGES`.

    ``runner``: ``"module:function"`` with the stage signature; ``phase``: ``reconstruct``
    (runs in :func:`~estopmotion.pipeline.reconstruct`, before the animation exists) or
    ``output`` (in :func:`~estopmotion.pipeline.write_outputs`, gets ``products["animation"]``);
    ``key``: what its cache key covers besides the package source (documentation, shown in
    the architecture notes); ``extras``: names of its products carried into
    :attr:`Animation.extras <estopmotion.animation.Animation.extras>` (where the writers and
    the report find the results of a stage added later, e.g. ``analyse``).
    """

    name: str
    runner: str
    description: str
    key: str
    phase: str = "reconstruct"
    extras: tuple[str, ...] = ()

    def load(self) -> Callable:
        mod, fn = self.runner.split(":")
        return getattr(importlib.import_module(mod), fn)


@dataclass
class RunContext:
    """One run's shared state: inputs, cache, progress, and what the report shows per stage."""

    inputs: Inputs
    out: Path
    cache: Cache
    bars: StageProgress = no_progress
    timings: dict = field(default_factory=dict)  # stage -> seconds
    cached: dict = field(default_factory=dict)  # stage -> True when reused from the cache
    warnings: list = field(default_factory=list)

    def key(self, stage: str, *parts) -> str:
        """The cache key of ``stage`` for ``parts`` (options, input digests, upstream keys)."""
        return stage_key(stage, *parts)
