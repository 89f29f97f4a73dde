"""Planar split from three picked vertices (thesis 5.2.1: "a plane defined by three selected vertices")."""
from __future__ import annotations

import numpy as np

from ..errors import OptionError
from .parts import Parts


def segment_plane(V: np.ndarray, ids, *, where: str | None = None) -> Parts:
    """Two parts: the vertices on the negative and positive side of the plane through ``V[ids]``.

    The plane's normal is ``(b - a) x (c - a)``; a vertex is in part ``above`` when
    ``(v - a) . n > 0``, else in ``below`` (the three picked vertices themselves: below).
    Raises :class:`OptionError` for ids out of range, repeated or (nearly) collinear vertices,
    or a plane with every vertex on one side.
    """
    V = np.asarray(V, dtype=np.float64)
    ids = [int(i) for i in ids]
    if len(ids) != 3 or len(set(ids)) != 3:
        raise OptionError(f"a plane needs three different vertex ids, got {ids}", where)
    bad = [i for i in ids if not 0 <= i < len(V)]
    if bad:
        raise OptionError(f"vertex id {bad[0]} is out of range (the mesh has {len(V)} vertices)", where)
    a, b, c = V[ids]
    n = np.cross(b - a, c - a)
    # sine of the angle at a below 1e-6 (or two vertices at one position): no plane
    if not np.linalg.norm(n) > 1e-6 * np.linalg.norm(b - a) * np.linalg.norm(c - a):
        raise OptionError(f"vertices {ids} are (nearly) collinear: they define no plane; pick three that span "
                          "a triangle across the cut", where)
    above = (V - a) @ n > 0
    if above.all() or not above.any():
        raise OptionError(f"the plane through vertices {ids} leaves every vertex on one side; pick vertices on the cut",
                          where)
    return Parts(above.astype(np.int64), ("below", "above"))
