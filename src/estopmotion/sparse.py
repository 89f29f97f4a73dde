"""One sparse SPD factorisation for every stage (registration, interpolation, virtual clay).

Backends, fastest first where installed (measured in ``register/solve.py``'s docstring and
``bench/interpolate.py``):

* ``cholmod`` — CHOLMOD supernodal through scikit-sparse (the optional ``fast`` extra; needs
  Debian's ``libsuitesparse-dev``).  Keeps one symbolic analysis for refactorisations with the
  same sparsity pattern.
* ``cholespy`` — self-contained wheel (CHOLMOD simplicial + METIS): always installed, the
  default.  Optional single precision for preconditioners.
* ``splu`` — SciPy's SuperLU in symmetric mode (diagonal pivots, ordering of ``A + A^T``): the
  last-resort fallback; several times faster on these SPD matrices than its default partial
  pivoting, but it ignores symmetry and fills in more than a Cholesky.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

BACKENDS = ("cholmod", "cholespy", "splu")


def available_backends() -> list[str]:
    """The importable backends, fastest first (``splu`` is always there)."""
    out = []
    try:
        import sksparse.cholmod  # noqa: F401

        out.append("cholmod")
    except Exception:  # optional extra
        pass
    try:
        import cholespy  # noqa: F401

        out.append("cholespy")
    except Exception:  # pragma: no cover - a pinned dependency
        pass
    out.append("splu")
    return out


class SPDFactor:
    """A factorisation of one symmetric positive definite matrix.

    ``backend``: one of :data:`BACKENDS`, or ``"auto"`` for cholespy (then SuperLU); pass
    ``available_backends()[0]`` to prefer CHOLMOD where installed.  ``single`` factors in
    float32 (cholespy only; for preconditioners).  ``symbolic`` reuses a CHOLMOD analysis of a
    matrix with the same pattern.  ``solve(B)`` takes ``(n,)`` or ``(n, k)`` and returns float64.
    """

    def __init__(self, A: sp.spmatrix, backend: str = "auto", *, single: bool = False, symbolic=None):
        if backend == "superlu":  # older spelling
            backend = "splu"
        if backend not in ("auto", *BACKENDS):
            raise ValueError(f"unknown sparse backend {backend!r} (use auto, {', '.join(BACKENDS)})")
        A = sp.csr_matrix(A)
        A.sort_indices()
        self.n = A.shape[0]
        self.symbolic = None
        self._dtype = np.float32 if single else np.float64
        self.backend = None
        if backend == "cholmod":
            from sksparse.cholmod import analyze

            Ac = A.tocsc()
            self.symbolic = symbolic if symbolic is not None else analyze(Ac, mode="supernodal")
            self._f = self.symbolic.cholesky(Ac)
            self.backend = "cholmod"
        elif backend in ("auto", "cholespy"):
            try:
                from cholespy import CholeskySolverD, CholeskySolverF, MatrixType

                cls = CholeskySolverF if single else CholeskySolverD
                self._f = cls(self.n, A.indptr.astype(np.int32), A.indices.astype(np.int32),
                              np.ascontiguousarray(A.data, dtype=self._dtype), MatrixType.CSR)
                self.backend = "cholespy"
            except (ImportError, ValueError, RuntimeError):
                if backend == "cholespy":
                    raise
        if self.backend is None:
            from scipy.sparse.linalg import splu

            self._f = splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
            self.backend = "splu"

    def solve(self, B: np.ndarray) -> np.ndarray:
        if self.backend == "cholespy":
            B = np.ascontiguousarray(B, dtype=self._dtype)
            X = np.zeros_like(B)
            self._f.solve(B, X)
            return X.astype(np.float64, copy=False)
        B = np.ascontiguousarray(B, dtype=np.float64)
        if self.backend == "cholmod":
            return np.asarray(self._f(B))
        return self._f.solve(B)
