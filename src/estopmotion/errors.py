"""One exception type per kind of user mistake.

Every message names the file (when there is one) and the problem, so that the CLI can print
it as a single ``error:`` line and exit with code 2.
"""
from __future__ import annotations

from collections.abc import Iterable


class EStopMotionError(Exception):
    """Base class: a problem with the user's input, reported without a traceback."""

    def __init__(self, problem: str, path: str | None = None):
        self.problem = problem
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class MeshError(EStopMotionError):
    """A mesh file is missing, unreadable, or violates what a stage requires."""


class LandmarkError(EStopMotionError):
    """A landmark file is malformed or does not fit its meshes."""


class ProjectError(EStopMotionError):
    """A character project file is malformed or names missing inputs."""


class OptionError(EStopMotionError):
    """A stage option has an invalid value."""


class OutputError(EStopMotionError):
    """An output location cannot be written, or writing there would lose someone's files."""


def first_few(items: Iterable, k: int = 5) -> str:
    """Format the first ``k`` offending elements, e.g. ``[3, 17, 42, ...]``."""
    items = list(items)
    head = ", ".join(str(x) for x in items[:k])
    return f"[{head}{', ...' if len(items) > k else ''}]"
