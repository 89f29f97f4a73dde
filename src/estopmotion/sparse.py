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

:class:`ReusedFactorSolver` is the one factor-reuse solver of the project: NRICP's normal
equations (:mod:`estopmotion.register.nricp`) and the thin shell's Gauss-Newton steps
(:mod:`estopmotion.deform.thinshell`) both factorise a matrix of a fixed sparsity pattern, keep
the factor (and CHOLMOD's symbolic analysis) and solve later matrices by conjugate gradients
preconditioned with it until that stops paying.  Every CHOLMOD / cholespy call goes through
:class:`SPDFactor`.
"""
from __future__ import annotations

import time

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


class ReusedFactorSolver:
    """Solve a sequence of SPD systems ``K_t X = B_t`` that share one sparsity pattern.

    Two ways to drive it:

    * :meth:`solve` ``(K, B, X0)`` decides itself (NRICP): PCG (one independent CG per column
      of ``B``, vectorised) preconditioned by the factor of an earlier ``K`` and warm-started
      at ``X0``, until the residual is below ``rtol |B|`` or ``reduction`` times the warm
      start's residual (the NRICP inner loop iterates anyway, so each solve only has to be
      accurate relative to the change it makes).  It re-factors, ski-rental style, once the
      PCG iterations since the last factorisation exceed what one factorisation costs in
      solves (``refactor_after``, measured: ~10 solves for CHOLMOD supernodal, ~40 for
      cholespy), and whenever PCG fails to converge in ``max_iter``.  The policy counts
      iterations, not seconds, so results are deterministic.
    * :meth:`factorise` ``(K)``, :meth:`apply` ``(b, c)`` and :meth:`pcg` ``(K, b, c=...)``
      leave the decision to the caller (the thin shell's Levenberg-Marquardt: a fresh factor
      for the first system of a step, PCG for the later ones, a fresh factor when PCG does
      not converge); ``c`` is an optional dense rank-one part, ``K + c c^T``, applied by
      Sherman-Morrison.

    ``backend``: an :class:`SPDFactor` backend; None picks the fastest installed.  CHOLMOD's
    symbolic analysis is done once and reused by every later factorisation; a matrix that
    CHOLMOD's supernodal pivot test rejects falls back to cholespy.  Counters
    ``factorizations``, ``pcg_iterations``, ``solves`` and timings are kept for reports.
    """

    REFACTOR_AFTER = {"cholmod": 10, "cholespy": 40, "splu": 20}

    def __init__(self, backend: str | None = None, rtol: float = 1e-8, reduction: float = 0.1,
                 max_iter: int = 40, refactor_after: int | None = None):
        self.backend = backend or available_backends()[0]
        self.rtol = rtol
        self.reduction = reduction
        self._pcg_its = 0
        self.max_iter = max_iter
        self.refactor_after = refactor_after or self.REFACTOR_AFTER.get(self.backend, 20)
        self._factor: SPDFactor | None = None
        self._symbolic = None
        self._stale = True
        self.factorizations = 0
        self.pcg_iterations = 0
        self.solves = 0
        self.t_factor = 0.0
        self.t_total = 0.0
        self.cpu_total = 0.0  # process CPU seconds in solve(): less sensitive to a shared machine's load

    def invalidate(self) -> None:
        """Force a fresh factorisation at the next :meth:`solve`."""
        self._stale = True

    def factorise(self, K: sp.spmatrix) -> float:
        """Factorise ``K`` now (numeric only when a CHOLMOD analysis exists); returns seconds."""
        t = time.perf_counter()
        try:
            self._factor = SPDFactor(K, self.backend, symbolic=self._symbolic)
        except Exception:  # CHOLMOD's supernodal pivot test is stricter: fall back to cholespy
            if self.backend != "cholmod":
                raise
            self.backend, self._symbolic = "cholespy", None
            self.refactor_after = self.REFACTOR_AFTER["cholespy"]
            self._factor = SPDFactor(K, self.backend)
        self._symbolic = self._factor.symbolic
        dt = time.perf_counter() - t
        self.factorizations += 1
        self.t_factor = dt
        self._stale = False
        self._pcg_its = 0
        return dt

    def apply(self, b: np.ndarray, c: np.ndarray | None = None) -> np.ndarray:
        """``(K_f + c c^T)^-1 b`` with the current factor ``K_f`` (Sherman-Morrison for ``c``)."""
        x = self._factor.solve(b)
        if c is not None:
            y = self._factor.solve(c)
            x = x - y * (c @ x) / (1.0 + c @ y)
        return x

    def pcg(self, K: sp.spmatrix, b: np.ndarray, *, c: np.ndarray | None = None, rtol: float = 1e-2,
            max_iter: int = 20) -> np.ndarray | None:
        """One system ``(K + c c^T) x = b`` by SciPy's CG preconditioned with the current factor,
        started at the factor's solution; None when it does not reach ``rtol |b|`` within
        ``max_iter`` iterations (the caller then factorises ``K``)."""
        from scipy.sparse.linalg import LinearOperator, cg

        n = K.shape[0]
        op = K if c is None else LinearOperator((n, n), matvec=lambda x: K @ x + c * (c @ x), dtype=np.float64)
        M = LinearOperator((n, n), matvec=lambda v: self.apply(v, c), dtype=np.float64)
        count = [0]

        def cb(_):
            count[0] += 1

        x, info = cg(op, b, x0=self.apply(b, c), rtol=rtol, atol=0.0, maxiter=max_iter, M=M, callback=cb)
        self.pcg_iterations += count[0]
        return x if info == 0 and np.isfinite(x).all() else None

    def solve(self, K: sp.csr_matrix, B: np.ndarray, X0: np.ndarray | None = None) -> np.ndarray:
        """``X`` with ``K X ~ B`` (see the class docstring's first mode)."""
        t0, c0 = time.perf_counter(), time.process_time()
        self.solves += 1
        fresh = self._factor is None or self._stale
        if fresh:
            self.factorise(K)
        X, its, ok = self._pcg_columns(K, B, X0)
        if not ok and not fresh:  # the old factor is too far from K: factor K itself
            self.factorise(K)
            X, its2, ok = self._pcg_columns(K, B, X)
            its += its2
        self._pcg_its += its
        if self._pcg_its > self.refactor_after:
            self._stale = True
        self.t_total += time.perf_counter() - t0
        self.cpu_total += time.process_time() - c0
        return X

    def _pcg_columns(self, K, B, X0):
        """Column-wise preconditioned CG; returns ``(X, iterations, converged)``."""
        f = self._factor
        B = np.asarray(B, dtype=np.float64)
        bnorm = np.linalg.norm(B, axis=0)
        bnorm[bnorm == 0] = 1.0
        if X0 is None:
            X = f.solve(B)
            R = B - K @ X
        else:
            X = np.array(X0, dtype=np.float64, copy=True)
            R = B - K @ X
        its = 0
        goal = np.maximum(self.rtol * bnorm, self.reduction * np.linalg.norm(R, axis=0))
        if (np.linalg.norm(R, axis=0) <= goal).all():
            return X, its, True
        Z = f.solve(R)
        P = Z.copy()
        rz = np.einsum("ij,ij->j", R, Z)
        while its < self.max_iter:
            its += 1
            KP = K @ P
            pkp = np.einsum("ij,ij->j", P, KP)
            a = np.divide(rz, pkp, out=np.zeros_like(rz), where=pkp > 0)
            X += P * a
            R -= KP * a
            if (np.linalg.norm(R, axis=0) <= goal).all():
                self.pcg_iterations += its
                return X, its, True
            Z = f.solve(R)
            rz_new = np.einsum("ij,ij->j", R, Z)
            beta = np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0)
            P = Z + P * beta
            rz = rz_new
        self.pcg_iterations += its
        return X, its, False
