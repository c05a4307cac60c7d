"""Linear complementarity problems with a non-symmetric matrix (the constraint stage of a
non-symmetric closed loop, e.g. a prioritised architecture).

Find λ ∈ ℝᵐ with

.. math::

    \\lambda \\ge 0, \\qquad w = D\\lambda + c \\ge 0, \\qquad \\lambda^\\top w = 0.

For a symmetric positive definite D this is the optimality system of the QP
``min ½λᵀDλ + cᵀλ, λ ≥ 0``; for a non-symmetric D it is not an optimisation problem and is
solved here directly:

1. **Block principal pivoting** (Júdice & Pires 1994): a guess F of the rows with λ > 0
   (e.g. the previous step's active set) gives ``D_FF λ_F = −c_F``, ``w_G = D_GF λ_F + c_G``;
   every index with λ_F < 0 or w_G < 0 is exchanged between F and G (a block pivot) while the
   number of such indices decreases, with at most 3 block pivots that do not decrease it,
   then single pivots on the largest infeasible index (Murty's rule, finite for P-matrices).
2. **Lemke's method** (covering vector of ones, complementary pivoting on a tableau) when 1.
   meets a singular D_FF or its iteration limit.

Every answer is verified on the LCP itself (:func:`lcp_residuals`): λ ≥ −tol·s_λ,
w ≥ −tol·s_w and max_i min(|λ_i|/s_λ, |w_i|/s_w) ≤ tol (s_λ = max(‖λ‖∞, s_w/‖D‖), s_w =
max(‖c‖∞, ‖D‖‖λ‖∞)); an unverified answer is reported ``solved=False`` with the reason.

Existence and uniqueness: for every c the LCP has exactly one solution iff D is a P-matrix
(every principal minor > 0).  The Delassus operator D = J_c L⁻¹ J_cᵀ of a non-symmetric
closed-loop operator L need not be one (L's symmetric part may be indefinite): then the LCP may
have no solution or several, and :func:`is_p_matrix` says which case may apply.

No maintained LCP solver was usable from PyPI (``lemkelcp`` 0.1, 2016, is Lemke only, without
warm start or verification), hence this hand-written one.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from manikin.errors import InvalidInputError

__all__ = ["LCPResult", "solve_lcp", "lemke", "lcp_residuals", "is_p_matrix"]

_BPP_BLOCK_TRIES = 3


@dataclass
class LCPResult:
    """An LCP answer: ``lam`` (m,), ``w = D lam + c`` (m,), ``solved`` (verified),
    ``method`` ("empty", "guess", "bpp", "lemke"), ``iterations``, the scaled residuals
    ``violation`` (of λ ≥ 0, w ≥ 0) and ``complementarity``, and ``reason`` when unsolved."""

    lam: np.ndarray
    w: np.ndarray
    solved: bool
    method: str
    iterations: int
    violation: float
    complementarity: float
    reason: str = ""

    @property
    def active(self) -> np.ndarray:
        """Rows with λ > 0 (the complementary basis)."""
        return self.lam > 0.0


def lcp_residuals(D: np.ndarray, c: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(w, scaled violation of λ ≥ 0 and w ≥ 0, scaled complementarity) — see module doc."""
    w = D @ lam + c
    if lam.size == 0:
        return w, 0.0, 0.0
    nD = max(float(np.max(np.abs(D))), 1e-300)
    s_w = max(float(np.max(np.abs(c))), nD * float(np.max(np.abs(lam))), 1e-300)
    s_l = max(float(np.max(np.abs(lam))), s_w / nD, 1e-300)
    viol = max(0.0, -float(lam.min()) / s_l, -float(w.min()) / s_w)
    comp = float(np.max(np.minimum(np.abs(lam) / s_l, np.abs(w) / s_w)))
    return w, viol, comp


def _check(D, c):
    D = np.asarray(D, dtype=float)
    c = np.asarray(c, dtype=float).reshape(-1)
    m = c.size
    if D.shape != (m, m):
        raise InvalidInputError(f"the LCP matrix has shape {D.shape}; expected ({m}, {m}).")
    if not (np.isfinite(D).all() and np.isfinite(c).all()):
        raise InvalidInputError("the LCP matrix or vector contains NaN or inf.")
    return D, c


def _basis_solution(D, c, F):
    """λ with λ_G = 0, w_F = 0 for the basis F (bool mask), or None if D_FF is singular."""
    m = c.size
    lam = np.zeros(m)
    if F.any():
        DFF = D[np.ix_(F, F)]
        try:
            lf = np.linalg.solve(DFF, -c[F])
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(lf).all():
            return None
        lam[F] = lf
    return lam


def _bpp(D, c, F, max_iter, tol):
    """Block principal pivoting from the basis F; (lam, iterations) or (None, iterations)."""
    m = c.size
    best = m + 1
    tries = _BPP_BLOCK_TRIES
    for it in range(1, max_iter + 1):
        lam = _basis_solution(D, c, F)
        if lam is None:
            return None, it
        w = D @ lam + c
        w[F] = 0.0
        scale = max(float(np.max(np.abs(c))), 1e-300)
        bad = (F & (lam < -tol * max(float(np.max(np.abs(lam))), 1e-300))) | (
            ~F & (w < -tol * scale)
        )
        n_bad = int(bad.sum())
        if n_bad == 0:
            return np.maximum(lam, 0.0), it
        if n_bad < best:
            best, tries = n_bad, _BPP_BLOCK_TRIES
            F = F ^ bad
        elif tries > 0:
            tries -= 1
            F = F ^ bad
        else:  # Murty: exchange only the largest infeasible index
            k = int(np.flatnonzero(bad)[-1])
            F = F.copy()
            F[k] = not F[k]
    return None, max_iter


def _bpp_compiled(D, c, F, max_iter, tol):
    """:func:`_bpp` in numba: (lam, iterations) or (None, iterations)."""
    from manikin._kernels.step import lcp_bpp

    lam = np.empty(c.size)
    it = int(lcp_bpp(D, c, F, max_iter, tol, lam))
    return (lam, it) if it > 0 else (None, -it)


def _residuals_compiled(D, c, lam):
    """:func:`lcp_residuals` in numba."""
    from manikin._kernels.step import lcp_residuals as _kernel

    w = np.empty(c.size)
    viol, comp = _kernel(D, c, lam, w)
    return w, float(viol), float(comp)


def lemke(
    D: np.ndarray, c: np.ndarray, max_iter: int | None = None
) -> tuple[np.ndarray | None, int, str]:
    """Lemke's complementary pivoting with the covering vector 1.  Returns (λ or None,
    pivots, reason): None on a secondary ray (no solution found: for a P-matrix this cannot
    happen) or at the pivot limit (default 50·(m+1))."""
    D, c = _check(D, c)
    m = c.size
    if m == 0 or c.min() >= 0.0:
        return np.zeros(m), 0, ""
    max_iter = 50 * (m + 1) if max_iter is None else max_iter
    # tableau [I, −D, −1 | c]: w − D λ − z0·1 = c, basis w
    T = np.hstack([np.eye(m), -D, -np.ones((m, 1)), c[:, None]])
    basis = list(range(m))  # variable index: w_i = i, λ_i = m + i, z0 = 2m
    r = int(np.argmin(c))
    entering = 2 * m
    for it in range(1, max_iter + 1):
        _pivot(T, r, entering)
        leaving = basis[r]
        basis[r] = entering
        if leaving == 2 * m:  # z0 left the basis: a complementary solution
            lam = np.zeros(m)
            for row, var in enumerate(basis):
                if m <= var < 2 * m:
                    lam[var - m] = T[row, -1]
            return np.maximum(lam, 0.0), it, ""
        entering = leaving + m if leaving < m else leaving - m  # the complement
        col = T[:, entering]
        pos = col > 1e-12
        if not pos.any():
            return None, it, "Lemke ended on a secondary ray (no complementary solution found)"
        ratios = np.full(m, np.inf)
        ratios[pos] = T[pos, -1] / col[pos]
        rmin = ratios.min()
        ties = np.flatnonzero(ratios <= rmin + 1e-12 * max(1.0, abs(rmin)))
        z_row = [k for k in ties if basis[k] == 2 * m]
        r = int(z_row[0]) if z_row else int(ties[0])
    return None, max_iter, f"Lemke reached its pivot limit ({max_iter})"


def _pivot(T, r, col):
    T[r] /= T[r, col]
    f = T[:, col].copy()
    f[r] = 0.0
    T -= np.outer(f, T[r])


def solve_lcp(
    D: np.ndarray,
    c: np.ndarray,
    *,
    guess: np.ndarray | None = None,
    tol: float = 1e-9,
    max_iter: int | None = None,
    compiled: bool = False,
) -> LCPResult:
    """Solve ``0 ≤ λ ⟂ Dλ + c ≥ 0`` (module doc): block principal pivoting from ``guess``
    (bool (m,), rows expected with λ > 0; default: rows with c < 0), Lemke as fallback, the
    answer verified to ``tol`` (scaled).  ``compiled``: the block pivoting and the
    verification in numba (:mod:`manikin._kernels.step`; the same rule, equal to round-off;
    needs numba)."""
    D, c = _check(D, c)
    m = c.size
    if m == 0:
        return LCPResult(np.zeros(0), np.zeros(0), True, "empty", 0, 0.0, 0.0)
    F0 = (c < 0.0) if guess is None else np.asarray(guess, dtype=bool).reshape(m).copy()
    max_iter = 10 * (m + 1) if max_iter is None else int(max_iter)
    lam, it = _bpp_compiled(D, c, F0, max_iter, tol) if compiled else _bpp(D, c, F0, max_iter, tol)
    method = "guess" if it == 1 else "bpp"
    reason = ""
    if lam is not None:
        w, viol, comp = _residuals_compiled(D, c, lam) if compiled else lcp_residuals(D, c, lam)
        if viol <= tol and comp <= tol:
            return LCPResult(lam, w, True, method, it, viol, comp)
        reason = f"block pivoting ended with residuals {viol:.2e}/{comp:.2e}"
    lam2, it2, why = lemke(D, c)
    it += it2
    if lam2 is None:
        why = f"{reason + '; ' if reason else ''}{why}"
        return LCPResult(np.zeros(m), c.copy(), False, "lemke", it, np.inf, np.inf, why)
    w, viol, comp = lcp_residuals(D, c, lam2)
    ok = viol <= tol and comp <= tol
    why = "" if ok else f"Lemke's answer has residuals {viol:.2e}/{comp:.2e} > {tol:g}"
    return LCPResult(lam2, w, ok, "lemke", it, viol, comp, why)


def is_p_matrix(D: np.ndarray, max_size: int = 12) -> bool | None:
    """Whether every principal minor of D is > 0 (then the LCP has exactly one solution for
    every c); None when m > ``max_size`` (2^m minors: not checked)."""
    D = np.asarray(D, dtype=float)
    m = D.shape[0]
    if m > max_size:
        return None
    for k in range(1, m + 1):
        for idx in combinations(range(m), k):
            if np.linalg.det(D[np.ix_(idx, idx)]) <= 0.0:
                return False
    return True
