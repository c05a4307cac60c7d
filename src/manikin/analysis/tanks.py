"""Energy-tank analysis: the augmented energy balance (springs + tank) of a tanked run and the eq. 4
adversary held against a tank (docs/passivity.md §9; the tank itself is manikin.control.tanks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from manikin.control.tanks import TankedArchitecture, TankError
from manikin.errors import InvalidInputError


@dataclass
class TankBalance:
    """The augmented energy balance of a tanked run (J):

    ``supplied = ΔS + ΔT + (D_Ba + D_Bc − E_fill) + D_c + residual``

    with supplied = ∫ Σ W_iᵀ r_i (the targets), ΔS the springs' stored energy, ΔT the tank's,
    ``D_Ba + D_Bc − E_fill ≥ 0`` the dissipation not put into the tank, D_c the constraint
    stage's.  ``min_margin`` = min over the samples of ``E_supplied(t) + S_aug(0)`` (≥ 0 is the
    passivity statement ``∫ supply ≥ −S_aug(0)``); ``min_T`` the lowest tank level;
    ``kept_fraction`` the fraction of steps with γ = 0 (strict priority kept).  ``supplied``
    is the rectangle rule of the recorded ``Wᵀr``, so ``residual`` carries the springs' O(h)
    Euler error (as :func:`~manikin.sim.trajectory.energy_balance`).

    Port side (the manikin + tank, springs outside): ``port_supplied`` = ∫ Σ W_iᵀV_i (rectangle
    rule, exact for the Euler loop) ``= ΔT + (D_Ba − E_fill) + D_c + port_residual``; this one
    has no spring storage and so no discretisation error (round-off only).
    ``port_min_margin`` = min ∫ Σ W_iᵀV_i + T(0).

    Discrete balance (only when :func:`tank_balance` is given the ports' targets; None
    otherwise; docs/passivity.md §9, eq. 9.3):
    ``discrete_supplied = ΔS + ΔT + (D_Ba + D_Bc − E_fill) + D_c + euler_spring +
    discrete_residual``, with ``discrete_supplied`` the targets' work ``Σ_k F̄_kᵀΔx_d,k +
    h f_kᵀr_k`` (midpoint spring force F̄_k = ½K(e_k + e_k+1), target displacement Δx_d,k from
    the targets themselves, damper force f_k = B_c(r_k − V_k)) and ``euler_spring`` =
    ``Σ_k h (F̄_k − K e_k)ᵀV_k``, the energy the explicit step's spring force (K e_k, held over
    the step) differs from the discrete gradient by: O(h), reported, not hidden in the
    residual."""

    supplied: float
    delta_stored: float
    delta_tank: float
    dissipated_unfilled: float
    dissipated_constraints: float
    residual: float
    relative_residual: float
    S_aug0: float
    min_margin: float
    min_T: float
    kept_fraction: float
    port_supplied: float = 0.0
    port_residual: float = 0.0
    port_relative_residual: float = 0.0
    port_min_margin: float = 0.0
    discrete_supplied: float | None = None
    euler_spring: float | None = None
    discrete_residual: float | None = None
    discrete_relative_residual: float | None = None


def _port_gains(traj, i: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(K, B_c) of port i from the trajectory's metadata (simulate records them)."""
    meta = (getattr(traj, "metadata", None) or {}).get("ports") or []
    if i >= len(meta) or meta[i].get("name") != name or "K" not in meta[i]:
        raise InvalidInputError(
            f"the trajectory's metadata has no gains K, B_c for port {name!r}: the discrete "
            "balance needs a trajectory recorded by manikin.simulate."
        )
    return np.atleast_2d(np.asarray(meta[i]["K"], float)), np.atleast_2d(
        np.asarray(meta[i]["B_c"], float)
    )


def _target_positions(target, t: np.ndarray, name: str, dim: int) -> np.ndarray:
    """x_d(t_k) (N, dim) from a target ``t -> (x_d, v_d)``."""
    if not callable(target):
        raise InvalidInputError(
            f"the target of port {name!r} must be a callable t -> (x_d, v_d) (a SpringPort's "
            "or PortSpring's target)."
        )
    X = np.array([np.asarray(target(float(tk))[0], dtype=float).reshape(-1) for tk in t])
    if X.shape != (len(t), dim):
        raise InvalidInputError(
            f"the target of port {name!r} gives x_d of shape {X.shape[1:]}, the port has dim {dim}."
        )
    return X


def _discrete_spring_terms(traj, targets) -> tuple[float, float]:
    """(targets' work Σ_k F̄_kᵀΔx_d,k + h f_kᵀr_k, Euler spring term Σ_k h (F̄_k − K e_k)ᵀV_k)
    summed over the ports and the steps (J); eq. 9.3 of docs/passivity.md."""
    names = list(traj.port_names)
    params = (getattr(traj, "metadata", None) or {}).get("parameters") or {}
    if len(traj.t) < 2 or params.get("record") is False:
        raise InvalidInputError(
            "the discrete balance needs every step's sample (simulate(..., record=True), at "
            "least 2 samples)."
        )
    if len(targets) != len(names):
        raise InvalidInputError(
            f"give one target per port ({len(names)}: {names}), got {len(targets)}."
        )
    h = np.diff(np.asarray(traj.t, dtype=float))[:, None]
    work, euler = [], []
    for i, name in enumerate(names):
        tgt = getattr(targets[i], "target", targets[i])
        K, B_c = _port_gains(traj, i, name)
        e, V, r = (np.asarray(x[name], dtype=float) for x in (traj.e, traj.V, traj.r))
        dx_d = np.diff(_target_positions(tgt, traj.t, name, e.shape[1]), axis=0)
        F = e @ K.T  # K e_k (K symmetric)
        Fbar = 0.5 * (F[:-1] + F[1:])
        f = (r[:-1] - V[:-1]) @ B_c.T
        work.append(np.sum(Fbar * dx_d) + np.sum(h * f * r[:-1]))
        euler.append(np.sum(h * (Fbar - F[:-1]) * V[:-1]))
    return float(np.sum(work)), float(np.sum(euler))


def _check_tank_channels(traj) -> dict:
    ch = getattr(traj, "channels", {})
    missing = [c for c in ("tank_T", "E_tank_fill", "tank_gamma") if c not in ch]
    if missing:
        raise InvalidInputError(
            f"the trajectory has no tank channels {missing}: record it with "
            "architecture=TankedArchitecture(...) / TankedPrioritized(...)."
        )
    return ch


def tank_balance(traj, targets=None) -> TankBalance:
    """The augmented balance of a :class:`~manikin.Trajectory` recorded with a
    :class:`TankedArchitecture` (channels ``tank_T``, ``E_tank_fill``, …), see
    :class:`TankBalance`.

    ``targets``: one per port, in port order, the port's target ``t -> (x_d, v_d)`` or an object
    with such a ``target`` (a :class:`~manikin.ports.frame_ports.SpringPort`, a
    :class:`~manikin.analysis.passivity.PortSpring`): then also the discrete balance (eq. 9.3,
    ports whose error is the vector difference ``x_d − x(q)``, recorded at every step)."""
    ch = _check_tank_channels(traj)
    Tk = np.asarray(ch["tank_T"], dtype=float)
    E_sup = traj.E_supplied.sum(axis=1)
    S = traj.stored.sum(axis=1)
    supplied = float(E_sup[-1] - E_sup[0])
    dS = float(S[-1] - S[0])
    dT = float(Tk[-1] - Tk[0])
    fill = np.asarray(ch["E_tank_fill"], dtype=float)
    dfill = float(fill[-1] - fill[0])
    dBa = float(traj.E_Ba[-1] - traj.E_Ba[0])
    dBc = float(traj.E_Bc[-1].sum() - traj.E_Bc[0].sum())
    unfilled = dBa + dBc - dfill
    dc = float(traj.E_constraint[-1] - traj.E_constraint[0])
    outflow = dS + dT + unfilled + dc
    residual = supplied - outflow
    scale = abs(dS) + abs(dT) + abs(dBa) + abs(dBc) + abs(dc)
    full = scale + abs(supplied)
    S0 = float(S[0] + Tk[0])
    gam = np.asarray(ch["tank_gamma"], dtype=float)
    P = traj.port_power.sum(axis=1)
    Eport = np.concatenate([[0.0], np.cumsum(P[:-1] * np.diff(traj.t))])
    psup = float(Eport[-1])
    pres = psup - (dT + dBa - dfill + dc)
    pscale = abs(psup) + abs(dT) + abs(dBa) + abs(dc) + abs(dfill)
    disc: dict[str, float | None] = {}
    if targets is not None:
        work, euler = _discrete_spring_terms(traj, list(targets))
        dres = work - (outflow + euler)
        dscale = abs(work) + scale + abs(euler)
        disc = {
            "discrete_supplied": work,
            "euler_spring": euler,
            "discrete_residual": dres,
            "discrete_relative_residual": abs(dres) / dscale if dscale > 0 else 0.0,
        }
    return TankBalance(
        port_supplied=psup,
        port_residual=pres,
        port_relative_residual=abs(pres) / pscale if pscale > 0 else 0.0,
        port_min_margin=float(Eport.min() + Tk[0]),
        supplied=supplied,
        delta_stored=dS,
        delta_tank=dT,
        dissipated_unfilled=unfilled,
        dissipated_constraints=dc,
        residual=residual,
        relative_residual=abs(residual) / full if full > 0 else 0.0,
        S_aug0=S0,
        min_margin=float(np.min(E_sup - E_sup[0]) + S0),
        min_T=float(Tk.min()),
        kept_fraction=float(np.mean(gam[:-1] == 0.0)) if len(gam) > 1 else 1.0,
        **disc,
    )


@dataclass
class TankHoldRun:
    """:func:`hold_eq4_inputs_tank`: samples ``t`` (N,), port power ``P`` (N,) = Σ W_iᵀV_i,
    observer ``E`` (N,) (rectangle rule, E[k] = energy before step k), tank level ``T`` (N,),
    gate ``gamma`` (N,), ``P_arch`` (N,), plant dissipation ``D_Ba`` (N,), admitted fill
    ``P_fill`` (N,), the task-1 twist ``V1`` (N, m1), ``q`` (N, nq), and the accumulated
    ``E_unfilled`` = ∫(D_Ba − P_fill), ``E_Ba`` = ∫D_Ba (N,)."""

    t: np.ndarray
    P: np.ndarray
    E: np.ndarray
    T: np.ndarray
    gamma: np.ndarray
    P_arch: np.ndarray
    D_Ba: np.ndarray
    P_fill: np.ndarray
    V1: np.ndarray
    q: np.ndarray

    E_unfilled: np.ndarray | None = None
    E_Ba: np.ndarray | None = None

    def balance_residual(self) -> tuple[float, float]:
        """(residual, relative) of ``∫P = ΔT + ∫(D_Ba − P_fill)`` over the run (J; wrench
        inputs, no springs: the ports' supply is Σ WᵀV; energies accumulated every step)."""
        sup = float(self.E[-1] - self.E[0])
        dT = float(self.T[-1] - self.T[0])
        unf = float(self.E_unfilled[-1] - self.E_unfilled[0])
        res = sup - dT - unf
        scale = abs(sup) + abs(dT) + abs(float(self.E_Ba[-1] - self.E_Ba[0]))
        return res, abs(res) / scale if scale > 0 else 0.0


def hold_eq4_inputs_tank(
    arch: TankedArchitecture,
    model,
    q0: np.ndarray,
    jac1: Callable[[np.ndarray], np.ndarray],
    jac2: Callable[[np.ndarray], np.ndarray],
    B_a: np.ndarray,
    T: float,
    dt: float,
    *,
    power_scale: float = 1.0,
    record_every: int = 1,
) -> TankHoldRun:
    """The eq. 4 adversary of :func:`manikin.analysis.passivity.hold_eq4_inputs` (re-solving eq. 4
    at
    every step for the current J_1(q), J_2(q), ``¼ gᵀB⁻¹g = power_scale`` W) against a tanked
    architecture on the first-order plant ``B_a v = Γ``, explicit Euler on the configuration
    group; the tank is advanced with :meth:`EnergyTank.update` (the step's rule, with
    D = vᵀB_a v: wrench inputs have no port damper).  ``model=None``: ℝⁿ (q⁺ = q + Δt v).
    Samples every ``record_every`` steps (the energies are accumulated at every step)."""
    import pinocchio as pin

    from manikin.analysis.passivity import _vector_space_model, eq4_counterexample

    if not isinstance(arch, TankedArchitecture):
        raise TankError(f"arch must be a TankedArchitecture, got {type(arch).__name__}.")
    if not (np.isfinite(dt) and np.isfinite(T) and dt > 0 and T > 0):
        raise InvalidInputError(f"T={T} and dt={dt} must be finite and > 0 (s).")
    if int(record_every) < 1:
        raise InvalidInputError(f"record_every = {record_every!r} must be an integer ≥ 1.")
    every = int(record_every)
    q = np.asarray(q0, dtype=float).copy()
    pm = _vector_space_model(q.size).model if model is None else getattr(model, "model", model)
    B = np.asarray(B_a, dtype=float)
    run = arch.begin_run()
    tank = run.tank
    n = int(round(T / dt))
    keys = ("t", "P", "E", "T", "g", "pa", "d", "f", "V1", "q", "Eu", "Eb")
    rows: dict[str, list] = {k: [] for k in keys}
    E = Eu = Eb = 0.0
    for k in range(n + 1):
        J1 = jac1(q)
        ce = eq4_counterexample(J1, B, J2=jac2(q), power_scale=power_scale)
        Ws = [ce.W1, ce.W2]
        tau = run.torque([J1, ce.J2], Ws, B)
        v = np.linalg.solve(B, tau)
        V1, V2 = J1 @ v, ce.J2 @ v
        P = float(ce.W1 @ V1 + ce.W2 @ V2)
        p_arch = P - float(v @ tau)
        D = float(v @ B @ v)
        T_next, fill = tank.update(run.T, p_arch, D, dt)
        if k % every == 0 or k == n:
            for key, val in (
                ("t", k * dt),
                ("P", P),
                ("E", E),
                ("T", run.T),
                ("g", run.gamma),
                ("pa", p_arch),
                ("d", D),
                ("f", fill),
                ("V1", V1),
                ("q", q.copy()),
                ("Eu", Eu),
                ("Eb", Eb),
            ):
                rows[key].append(val)
        if k == n:
            break
        E += dt * P
        Eu += dt * (D - fill)
        Eb += dt * D
        run.T = T_next
        run.gamma = tank.gate(T_next)
        q = pin.integrate(pm, q, dt * v)
    a = {k: np.array(v) for k, v in rows.items()}
    return TankHoldRun(
        t=a["t"],
        P=a["P"],
        E=a["E"],
        T=a["T"],
        gamma=a["g"],
        P_arch=a["pa"],
        D_Ba=a["d"],
        P_fill=a["f"],
        V1=a["V1"],
        q=a["q"],
        E_unfilled=a["Eu"],
        E_Ba=a["Eb"],
    )


# ------------------------------------------------------------------------------------------------
# the periodic-target counterexample, run by the one control step
# ------------------------------------------------------------------------------------------------
#: the periodic counterexample on ℝ² (tests/test_tanks.py, analyses/tank_periodic.py): period
#: (s), spring stiffness K (N/m), target amplitude (m), phase of target 2 (rad), step (s)
PERIODIC = {"period": 0.1, "K": 100.0, "amp": 0.1, "phase": 5.0 * np.pi / 4.0, "dt": 1e-3}
#: the tank of that run (J; fill fraction ρ)
PERIODIC_TANK = {"T_init": 0.05, "T_min": 0.005, "T_max": 0.1, "fill_fraction": 0.5}


def periodic_springs(B_c: float = 0.0, params: dict | None = None) -> list:
    """The two :class:`~manikin.analysis.passivity.PortSpring` of the periodic counterexample:
    both on x_0 of ℝ² (row(J_2) = row(J_1), the eq. 4 structure), stiffness K to targets
    ``amp sin(ωt)`` and ``amp sin(ωt + phase)`` (ω = 2π/period), port damping B_c (N s/m)."""
    from manikin.analysis.passivity import PortSpring

    p = {**PERIODIC, **(params or {})}
    w = 2.0 * np.pi / p["period"]
    J = np.array([[1.0, 0.0]])
    amp, K = p["amp"], p["K"]

    def spring(ph: float):
        def target(t: float):
            return np.array([amp * np.sin(w * t + ph)]), np.array([amp * w * np.cos(w * t + ph)])

        return PortSpring(lambda q: J @ q, lambda q: J, target, K * np.eye(1), B_c * np.eye(1))

    return [spring(0.0), spring(p["phase"])]


def periodic_run(
    architecture,
    ncycles: float,
    *,
    record: bool = True,
    B_c: float = 0.0,
    dt: float | None = None,
):
    """:func:`manikin.simulate` of the periodic counterexample (:func:`periodic_springs`) on ℝ²,
    first-order plant ``B_a = I`` (N s/m), explicit Euler, step ``dt`` (default
    ``PERIODIC["dt"]`` = 1 ms), for ``ncycles`` periods from q = 0; returns the
    :class:`~manikin.Trajectory` (its ports' targets: :func:`periodic_springs`)."""
    from manikin.analysis.passivity import _vector_space_model
    from manikin.control.plant import FirstOrderPlant
    from manikin.sim.simulation import simulate

    if not (np.isfinite(ncycles) and ncycles > 0):
        raise InvalidInputError(f"ncycles = {ncycles!r} must be finite and > 0.")
    m = _vector_space_model(2)
    ports = [s.port(m, name=f"spring{i}") for i, s in enumerate(periodic_springs(B_c))]
    return simulate(
        m,
        ports,
        dt=PERIODIC["dt"] if dt is None else dt,
        duration=float(ncycles) * PERIODIC["period"],
        architecture=architecture,
        plant=FirstOrderPlant(B_a=np.eye(2)),
        q0=np.zeros(2),
        record=record,
        on_infeasible="raise",
    )
