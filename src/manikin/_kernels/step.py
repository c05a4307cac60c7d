"""Compiled (numba) kernels of the control step's hot path — optional.

Imported only when numba is installed (``pip install manikin[fast]``) and a
:class:`~manikin.sim.simulation.ControlStep` is built with ``accel="auto"`` or ``"numba"``.  They
compute exactly what the numpy path computes (checked in tests/test_plant.py):

* :func:`pose_group`: for P static-target Pose6D ports, from the frame placements X_k and the
  targets' inverse placements: e_k = log6(X_k⁻¹ X_d,k), J_k = Jlog6(M_k) Ad(X_d,k⁻¹) ⁰J masked to
  the frame's support.  SE(3) log and its Jacobian (inverse right Jacobian) written from the
  closed forms below; rotations with θ > 3 rad are flagged and recomputed by Pinocchio;
* :func:`metric_solve`: B = B_a + (S J)ᵀ(S J), rhs = Jᵀ [K B_c][e; r], Cholesky, solve.

SE(3) formulas (ξ = (ρ, φ), θ = |φ|, [·] the skew matrix; pinocchio ordering, linear first):

    log3: cosθ = (tr R − 1)/2, 2 sinθ n = (R − Rᵀ)∨,  φ = θ n
    Jr⁻¹(φ) = I + ½[φ] + β[φ]²,       β = (1 − (θ/2) cot(θ/2)) / θ²
    V⁻¹(φ)  = I − ½[φ] + β[φ]²,       ρ = V⁻¹ p
    Jlog6   = [[Jr⁻¹, −Jr⁻¹ Q Jr⁻¹], [0, Jr⁻¹]],   Q = Q_left(−ρ, −φ):
    Q = −½[ρ] + a([φ][ρ] + [ρ][φ] − [φ][ρ][φ]) − b([φ]²[ρ] + [ρ][φ]² − 3[φ][ρ][φ])
        + c([φ][ρ][φ]² + [φ]²[ρ][φ])
    a = (θ − sinθ)/θ³,  b = (θ² + 2cosθ − 2)/(2θ⁴),  c = (2θ − 3sinθ + θcosθ)/(2θ⁵)

(series expansions below θ = 1e-2).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _mm(A, B):
    """Small dense product with explicit loops (BLAS calls cost more than 3×3 arithmetic)."""
    n, k = A.shape
    m = B.shape[1]
    C = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for r in range(k):
                s += A[i, r] * B[r, j]
            C[i, j] = s
    return C


@njit(cache=True)
def _skew(w):
    S = np.zeros((3, 3))
    S[0, 1] = -w[2]
    S[0, 2] = w[1]
    S[1, 0] = w[2]
    S[1, 2] = -w[0]
    S[2, 0] = -w[1]
    S[2, 1] = w[0]
    return S


@njit(cache=True, inline="always")
def _mm_into(A, B, C):
    """C = A B for 3 × 3 arrays (the sums of :func:`_mm`, written into C)."""
    for i in range(3):
        for j in range(3):
            s = 0.0
            for r in range(3):
                s += A[i, r] * B[r, j]
            C[i, j] = s


@njit(cache=True, inline="always")
def _skew_into(w, S):
    S[0, 0] = 0.0
    S[0, 1] = -w[2]
    S[0, 2] = w[1]
    S[1, 0] = w[2]
    S[1, 1] = 0.0
    S[1, 2] = -w[0]
    S[2, 0] = -w[1]
    S[2, 1] = w[0]
    S[2, 2] = 0.0


@njit(cache=True)
def _log6_jlog6(R, p, e, Jl):
    """e (6,) = log6(R, p), Jl (6, 6) = Jlog6; returns False if θ > 3 (near π: use Pinocchio)."""
    return _log6_jlog6_ws(R, p, e, Jl, np.empty((13, 3, 3)), np.empty((3, 3)))


@njit(cache=True)
def _log6_jlog6_ws(R, p, e, Jl, ws, v3):
    """:func:`_log6_jlog6` with its workspaces given: ws (13, 3, 3), v3 (3, 3) (w, φ, ρ)."""
    w = v3[0]
    w[0] = R[2, 1] - R[1, 2]
    w[1] = R[0, 2] - R[2, 0]
    w[2] = R[1, 0] - R[0, 1]
    s = 0.5 * np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    theta = np.arctan2(s, c)
    if theta > 3.0:
        return False
    t2 = theta * theta
    if theta < 1e-2:
        f = 0.5 * (1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0)  # θ / (2 sinθ)
        beta = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
        a = 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0
        b = 1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0
        cc = 1.0 / 120.0 - t2 / 2520.0
    else:
        st, ct = np.sin(theta), np.cos(theta)
        f = theta / (2.0 * st)
        beta = (1.0 - 0.5 * theta * st / (1.0 - ct)) / t2
        a = (theta - st) / (t2 * theta)
        b = (t2 + 2.0 * ct - 2.0) / (2.0 * t2 * t2)
        cc = (2.0 * theta - 3.0 * st + theta * ct) / (2.0 * t2 * t2 * theta)
    # the 3 × 3 products in a workspace (no temporaries; same operations, same order)
    P, P2, Vinv, Jr, Rh, PR, RP, PRP, PPR, RPP, Q, T1, C = (
        ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7], ws[8], ws[9], ws[10], ws[11],
        ws[12],
    )  # fmt: skip
    phi = v3[1]
    for i in range(3):
        phi[i] = f * w[i]
    _skew_into(phi, P)
    _mm_into(P, P, P2)
    for i in range(3):
        for j in range(3):
            d = 1.0 if i == j else 0.0
            Vinv[i, j] = (d - 0.5 * P[i, j]) + beta * P2[i, j]
            Jr[i, j] = (d + 0.5 * P[i, j]) + beta * P2[i, j]
    rho = v3[2]
    for i in range(3):
        rho[i] = Vinv[i, 0] * p[0] + Vinv[i, 1] * p[1] + Vinv[i, 2] * p[2]
    _skew_into(rho, Rh)
    _mm_into(P, Rh, PR)
    _mm_into(Rh, P, RP)
    _mm_into(PR, P, PRP)
    _mm_into(P, PR, PPR)
    _mm_into(RP, P, RPP)
    _mm_into(PRP, P, T1)  # PRPP
    _mm_into(P, PRP, C)  # PPRP (C reused below)
    for i in range(3):
        for j in range(3):
            Q[i, j] = (
                (-0.5 * Rh[i, j] + a * ((PR[i, j] + RP[i, j]) - PRP[i, j]))
                - b * ((PPR[i, j] + RPP[i, j]) - 3.0 * PRP[i, j])
            ) + cc * (T1[i, j] + C[i, j])
    _mm_into(Jr, Q, T1)
    _mm_into(T1, Jr, C)
    for i in range(3):
        for j in range(3):
            C[i, j] = -C[i, j]
    for i in range(3):
        e[i] = rho[i]
        e[3 + i] = phi[i]
        for j in range(3):
            Jl[i, j] = Jr[i, j]
            Jl[3 + i, 3 + j] = Jr[i, j]
            Jl[i, 3 + j] = C[i, j]
            Jl[3 + i, j] = 0.0
    return True


@njit(cache=True)
def pose_group(X, Xd, Adi, dataJ, mask, e_out, J_out, Jl_out, ok):
    """X, Xd (P, 4, 4): frame and target placements; Adi (P, 6, 6) = Ad(X_d⁻¹); dataJ (6, nv);
    mask (P, nv); writes e_out (P, 6), J_out (6P, nv), Jl_out (P, 6, 6), ok (P,) bool."""
    P = X.shape[0]
    nv = dataJ.shape[1]
    R = np.empty((3, 3))  # workspaces, allocated once (every entry written before it is read)
    p = np.empty(3)
    ws = np.empty((13, 3, 3))
    v3 = np.empty((3, 3))
    A = np.empty((6, 6))
    for k in range(P):
        for i in range(3):  # R = Rxᵀ R_d, p = Rxᵀ (p_d − p_x)
            s = 0.0
            for m in range(3):
                s += X[k, m, i] * (Xd[k, m, 3] - X[k, m, 3])
            p[i] = s
            for j in range(3):
                s = 0.0
                for m in range(3):
                    s += X[k, m, i] * Xd[k, m, j]
                R[i, j] = s
        ok[k] = _log6_jlog6_ws(R, p, e_out[k], Jl_out[k], ws, v3)
        if not ok[k]:
            continue
        Jk, Ak = Jl_out[k], Adi[k]
        for i in range(6):  # A = Jlog6 Ad(X_d⁻¹) (the sums of _mm)
            for j in range(6):
                s = 0.0
                for r in range(6):
                    s += Jk[i, r] * Ak[r, j]
                A[i, j] = s
        for i in range(6):
            for col in range(nv):
                if mask[k, col] != 0.0:
                    s = 0.0
                    for j in range(6):
                        s += A[i, j] * dataJ[j, col]
                    J_out[6 * k + i, col] = s
                else:
                    J_out[6 * k + i, col] = 0.0


@njit(cache=True)
def tree_ldl_solve(B, parents, nvsub, b, cond_max, x, U, D):
    """Solve B x = b for B with the kinematic tree's sparsity (B_ij = 0 unless one of i, j is an
    ancestor of the other, as for B_a diagonal + port Jacobians each supported on one chain).

    B = U D Uᵀ, U unit upper triangular, eliminated from the leaves (j = nv−1 … 0), no fill-in:
    D_j = B_jj − Σ_{k ∈ desc(j)} U_jk² D_k,  U_ij = (B_ij − Σ_{k ∈ desc(j)} U_ik D_k U_jk) / D_j for
    the ancestors i of j; desc(j) = j+1 … j+nvSubtree(j)−1 (depth-first order), ancestors through
    ``parents`` (Pinocchio's parents_fromRow).  Returns 0, 1 (not positive definite) or 2
    (max D / min D > cond_max).  The factor is written into U (its ancestor entries and unit
    diagonal; the rest is not touched) and D, for :func:`dual_guess`."""
    nv = B.shape[0]
    if not tree_factor(B, parents, nvsub, U, D):
        return 1
    dmin = D[0]
    dmax = D[0]
    for j in range(nv):
        if D[j] < dmin:
            dmin = D[j]
        if D[j] > dmax:
            dmax = D[j]
    if dmax > cond_max * dmin:
        return 2
    _tree_solve_into(U, D, parents, nvsub, b, x)
    return 0


@njit(cache=True, inline="always")
def _scaled_port_rows(J, S, a, m, cols_k, n, diag, T):
    """T (m × n) = S_k J_k on the port's support columns ``cols_k[:n]`` (rows a … a+m−1)."""
    for i in range(m):
        if diag:
            sii = S[a + i, a + i]
            for c in range(n):
                T[i, c] = sii * J[a + i, cols_k[c]]
            continue
        for c in range(n):
            col = cols_k[c]
            s = 0.0
            for r in range(m):
                s += S[a + i, a + r] * J[a + r, col]
            T[i, c] = s


@njit(cache=True, inline="always")
def _add_gram(T, cols_k, n, B):
    """B[cols, cols] += Tᵀ T (upper triangle computed, mirrored)."""
    m = T.shape[0]
    for c1 in range(n):
        i1 = cols_k[c1]
        for c2 in range(c1, n):
            s = 0.0
            for i in range(m):
                s += T[i, c1] * T[i, c2]
            i2 = cols_k[c2]
            B[i1, i2] += s
            if i2 != i1:
                B[i2, i1] += s


@njit(cache=True, inline="always")
def _metric_into(J, offs, cols, ncols, S, diag, B):
    """B += Σ_k (S_k J_k)ᵀ (S_k J_k) over each port's rows [offs[k], offs[k+1]) and the
    columns cols[k, :ncols[k]] (sorted) that can be non-zero: the frames' supports."""
    for k in range(offs.shape[0] - 1):
        a = offs[k]
        m = offs[k + 1] - a
        n = ncols[k]
        T = np.empty((m, n))
        _scaled_port_rows(J, S, a, m, cols[k], n, diag, T)
        _add_gram(T, cols[k], n, B)


@njit(cache=True, inline="always")
def _rhs_into(J, offs, cols, ncols, KB, er, diag, rhs):
    """rhs = Jᵀ (KB er) (diag: zk = K_kk e_k + B_c,kk r_k over the port's support columns)."""
    M, nv = J.shape
    if diag:
        for p in range(offs.shape[0] - 1):
            for k in range(offs[p], offs[p + 1]):
                zk = KB[k, k] * er[k] + KB[k, M + k] * er[M + k]
                for c in range(ncols[p]):
                    i = cols[p, c]
                    rhs[i] += J[k, i] * zk
        return
    for k in range(M):
        zk = 0.0
        for c in range(KB.shape[1]):
            zk += KB[k, c] * er[c]
        for i in range(nv):
            rhs[i] += J[k, i] * zk


@njit(cache=True, inline="always")
def _all_finite(v):
    for i in range(v.shape[0]):
        if not np.isfinite(v[i]):
            return False
    return True


@njit(cache=True, inline="always")
def _dense_cholesky(B, L):
    """B = L Lᵀ (lower, into the zeroed L); False when a pivot is not > 0."""
    nv = B.shape[0]
    for j in range(nv):
        s = B[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0):
            return False
        d = np.sqrt(s)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, nv):
            s = B[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s * inv
    return True


@njit(cache=True, inline="always")
def _diag_ratio_squared(L):
    """(max Lᵢᵢ / min Lᵢᵢ)²."""
    dmin = L[0, 0]
    dmax = L[0, 0]
    for j in range(L.shape[0]):
        if L[j, j] < dmin:
            dmin = L[j, j]
        if L[j, j] > dmax:
            dmax = L[j, j]
    return (dmax / dmin) ** 2


@njit(cache=True, inline="always")
def _cholesky_solve_into(L, rhs, v):
    """v = (L Lᵀ)⁻¹ rhs."""
    nv = L.shape[0]
    y = np.empty(nv)
    for i in range(nv):
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(nv - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, nv):
            s -= L[k, i] * v[k]
        v[i] = s / L[i, i]


@njit(cache=True)
def metric_solve(J, offs, cols, ncols, S, KB, er, B_a, cond_max, tree, parents, nvsub, U, D, diag):
    """B = B_a + (S J)ᵀ(S J) (S block diagonal by port); B v = Jᵀ (KB er) by Cholesky
    B = L Lᵀ (tree: B = U D Uᵀ into U, D).  Returns (status, B, v): status 0 (ok), 1 (not
    positive definite),
    2 ((max Lᵢᵢ / min Lᵢᵢ)² > cond_max) or 3 (non-finite solution).  ``diag``: S, K and B_c
    are diagonal, so the products skip their zero terms (the same sums)."""
    nv = J.shape[1]
    v = np.zeros(nv)
    B = B_a.copy()
    _metric_into(J, offs, cols, ncols, S, diag, B)
    rhs = np.zeros(nv)
    _rhs_into(J, offs, cols, ncols, KB, er, diag, rhs)
    if tree:
        status = tree_ldl_solve(B, parents, nvsub, rhs, cond_max, v, U, D)
        if status == 0 and not _all_finite(v):
            return 3, B, v
        return status, B, v
    L = np.zeros((nv, nv))
    if not _dense_cholesky(B, L):
        return 1, B, v
    if _diag_ratio_squared(L) > cond_max:
        return 2, B, v
    _cholesky_solve_into(L, rhs, v)
    if not _all_finite(v):
        return 3, B, v
    return 0, B, v


@njit(cache=True)
def pose_group_metric_solve(
    X,
    Xd,
    Adi,
    dataJ,
    mask,
    e_out,
    J_out,
    Jl_out,
    ok,
    J,
    offs,
    cols,
    ncols,
    S,
    KB,
    er,
    B_a,
    cond_max,
    tree,
    parents,
    nvsub,
    U,
    D,
    diag,
):
    """:func:`pose_group` then :func:`metric_solve` in one call (J_out a view into J).
    Returns (all_ok, status, B, v); when not all_ok, B and v are not computed (status −1)."""
    pose_group(X, Xd, Adi, dataJ, mask, e_out, J_out, Jl_out, ok)
    for k in range(ok.shape[0]):
        if not ok[k]:
            nv = J.shape[1]
            return False, -1, np.zeros((nv, nv)), np.zeros(nv)
    status, B, v = metric_solve(
        J, offs, cols, ncols, S, KB, er, B_a, cond_max, tree, parents, nvsub, U, D, diag
    )
    return True, status, B, v


@njit(cache=True)
def tree_factor(B, parents, nvsub, U, D):
    """``B = U D Uᵀ`` (U unit upper triangular, written in place) with the tree sparsity of
    :func:`tree_ldl_solve`; a dense B is the chain ``parents[j] = j − 1``, ``nvsub[j] = nv − j``.
    Returns False when B is not positive definite."""
    nv = B.shape[0]
    for j in range(nv - 1, -1, -1):
        end = j + nvsub[j]
        s = B[j, j]
        for k in range(j + 1, end):
            s -= U[j, k] * U[j, k] * D[k]
        if not (s > 0.0):
            return False
        D[j] = s
        U[j, j] = 1.0
        i = parents[j]
        while i >= 0:
            s = B[i, j]
            for k in range(j + 1, end):
                s -= U[i, k] * D[k] * U[j, k]
            U[i, j] = s / D[j]
            i = parents[i]
    return True


@njit(cache=True)
def _tree_solve_into(U, D, parents, nvsub, b, x):
    """x = B⁻¹ b with the factor of :func:`tree_factor` (b is not modified)."""
    nv = D.shape[0]
    y = b.copy()
    for j in range(nv - 1, -1, -1):
        s = y[j]
        for k in range(j + 1, j + nvsub[j]):
            s -= U[j, k] * y[k]
        y[j] = s
    for j in range(nv):
        s = y[j] / D[j]
        i = parents[j]
        while i >= 0:
            s -= U[i, j] * x[i]
            i = parents[i]
        x[j] = s


@njit(cache=True)
def _chol_solve_small(A, rhs, out):
    """out = A⁻¹ rhs for a small symmetric A by Cholesky; False when A is not positive
    definite (to working precision: a pivot ≤ 1e-14 · max diagonal)."""
    n = A.shape[0]
    L = np.zeros((n, n))
    dmax = 0.0
    for i in range(n):
        if A[i, i] > dmax:
            dmax = A[i, i]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 1e-14 * dmax):
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    y = np.empty(n)
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@njit(cache=True)
def _fill_x(U, D, parents, Y, X):
    """X[:, k] = U⁻ᵀ D⁻¹ Y[k] (root-to-leaf sweep) for every row k; returns 1."""
    m, nv = Y.shape
    for k in range(m):
        for j in range(nv):
            t = Y[k, j] / D[j]
            i = parents[j]
            while i >= 0:
                t -= U[i, j] * X[i, k]
                i = parents[i]
            X[j, k] = t
    return 1


#: Block-principal-pivoting steps of :func:`dual_guess` before the QP takes over.
MAX_PIVOTS = 8


@njit(cache=True, inline="always")
def _tree_rows_solve(J, U, nvsub, Y):
    """Y = U⁻¹ Jᵀ stored by rows (leaf-to-root sweep per row of J)."""
    m, nv = J.shape
    for k in range(m):
        for j in range(nv - 1, -1, -1):
            t = J[k, j]
            for kk in range(j + 1, j + nvsub[j]):
                t -= U[j, kk] * Y[k, kk]
            Y[k, j] = t


@njit(cache=True, inline="always")
def _dual_matrix(Y, D, J, v_free, b, W, c):
    """W = Yᵀ D⁻¹ Y (symmetric by construction) and c = J v_f − b."""
    m, nv = J.shape
    for a in range(m):
        for bb in range(a, m):
            t = 0.0
            for j in range(nv):
                t += Y[a, j] * Y[bb, j] / D[j]
            W[a, bb] = t
            W[bb, a] = t
        t = 0.0
        for i in range(nv):
            t += J[a, i] * v_free[i]
        c[a] = t - b[a]


@njit(cache=True, inline="always")
def _solve_on_active(W, c, A, lA_out):
    """(indices of A, λ_A = −W_AA⁻¹ c_A or None when W_AA is not positive definite)."""
    m = A.shape[0]
    na = 0
    for a in range(m):
        if A[a]:
            na += 1
    idx = np.empty(na, dtype=np.int64)
    na = 0
    for a in range(m):
        if A[a]:
            idx[na] = a
            na += 1
    WA = np.empty((na, na))
    rA = np.empty(na)
    for p in range(na):
        rA[p] = -c[idx[p]]
        for r in range(na):
            WA[p, r] = W[idx[p], idx[r]]
    lA = np.empty(na)
    ok = _chol_solve_small(WA, rA, lA)
    return idx, lA, ok


@njit(cache=True, inline="always")
def _drop_negative(idx, lA, tol, A, lam):
    """λ from λ_A (clipped at 0); drops the rows with λ_k < −tol from A.  Returns 0 (none
    dropped), 1 (some dropped) or 2 (a non-finite λ)."""
    for a in range(lam.shape[0]):
        lam[a] = 0.0
    changed = 0
    for p in range(idx.shape[0]):
        if not (lA[p] >= -tol):  # also catches NaN
            if not np.isfinite(lA[p]):
                return 2
            A[idx[p]] = False
            changed = 1
        lam[idx[p]] = lA[p] if lA[p] > 0.0 else 0.0
    return changed


@njit(cache=True, inline="always")
def _add_violated(W, c, lam, tol, A):
    """Adds the rows with (W λ + c)_k < −tol to A; True when it added one."""
    m = c.shape[0]
    changed = False
    for a in range(m):
        t = c[a]
        for r in range(m):
            t += W[a, r] * lam[r]
        if t < -tol:
            A[a] = True
            changed = True
    return changed


@njit(cache=True, inline="always")
def _pivot_from_guess(W, c, guess, tol, lam):
    """Block principal pivoting from the guess (see :func:`dual_guess`): True when accepted
    (λ in ``lam``), False when W_AA is singular, λ not finite or the pivots run out."""
    A = guess.copy()
    for _it in range(MAX_PIVOTS + 1):
        idx, lA, ok = _solve_on_active(W, c, A, lam)
        if not ok:
            # W_AA singular (dependent active rows): λ not unique, let the QP decide
            return False
        dropped = _drop_negative(idx, lA, tol, A, lam)
        if dropped == 2:
            return False
        if dropped == 1:
            continue
        if not _add_violated(W, c, lam, tol, A):
            return True
    return False


@njit(cache=True, inline="always")
def _apply_forces(Y, D, U, parents, lam, v_free, x):
    """x = v_f + B⁻¹Jᵀλ = v_f + U⁻ᵀ D⁻¹ (Y λ)."""
    m, nv = Y.shape
    z = np.zeros(nv)
    for k in range(m):
        if lam[k] != 0.0:
            for j in range(nv):
                z[j] += Y[k, j] * lam[k]
    for j in range(nv):
        t = z[j] / D[j]
        i = parents[j]
        while i >= 0:
            t -= U[i, j] * z[i]
            i = parents[i]
        z[j] = t
    for i in range(nv):
        x[i] = v_free[i] + z[i]


@njit(cache=True, inline="always")
def _primal_complementarity(J, b, x, lam, s):
    """s = J x − b; returns (max(0, −min s), max |min(λ, s)|)."""
    m, nv = J.shape
    primal = 0.0
    comp = 0.0
    for a in range(m):
        t = -b[a]
        for i in range(nv):
            t += J[a, i] * x[i]
        s[a] = t
        if -t > primal:
            primal = -t
        mn = lam[a] if lam[a] < t else t
        if abs(mn) > comp:
            comp = abs(mn)
    return primal, comp


@njit(cache=True, inline="always")
def _tree_dual_residual(B, parents, x, v_free, J, lam):
    """max |B (x − v_f) − Jᵀλ|; B is zero outside the tree's ancestor pairs."""
    m, nv = J.shape
    dx = np.empty(nv)
    for i in range(nv):
        dx[i] = x[i] - v_free[i]
    r = np.zeros(nv)
    for j in range(nv):
        r[j] += B[j, j] * dx[j]
        i = parents[j]
        while i >= 0:
            r[i] += B[i, j] * dx[j]
            r[j] += B[j, i] * dx[i]
            i = parents[i]
    dual = 0.0
    for i in range(nv):
        t = r[i]
        for k in range(m):
            t -= J[k, i] * lam[k]
        if abs(t) > dual:
            dual = abs(t)
    return dual


@njit(cache=True)
def dual_guess(B, parents, nvsub, U, D, have, J, v_free, b, guess, tol, X, W, c, lam, x, s, res):
    """The dual LCP ``0 ≤ λ ⟂ W λ + c ≥ 0`` of the velocity QP and its active-set guess.

    Factors B (tree sparsity, :func:`tree_factor`, into U, D; ``have``: U, D already hold
    B's factor, as :func:`metric_solve` leaves it), forms ``X = B⁻¹Jᵀ`` (nv, m),
    ``W = J X`` (m, m, symmetrised) and ``c = J v_f − b``.  With the guessed active set
    (``guess``: bool mask (m,), may be empty) solves ``W_AA λ_A = −c_A`` and accepts when
    ``λ_A ≥ −tol`` and ``W λ + c ≥ −tol``; otherwise drops the rows with ``λ_k < −tol`` (or,
    when there are none, adds the rows with ``(W λ + c)_k < −tol``) and tries again, at most
    :data:`MAX_PIVOTS` times (block principal pivoting; every accepted λ satisfies the LCP
    to tol whatever the path).  Then ``x = v_f + X λ``, ``s = J x − b`` and
    ``res = (primal, dual, complementarity)`` as :func:`manikin.constraints.qp.residuals`.
    Returns 0 (accepted; X not computed), 1 (rejected: X, W, c valid) or 2 (B not positive
    definite: nothing valid)."""
    nv = B.shape[0]
    m = J.shape[0]
    if not have and not tree_factor(B, parents, nvsub, U, D):
        return 2
    # Y = U⁻¹ Jᵀ, W = Yᵀ D⁻¹ Y; X = B⁻¹ Jᵀ = U⁻ᵀ D⁻¹ Y only when the QP needs it
    Y = np.empty((m, nv))
    _tree_rows_solve(J, U, nvsub, Y)
    _dual_matrix(Y, D, J, v_free, b, W, c)
    # block principal pivoting from the guess: solve on A, drop the rows with λ < −tol, add
    # the rows with (Wλ + c) < −tol, repeat; accepted only when no row is violated
    if not _pivot_from_guess(W, c, guess, tol, lam):
        return _fill_x(U, D, parents, Y, X)
    _apply_forces(Y, D, U, parents, lam, v_free, x)
    primal, comp = _primal_complementarity(J, b, x, lam, s)
    res[0] = primal
    res[1] = _tree_dual_residual(B, parents, x, v_free, J, lam)
    res[2] = comp
    return 0


@njit(cache=True)
def joint_limit_select(q, v_free, h, iq2, iv2, sign, bound, margin, idx, phi):
    """Candidate bounds near their limit (see :meth:`manikin.constraints.stage.JointLimits.rows`):
    ``φ_k = sign_k q[iq2_k] − bound_k``; row k is kept when ``φ_k < margin`` or
    ``φ_k + h sign_k v_f[iv2_k] < margin`` (h > 0).  Writes the kept candidates' indices into
    idx and their φ into phi; returns their number."""
    n = 0
    for k in range(iq2.shape[0]):
        p = sign[k] * q[iq2[k]] - bound[k]
        near = p < margin
        if not near and h > 0.0:
            near = (p + h * (sign[k] * v_free[iv2[k]])) < margin
        if near:
            idx[n] = k
            phi[n] = p
            n += 1
    return n


@njit(cache=True)
def stage_lcp(
    B, parents, nvsub, U, D, have, J, phi, v_free, h, gamma, fast_tol, ids, mem, tol, active_tol,
    out, active,
):  # fmt: skip
    """One constraint-stage step on rows J (m, nv), gaps φ (m,): the trusted fast path of
    :meth:`manikin.constraints.stage.ConstraintStage.solve_problem`.

    ``b = −φ̃/h`` (φ̃ = γφ where φ < 0); the free step ``s = J v_f − b``; when every
    ``s ≥ −fast_tol`` returns 0 (no QP).  Otherwise the active-set guess of :func:`dual_guess`
    from the previous active set ``mem[ids]`` (``ids``: a global key per row); when accepted
    with every residual ≤ tol, sets ``mem`` to the new active set (λ > active_tol) and returns
    1.  Returns 2 when a QP is needed (guess rejected, or B not positive definite), 3 when a
    gap, row or the velocity is not finite.  ``active`` (m,): ``s ≤ active_tol`` (codes 0, 1).

    ``out`` (tuple of arrays) = (b (m,), s (m,), λ (m,), x (nv,), res (5,)): res = (primal,
    dual, complementarity, power λᵀJx, injected power of the rows with φ < 0)."""
    b, s, lam, x, res = out
    nv = B.shape[0]
    m = J.shape[0]
    code = _free_step(J, phi, v_free, h, gamma, fast_tol, b, s)
    if code == 3:
        return 3
    if code == 0:
        for a in range(m):
            active[a] = s[a] <= active_tol
        return 0
    guess = np.empty(m, dtype=np.bool_)
    for a in range(m):
        guess[a] = mem[ids[a]]
    X = np.empty((nv, m))
    W = np.empty((m, m))
    c = np.empty(m)
    r3 = np.zeros(3)
    st = dual_guess(B, parents, nvsub, U, D, have, J, v_free, b, guess, tol, X, W, c, lam, x, s, r3)
    if st != 0:
        return 2
    if not _all_finite(x):
        return 3
    if r3[0] > tol or r3[1] > tol or r3[2] > tol:  # would be polished: let the QP path do it
        return 2
    power, injected = _row_powers(lam, s, b, phi)
    res[0] = r3[0]
    res[1] = r3[1]
    res[2] = r3[2]
    res[3] = power
    res[4] = injected
    _remember_active(mem, ids, lam, s, active_tol, active)
    return 1


@njit(cache=True, inline="always")
def _free_step(J, phi, v_free, h, gamma, fast_tol, b, s):
    """b = −φ̃/h and s = J v_f − b; returns 0 (free step: every s ≥ −fast_tol), 1 (not) or 3
    (a non-finite s)."""
    m, nv = J.shape
    fast = True
    for a in range(m):
        p = phi[a]
        pt = gamma * p if p < 0.0 else p
        b[a] = -pt / h
        t = 0.0
        for i in range(nv):
            t += J[a, i] * v_free[i]
        s[a] = t - b[a]
        if not np.isfinite(s[a]):
            return 3
        if s[a] < -fast_tol:
            fast = False
    return 0 if fast else 1


@njit(cache=True, inline="always")
def _row_powers(lam, s, b, phi):
    """(λᵀ J x, the same over the rows with φ < 0), J x = s + b."""
    power = 0.0
    injected = 0.0
    for a in range(lam.shape[0]):
        jx = s[a] + b[a]  # J x
        power += lam[a] * jx
        if phi[a] < 0.0:
            injected += lam[a] * jx
    return power, injected


@njit(cache=True, inline="always")
def _remember_active(mem, ids, lam, s, active_tol, active):
    """mem ← the rows with λ > active_tol (by key); active = s ≤ active_tol."""
    for k in range(mem.shape[0]):
        mem[k] = False
    for a in range(lam.shape[0]):
        if lam[a] > active_tol:
            mem[ids[a]] = True
        active[a] = s[a] <= active_tol


@njit(cache=True)
def _clamp01(x):
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@njit(cache=True)
def _segment_distance(P, a, b):
    """Distance between the segments [P[a, 0], P[a, 1]] and [P[b, 0], P[b, 1]] (closest points
    by the clamped normal equations of the two parameters, as in Ericson, Real-Time Collision
    Detection §5.1.9); scalar code (no temporaries)."""
    d10 = P[a, 1, 0] - P[a, 0, 0]
    d11 = P[a, 1, 1] - P[a, 0, 1]
    d12 = P[a, 1, 2] - P[a, 0, 2]
    d20 = P[b, 1, 0] - P[b, 0, 0]
    d21 = P[b, 1, 1] - P[b, 0, 1]
    d22 = P[b, 1, 2] - P[b, 0, 2]
    r0 = P[a, 0, 0] - P[b, 0, 0]
    r1 = P[a, 0, 1] - P[b, 0, 1]
    r2 = P[a, 0, 2] - P[b, 0, 2]
    aa = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    f = d20 * r0 + d21 * r1 + d22 * r2
    eps = 1e-300
    if aa <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif aa <= eps:
        s = 0.0
        t = _clamp01(f / e)
    else:
        c = d10 * r0 + d11 * r1 + d12 * r2
        if e <= eps:
            t = 0.0
            s = _clamp01(-c / aa)
        else:
            bb = d10 * d20 + d11 * d21 + d12 * d22
            den = aa * e - bb * bb
            s = _clamp01((bb * f - c * e) / den) if den > 0.0 else 0.0
            t = (bb * s + f) / e
            if t < 0.0:
                t = 0.0
                s = _clamp01(-c / aa)
            elif t > 1.0:
                t = 1.0
                s = _clamp01((bb - c) / aa)
    w0 = r0 + s * d10 - t * d20
    w1 = r1 + s * d11 - t * d21
    w2 = r2 + s * d12 - t * d22
    return np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


@njit(cache=True)
def broad_phase(
    H, gslot, centre_h, self_idx, self_a, self_b, self_rr,
    scene_idx, sc_a, sc_R, sc_m, sc_h, sc_r, sc_kind, sc_n, sc_d, lb,
    seg_h, cap_pair, cap_rr, margin,
):  # fmt: skip
    """Broad-phase bounds of :meth:`manikin.scene.collision.CollisionChecker.lower_bounds` from the
    joint placements H (n_joints, 4, 4): sphere centres ``c_g = H[gslot_g] [c_g,local; 1]``;
    self pairs ``|c_a − c_b| − (r_a + r_b)``; scene pairs ``dist(c_a, box) − r_a`` (box:
    ``|max(|Rᵀc − m| − half, 0)|``), or ``n·c − d − r_a`` (halfspace, kind 1), ``|n·c − d| −
    r_a`` (plane, kind 2).  Self pairs of two capsules (``cap_pair``) use the exact
    segment–segment distance of their axes (``seg_h`` (ng, 2, 4): the axis end points in the
    joint frame, homogeneous) minus the radii and ``margin``.  Writes lb."""
    ng = gslot.shape[0]
    C = np.empty((ng, 3))
    P = np.empty((ng, 2, 3))
    for g in range(ng):
        s = gslot[g]
        for i in range(3):
            C[g, i] = (
                H[s, i, 0] * centre_h[g, 0]
                + H[s, i, 1] * centre_h[g, 1]
                + H[s, i, 2] * centre_h[g, 2]
                + H[s, i, 3] * centre_h[g, 3]
            )
            for e in range(2):
                P[g, e, i] = (
                    H[s, i, 0] * seg_h[g, e, 0]
                    + H[s, i, 1] * seg_h[g, e, 1]
                    + H[s, i, 2] * seg_h[g, e, 2]
                    + H[s, i, 3] * seg_h[g, e, 3]
                )
    for k in range(self_idx.shape[0]):
        a = self_a[k]
        b = self_b[k]
        if cap_pair[k]:
            lb[self_idx[k]] = _segment_distance(P, a, b) - cap_rr[k] - margin
            continue
        d0 = C[a, 0] - C[b, 0]
        d1 = C[a, 1] - C[b, 1]
        d2 = C[a, 2] - C[b, 2]
        lb[self_idx[k]] = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - self_rr[k]
    for k in range(scene_idx.shape[0]):
        a = sc_a[k]
        if sc_kind[k] == 0:
            s2 = 0.0
            for i in range(3):
                loc = (
                    sc_R[k, 0, i] * C[a, 0] + sc_R[k, 1, i] * C[a, 1] + sc_R[k, 2, i] * C[a, 2]
                ) - sc_m[k, i]
                e = abs(loc) - sc_h[k, i]
                if e > 0.0:
                    s2 += e * e
            val = np.sqrt(s2)
        else:
            sd = sc_n[k, 0] * C[a, 0] + sc_n[k, 1] * C[a, 1] + sc_n[k, 2] * C[a, 2] - sc_d[k]
            val = sd if sc_kind[k] == 1 else abs(sd)
        lb[scene_idx[k]] = val - sc_r[k]


@njit(cache=True)
def normal_rows(dataJ, N, pa, pb, ja, jb, mask, out):
    """Rows ``n_kᵀ (J_b(p_b) − J_a(p_a))`` of
    :meth:`manikin.scene.collision.CollisionChecker.normal_jacobian` from the world joint Jacobians
    dataJ (6, nv): for a point p on joint j, ``nᵀ J_lin(p) = nᵀ J_v + (p × n)ᵀ J_ω`` over the
    columns of the joints supporting j (``mask[j]``).  Writes out (n, nv)."""
    nv = dataJ.shape[1]
    for k in range(N.shape[0]):
        n0, n1, n2 = N[k, 0], N[k, 1], N[k, 2]
        # p × n for both witness points
        ax = pa[k, 1] * n2 - pa[k, 2] * n1
        ay = pa[k, 2] * n0 - pa[k, 0] * n2
        az = pa[k, 0] * n1 - pa[k, 1] * n0
        bx = pb[k, 1] * n2 - pb[k, 2] * n1
        by = pb[k, 2] * n0 - pb[k, 0] * n2
        bz = pb[k, 0] * n1 - pb[k, 1] * n0
        for c in range(nv):
            nj = n0 * dataJ[0, c] + n1 * dataJ[1, c] + n2 * dataJ[2, c]
            ma = mask[ja[k], c]
            mb = mask[jb[k], c]
            va = ax * dataJ[3, c] + ay * dataJ[4, c] + az * dataJ[5, c]
            vb = bx * dataJ[3, c] + by * dataJ[4, c] + bz * dataJ[5, c]
            out[k, c] = nj * (mb - ma) + vb * mb - va * ma


# ------------------------------------------------------------------------------------------
# the prioritised closed loop and the non-symmetric LCP (control.step._GeneralLoop,
# constraints.stage: the numpy path computes the same, see the docstrings there)
# ------------------------------------------------------------------------------------------
@njit(cache=True)
def _chol_lower(A, Lc):
    """A = Lc Lcᵀ (lower, in Lc); False when a pivot is not > 0."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        Lc[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = t / d
        for i in range(j):
            Lc[i, j] = 0.0
    return True


@njit(cache=True)
def _chol_solve_cols(Lc, X):
    """X ← (Lc Lcᵀ)⁻¹ X column by column (Lc lower)."""
    n, k = X.shape
    for c in range(k):
        for i in range(n):
            s = X[i, c]
            for j in range(i):
                s -= Lc[i, j] * X[j, c]
            X[i, c] = s / Lc[i, i]
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for j in range(i + 1, n):
                s -= Lc[j, i] * X[j, c]
            X[i, c] = s / Lc[i, i]


@njit(cache=True)
def _task_factor(Ja, Lba, dynamic, damping, Y, Lc):
    """Y = B_a⁻¹ Jaᵀ (``dynamic``) or Jaᵀ, and the lower Cholesky factor Lc of
    ``A + ε² s I``, A = Ja Y (symmetrised when dynamic), s = tr(A)/m (1 when A = 0); damping 0:
    of A itself, refused below diag(Lc) ≤ 1e-7 √s.  False when not positive definite."""
    m = Ja.shape[0]
    Y[:, :] = Ja.T
    if dynamic:
        _chol_solve_cols(Lba, Y)
    A = Ja @ Y
    if dynamic:
        A = 0.5 * (A + A.T)
    s = 0.0
    for i in range(m):
        s += A[i, i]
    s /= m
    if not s > 1e-300:
        s = 1.0
    if damping > 0:
        for i in range(m):
            A[i, i] += damping * s
        return _chol_lower(A, Lc)
    if not _chol_lower(A, Lc):
        return False
    dmin = Lc[0, 0]
    for i in range(m):
        dmin = min(dmin, Lc[i, i])
    return dmin > 1e-7 * np.sqrt(s)


@njit(cache=True)
def prioritized_torque_map(J, rows, ptr, Lba, dynamic, damping, T):
    """T (nv × M), the torque per unit port wrench of a strict priority (eq. 2):
    ``T[:, i] = Π_prev(k)ᵀ J_iᵀ`` for the rows i of level k, Π_prev(k) the projector of the
    stacked rows of the levels before k (``rows[ptr[k]:ptr[k+1]]`` lists level k's rows of J):
    ``Πᵀ G = G − Jaᵀ Λ (Ja B_a⁻¹ G)``, Λ = (Ja B_a⁻¹ Jaᵀ + ε² s I)⁻¹ (``dynamic``; ``pinv``:
    B_a → I).  ``Lba``: lower Cholesky factor of B_a.  Returns False when a task matrix is not
    positive definite (the numpy path names the ports)."""
    nlev = ptr.size - 1
    for r in rows[ptr[0] : ptr[1]]:
        T[:, r] = J[r]
    for k in range(1, nlev):
        prev = rows[: ptr[k]]
        own = rows[ptr[k] : ptr[k + 1]]
        Ja = np.ascontiguousarray(J[prev])
        ma = prev.size
        Y = np.empty((J.shape[1], ma))
        Lc = np.zeros((ma, ma))
        if not _task_factor(Ja, Lba, dynamic, damping, Y, Lc):
            return False
        G = np.ascontiguousarray(J[own].T)  # nv × m_k
        Z = Y.T @ G  # Ja B_a⁻¹ G
        _chol_solve_cols(Lc, Z)
        G -= Ja.T @ Z
        for c in range(own.size):
            T[:, own[c]] = G[:, c]
    return True


@njit(cache=True)
def general_operator(T, J, Bc, KB, er, B_a, L, rhs):
    """``L = B_a + T (B_c J)`` and ``rhs = T ([K B_c] [e; r])`` (the closed loop of a
    non-symmetric architecture, control.step._GeneralLoop)."""
    L[:, :] = B_a + T @ (Bc @ J)
    rhs[:] = T @ (KB @ er)


@njit(cache=True)
def lu_solve_cols(lu, piv, Bm, X):
    """X (n × m) solving ``L X = Bm`` from LAPACK getrf's combined factor ``lu`` of L and its
    0-based row interchanges ``piv`` (what getrs computes)."""
    n, m = Bm.shape
    X[:, :] = Bm
    for i in range(n):
        p = piv[i]
        if p != i:
            for c in range(m):
                t = X[i, c]
                X[i, c] = X[p, c]
                X[p, c] = t
    for c in range(m):
        for i in range(n):
            s = X[i, c]
            for j in range(i):
                s -= lu[i, j] * X[j, c]
            X[i, c] = s
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for j in range(i + 1, n):
                s -= lu[i, j] * X[j, c]
            X[i, c] = s / lu[i, i]


@njit(cache=True)
def _gauss_solve(A, x):
    """x ← A⁻¹ x by Gaussian elimination with partial pivoting (A overwritten); False on a
    zero pivot."""
    k = A.shape[0]
    for j in range(k):
        p = j
        for i in range(j + 1, k):
            if abs(A[i, j]) > abs(A[p, j]):
                p = i
        if A[p, j] == 0.0:
            return False
        if p != j:
            for b in range(k):
                t = A[j, b]
                A[j, b] = A[p, b]
                A[p, b] = t
            t = x[j]
            x[j] = x[p]
            x[p] = t
        for i in range(j + 1, k):
            f = A[i, j] / A[j, j]
            for b in range(j, k):
                A[i, b] -= f * A[j, b]
            x[i] -= f * x[j]
    for i in range(k - 1, -1, -1):
        s = x[i]
        for b in range(i + 1, k):
            s -= A[i, b] * x[b]
        x[i] = s / A[i, i]
    return True


@njit(cache=True)
def _basis_solve(D, c, F, lam):
    """λ_F = −D_FF⁻¹ c_F, λ_G = 0 (partial-pivoting LU); False when D_FF is singular or the
    answer not finite."""
    idx = np.flatnonzero(F)
    k = idx.size
    lam[:] = 0.0
    if k == 0:
        return True
    A = np.empty((k, k))
    x = np.empty(k)
    for a in range(k):
        x[a] = -c[idx[a]]
        for b in range(k):
            A[a, b] = D[idx[a], idx[b]]
    if not _gauss_solve(A, x):
        return False
    for a in range(k):
        if not np.isfinite(x[a]):
            return False
        lam[idx[a]] = x[a]
    return True


@njit(cache=True)
def _infeasible_set(D, c, F, lam, tol, bad):
    """bad_i: λ_i < −tol·max|λ| on F, or w_i < −tol·max|c| off F; returns their count."""
    m = c.size
    lmax = 1e-300
    cmax = 1e-300
    for i in range(m):
        lmax = max(lmax, abs(lam[i]))
        cmax = max(cmax, abs(c[i]))
    n = 0
    for i in range(m):
        if F[i]:
            bad[i] = lam[i] < -tol * lmax
        else:
            w = c[i]
            for j in range(m):
                w += D[i, j] * lam[j]
            bad[i] = w < -tol * cmax
        if bad[i]:
            n += 1
    return n


@njit(cache=True)
def lcp_bpp(D, c, F0, max_iter, tol, lam):
    """Block principal pivoting of ``0 ≤ λ ⟂ Dλ + c ≥ 0`` from the basis F0 (the rule of
    constraints.lcp._bpp: block exchanges while the number of infeasible indices decreases, 3
    more that do not, then Murty's single pivots on the last one).  Returns the iterations
    (> 0: λ ≥ 0 in ``lam``; < 0: −iterations, singular D_FF or the iteration limit)."""
    m = c.size
    F = F0.copy()
    bad = np.zeros(m, dtype=np.bool_)
    best = m + 1
    tries = 3
    for it in range(1, max_iter + 1):
        if not _basis_solve(D, c, F, lam):
            return -it
        n_bad = _infeasible_set(D, c, F, lam, tol, bad)
        if n_bad == 0:
            for i in range(m):
                lam[i] = max(lam[i], 0.0)
            return it
        if n_bad < best or tries > 0:
            if n_bad < best:
                best, tries = n_bad, 3
            else:
                tries -= 1
            for i in range(m):
                F[i] = F[i] != bad[i]
        else:
            k = np.flatnonzero(bad)[-1]
            F[k] = not F[k]
    return -max_iter


@njit(cache=True)
def lcp_residuals(D, c, lam, w):
    """w = Dλ + c; returns (scaled violation, scaled complementarity) as
    constraints.lcp.lcp_residuals."""
    m = c.size
    nD = 1e-300
    for i in range(m):
        s = c[i]
        for j in range(m):
            s += D[i, j] * lam[j]
            nD = max(nD, abs(D[i, j]))
        w[i] = s
    if m == 0:
        return 0.0, 0.0
    cmax = 0.0
    lmax = 0.0
    lmin = lam[0]
    wmin = w[0]
    for i in range(m):
        cmax = max(cmax, abs(c[i]))
        lmax = max(lmax, abs(lam[i]))
        lmin = min(lmin, lam[i])
        wmin = min(wmin, w[i])
    s_w = max(cmax, nD * lmax, 1e-300)
    s_l = max(lmax, s_w / nD, 1e-300)
    viol = max(0.0, -lmin / s_l, -wmin / s_w)
    comp = 0.0
    for i in range(m):
        comp = max(comp, min(abs(lam[i]) / s_l, abs(w[i]) / s_w))
    return viol, comp


@njit(cache=True)
def _free_slack(J, phi, v_free, h, gamma, b, s):
    """b = −φ̃/h (φ̃ = γφ where φ < 0), s = J v_f − b (as ConstraintStage.lower_bounds)."""
    m, nv = J.shape
    for a in range(m):
        p = phi[a]
        pt = gamma * p if p < 0.0 else p
        b[a] = -pt / h
        t = 0.0
        for i in range(nv):
            t += J[a, i] * v_free[i]
        s[a] = t - b[a]


@njit(cache=True)
def _lcp_outcome(L, J, phi, v_free, b, lam, v, active_tol, slack, active, res):
    """The solution's diagnostics from (v, λ): slack = J v − b, active = slack ≤ active_tol;
    res = (complementarity max|min(λ, slack)|, power λᵀJv, injected power (rows with φ < 0),
    primal max(0, −min slack), dual max|L(v − v_f) − Jᵀλ|)."""
    m, nv = J.shape
    comp = 0.0
    power = 0.0
    inj = 0.0
    smin = 0.0
    for a in range(m):
        jv = 0.0
        for i in range(nv):
            jv += J[a, i] * v[i]
        slack[a] = jv - b[a]
        active[a] = slack[a] <= active_tol
        comp = max(comp, abs(min(lam[a], slack[a])))
        power += lam[a] * jv
        if phi[a] < 0.0:
            inj += lam[a] * jv
        smin = min(smin, slack[a])
    dv = v - v_free
    r = L @ dv - J.T @ lam
    dual = 0.0
    for i in range(nv):
        dual = max(dual, abs(r[i]))
    res[0] = comp
    res[1] = power
    res[2] = inj
    res[3] = max(0.0, -smin)
    res[4] = dual


@njit(cache=True)
def nonsymmetric_lcp(
    lu, piv, L, J, phi, v_free, h, gamma, fast_tol, guess, max_iter, tol, active_tol, out
):
    """The constraint stage's step for a non-symmetric closed loop ``L v = L v_f + J_cᵀλ``
    (constraints.stage.ConstraintStage._solve_nonsymmetric, the same steps): b and the free
    slack s_f; X = L⁻¹J_cᵀ from L's LU (``lu``, ``piv``), D = J_c X; the LCP
    ``0 ≤ λ ⟂ Dλ + s_f ≥ 0`` by block pivoting from ``guess`` (:func:`lcp_bpp`), verified
    (:func:`lcp_residuals` ≤ tol); v = v_f + Xλ and the diagnostics (:func:`_lcp_outcome`).

    ``out`` = (b, s_f, λ, w (m,), v (nv,), slack (m,), active (m,), res (5,), info (3,)):
    info = (block-pivoting iterations, violation, complementarity of the LCP); ``guess``: the
    rows expected active (none: the rows with s_f < 0).  Returns 0 (the
    free step: every s_f ≥ −fast_tol; only b, s_f set), 1 (solved) or 2 (not solved here: the
    numpy path with Lemke's fallback decides)."""
    b, s, lam, w, v, slack, active, res, info = out
    m, nv = J.shape
    _free_slack(J, phi, v_free, h, gamma, b, s)
    free = True
    for a in range(m):
        if not s[a] >= -fast_tol:
            free = False
    if m == 0 or free:
        return 0
    X = np.empty((nv, m))
    lu_solve_cols(lu, piv, J.T, X)
    D = J @ X
    if not guess.any():  # no previous active row: the rows with s_f < 0 (solve_lcp's default)
        guess = s < 0.0
    it = lcp_bpp(D, s, guess, max_iter, tol, lam)
    if it <= 0:
        return 2
    viol, comp = lcp_residuals(D, s, lam, w)
    if not (viol <= tol and comp <= tol):
        return 2
    info[0] = it
    info[1] = viol
    info[2] = comp
    v[:] = v_free + X @ lam
    _lcp_outcome(L, J, phi, v_free, b, lam, v, active_tol, slack, active, res)
    return 1


# ------------------------------------------------------------------------------------------
# virtual mechanisms: the Schur complement of an engaged guide's block (control.guides)
# ------------------------------------------------------------------------------------------
@njit(cache=True)
def _forward_rows(Lc, X):
    """X ← Lc⁻¹ X (Lc lower triangular, X with Lc.shape[0] rows)."""
    n, k = X.shape
    for c in range(k):
        for i in range(n):
            s = X[i, c]
            for j in range(i):
                s -= Lc[i, j] * X[j, c]
            X[i, c] = s / Lc[i, i]


@njit(cache=True)
def guide_schur(Bss, C, bs, B, b, chol):
    """Eliminate a guide's mechanism block: chol = lower Cholesky factor of ½(B_ss + B_ssᵀ),
    Y = chol⁻¹C, y = chol⁻¹b_s, then ``B −= YᵀY`` and ``b += Yᵀy`` (in place).  False when
    B_ss is not positive definite (nothing changed: the numpy path raises)."""
    S = 0.5 * (Bss + Bss.T)
    if not _chol_lower(S, chol):
        return False
    Y = C.copy()
    _forward_rows(chol, Y)
    y = bs.reshape(-1, 1).copy()
    _forward_rows(chol, y)
    B -= Y.T @ Y
    b += (Y.T @ y)[:, 0]
    return True


@njit(cache=True)
def guide_velocity(chol, C, bs, v):
    """ṡ = B_ss⁻¹ (b_s + C v) from the lower factor ``chol`` of :func:`guide_schur`."""
    x = (bs + C @ v).reshape(-1, 1)
    _chol_solve_cols(chol, x)
    return x[:, 0]


@njit(cache=True)
def guide_engaged_blocks(
    Jlm, Jls, Jos, Bl, Bo, Kl, Ko, el, eo, ro, Bvm, hess, grad, th, B, b, chol
):  # fmt: skip
    """An engaged guide's terms of the closed loop (control.guides.GuideCoupling._add_guide):
    the link on the manikin, ``B += J_lmᵀB_lJ_lm``, ``b += J_lmᵀK_l e_l``, the coupling
    ``C = J_lsᵀB_lJ_lm``, the mechanism block ``B_ss = B_vm + J_lsᵀB_lJ_ls + J_osᵀB_oJ_os +
    θh H_U`` and ``b_s = −J_lsᵀK_l e_l + J_osᵀ(K_o e_o + B_o r_o) − ∂U/∂s``, then its
    elimination (:func:`guide_schur`).  Returns (ok, C, b_s); ok False: B_ss not positive
    definite (B and b then hold the link terms only; the numpy path raises)."""
    BlJm = Bl @ Jlm
    B += Jlm.T @ BlJm
    Kel = Kl @ el
    b += Jlm.T @ Kel
    C = Jls.T @ BlJm
    Bss = Bvm + Jls.T @ (Bl @ Jls) + Jos.T @ (Bo @ Jos) + th * hess
    bs = -(Jls.T @ Kel) + Jos.T @ (Ko @ eo + Bo @ ro)
    bs = bs - grad
    ok = guide_schur(Bss, C, bs, B, b, chol)
    return ok, C, bs
