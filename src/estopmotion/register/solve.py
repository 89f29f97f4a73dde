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
iteration.  :class:`estopmotion.sparse.ReusedFactorSolver` keeps the factor of a recent matrix and solves the
current one by preconditioned conjugate gradients (PCG) warm-started from the previous
solution.  Successive NRICP matrices differ by a smaller stiffness and a few changed
correspondence weights, so the preconditioned spectrum stays near 1 and PCG converges in a
handful of iterations; when PCG gets expensive (its cost approaches that of a fresh
factorisation) the current matrix is factored instead.  Each solve stops at a 10x residual
reduction from its warm start (the NRICP inner loop re-solves anyway until the transforms stop
changing), so one inner iteration costs one to three triangular solves.
"""
from __future__ import annotations

# the solver itself lives in the foundation layer, shared with the thin shell
from ..sparse import ReusedFactorSolver, SPDFactor, available_backends  # noqa: F401  (re-exported)
