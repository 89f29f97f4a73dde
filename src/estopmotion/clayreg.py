"""Deform-then-register (thesis Algorithm 3): kept importable here; it lives in :mod:`estopmotion.inits.deform`.

``estopmotion.clayreg.deform_then_register`` and ``HAUSDORFF_THRESHOLD`` are the same objects
as in :mod:`estopmotion.inits.deform`, the registration initialisation ``deform`` of the
:mod:`estopmotion.inits` table.
"""
from __future__ import annotations

from .inits.deform import HAUSDORFF_THRESHOLD, deform_then_register

__all__ = ["HAUSDORFF_THRESHOLD", "deform_then_register"]
