"""Registration initialisations: how the template is brought onto a key-pose scan.

One table, :data:`INITS`, read by ``character.toml`` (``[register] init``), the ``register``
command (``--init`` choices and help) and the pipeline.  Every entry names a function with
one signature::

    run(source: Mesh, target: Mesh, pairs: LandmarkPairs, options: dict[str, object],
        progress: ProgressFn | None) -> (Mesh, RegistrationResult)

``options`` maps an option section (``"register"``, ``"deform"``) to its options object,
``None`` or absent meaning the library defaults; an init reads only the sections it lists in
:attr:`Init.sections` (they also form its cache key).  A new initialisation is one module in
this package with a ``run`` function plus one :class:`Init` entry here.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import OptionError


@dataclass(frozen=True)
class Init:
    """One registration initialisation.

    ``runner``: ``"module:function"`` imported on first use; ``description``: one line (CLI
    help); ``sections``: option sections it uses, in order; ``needs_landmarks``: every pose
    needs a landmark file; ``aliases``: old spellings still accepted (one release).
    """

    name: str
    runner: str
    description: str
    sections: tuple[str, ...] = ("register",)
    needs_landmarks: bool = True
    aliases: tuple[str, ...] = ()

    def load(self) -> Callable:
        """The ``run`` function (imports its module)."""
        mod, fn = self.runner.split(":")
        return getattr(importlib.import_module(mod), fn)

    def available(self) -> bool:
        """True when the runner's module and everything it imports can be loaded."""
        try:
            self.load()
        except (ImportError, AttributeError):
            return False
        return True


INITS: dict[str, Init] = {}


def add_init(init: Init) -> Init:
    """Enter ``init`` into :data:`INITS` (its name and aliases must be new)."""
    taken = set(INITS) | {a for i in INITS.values() for a in i.aliases}
    clash = [n for n in (init.name, *init.aliases) if n in taken]
    if clash:
        raise ValueError(f"registration init {clash[0]!r} is already in the table")
    INITS[init.name] = init
    return init


add_init(Init("rigid", "estopmotion.inits.rigid:run",
              "start from the landmark similarity, then non-rigid ICP (faster)", aliases=("procrustes",)))
add_init(Init("deform", "estopmotion.inits.deform:run",
              "deform the template like clay toward the landmarks first, then non-rigid ICP (thesis Alg. 3)",
              sections=("deform", "register")))
add_init(Init("parts", "estopmotion.inits.parts:run",
              "every part starts from the similarity of its own landmarks, blended across part borders, then "
              "non-rigid ICP (thesis Enhancement 4; --parts PARTS.json or auto)", sections=("parts", "register")))

add_init(Init("auto", "estopmotion.inits.auto:run",
              "pick rigid, deform (local stiffness for a squash) or parts from a quick analysis of the pair "
              "(overlap, landmark motion; thesis 2.2)", sections=("deform", "register")))


def names(*, aliases: bool = False) -> tuple[str, ...]:
    """Init names in table order (with their old spellings after them when ``aliases``)."""
    out = list(INITS)
    if aliases:
        out += [a for i in INITS.values() for a in i.aliases]
    return tuple(out)


def get_init(name: str, where: str | None = None) -> Init:
    """The entry for ``name`` or one of its aliases; :class:`OptionError` naming the choices."""
    if name in INITS:
        return INITS[name]
    for init in INITS.values():
        if name in init.aliases:
            return init
    raise OptionError(f"unknown registration init {name!r} (choose one of {', '.join(INITS)})", where)


__all__ = ["INITS", "Init", "add_init", "get_init", "names"]
