"""Sparse SPD solves for the NRICP normal equations: a reused Cholesky factor + PCG.

Choice of factorisation.  Measured on this 2-core machine under shared load (load average
4-7, so absolute times are 2-3x a quiet machine's; the ratios are the point), on the NRICP
normal matrix ``alpha^2 (M^T M) (x) I_4 + D^T D`` of icospheres (seconds; "solve" = one solve
with the 3 right-hand sides of the x, y, z columns):

===================  ===================  =====================  ==================  ========
unknowns (4 n)       CHOLMOD supernodal   CHOLMOD simplicial     cholespy            splu
                     factor / solve       factor / solve         factor / solve      factor
===================  ===================  =====================  ==================  ========
2.6 k  (642 v)       0.11 / 0.009         0.19 / 0.007           0.27 / 0.005
10 k   (2.6 k v)     0.33 / 0.025         1.49 / 0.020           1.30 / 0.013        6.2
41 k   (10 k v)      3.1  / 0.31          19.4 / 0.24            19.0 / 0.13         > 60
164 k  (41 k v)      --                   --                     68   / 0.95
===================  ===================  =====================  ==================  ========

* scipy's SuperLU (``splu``/``factorized``) ignores symmetry and fills in badly: 5-20x slower
  than a Cholesky already at 10 k unknowns: only the last-resort fallback.
* cholespy (self-contained wheel: CHOLMOD simplicial + METIS, no BLAS) solves fastest but
  factors ~6x slower than supernodal CHOLMOD on the bigger systems.
* CHOLMOD supernodal (scikit-sparse 0.4.16, built against Debian's ``libsuitesparse-dev``; the
  optional ``fast`` extra) factors fastest and keeps one symbolic analysis for every
  re-factorisation (the pattern never changes).  It is preferred when importable; cholespy is
  the default everywhere else, so no system package is ever required.

Because a factorisation costs ~100 solves, the matrix is *not* re-factored for every NRICP
iteration.  :class:`ReusedFactorSolver` keeps the factor of a recent matrix and solves the
current one by preconditioned conjugate gradients (PCG) warm-started from the previous
solution.  Successive NRICP matrices differ by a smaller stiffness and a few changed
correspondence weights, so the preconditioned spectrum stays near 1 and PCG converges in a
handful of iterations; when PCG gets expensive (its cost approaches that of a fresh
factorisation) the current matrix is factored instead.  Each solve stops at a 10x residual
reduction from its warm start (the NRICP inner loop re-solves anyway until the transforms stop
changing), so one inner iteration costs one to three triangular solves.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..sparse import SPDFactor, available_backends  # noqa: F401  (re-exported)


# the factorisation itself is shared by every stage: estopmotion.sparse.SPDFactor


class ReusedFactorSolver:
    """Solve a sequence of SPD systems ``K_t X = B_t`` that share one sparsity pattern.

    ``solve(K, B, X0)`` runs PCG (one independent CG per column of ``B``, vectorised)
    preconditioned by the factor of an earlier ``K`` and warm-started at ``X0``, until the
    residual is below ``rtol |B|`` or ``reduction`` times the warm start's residual (the
    NRICP inner loop iterates anyway, so each solve only has to be accurate relative to the
    change it makes).  It re-factors, ski-rental style, once the PCG iterations since the
    last factorisation exceed what one factorisation costs in solves (``refactor_after``,
    measured: ~10 solves for CHOLMOD supernodal, ~40 for cholespy), so the total stays within
    a small factor of the better of "always factor" and "never factor"; and whenever PCG fails
    to converge in ``max_iter``.  The policy counts iterations, not seconds, so results are
    deterministic.

    Counters ``factorizations``, ``pcg_iterations`` and timings are kept for reports.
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

    def invalidate(self) -> None:
        """Force a fresh factorisation at the next solve."""
        self._stale = True

    def _refactor(self, K: sp.csr_matrix) -> float:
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

    def solve(self, K: sp.csr_matrix, B: np.ndarray, X0: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        self.solves += 1
        fresh = self._factor is None or self._stale
        if fresh:
            self._refactor(K)
        X, its, ok = self._pcg(K, B, X0)
        if not ok and not fresh:  # the old factor is too far from K: factor K itself
            self._refactor(K)
            X, its2, ok = self._pcg(K, B, X)
            its += its2
        self._pcg_its += its
        if self._pcg_its > self.refactor_after:
            self._stale = True
        self.t_total += time.perf_counter() - t0
        return X

    def _pcg(self, K, B, X0):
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
