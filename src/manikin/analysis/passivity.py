"""Passivity analysis of whole-body control architectures (paper eqs. 3, 4, 7, 8).

Three complementary tests, all on plain numpy data:

* **Time domain** — :func:`passivity_observer`: the passivity observer
  ``E(t) = ∫₀ᵗ Σ_i W_iᵀ V_i dt`` (J) along a recorded run, per port and in total, compared with
  the bound ``−β²`` of eq. 3 (``β²`` = energy initially stored in the system, stated by the
  caller).  Vectorised over the samples.
* **Instantaneous** — :func:`power_certificate` / :func:`certify`: a memoryless first-order
  architecture ``v = Σ_j N_j W_j`` has port power ``Σ_i W_iᵀ V_i = wᵀ M w`` with
  ``M_ij = J_i N_j`` (``w`` the stacked wrenches).  It is passive at q iff ``sym(M) ⪰ 0``; the
  eigenvector of a negative eigenvalue *is* a counterexample wrench set, verified by pushing it
  through the architecture's torque and the plant ``B_a v = Γ``.
* **Constructive** — :func:`eq4_counterexample` (the paper's eq. 4), :func:`simulate_ports`
  (damped springs with periodic targets, energy generated per cycle) and
  :func:`hold_eq4_inputs` (the observer sinking below any ``−β²``).

The linearised (KYP / positive-real) test lives in :mod:`manikin.analysis.lti`.  The theory, with
the
derivations, is in ``docs/passivity.md``.

Architectures are duck-typed (see :mod:`manikin.control.architectures`): they provide
``torque(Js, Ws, B_a, grad_U=None) -> Γ`` and ``port_maps(Js, B_a) -> [N_j]``, and optionally
``internal_map(Js, B_a, grad_U)``.  Units: wrenches in N / N·m, twists in m/s / rad/s, powers in
W, energies in J.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from manikin.control.architectures import power_matrix
from manikin.errors import InvalidInputError, check_finite

__all__ = [
    "ObserverResult",
    "passivity_observer",
    "observer_from_trajectory",
    "Certificate",
    "power_certificate",
    "supplied_power",
    "CertifyResult",
    "certify",
    "frame_jacobian_fn",
    "Eq4Counterexample",
    "eq4_counterexample",
    "hold_eq4_inputs",
    "PortSpring",
    "PortRun",
    "simulate_ports",
    "energy_per_cycle",
    "frame_position_fn",
    "circle_target",
    "CycleRun",
    "periodic_position_ports",
    "BlackBoxMaps",
    "black_box_maps",
]


# ================================================================================================
# Time domain: the passivity observer
# ================================================================================================
@dataclass
class ObserverResult:
    """Result of :func:`passivity_observer`.

    Attributes
    ----------
    t : (N,) sample times (s).
    power : (N, p) port powers ``W_i(t_k)ᵀ V_i(t_k)`` (W).
    energy : (N, p) per-port observer ``E_i(t_k)`` (J), ``E_i(t_0) = 0``.
    total : (N,) total observer ``E(t_k) = Σ_i E_i(t_k)`` (J).
    min_total, i_min, t_min : minimum of ``total`` and where it occurs.
    port_min : (p,) minimum of each port's observer.
    beta2 : the bound's ``β²`` (J) stated by the caller.
    tol : the tolerance used in the verdict (J); see :func:`passivity_observer`.
    passive : ``min_total ≥ −β² − tol``.
    margin : ``min_total + β²`` (J); negative means energy was generated beyond what was stored.
    rule : ``"trapezoid"`` or ``"rectangle"``.
    error_estimate : Richardson estimate of the quadrature error of ``total`` (J).
    balance_residual : (N,) ``E − (S − S₀) − ∫D dt`` when stored energy / dissipation were
        given, else ``None``; ``max_balance_residual`` its largest magnitude.
    """

    t: np.ndarray
    power: np.ndarray
    energy: np.ndarray
    total: np.ndarray
    min_total: float
    i_min: int
    t_min: float
    port_min: np.ndarray
    beta2: float
    tol: float
    passive: bool
    margin: float
    rule: str
    error_estimate: float
    balance_residual: np.ndarray | None = None
    max_balance_residual: float | None = None

    def summary(self) -> dict:
        """JSON-serialisable digest (no arrays)."""
        out = {
            "passive": bool(self.passive),
            "min_total": float(self.min_total),
            "t_min": float(self.t_min),
            "final_total": float(self.total[-1]),
            "port_min": [float(x) for x in self.port_min],
            "beta2": float(self.beta2),
            "tol": float(self.tol),
            "margin": float(self.margin),
            "rule": self.rule,
            "error_estimate": float(self.error_estimate),
        }
        if self.max_balance_residual is not None:
            out["max_balance_residual"] = float(self.max_balance_residual)
        return out


def _as_port_arrays(name: str, arrs, n: int) -> list[np.ndarray]:
    """Per-port (N, m_i) float arrays (shapes checked here; finiteness is checked by the caller
    on the port powers, see :func:`passivity_observer`)."""
    if isinstance(arrs, np.ndarray) and arrs.ndim in (1, 2):
        arrs = [arrs]
    out = []
    for i, a in enumerate(arrs):
        a = np.asarray(a, dtype=float)
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[0] != n:
            raise InvalidInputError(
                f"{name}[{i}] has shape {a.shape}; each port's array must be (N, m_i) with "
                f"N = len(t) = {n}."
            )
        out.append(a)
    return out


def _cumulative(p: np.ndarray, dt: np.ndarray, rule: str) -> np.ndarray:
    """Cumulative integral of samples ``p`` (N, …) on steps ``dt`` (N-1,), ``E[0] = 0``.

    Left rectangle ``E[n] = Σ_{k<n} p_k Δt_k`` or trapezoid ``Σ_{k<n} ½ (p_k + p_{k+1}) Δt_k``,
    summed sequentially (``np.cumsum``); written into one output array (no temporaries)."""
    out = np.empty(p.shape)
    out[0] = 0.0
    inc = out[1:]
    d = dt.reshape((-1,) + (1,) * (p.ndim - 1))
    if rule == "trapezoid":
        np.add(p[1:], p[:-1], out=inc)
        inc *= 0.5
        inc *= d
    else:  # left rectangle: P_k held over [t_k, t_{k+1}] (explicit Euler)
        np.multiply(p[:-1], d, out=inc)
    np.cumsum(inc, axis=0, out=inc)
    return out


def _row_sum(a: np.ndarray) -> np.ndarray:
    """``a.sum(axis=1)`` for (N, p), by whole columns (contiguous passes instead of a reduction
    over a short strided axis); the same additions in the same order as numpy's reduction
    (``a₀ + a₁`` for p = 2; numpy's own reduction otherwise)."""
    if a.shape[1] == 1:
        return a[:, 0].copy()
    if a.shape[1] == 2:
        return np.add(a[:, 0], a[:, 1])
    return a.sum(axis=1)


#: runs with at least this many port entries N·Σm_i use the compiled one-pass kernels
#: (:mod:`manikin._kernels.passivity`, when numba is installed); shorter ones use numpy and never
#: pay the compilation.  The two paths agree to round-off (the per-sample dot products).
_NUMBA_MIN_ENTRIES = 1 << 18
_NB_OBSERVER: list = []


def _observer_kernels(entries: int):
    """The compiled observer kernels, or None (short run, or numba not installed)."""
    if entries < _NUMBA_MIN_ENTRIES:
        return None
    if not _NB_OBSERVER:
        try:
            from manikin._kernels import passivity as mod
        except ImportError:  # numba absent: the numpy path
            mod = None
        _NB_OBSERVER.append(mod)
    return _NB_OBSERVER[0]


def _check_ports_finite(name: str, arrs: list[np.ndarray]) -> None:
    for i, a in enumerate(arrs):
        check_finite(f"{name}[{i}]", a, "give finite port wrenches and twists")


def _observer_inputs(t, W_list, V_list, beta2, rule: str):
    """Checked inputs of :func:`passivity_observer`: ``(t, Ws, Vs, β²)`` (the end times are
    checked finite here, the steps > 0 by the path that integrates)."""
    if rule not in ("rectangle", "trapezoid"):
        raise InvalidInputError(f"rule={rule!r}; use 'rectangle' (explicit Euler) or 'trapezoid'.")
    t = np.asarray(t, dtype=float).ravel()
    n = t.size
    if n < 2:
        raise InvalidInputError(f"need at least 2 samples, got {n}.")
    if not (np.isfinite(t[0]) and np.isfinite(t[-1])):
        _refuse_times(t)
    Ws = _as_port_arrays("W_list", W_list, n)
    Vs = _as_port_arrays("V_list", V_list, n)
    if len(Ws) != len(Vs) or len(Ws) == 0:
        raise InvalidInputError(
            f"{len(Ws)} wrench arrays but {len(Vs)} twist arrays; give one of each per port."
        )
    for i, (w, v) in enumerate(zip(Ws, Vs, strict=True)):
        if w.shape != v.shape:
            raise InvalidInputError(
                f"port {i}: wrench shape {w.shape} differs from twist shape {v.shape}."
            )
    beta2 = float(beta2)
    if not np.isfinite(beta2) or beta2 < 0:
        raise InvalidInputError(f"beta2={beta2} must be finite and ≥ 0 (an energy, J).")
    return t, Ws, Vs, beta2


def _refuse_times(t: np.ndarray) -> None:
    """Raise the error for sample times that are not finite and strictly increasing."""
    check_finite("t", t, "give finite sample times")
    raise InvalidInputError("t must be strictly increasing; sort the samples or drop repeats.")


def _sample_steps(t: np.ndarray) -> np.ndarray:
    """``Δt = diff(t)``, checked > 0 (strictly increasing with finite ends ⇔ increasing and all
    finite: NaN fails Δt > 0)."""
    dt = np.diff(t)
    if not np.all(dt > 0):
        _refuse_times(t)
    return dt


def _observer_compiled(nb, t, Ws, Vs, rule: str):
    """The observer's arrays by the compiled kernels (:mod:`manikin._kernels.passivity`: one
    pass per port for its powers, one pass for everything else, no temporary):
    ``(power, energy, total, port_min, err_raw, floor_sum, i_min)``, ``err_raw`` the
    Richardson difference before the division by 2^order − 1."""
    n, p = t.size, len(Ws)
    power = np.empty((n, p))
    energy = np.empty((n, p))
    total = np.empty(n)
    port_min = np.empty(p)
    for i, (w, v) in enumerate(zip(Ws, Vs, strict=True)):
        nb.port_power_into(w, v, power, i)
    finite, increasing, err_raw, floor_sum, i_min = nb.integrate_powers_into(
        power, t, rule == "trapezoid", energy, total, port_min
    )
    if not increasing:
        _refuse_times(t)
    if not finite:
        _check_ports_finite("W_list", Ws)
        _check_ports_finite("V_list", Vs)
    return power, energy, total, port_min, err_raw, floor_sum, i_min


def _observer_numpy(t, Ws, Vs, rule: str):
    """The observer's arrays with numpy (short runs, or no numba); returns as
    :func:`_observer_compiled`."""
    dt = _sample_steps(t)
    power = np.empty((t.size, len(Ws)))
    for i, (w, v) in enumerate(zip(Ws, Vs, strict=True)):
        power[:, i] = np.einsum("ij,ij->i", w, v)
    p_tot = _row_sum(power)
    # Finiteness, cheaply: a NaN or inf entry of any W_i or V_i makes its sample's power,
    # hence p_tot and its sum, non-finite (x·NaN = NaN, 0·inf = NaN, inf − inf = NaN).  Only
    # then are the inputs scanned, to name the offending entry (a finite overflow passes).
    if not np.isfinite(p_tot.sum()):
        _check_ports_finite("W_list", Ws)
        _check_ports_finite("V_list", Vs)
    energy = _cumulative(power, dt, rule)
    total = _row_sum(energy)
    # Richardson error estimate from the even-indexed sub-grid.
    err_raw = 0.0
    if t.size >= 5:
        e2 = _cumulative(p_tot[::2], np.diff(t[::2]), rule)
        err_raw = np.max(np.abs(total[::2] - e2))
    floor_sum = np.sum(np.abs(p_tot[:-1]) * dt)
    i_min = int(np.argmin(total))
    # per column: contiguous-ish passes (a min is exact in any order)
    port_min = np.array([energy[:, i].min() for i in range(energy.shape[1])])
    return power, energy, total, port_min, err_raw, floor_sum, i_min


def _observer_balance(t, total, rule: str, stored_energy, dissipation):
    """``(E − (S − S₀) − ∫D dt, its max |·|)``, or ``(None, None)`` without S and D."""
    if stored_energy is None and dissipation is None:
        return None, None
    n = total.size
    bal = np.zeros(n)
    if stored_energy is not None:
        s = np.asarray(stored_energy, dtype=float).ravel()
        if s.shape != (n,):
            raise InvalidInputError(f"stored_energy has shape {s.shape}, need ({n},).")
        check_finite("stored_energy", s, "give a finite stored energy (J)")
        bal = bal + (s - s[0])
    if dissipation is not None:
        d = np.asarray(dissipation, dtype=float).ravel()
        if d.shape != (n,):
            raise InvalidInputError(f"dissipation has shape {d.shape}, need ({n},).")
        check_finite("dissipation", d, "give a finite dissipated power (W)")
        bal = bal + _cumulative(d, np.diff(t), rule)
    res = total - bal
    return res, float(np.max(np.abs(res)))


def passivity_observer(
    t,
    W_list,
    V_list,
    beta2: float = 0.0,
    tol: float | None = None,
    *,
    rule: str = "rectangle",
    stored_energy=None,
    dissipation=None,
) -> ObserverResult:
    """Passivity observer of eq. 3 along a sampled run.

    ``E_i(t_n) = ∫_{t_0}^{t_n} W_iᵀ V_i dt`` per port, ``E = Σ_i E_i``, and the verdict
    ``min_n E(t_n) ≥ −β² − tol``.

    Quadrature (``rule``):

    * ``"rectangle"`` (default) — left rectangle ``E(t_n) = Σ_{k<n} P_k (t_{k+1} − t_k)``. This is
      *exact* for a run made with explicit Euler, where ``W_k`` and ``V_k`` are held over the step
      ``[t_k, t_{k+1}]``; the last sample's power is not used.
    * ``"trapezoid"`` — ``Σ_{k<n} ½ (P_k + P_{k+1}) Δt_k``, second order for smooth samples of a
      continuous-time run (RK4 and the like).

    Tolerance: when ``tol`` is ``None`` it is tied to the quadrature error, estimated by
    Richardson extrapolation between the full sample set and every other sample,
    ``err ≈ max_n |E_h(t_n) − E_2h(t_n)| / (2^p − 1)`` (p = 1 rectangle, 2 trapezoid), times a
    safety factor 2, plus a round-off floor ``64 ε Σ_k |P_k| Δt_k``.  A run that is exactly
    integrated (held inputs) thus gets a tolerance at round-off level.

    Parameters
    ----------
    t : (N,) strictly increasing sample times (s), N ≥ 2.
    W_list, V_list : per-port arrays (N, m_i) of wrenches and twists (a single (N, m) array is
        one port).
    beta2 : ``β² ≥ 0``, the energy initially stored (J), stated by the caller.
    tol : verdict tolerance (J), or ``None`` for the estimate above.
    stored_energy : optional (N,) stored energy S(t) (J) for the balance
        ``E = S − S₀ + ∫ D dt``.
    dissipation : optional (N,) dissipated power D(t) ≥ 0 (W), integrated with the same rule.
    """
    t, Ws, Vs, beta2 = _observer_inputs(t, W_list, V_list, beta2, rule)
    n = t.size
    order = 1 if rule == "rectangle" else 2
    nb = _observer_kernels(n * sum(w.shape[1] for w in Ws))
    if nb is not None:
        power, energy, total, port_min, err_raw, floor_sum, i_min = _observer_compiled(
            nb, t, Ws, Vs, rule
        )
    else:
        power, energy, total, port_min, err_raw, floor_sum, i_min = _observer_numpy(t, Ws, Vs, rule)
    err = float(err_raw / (2**order - 1)) if n >= 5 else 0.0
    floor = 64 * np.finfo(float).eps * float(floor_sum + beta2 + 1e-300)
    if tol is None:
        tol_used = 2.0 * err + floor
    else:
        tol_used = float(tol)
        if not np.isfinite(tol_used) or tol_used < 0:
            raise InvalidInputError(f"tol={tol} must be finite and ≥ 0 (J).")
    i_min = int(i_min)
    min_total = float(total[i_min])
    res, max_res = _observer_balance(t, total, rule, stored_energy, dissipation)
    return ObserverResult(
        t=t,
        power=power,
        energy=energy,
        total=total,
        min_total=min_total,
        i_min=i_min,
        t_min=float(t[i_min]),
        port_min=port_min,
        beta2=beta2,
        tol=tol_used,
        passive=bool(min_total >= -beta2 - tol_used),
        margin=min_total + beta2,
        rule=rule,
        error_estimate=err,
        balance_residual=res,
        max_balance_residual=max_res,
    )


def _first_attr(obj, names: Sequence[str]):
    for nm in names:
        if isinstance(obj, dict) and nm in obj:
            return obj[nm]
        if hasattr(obj, nm):
            return getattr(obj, nm)
    return None


def _trajectory_ports(traj):
    """``(t, W, V)`` of a recorded trajectory, the per-port lists in ``port_names`` order."""
    t = _first_attr(traj, ("t", "time", "times"))
    W = _first_attr(traj, ("W", "wrenches", "port_wrenches"))
    V = _first_attr(traj, ("V", "twists", "port_twists"))
    if t is None or W is None or V is None:
        raise InvalidInputError(
            "the trajectory needs attributes t, W (per-port wrenches) and V (per-port twists); "
            "pass the arrays to passivity_observer directly otherwise."
        )
    if isinstance(W, dict):
        names = _first_attr(traj, ("port_names",))
        keys = list(names) if names is not None else list(W.keys())
        missing = [k for k in keys if k not in W or k not in V]
        if missing:
            raise InvalidInputError(f"ports {missing} have no wrench or twist record.")
        W = [W[k] for k in keys]
        V = [V[k] for k in keys]
    return t, W, V


def _trajectory_storage(traj, n: int):
    """The manikin's stored energy S (N,) (J): ``stored_energy``, else kinetic + potential,
    else ``None``."""
    S = _first_attr(traj, ("stored_energy",))
    if S is None:
        kin = _first_attr(traj, ("kinetic",))
        pot = _first_attr(traj, ("potential",))
        if kin is not None or pot is not None:
            S = np.zeros(n)
            for x in (kin, pot):
                if x is not None:
                    S = S + np.asarray(x, dtype=float).ravel()
    return S


def _trajectory_dissipation(traj):
    """The dissipated power D (N,) (W): ``dissipation`` / ``dissipated_power``, else
    ``dissipation_Ba`` (+ ``constraint_power``), else ``None``."""
    D = _first_attr(traj, ("dissipation", "dissipated_power"))
    if D is None:
        dba = _first_attr(traj, ("dissipation_Ba",))
        if dba is not None:
            D = np.asarray(dba, dtype=float).ravel()
            cp = _first_attr(traj, ("constraint_power",))
            if cp is not None:
                D = D + np.asarray(cp, dtype=float).ravel()
    return D


def _trajectory_rule(traj) -> str:
    """The quadrature for the trajectory's integrator (see :func:`observer_from_trajectory`)."""
    meta = _first_attr(traj, ("metadata",))
    integ = None
    if isinstance(meta, dict):
        # manikin.simulate writes metadata["parameters"]["integrator"]; a flat
        # metadata["integrator"] (hand-made trajectories) is read too.
        params = meta.get("parameters")
        if isinstance(params, dict):
            integ = params.get("integrator")
        if integ is None:
            integ = meta.get("integrator")
    if integ is None:
        integ = _first_attr(traj, ("integrator", "quadrature"))
    if isinstance(integ, str) and integ.lower() in ("trapezoid", "rk4", "rkmk4"):
        return "trapezoid"
    return "rectangle"


def observer_from_trajectory(
    traj, beta2: float | None = None, tol: float | None = None, *, rule: str | None = None
) -> ObserverResult:
    """:func:`passivity_observer` on a recorded trajectory (duck-typed object, or a dict).

    Reads

    * ``t``; per-port wrenches ``W`` (or ``wrenches`` / ``port_wrenches``) and twists ``V`` (or
      ``twists`` / ``port_twists``): lists of (N, m_i) arrays, or dicts port name → array
      (ordered by ``port_names`` when the trajectory has it, as
      :class:`manikin.Trajectory` does);
    * for the energy balance at the ports, the manikin's own storage and dissipation:
      ``stored_energy`` (N,) if present, else ``kinetic + potential`` (second-order plant; zeros
      for the first-order one), and ``dissipation`` / ``dissipated_power`` (N,) if present, else
      ``dissipation_Ba`` plus ``constraint_power`` (``vᵀB_a v − λᵀJ_c v``).  For a passive
      architecture ``Σ W_iᵀV_i = vᵀΓ`` and the balance residual is the integration error; for a
      prioritised one the residual is the energy the projection generated.  (The springs'
      energy ``stored`` is *outside* these ports and is not used.)

    ``beta2`` defaults to the trajectory's ``beta2`` attribute, else ``max(stored_energy[0], 0)``,
    else 0; ``rule`` to ``metadata["parameters"]["integrator"]`` (what
    :func:`manikin.simulate` records) / ``metadata["integrator"]`` / ``integrator`` /
    ``quadrature``
    (``"euler"`` → rectangle; ``"rkmk4"``, ``"rk4"``, ``"trapezoid"`` → trapezoid), else
    rectangle.
    """
    t, W, V = _trajectory_ports(traj)
    S = _trajectory_storage(traj, len(np.ravel(t)))
    D = _trajectory_dissipation(traj)
    if beta2 is None:
        b = _first_attr(traj, ("beta2",))
        if b is not None:
            beta2 = float(b)
        elif S is not None:
            beta2 = max(float(np.asarray(S, dtype=float).ravel()[0]), 0.0)
        else:
            beta2 = 0.0
    if rule is None:
        rule = _trajectory_rule(traj)
    return passivity_observer(
        t, W, V, beta2=max(beta2, 0.0), tol=tol, rule=rule, stored_energy=S, dissipation=D
    )


# ================================================================================================
# Instantaneous certificate
# ================================================================================================
@dataclass
class Certificate:
    """Instantaneous passivity certificate of a power matrix ``M`` (``P = wᵀ M w``).

    ``min_eig`` is the smallest eigenvalue of ``sym(M) = ½(M + Mᵀ)`` (W per (N)² — the units of
    ``M`` are those of the port admittance); ``eigvec`` its unit eigenvector split per port
    (a counterexample wrench set when ``min_eig < 0``: it supplies ``P = min_eig`` W);
    ``passive`` is ``min_eig ≥ −tol`` with ``tol`` relative to ``‖M‖₂``.
    """

    min_eig: float
    eigvec: list[np.ndarray]
    passive: bool
    eigenvalues: np.ndarray
    tol: float
    scale: float

    @property
    def counterexample(self) -> list[np.ndarray] | None:
        """The wrench set of the most negative eigenvector, or ``None`` when passive."""
        return None if self.passive else self.eigvec


def power_certificate(
    M, port_sizes: Sequence[int] | None = None, rtol: float = 1e-10
) -> Certificate:
    """Certificate of ``P(w) = wᵀ M w ≥ 0 ∀w`` from the symmetric part of ``M``.

    ``wᵀ M w = wᵀ sym(M) w`` so the form is non-negative iff ``λ_min(sym(M)) ≥ 0``; when it is
    negative, its unit eigenvector ``w*`` gives ``P(w*) = λ_min < 0``.  ``rtol`` scales the
    verdict's tolerance with ``‖M‖₂`` (round-off of the eigen-solver).
    """
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise InvalidInputError(f"power matrix must be square, got shape {M.shape}.")
    check_finite("M", M, "check the Jacobians and B_a")
    n = M.shape[0]
    if port_sizes is None:
        port_sizes = [n]
    port_sizes = [int(s) for s in port_sizes]
    if sum(port_sizes) != n:
        raise InvalidInputError(f"port sizes {port_sizes} do not add up to the matrix size {n}.")
    S = 0.5 * (M + M.T)
    lam, vec = np.linalg.eigh(S)
    scale = float(np.linalg.norm(M, 2)) if n else 0.0
    tol = rtol * max(scale, np.finfo(float).tiny)
    w = vec[:, 0]
    # sign convention: largest-magnitude entry positive (deterministic output)
    if w[np.argmax(np.abs(w))] < 0:
        w = -w
    split = np.split(w, np.cumsum(port_sizes)[:-1])
    return Certificate(
        min_eig=float(lam[0]),
        eigvec=[s.copy() for s in split],
        passive=bool(lam[0] >= -tol),
        eigenvalues=lam,
        tol=tol,
        scale=scale,
    )


def _check_B(B_a, nv: int) -> np.ndarray:
    B = np.asarray(B_a, dtype=float)
    if B.shape != (nv, nv):
        raise InvalidInputError(f"B_a has shape {B.shape}, need ({nv}, {nv}).")
    check_finite("B_a", B)
    return B


def _b_fn(B_a) -> Callable[[np.ndarray], np.ndarray]:
    """``B_a`` as a callable ``q -> B_a(q)`` (a constant matrix or already a callable)."""
    if callable(B_a):
        return B_a
    B = np.asarray(B_a, dtype=float)

    def const(q: np.ndarray) -> np.ndarray:
        return B

    return const


def supplied_power(
    arch, Js: Sequence[np.ndarray], Ws: Sequence[np.ndarray], B_a, grad_U=None
) -> tuple[float, np.ndarray, np.ndarray]:
    """Power supplied at the ports, through the architecture's torque and the plant.

    ``Γ = arch.torque(Js, Ws, B_a, grad_U)``, ``v = B_a⁻¹ Γ`` (first-order plant, eq. 1),
    ``V_i = J_i v``.  Returns ``(Σ_i W_iᵀ V_i, per-port powers, v)``.  This is independent of the
    power-matrix route and is what a counterexample is verified with.
    """
    Js = [np.atleast_2d(np.asarray(J, dtype=float)) for J in Js]
    B = _check_B(B_a, Js[0].shape[1])
    Ws = [np.asarray(W, dtype=float).ravel() for W in Ws]
    if grad_U is None:
        tau = arch.torque(Js, Ws, B)
    else:
        tau = arch.torque(Js, Ws, B, grad_U)
    v = np.linalg.solve(B, np.asarray(tau, dtype=float))
    p = np.array([float(W @ (J @ v)) for J, W in zip(Js, Ws, strict=True)])
    return float(p.sum()), p, v


@dataclass
class CertifyResult:
    """Result of :func:`certify` over a set of configurations.

    ``min_eigs[k]`` is ``λ_min(sym M(q_k))``; ``worst`` the certificate at the most negative one
    (index ``worst_index``, configuration ``worst_q``); ``verified_power`` the supplied power of
    its eigenvector recomputed through ``arch.torque`` and the plant (equals ``worst.min_eig``
    when the architecture's maps and torque agree); ``passive`` is all configurations passive.
    """

    min_eigs: np.ndarray
    configurations: np.ndarray
    worst_index: int
    worst_q: np.ndarray
    worst: Certificate
    verified_power: float
    verified: bool
    passive: bool
    n_negative: int
    port_sizes: list[int] = field(default_factory=list)

    def summary(self) -> dict:
        return {
            "passive": bool(self.passive),
            "n_configurations": int(self.min_eigs.size),
            "n_negative": int(self.n_negative),
            "min_eig": float(self.min_eigs.min()),
            "max_eig_of_min": float(self.min_eigs.max()),
            "worst_index": int(self.worst_index),
            "verified_power": float(self.verified_power),
            "verified": bool(self.verified),
        }


def frame_jacobian_fn(model, frame: str, rows=None) -> Callable[[np.ndarray], np.ndarray]:
    """A port Jacobian ``q -> J`` for a frame of a :class:`manikin.Model` (or a
    ``pin.Model``): the 6×nv frame Jacobian in ``LOCAL_WORLD_ALIGNED`` (linear rows 0–2, angular
    rows 3–5), restricted to ``rows`` (e.g. ``slice(0, 3)`` for a position port)."""
    import pinocchio as pin

    pm = getattr(model, "model", model)
    if not pm.existFrame(frame):
        raise InvalidInputError(f"model has no frame {frame!r}.")
    fid = pm.getFrameId(frame)
    data = pm.createData()
    sel = slice(None) if rows is None else rows

    def jac(q: np.ndarray) -> np.ndarray:
        J = pin.computeFrameJacobian(pm, data, np.asarray(q, float), fid, pin.LOCAL_WORLD_ALIGNED)
        return np.array(J[sel], dtype=float)

    return jac


def _draw_configurations(model, seed: int, n: int, margin: float) -> np.ndarray:
    """``[model.random_configuration(seed + k, margin) for k < n]`` with the limit arithmetic
    done once: the same draws (``rng.uniform(lo, hi)`` of ``default_rng(seed + k)``, which is
    ``lo + (hi − lo)·u`` with ``u = rng.random()``, then ``pin.normalize``), checked bitwise
    against ``model.random_configuration`` on the first one (if it differs, or for any other
    model object: its own method, one call per configuration)."""
    q0 = model.random_configuration(seed, margin=margin)  # validates margin
    pm = getattr(model, "model", None)
    limits = getattr(model, "position_limits", None)
    if n == 1 or pm is None or limits is None:
        return np.array([q0] + [model.random_configuration(seed + k, margin) for k in range(1, n)])
    import pinocchio as pin

    margin = float(margin)
    lo0, hi0 = limits()
    bounded = np.isfinite(lo0) & np.isfinite(hi0) & (np.abs(lo0) < 1e10) & (np.abs(hi0) < 1e10)
    lo = np.where(np.isfinite(lo0) & (np.abs(lo0) < 1e10), lo0 + margin, -1.0)
    hi = np.where(np.isfinite(hi0) & (np.abs(hi0) < 1e10), hi0 - margin, 1.0)
    narrow = bounded & (hi < lo)
    mid = 0.5 * (lo0 + hi0)
    lo, hi = np.where(narrow, mid, lo), np.where(narrow, mid, hi)
    width = np.maximum(lo, hi) - lo  # what Generator.uniform(lo, hi) computes, then lo + width·u
    Q = np.empty((n, q0.size))
    u = np.empty(q0.size)
    for k in range(n):
        np.random.default_rng(seed + k).random(out=u)
        Q[k] = pin.normalize(pm, lo + width * u)
    if not np.array_equal(Q[0], q0):  # the model draws differently: use its own method
        return np.array([model.random_configuration(seed + k, margin) for k in range(n)])
    return Q


def _batched_power_matrices(arch, Q: np.ndarray, fns, B_a):
    """Power matrices ``M(q_k)`` (K, m, m) and the port sizes, for a constant ``B_a`` and the
    architectures whose maps are known in closed form (exact types only, so a subclass that
    overrides ``port_maps`` takes the general path); ``None`` otherwise.

    With ``G = B_a⁻¹ Jᵀ`` (one Cholesky solve for all configurations) and ``C = J G`` (per
    configuration the same (m × nv)(nv × m) product as
    :func:`~manikin.control.architectures.power_matrix`):

    * PlainSum, ProjectedPotential, ExtendedProjection: ``N_j = B_a⁻¹ J_jᵀ``, so ``M = C``;
    * Prioritized: for a port i of level k, with ``a`` the stacked ports of the levels above,
      ``N_i = G_i − G_a Λ X_ai`` and so ``M_ji = C_ji − C_ja Λ X_ai``, ``X = C`` (dynamic
      projector) or ``X = J Jᵀ`` (pinv), ``Λ = (X_aa + ε² s I)⁻¹``, ``s = tr X_aa / m_a``: the
      same projector as :class:`~manikin.control.architectures.Prioritized`, in m × m algebra
      (equal to
      round-off).  A singular task (Cholesky failure, or the damping-0 condition test) falls
      back to the general path, which raises the architecture's own error.
    """
    from manikin.control import architectures as ar

    kind = type(arch)
    if kind not in (ar.PlainSum, ar.ProjectedPotential, ar.ExtendedProjection, ar.Prioritized):
        return None
    K = len(Q)
    if K == 0:
        return None
    Js0 = [np.atleast_2d(np.asarray(f(Q[0]), dtype=float)) for f in fns]
    sizes = [J.shape[0] for J in Js0]
    nv = Js0[0].shape[1]
    if any(J.ndim != 2 or J.shape[1] != nv for J in Js0):
        return None
    B = _check_B(B_a, nv)
    metric = arch._metric(B, nv)  # validates B_a (symmetric, PD) as the architecture does
    m = sum(sizes)
    offs = np.concatenate([[0], np.cumsum(sizes)])
    J = np.empty((K, m, nv))
    for k, q in enumerate(Q):
        for i, f in enumerate(fns):
            Ji = Js0[i] if k == 0 else np.atleast_2d(f(q))
            if Ji.shape != (sizes[i], nv):
                return None
            J[k, offs[i] : offs[i + 1]] = Ji
    if not np.all(np.isfinite(J)):
        return None  # the general path names the bad Jacobian
    G = metric.solve(J.reshape(K * m, nv).T)  # (nv, K m): B_a⁻¹ Jᵀ for every configuration
    G = np.ascontiguousarray(G.reshape(nv, K, m).transpose(1, 0, 2))
    C = np.matmul(J, G)
    if kind is not ar.Prioritized:
        return C, sizes
    levels = ar._check_levels(arch.levels, len(sizes))
    X = C if arch.projector == "dynamic" else np.matmul(J, J.transpose(0, 2, 1))
    M = np.empty_like(C)
    rows = [np.arange(offs[i], offs[i + 1]) for i in range(len(sizes))]
    for lk, lvl in enumerate(levels):
        cols = np.concatenate([rows[i] for i in lvl])
        if lk == 0:
            M[:, :, cols] = C[:, :, cols]
            continue
        a = np.concatenate([rows[i] for lv in levels[:lk] for i in lv])
        A = X[:, a][:, :, a]
        A = 0.5 * (A + A.transpose(0, 2, 1))
        ma = a.size
        s = np.trace(A, axis1=1, axis2=2) / ma
        s = np.where(s > 1e-300, s, 1.0)
        if arch.damping > 0:
            A = A + (arch.damping * s)[:, None, None] * np.eye(ma)
        try:
            L = np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            return None
        if arch.damping == 0 and not np.all(
            np.diagonal(L, axis1=1, axis2=2).min(axis=1) > 1e-7 * np.sqrt(s)
        ):
            return None
        Y = np.linalg.solve(A, X[:, a][:, :, cols])  # Λ X_a,cols
        M[:, :, cols] = C[:, :, cols] - np.matmul(C[:, :, a], Y)
    return M, sizes


def certify(
    arch,
    model,
    configurations=None,
    port_jacobian_fns: Sequence[Callable[[np.ndarray], np.ndarray]] = (),
    B_a=None,
    *,
    n: int = 1000,
    seed: int = 0,
    margin: float = 0.0,
    rtol: float = 1e-10,
) -> CertifyResult:
    """Instantaneous certificate over configurations.

    Parameters
    ----------
    arch : architecture (``port_maps`` and ``torque``).
    model : :class:`manikin.Model` (used to draw random configurations; may be ``None``
        when ``configurations`` is given).
    configurations : (K, nq) array (e.g. a trajectory's ``q``), or ``None`` to draw ``n`` seeded
        random configurations inside the joint limits (``model.random_configuration(seed+k)``).
    port_jacobian_fns : one callable ``q -> J_i`` (m_i × nv) per port (see
        :func:`frame_jacobian_fn`).
    B_a : (nv, nv) damping, or a callable ``q -> B_a`` (e.g. the joint-space inertia).

    Speed: with a constant ``B_a`` and a PlainSum / ProjectedPotential / ExtendedProjection /
    Prioritized architecture the power matrices of all configurations are built as one stack
    (see ``_batched_power_matrices``; other cases one configuration at a time through
    ``arch.port_maps``), and ``λ_min`` and ``‖M‖₂`` come from stacked ``eigh`` / ``svd`` (the
    LAPACK calls of :func:`power_certificate`).  The worst configuration's certificate is then
    recomputed by :func:`power_certificate` on the architecture's own power matrix.
    """
    if not port_jacobian_fns:
        raise InvalidInputError("give at least one port Jacobian function.")
    if not (hasattr(arch, "port_maps") and hasattr(arch, "torque")):
        raise InvalidInputError(
            f"arch must be an architecture (port_maps and torque), got {type(arch).__name__}; "
            "build one with manikin.control.architectures.make_architecture."
        )
    if configurations is None:
        if model is None:
            raise InvalidInputError("give configurations or a model to draw them from.")
        if n < 1:
            raise InvalidInputError(f"n={n} must be ≥ 1.")
        Q = _draw_configurations(model, seed, n, margin)
    else:
        Q = np.atleast_2d(np.asarray(configurations, dtype=float))
        check_finite("configurations", Q)
        if model is not None and (Q.ndim != 2 or Q.shape[1] != model.nq):
            raise InvalidInputError(
                f"configurations have shape {Q.shape}; give (K, nq) with nq = {model.nq}."
            )
    if B_a is None:
        raise InvalidInputError("give B_a (a matrix or a callable q -> matrix).")
    Bfn = _b_fn(B_a)
    fast = None if callable(B_a) else _batched_power_matrices(arch, Q, port_jacobian_fns, B_a)
    if fast is None:  # any architecture, B_a(q): one configuration at a time
        Ms = []
        for q in Q:
            Js = [np.atleast_2d(f(q)) for f in port_jacobian_fns]
            B = _check_B(Bfn(q), Js[0].shape[1])
            Ms.append(power_matrix(arch, Js, B))
            sizes = [J.shape[0] for J in Js]
        Ms = np.array(Ms)
    else:
        Ms, sizes = fast
    check_finite("M", Ms, "check the Jacobians and B_a")
    # the certificate of every configuration at once: the same LAPACK calls as
    # power_certificate (syevd on sym M, gesdd for ‖M‖₂), stacked
    lam = np.linalg.eigh(0.5 * (Ms + Ms.transpose(0, 2, 1)))[0]
    min_eigs = np.ascontiguousarray(lam[:, 0])
    scale = np.linalg.svd(Ms, compute_uv=False)[:, 0]
    negative = min_eigs < -rtol * np.maximum(scale, np.finfo(float).tiny)
    k = int(np.argmin(min_eigs))
    Js = [np.atleast_2d(f(Q[k])) for f in port_jacobian_fns]
    B = _check_B(Bfn(Q[k]), Js[0].shape[1])
    c = power_certificate(power_matrix(arch, Js, B), sizes, rtol=rtol)
    min_eigs[k] = c.min_eig  # the worst one exactly as power_certificate states it
    negative[k] = not c.passive
    p, _, _ = supplied_power(arch, Js, c.eigvec, B)
    verified = bool(abs(p - c.min_eig) <= 1e-8 * max(c.scale, 1.0))
    if not c.passive:
        verified = verified and p < 0
    n_neg = int(np.sum(negative))
    return CertifyResult(
        min_eigs=min_eigs,
        configurations=Q,
        worst_index=k,
        worst_q=Q[k].copy(),
        worst=c,
        verified_power=p,
        verified=verified,
        passive=n_neg == 0,
        n_negative=n_neg,
        port_sizes=[J.shape[0] for J in Js],
    )


# ================================================================================================
# Eq. 4: the constructive counterexample
# ================================================================================================
@dataclass
class Eq4Counterexample:
    """The wrenches and task of eq. 4 and the power they supply.

    ``J2`` satisfies ``row(J2) ⊂ row(J1)`` (needed for ``J2 B⁻¹ Π₁ᵀ J2ᵀ = 0``, see
    ``docs/passivity.md``); ``J2_synthetic`` says whether it had to be projected onto ``row(J1)``
    (``False`` when the given ``J2`` already was, e.g. a frame on the same body as a 6D port 1).
    ``g = J2ᵀW2``; ``power_formula = −¼ gᵀB⁻¹g``; ``power`` the supplied power recomputed through
    the architecture (when one was given); ``conditions`` the residuals of the three lines of
    eq. 4 (``‖g‖``, ``‖J1ᵀW1 + ½g‖``, ``‖J2 B⁻¹Π₁ᵀJ2ᵀ‖`` via the port maps).
    """

    J1: np.ndarray
    J2: np.ndarray
    W1: np.ndarray
    W2: np.ndarray
    g: np.ndarray
    power_formula: float
    power: float | None
    J2_synthetic: bool
    row_space_residual: float
    conditions: dict


def _row_space_projector(J: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    r = int(np.sum(s > rcond * max(s.max(initial=0.0), 1e-300)))
    R = Vt[:r]
    return R.T @ R


def eq4_counterexample(
    J1,
    B_a,
    J2=None,
    W2=None,
    arch=None,
    *,
    seed: int = 0,
    power_scale: float | None = None,
    rcond: float = 1e-10,
) -> Eq4Counterexample:
    """Build ``W1, W2, J2`` satisfying eq. 4 for a given port 1 and damping.

    Construction (derived in ``docs/passivity.md``): ``B⁻¹Π₁ᵀ`` is symmetric PSD with kernel
    ``range(J1ᵀ)``, so ``J2 B⁻¹Π₁ᵀJ2ᵀ = 0`` holds iff ``row(J2) ⊂ row(J1)``; then
    ``g = J2ᵀW2 ∈ range(J1ᵀ)`` and ``W1 = −½ (J1ᵀ)⁺ g`` solves ``J1ᵀW1 = −½ g`` exactly, and the
    power is ``(½g)ᵀB⁻¹(−½g + Π₁ᵀg) = −¼ gᵀB⁻¹g``.  A solution exists iff ``J1 ≠ 0``.

    ``J2`` : a candidate task (e.g. a real frame's Jacobian rows); its rows are projected onto
    ``row(J1)`` if they are not already inside (``J2_synthetic`` then ``True``).  Default:
    ``J2 = J1``.  ``W2`` : default the top left singular vector of ``J2`` (largest ``‖g‖``);
    ``power_scale`` rescales ``W2`` so that ``¼ gᵀB⁻¹g = power_scale`` (W).  ``arch`` : a
    prioritised architecture (task 1 first) to recompute the power through its torque and
    check the third condition through its port maps.
    """
    J1 = np.atleast_2d(np.asarray(J1, dtype=float))
    nv = J1.shape[1]
    B = _check_B(B_a, nv)
    check_finite("J1", J1)
    if np.linalg.norm(J1) == 0:
        raise InvalidInputError(
            "J1 = 0: eq. 4 has no solution (J1ᵀW1 = −½ J2ᵀW2 ≠ 0 needs range(J1ᵀ) ≠ {0})."
        )
    P = _row_space_projector(J1, rcond)
    if J2 is None:
        J2 = J1.copy()
    J2 = np.atleast_2d(np.asarray(J2, dtype=float))
    if J2.shape[1] != nv:
        raise InvalidInputError(f"J2 has {J2.shape[1]} columns, J1 has {nv}.")
    resid = float(np.linalg.norm(J2 - J2 @ P) / max(np.linalg.norm(J2), 1e-300))
    synthetic = resid > 1e-9
    if synthetic:
        J2 = J2 @ P
        if np.linalg.norm(J2) < rcond:
            rng = np.random.default_rng(seed)
            J2 = rng.standard_normal((J2.shape[0], J1.shape[0])) @ J1
    if W2 is None:
        U, s, _ = np.linalg.svd(J2, full_matrices=False)
        W2 = U[:, 0]
    W2 = np.asarray(W2, dtype=float).ravel()
    g = J2.T @ W2
    if np.linalg.norm(g) <= rcond * max(np.linalg.norm(J2), 1e-300):
        raise InvalidInputError("J2ᵀW2 = 0 for the given W2; pick W2 outside ker(J2ᵀ).")
    Binv_g = np.linalg.solve(B, g)
    q = float(g @ Binv_g)
    if power_scale is not None:
        s = np.sqrt(4.0 * power_scale / q)
        W2 = W2 * s
        g = g * s
        Binv_g = Binv_g * s
        q = float(g @ Binv_g)
    W1 = -0.5 * np.linalg.lstsq(J1.T, g, rcond=None)[0]
    conditions = {
        "norm_g": float(np.linalg.norm(g)),
        "balance_residual": float(np.linalg.norm(J1.T @ W1 + 0.5 * g)),
    }
    power = None
    if arch is not None:
        Ns = arch.port_maps([J1, J2], B)
        conditions["J2_B_Pi1T_J2T"] = float(np.linalg.norm(J2 @ Ns[1]))
        conditions["J1_B_Pi1T_J2T"] = float(np.linalg.norm(J1 @ Ns[1]))
        power, _, _ = supplied_power(arch, [J1, J2], [W1, W2], B)
    return Eq4Counterexample(
        J1=J1,
        J2=J2,
        W1=W1,
        W2=W2,
        g=g,
        power_formula=-0.25 * q,
        power=power,
        J2_synthetic=synthetic,
        row_space_residual=resid,
        conditions=conditions,
    )


def hold_eq4_inputs(
    arch,
    model,
    q0,
    jac1: Callable[[np.ndarray], np.ndarray],
    jac2: Callable[[np.ndarray], np.ndarray],
    B_a,
    T: float,
    dt: float,
    *,
    power_scale: float = 1.0,
    refresh: bool = True,
) -> tuple[ObserverResult, np.ndarray]:
    """Apply eq. 4's inputs for a time ``T`` on the first-order plant (explicit Euler on the
    configuration group, ``q⁺ = pin.integrate(q, Δt v)``), and run the observer.

    Task 2 is ``jac2(q)`` with its rows projected onto ``row(J1(q))`` when they are not inside
    already (see :func:`eq4_counterexample`).  With ``refresh=True`` the adversary re-solves
    eq. 4 at every step for the current ``J1(q), J2(q)`` with ``¼ gᵀB⁻¹g = power_scale``: the
    supplied power is ``−power_scale`` at every step and ``E(T) = −power_scale · T``, below any
    ``−β²`` for ``T > β²/power_scale``.  With ``refresh=False`` the wrenches of the first step
    are held constant (the configuration drifts, the power changes).  Returns
    ``(observer, q trajectory (N, nq))``; the observer uses the
    rectangle rule, exact for this Euler loop.
    """
    import pinocchio as pin

    pm = getattr(model, "model", model)
    if not (np.isfinite(dt) and np.isfinite(T) and dt > 0 and T > 0):
        raise InvalidInputError(f"T={T} and dt={dt} must be finite and > 0 (s).")
    Bfn = _b_fn(B_a)
    nsteps = int(round(T / dt))
    q = np.asarray(q0, dtype=float).copy()
    qs = [q.copy()]
    Wl1, Wl2, Vl1, Vl2 = [], [], [], []
    W_held = None
    for _ in range(nsteps + 1):
        J1 = jac1(q)
        B = Bfn(q)
        ce = eq4_counterexample(J1, B, J2=jac2(q), power_scale=power_scale)
        if W_held is None or refresh:
            W_held = (ce.W1, ce.W2)
        tau = arch.torque([J1, ce.J2], list(W_held), B)
        v = np.linalg.solve(B, tau)
        Wl1.append(W_held[0])
        Wl2.append(W_held[1])
        Vl1.append(J1 @ v)
        Vl2.append(ce.J2 @ v)
        q = pin.integrate(pm, q, dt * v)
        qs.append(q.copy())
    t = dt * np.arange(nsteps + 1)
    obs = passivity_observer(
        t, [np.array(Wl1), np.array(Wl2)], [np.array(Vl1), np.array(Vl2)], rule="rectangle"
    )
    return obs, np.array(qs[:-1])


# ================================================================================================
# Dynamic runs: damped springs on the ports, first-order plant
# ================================================================================================
@dataclass
class PortSpring:
    """A damped spring between a port and its moving target: ``W = K (x_d − x) + B_c (v_d − V)``.

    ``position(q) -> x`` (m_i,), ``jacobian(q) -> J`` (m_i × nv) with ``V = J v``, the target
    ``target(t) -> (x_d, v_d)``; ``K``, ``B_c`` (m_i × m_i) symmetric PSD.  The spring error is
    ``x_d − x`` (a vector difference: use position or linearised ports).  The specification of a
    :class:`manikin.ports.frame_ports.SpringPort` (the one port concept), built by :meth:`port`
    once the
    model is known.
    """

    position: Callable[[np.ndarray], np.ndarray]
    jacobian: Callable[[np.ndarray], np.ndarray]
    target: Callable[[float], tuple[np.ndarray, np.ndarray]]
    K: np.ndarray
    B_c: np.ndarray

    def port(self, model, name: str = "spring"):
        """The :class:`manikin.ports.frame_ports.SpringPort` of this spring on ``model``."""
        from manikin.ports.frame_ports import SpringPort

        return SpringPort(
            model, self.position, self.jacobian, self.target, K=self.K, B_c=self.B_c, name=name
        )


@dataclass
class PortRun:
    """A run of :func:`simulate_ports`: samples at ``t`` (N,), configurations ``q`` (N, nq),
    per-port ``W``/``V`` lists of (N, m_i), the springs' stored energy ``stored_energy`` (N,),
    the springs' damper power ``damper_power`` (N,), the targets' supplied power
    ``target_power`` (N,), and ``observer`` (rectangle rule, exact for the Euler loop).
    ``trajectory``: the :class:`~manikin.Trajectory` of the run (with its
    architecture channels)."""

    t: np.ndarray
    q: np.ndarray
    W: list[np.ndarray]
    V: list[np.ndarray]
    stored_energy: np.ndarray
    damper_power: np.ndarray
    target_power: np.ndarray
    observer: ObserverResult
    internal_energy: np.ndarray | None = None
    trajectory: Any = None


class _CallablePotential:
    """A potential from callables: ``gradient(q)`` and, optionally, ``value(q)`` (0 if None)."""

    def __init__(self, gradient, value=None) -> None:
        self._g, self._v = gradient, value

    def gradient(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self._g(q), dtype=float).reshape(-1)

    def value(self, q: np.ndarray) -> float:
        return 0.0 if self._v is None else float(self._v(q))


def _vector_space_model(n: int):
    """A manikin Model on ℝⁿ (n prismatic joints, no limits): pin.integrate is q + dq."""
    import pinocchio as pin

    from manikin.model.loading import Model

    pm = pin.Model()
    j = 0
    for i in range(n):
        j = pm.addJoint(j, pin.JointModelPX(), pin.SE3.Identity(), f"x{i}")
    pm.lowerPositionLimit[:] = -np.inf
    pm.upperPositionLimit[:] = np.inf
    return Model("vector_space", pm, pin.GeometryModel(), pin.GeometryModel())


def _as_model(model, n: int):
    import pinocchio as pin

    from manikin.model.loading import Model

    if model is None:
        return _vector_space_model(n)
    if isinstance(model, Model):
        return model
    if isinstance(model, pin.Model):
        return Model(model.name or "model", model, pin.GeometryModel(), pin.GeometryModel())
    raise InvalidInputError(
        "model must be a manikin Model, a pinocchio.Model or None (ℝⁿ), got "
        f"{type(model).__name__}."
    )


def simulate_ports(
    arch,
    model,
    q0,
    springs: Sequence[PortSpring],
    B_a,
    T: float,
    dt: float,
    *,
    grad_U: Callable[[np.ndarray], np.ndarray] | None = None,
    U: Callable[[np.ndarray], float] | None = None,
) -> PortRun:
    """Integrate the first-order plant ``B_a v = Γ`` with damped springs on the ports: the
    one control step (:func:`manikin.simulate` with ``architecture=arch``) on the
    springs' :class:`~manikin.ports.frame_ports.SpringPort`, explicit Euler on the configuration
    group.

    At each step the wrenches and velocity solve ``v = Σ_j N_j W_j + n₀``,
    ``W_j = K_j e_j + B_c,j (v_d,j − J_j v)`` (``N_j`` the architecture's port maps, ``n₀`` the
    internal potential's contribution when ``grad_U`` is given, α ∂U/∂q through the
    architecture's internal channel).  ``model=None`` runs on ℝⁿ (q⁺ = q + Δt v); ``B_a`` a
    constant (nv × nv) damping.  The trajectory's ``P_arch`` channel (``Σ WᵀJv − vᵀΓ_arch``,
    Γ_arch from ``arch.torque``) checks the port maps against the torque independently.
    """
    if not (np.isfinite(dt) and np.isfinite(T) and dt > 0 and T > 0):
        raise InvalidInputError(f"T={T} and dt={dt} must be finite and > 0 (s).")
    if callable(B_a):
        raise InvalidInputError(
            "simulate_ports takes a constant B_a (nv × nv); a configuration-dependent damping "
            "is not supported by the one control step."
        )
    from manikin.control.plant import FirstOrderPlant
    from manikin.sim.simulation import simulate

    q0 = np.asarray(q0, dtype=float).reshape(-1)
    m = _as_model(model, q0.size)
    ports = [s.port(m, name=f"spring{i}") for i, s in enumerate(springs)]
    potential = None if grad_U is None else _CallablePotential(grad_U, U)
    traj = simulate(
        m,
        ports,
        dt=dt,
        duration=T,
        architecture=arch,
        potential=potential,
        plant=FirstOrderPlant(B_a=np.asarray(B_a, dtype=float)),
        q0=q0,
        on_infeasible="raise",
    )
    names = [p.name for p in ports]
    Wa = [traj.W[n] for n in names]
    Va = [traj.V[n] for n in names]
    obs = passivity_observer(traj.t, Wa, Va, rule="rectangle")
    return PortRun(
        t=traj.t,
        q=traj.q,
        W=Wa,
        V=Va,
        stored_energy=traj.stored.sum(axis=1),
        damper_power=traj.dissipation_Bc.sum(axis=1),
        target_power=traj.supplied_power.sum(axis=1),
        observer=obs,
        internal_energy=None if U is None else np.array([float(U(q)) for q in traj.q]),
        trajectory=traj,
    )


def energy_per_cycle(t, E, period: float, skip: int = 0) -> np.ndarray:
    """Increments of an observer ``E(t)`` over consecutive periods: ``E(t₀+(k+1)T) − E(t₀+kT)``,
    sampled at the nearest samples, for the complete cycles after the first ``skip`` ones.
    Negative entries are energy *generated* by the system per cycle (J)."""
    t = np.asarray(t, dtype=float)
    E = np.asarray(E, dtype=float)
    if not (np.isfinite(period) and period > 0):
        raise InvalidInputError(f"period={period} must be finite and > 0 (s).")
    if t.shape != E.shape or t.size < 2:
        raise InvalidInputError(f"t {t.shape} and E {E.shape} must be the same (N,) with N ≥ 2.")
    check_finite("t", t, "give finite sample times")
    check_finite("E", E, "give a finite observer energy")
    half = 0.5 * float(np.median(np.diff(t)))  # a cycle may end up to half a step past t[-1]
    ncyc = int(np.floor((t[-1] - t[0] + half) / period))
    marks = t[0] + period * np.arange(ncyc + 1)
    idx = np.clip(np.searchsorted(t, marks - half), 0, t.size - 1)
    return np.diff(E[idx])[skip:]


# ================================================================================================
# Ready-made periodic scenarios (used by the tests and the report)
# ================================================================================================
def frame_position_fn(model, frame: str) -> Callable[[np.ndarray], np.ndarray]:
    """``q -> x`` (3,): world position of a frame (m), matching :func:`frame_jacobian_fn`'s
    linear rows (LOCAL_WORLD_ALIGNED)."""
    import pinocchio as pin

    pm = getattr(model, "model", model)
    if not pm.existFrame(frame):
        raise InvalidInputError(f"model has no frame {frame!r}.")
    fid = pm.getFrameId(frame)
    data = pm.createData()

    def pos(q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(pm, data, np.asarray(q, float))
        return data.oMf[fid].translation.copy()

    return pos


def circle_target(
    x0, radius: float, period: float, phase: float = 0.0, plane: tuple[int, int] = (1, 2)
) -> Callable[[float], tuple[np.ndarray, np.ndarray]]:
    """A target running on a circle through ``x0`` (m) in the world plane ``plane`` (axis
    indices), ``x_d(t) = x0 + r (sin(ωt+φ) − sin φ) e_a + r (cos(ωt+φ) − cos φ) e_b``,
    ``ω = 2π/period``; returns ``t -> (x_d, v_d)``."""
    x0 = np.asarray(x0, dtype=float).copy()
    if not (np.isfinite(period) and np.isfinite(radius) and period > 0 and radius >= 0):
        raise InvalidInputError(
            f"period={period} must be finite and > 0 and radius={radius} finite and ≥ 0."
        )
    check_finite("x0", x0, "give a finite centre point (m)")
    a, b = plane
    if x0.ndim != 1 or not (0 <= a < x0.size and 0 <= b < x0.size and a != b):
        raise InvalidInputError(
            f"plane={plane} must be two distinct axis indices of x0 (shape {x0.shape})."
        )
    w = 2 * np.pi / period

    def f(t: float) -> tuple[np.ndarray, np.ndarray]:
        x = x0.copy()
        v = np.zeros_like(x0)
        x[a] += radius * (np.sin(w * t + phase) - np.sin(phase))
        x[b] += radius * (np.cos(w * t + phase) - np.cos(phase))
        v[a] = radius * w * np.cos(w * t + phase)
        v[b] = -radius * w * np.sin(w * t + phase)
        return x, v

    return f


@dataclass
class CycleRun:
    """A periodic run: ``run`` (:class:`PortRun`), ``period`` (s), ``per_cycle`` the observer's
    energy per complete cycle after the first (J; negative = generated), ``mean_per_cycle``."""

    run: PortRun
    period: float
    per_cycle: np.ndarray
    mean_per_cycle: float

    def summary(self) -> dict:
        return {
            **self.run.observer.summary(),
            "period": float(self.period),
            "energy_per_cycle": [float(x) for x in self.per_cycle],
            "mean_energy_per_cycle": float(self.mean_per_cycle),
        }


def periodic_position_ports(
    arch,
    model,
    q0,
    frames: Sequence[str],
    B_a,
    *,
    radius: float = 0.1,
    period: float = 2.0,
    phases: Sequence[float] | None = None,
    K: float = 20.0,
    B_c: float = 0.0,
    ncycles: int = 3,
    dt: float = 4e-3,
) -> CycleRun:
    """Damped springs ``K``/``B_c`` (N/m, N·s/m, isotropic) between the positions of ``frames``
    (port order = priority order) and targets on circles of ``radius`` (m) through their initial
    positions, one per port with phase ``phases[i]`` (default 0 and 5π/4), for ``ncycles``
    periods; first-order plant, Euler (:func:`simulate_ports`).  Per-cycle observer energies
    skip the first (transient) cycle."""
    if phases is None:
        phases = [0.0, 5 * np.pi / 4] + [0.0] * max(0, len(frames) - 2)
    if len(phases) != len(frames):
        raise InvalidInputError(f"{len(phases)} phases for {len(frames)} frames.")
    if ncycles < 2:
        raise InvalidInputError("ncycles must be ≥ 2 (the first cycle is a transient).")
    springs = []
    for f, ph in zip(frames, phases, strict=True):
        pos = frame_position_fn(model, f)
        springs.append(
            PortSpring(
                pos,
                frame_jacobian_fn(model, f, slice(0, 3)),
                circle_target(pos(q0), radius, period, ph),
                K * np.eye(3),
                B_c * np.eye(3),
            )
        )
    run = simulate_ports(arch, model, q0, springs, B_a, ncycles * period, dt)
    e = energy_per_cycle(run.t, run.observer.total, period, skip=1)
    return CycleRun(run=run, period=period, per_cycle=e, mean_per_cycle=float(e.mean()))


# ================================================================================================
# Black-box controllers
# ================================================================================================
@dataclass
class BlackBoxMaps:
    """Port maps identified from a black-box controller at a frozen configuration:
    ``v(w) ≈ v0 + Σ_j N_j W_j``; ``M`` the power matrix ``M_ij = J_i N_j``; ``linearity_residual``
    the relative mismatch of the affine model on a random probe (≈ 1e-12 for a linear
    controller; large means the certificate does not apply)."""

    N: list[np.ndarray]
    v0: np.ndarray
    M: np.ndarray
    linearity_residual: float


def black_box_maps(
    velocity_fn: Callable[[Sequence[np.ndarray]], np.ndarray],
    Js: Sequence[np.ndarray],
    *,
    probe: float = 1.0,
    seed: int = 0,
) -> BlackBoxMaps:
    """Identify ``v = v0 + Σ_j N_j W_j`` of a controller given only as ``velocity_fn(Ws) -> v``
    (the controller and plant at a frozen configuration: wrenches in, joint velocities out),
    by probing each wrench component with ``probe`` (central differences, exact for an affine
    map), then check the affine model on a seeded random wrench set.  Feed ``.M`` to
    :func:`power_certificate`; verify a counterexample by calling ``velocity_fn`` on it."""
    if not (np.isfinite(probe) and probe > 0):
        raise InvalidInputError(f"probe={probe} must be finite and > 0 (a wrench amplitude).")
    Js = [np.atleast_2d(np.asarray(J, dtype=float)) for J in Js]
    sizes = [J.shape[0] for J in Js]
    zeros = [np.zeros(m) for m in sizes]
    v0 = np.asarray(velocity_fn(zeros), dtype=float).ravel()
    check_finite("velocity_fn(0)", v0)
    Ns = []
    for j, m in enumerate(sizes):
        cols = []
        for k in range(m):
            Wp = [z.copy() for z in zeros]
            Wm = [z.copy() for z in zeros]
            Wp[j][k] = probe
            Wm[j][k] = -probe
            vp = np.asarray(velocity_fn(Wp), dtype=float).ravel()
            vm = np.asarray(velocity_fn(Wm), dtype=float).ravel()
            cols.append((vp - vm) / (2 * probe))
        Ns.append(np.column_stack(cols))
    rng = np.random.default_rng(seed)
    Wr = [probe * rng.standard_normal(m) for m in sizes]
    vr = np.asarray(velocity_fn(Wr), dtype=float).ravel()
    pred = v0 + sum(N @ W for N, W in zip(Ns, Wr, strict=True))
    res = float(np.linalg.norm(vr - pred) / max(np.linalg.norm(vr - v0), 1e-300))
    M = np.block([[Ji @ Nj for Nj in Ns] for Ji in Js])
    return BlackBoxMaps(N=Ns, v0=v0, M=M, linearity_residual=res)
