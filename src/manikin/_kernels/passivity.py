"""Compiled (numba) kernels of the passivity observer on long runs — optional.

Imported by :func:`manikin.analysis.passivity.passivity_observer` only when numba is installed
(``pip install manikin[fast]``) and the run is long (see ``_NUMBA_MIN_ENTRIES`` there).  One pass
over the samples instead of numpy's separate passes (and its per-row ``einsum`` overhead on short
rows).  They compute what the numpy path computes:

* :func:`port_power_into`: ``P_i(t_k) = Σ_j W_i[k, j] V_i[k, j]``, summed left to right (numpy's
  ``einsum`` may pair the terms differently: equal to round-off, a few ulp of ``Σ_j |W V|``);
* :func:`integrate_into`: from the powers, the total power, the per-port and total observers with
  the same additions in the same order as the numpy path (``np.cumsum`` of the increments
  ``P_k Δt_k`` or ``((P_k + P_{k+1}) · ½) Δt_k``; total ``E_0 + E_1 + …`` left to right), the
  Richardson sub-grid estimate and the round-off floor's sum ``Σ_k |P_k| Δt_k`` (summed
  sequentially here, pairwise in numpy: equal to round-off).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def port_power_into(w, v, power, col):  # pragma: no cover - compiled
    """power[k, col] = Σ_j w[k, j] v[k, j] (left to right)."""
    n, m = w.shape
    for k in range(n):
        s = 0.0
        for j in range(m):
            s += w[k, j] * v[k, j]
        power[k, col] = s


@njit(cache=True)
def integrate_into(power, t, trapezoid, energy, total, p_tot, port_min):  # pragma: no cover
    """Fill p_tot (N,), energy (N, p), total (N,), port_min (p,) (each port's minimum);
    return (finite, err_raw, floor_sum, i_min).

    ``finite`` is False when a power (hence an input) is NaN or inf; ``err_raw`` is
    ``max_j |E(t_2j) − E_2h(t_2j)|`` (before the division by 2^order − 1)."""
    n, p = power.shape
    finite = True
    for k in range(n):
        s = power[k, 0]
        for i in range(1, p):
            s = s + power[k, i]
        p_tot[k] = s
        if not np.isfinite(s):
            finite = False
    for i in range(p):
        energy[0, i] = 0.0
        port_min[i] = 0.0
    total[0] = 0.0
    floor_sum = 0.0
    i_min = 0
    e_min = 0.0
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        floor_sum += abs(p_tot[k]) * dt
        tot = 0.0
        for i in range(p):
            if trapezoid:
                inc = (power[k + 1, i] + power[k, i]) * 0.5 * dt
            else:
                inc = power[k, i] * dt
            e = energy[k, i] + inc
            energy[k + 1, i] = e
            if e < port_min[i]:
                port_min[i] = e
            tot = e if i == 0 else tot + e
        total[k + 1] = tot
        if tot < e_min:
            e_min = tot
            i_min = k + 1
    # Richardson: the same rule on every other sample
    err = 0.0
    e2 = 0.0
    for j in range(1, (n + 1) // 2):
        a = 2 * j - 2
        b = 2 * j
        d2 = t[b] - t[a]
        if trapezoid:
            e2 = e2 + (p_tot[b] + p_tot[a]) * 0.5 * d2
        else:
            e2 = e2 + p_tot[a] * d2
        r = abs(total[b] - e2)
        if r > err:
            err = r
    return finite, err, floor_sum, i_min


@njit(cache=True, inline="always")
def _row_total(power, k):  # pragma: no cover - compiled
    """Σ_i power[k, i], left to right (as :func:`integrate_into`'s p_tot)."""
    s = power[k, 0]
    for i in range(1, power.shape[1]):
        s = s + power[k, i]
    return s


@njit(cache=True)
def integrate_powers_into(power, t, trapezoid, energy, total, port_min):  # pragma: no cover
    """:func:`integrate_into` in one pass over the samples and without its (N,) total-power
    array (each row's total is summed where it is used, the same additions in the same order:
    the same bits).  Returns (finite, increasing, err_raw, floor_sum, i_min): ``increasing`` is
    False when some ``t[k + 1] − t[k]`` is not > 0 (NaN included); the results are then void."""
    n, p = power.shape
    p_k = _row_total(power, 0)  # total power at sample k
    finite = np.isfinite(p_k)
    p_even = p_k  # total power at the last even sample (Richardson's sub-grid)
    for i in range(p):
        energy[0, i] = 0.0
        port_min[i] = 0.0
    total[0] = 0.0
    floor_sum = 0.0
    i_min = 0
    e_min = 0.0
    err = 0.0
    e2 = 0.0
    increasing = True
    for k in range(n - 1):
        p_next = _row_total(power, k + 1)
        if not np.isfinite(p_next):
            finite = False
        dt = t[k + 1] - t[k]
        if not dt > 0.0:
            increasing = False
        floor_sum += abs(p_k) * dt
        tot = 0.0
        for i in range(p):
            if trapezoid:
                inc = (power[k + 1, i] + power[k, i]) * 0.5 * dt
            else:
                inc = power[k, i] * dt
            e = energy[k, i] + inc
            energy[k + 1, i] = e
            if e < port_min[i]:
                port_min[i] = e
            tot = e if i == 0 else tot + e
        total[k + 1] = tot
        if tot < e_min:
            e_min = tot
            i_min = k + 1
        if (k + 1) % 2 == 0:  # Richardson: the same rule on the even samples, b = k + 1 = a + 2
            d2 = t[k + 1] - t[k - 1]
            if trapezoid:
                e2 = e2 + (p_next + p_even) * 0.5 * d2
            else:
                e2 = e2 + p_even * d2
            r = abs(tot - e2)
            if r > err:
                err = r
            p_even = p_next
        p_k = p_next
    return finite, increasing, err, floor_sum, i_min
