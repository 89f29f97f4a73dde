"""Sizes a run may ask for, checked before any work (issue 17: limits up front).

Foundation layer.  Each limit is what this machine's memory and a sensible run time allow, not a
guess of the user's intent: a request above it is one :class:`~estopmotion.errors.OptionError`
line that says what fits and what to do, never a ``MemoryError`` after allocating, a 16-hour run
or a solver segfault.  The memory model of each stage is measured (docs/benchmarks.md) and
scaled linearly with a safety factor; the budget is :data:`MEMORY_SHARE` of the memory the
operating system reports as available when the check runs.
"""
from __future__ import annotations

import os

from .errors import OptionError

#: Share of the available memory one run may plan to use.
MEMORY_SHARE = 0.7
#: Frames of one animation (keys and in-betweens).  10 000 frames are 14 minutes at 12 fps;
#: every exporter writes one morph target / OBJ / time sample per frame.
MAX_FRAMES = 10_000
#: Virtual-clay steps (the thesis uses 5; each step is a Levenberg-Marquardt solve, ~0.5 s at
#: 3.5k faces, so 100 steps are already minutes).
MAX_DEFORM_STEPS = 100
#: Face budget of ``clean --faces`` (the remesher's output is held in memory several times).
MAX_CLEAN_FACES = 5_000_000
#: Template faces NRICP registers.  Measured peak: 0.98 GB at 100k faces (docs/benchmarks.md,
#: Registration); a 1.31M-face template made CHOLMOD fail (out of memory, then a segfault) at
#: 8.5 GB, so the hard limit sits below that whatever the memory.
MAX_TEMPLATE_FACES = 1_000_000
#: Bytes per template face of a registration (the 100k measurement, with a 1.5x margin).
REGISTER_BYTES_PER_FACE = 15_000
#: Scan faces a registration queries (a 3M-face scan took 150 s per iteration in the audit).
MAX_SCAN_FACES = 2_000_000


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable`` on Linux)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def memory_budget() -> int:
    """Bytes one run may plan to use: :data:`MEMORY_SHARE` of :func:`available_memory`."""
    return int(MEMORY_SHARE * available_memory())


def _gb(n: float) -> str:
    return f"{n / 2**30:.1f} GB"


def check_frames(n_frames: int, n_vertices: int, where: str | None = None) -> None:
    """Refuse an animation of more than :data:`MAX_FRAMES` frames or more than the memory holds.

    Each frame is ``n_vertices x 3`` doubles, held about three times (frames, exports, stats).
    """
    need = 3 * 24 * int(n_frames) * int(n_vertices)
    if n_frames > MAX_FRAMES:
        raise OptionError(f"{n_frames} frames asked for, at most {MAX_FRAMES} are supported "
                          f"({MAX_FRAMES / 12 / 60:.0f} minutes at 12 fps): lower the in-betweens per pair", where)
    if need > memory_budget():
        fit = max(1, memory_budget() // (3 * 24 * max(int(n_vertices), 1)))
        raise OptionError(f"{n_frames} frames of {n_vertices} vertices need about {_gb(need)}, more than the "
                          f"{_gb(memory_budget())} this machine can spare: at most {fit} frames fit", where)


def check_deform_steps(steps: int, where: str | None = None) -> None:
    """Refuse more than :data:`MAX_DEFORM_STEPS` virtual-clay steps."""
    if steps > MAX_DEFORM_STEPS:
        raise OptionError(f"steps = {steps} is more than the {MAX_DEFORM_STEPS} virtual-clay steps supported "
                          "(the thesis uses 5; each step is one solve)", where)


def check_clean_faces(faces: int, where: str | None = None) -> None:
    """Refuse a cleanup face budget above :data:`MAX_CLEAN_FACES`."""
    if faces > MAX_CLEAN_FACES:
        raise OptionError(f"faces = {faces} is above the {MAX_CLEAN_FACES} faces cleanup supports "
                          "(templates of 5k-50k faces register fastest; see docs/tutorial.md)", where)


def check_registration_size(template_faces: int, scan_faces: int, *, template: str | None = None,
                            scan: str | None = None) -> None:
    """Refuse a registration the solver cannot hold or that would take hours.

    Template: at most :data:`MAX_TEMPLATE_FACES` and within the memory budget
    (:data:`REGISTER_BYTES_PER_FACE` per face); scan: at most :data:`MAX_SCAN_FACES`.  The fix
    named in the message is ``estopmotion clean --faces N``.
    """
    need = REGISTER_BYTES_PER_FACE * int(template_faces)
    fit = min(MAX_TEMPLATE_FACES, memory_budget() // REGISTER_BYTES_PER_FACE)
    if template_faces > MAX_TEMPLATE_FACES or need > memory_budget():
        raise OptionError(
            f"the template has {template_faces} faces; registering it needs about {_gb(need)} "
            f"(this machine can spare {_gb(memory_budget())}, and the solver supports {MAX_TEMPLATE_FACES} faces): "
            f"make a lighter template first, e.g. estopmotion clean TEMPLATE --out T.obj --faces {min(fit, 100_000)}",
            template)
    if scan_faces > MAX_SCAN_FACES:
        raise OptionError(
            f"the scan has {scan_faces} faces, more than the {MAX_SCAN_FACES} a registration queries in reasonable "
            f"time: decimate it first, e.g. estopmotion clean SCAN --out S.obj --faces 500000", scan)
