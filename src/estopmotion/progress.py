"""The progress-callback convention shared by every long-running stage.

A stage accepts ``progress: ProgressFn | None`` and calls ``progress(done, total, message)``
as it advances (``done`` of ``total`` units, a short human-readable message).  Stages never
print; the CLI renders the calls (see :mod:`estopmotion.cli._common`).
"""
from __future__ import annotations

from collections.abc import Callable

ProgressFn = Callable[[int, int, str], None]


def report(progress: ProgressFn | None, done: int, total: int, message: str = "") -> None:
    """Call ``progress`` if one was given."""
    if progress is not None:
        progress(done, total, message)
