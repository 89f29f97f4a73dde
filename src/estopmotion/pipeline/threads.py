"""The pipeline's thread counts: :mod:`estopmotion.threads` (moved there so that the ``register``
command pins them too without importing the pipeline package)."""
from __future__ import annotations

from ..threads import BLAS_THREADS, pipeline_threads  # noqa: F401  (re-exported)
