"""Automatic correspondences: suggested landmark pairs from salient points (thesis 5.3).

:func:`suggest_pairs` (salient points, kernel signatures, RANSAC with geodesic consistency);
dense correspondences from landmarks live in :mod:`estopmotion.dense` (foundation: the NRICP
term uses them too), landmarks carried from pose to pose in :mod:`estopmotion.register.carry`.
"""
from __future__ import annotations

from .suggest import SuggestOptions, Suggestions, suggest_pairs

__all__ = ["SuggestOptions", "Suggestions", "suggest_pairs"]
