"""Shared helpers of the Fig. 18 / Fig. 19 experiments (:mod:`manikin.experiments.lean_on_table`,
:mod:`manikin.experiments.collisions`; formerly ``analyses/_common.py``).

* :class:`MinJerkPath` — a piecewise minimum-jerk target path through way-points, with its
  analytic velocity (so the ports' target rate ``r`` is exact and the energy balance holds);
* :class:`RecordingStage` — wraps a constraint stage and keeps the QP instances it solved
  (B, v_free, J_c, φ, the imposed bound ``−φ̃/h`` and λ) for independent re-solves;
* :func:`solve_lcp_cvxpy` — the same QP by cvxpy (Clarabel), the independent reference;
* :func:`constraint_metrics` — penetration, joint-limit violation, complementarity, energy
  residual of a recorded run;
* :func:`capsule_lowest_z` — the lowest point of a robot capsule (the hand's height);
* :func:`check_outputs` / :func:`plot_path` — refuse to overwrite files, Agg backend;
* :func:`simulate_recorded`, :func:`phase_force_stats`, :func:`experiment_cli` — the run, the
  contact-force figures of a phase and the command line that both experiments share.

Units: m, rad, s, N.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.constraints.stage import JointLimits
from manikin.errors import InvalidInputError, ManikinError
from manikin.model.loading import Model
from manikin.sim.trajectory import Trajectory, energy_balance


class MinJerkPath:
    """Piecewise minimum-jerk path through way-points ``P_0 … P_n`` reached at times
    ``t_0 < … < t_n`` [s]; constant ``P_0`` before ``t_0`` and ``P_n`` after ``t_n``.

    On segment k with ``s = (t − t_k)/(t_{k+1} − t_k)``:
    ``p = P_k + (P_{k+1} − P_k)(10 s³ − 15 s⁴ + 6 s⁵)``, velocity its exact derivative (zero at
    every way-point, so the path is C¹).
    """

    def __init__(self, points: Sequence[Sequence[float]], times: Sequence[float]) -> None:
        P = np.asarray(points, dtype=float)
        T = np.asarray(times, dtype=float)
        if P.ndim != 2 or P.shape[0] != T.shape[0] or P.shape[0] < 1:
            raise InvalidInputError(
                f"MinJerkPath needs n way-points (n, d) and n times, got {P.shape} and {T.shape}."
            )
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(T))):
            raise InvalidInputError("MinJerkPath way-points and times must be finite.")
        if np.any(np.diff(T) <= 0):
            raise InvalidInputError(f"MinJerkPath times must increase strictly, got {T}.")
        self.points, self.times = P, T

    def _seg(self, t: float) -> tuple[int, float, float]:
        T = self.times
        if t <= T[0]:
            return 0, 0.0, 1.0
        if t >= T[-1]:
            return len(T) - 2, 1.0, 1.0
        k = int(np.searchsorted(T, t, side="right") - 1)
        d = T[k + 1] - T[k]
        return k, (t - T[k]) / d, d

    def __call__(self, t: float) -> np.ndarray:
        """Position at time t."""
        if len(self.times) == 1:
            return self.points[0].copy()
        k, s, _ = self._seg(float(t))
        w = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
        return self.points[k] + (self.points[k + 1] - self.points[k]) * w

    def velocity(self, t: float) -> np.ndarray:
        """Velocity at time t (units of the way-points per second)."""
        if len(self.times) == 1:
            return np.zeros(self.points.shape[1])
        k, s, d = self._seg(float(t))
        if s <= 0.0 or s >= 1.0:
            return np.zeros(self.points.shape[1])
        dw = 30.0 * s * s * (1.0 - s) ** 2 / d
        return (self.points[k + 1] - self.points[k]) * dw


@dataclass
class QPInstance:
    """One constraint QP ``min ½(v − v_f)ᵀB(v − v_f) s.t. J_c v ≥ b`` (b = −φ̃/h) and its λ."""

    t: float
    B: np.ndarray
    v_free: np.ndarray
    J_c: np.ndarray
    phi: np.ndarray
    b: np.ndarray
    lam: np.ndarray
    v: np.ndarray
    names: list[str]


@dataclass
class RecordingStage:
    """A constraint stage that forwards to ``inner`` and keeps every ``every``-th QP it really
    solved (``solved_qp``), up to ``max_records`` (later ones are dropped)."""

    inner: Any
    max_records: int = 10_000
    every: int = 1
    records: list[QPInstance] = field(default_factory=list)
    n_qp: int = 0

    def solve(self, q, v_free, B, h, t):
        sol = self.inner.solve(q, v_free, B, h, t)
        if not sol.solved_qp:
            return sol
        self.n_qp += 1
        if (self.n_qp - 1) % max(1, self.every) == 0 and len(self.records) < self.max_records:
            self.records.append(
                QPInstance(
                    t=float(t),
                    B=np.array(B, dtype=float),
                    v_free=np.array(v_free, dtype=float),
                    J_c=np.array(sol.J_c, dtype=float),
                    phi=np.array(sol.phi, dtype=float),
                    b=np.array(sol.rhs, dtype=float),
                    lam=np.array(sol.lam, dtype=float),
                    v=np.array(sol.v, dtype=float),
                    names=list(sol.names),
                )
            )
        return sol


def solve_lcp_cvxpy(inst: QPInstance, polish: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(v, λ) of the instance's QP by cvxpy with Clarabel (tight tolerances), λ the duals of
    ``J_c v ≥ b`` — the independent reference for the stage's proxsuite solution.

    ``polish``: an interior-point method stops at a small but finite duality gap, which on
    degenerate instances (a row active with λ = 0, e.g. a straight knee at rest on its limit)
    leaves λ off by ~1e-6.  The polish takes the active set Clarabel found (rows whose λ_k
    exceeds their slack; else λ_k or slack beyond 1e-7; else λ_k > 1e-9), solves the equality
    KKT system ``B v − J_Aᵀλ_A = B v_f, J_A v = b_A`` with numpy (least squares) and keeps the
    first that is a KKT point (λ ≥ 0, J v ≥ b to 1e-10, stationarity to 1e-9 relative);
    otherwise Clarabel's raw solution is returned.
    """
    import cvxpy as cp

    B = 0.5 * (inst.B + inst.B.T)
    L = np.linalg.cholesky(B)  # ½‖Lᵀ(v − v_f)‖²: better conditioned than a quad_form
    v = cp.Variable(B.shape[0])
    con = [inst.J_c @ v >= inst.b]
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ (v - inst.v_free))), con)
    for tol in (1e-11, 1e-10, 1e-9):  # Clarabel may stop on numerics at the tightest
        try:
            prob.solve(
                solver=cp.CLARABEL,
                tol_gap_abs=tol,
                tol_gap_rel=tol,
                tol_feas=tol,
                tol_ktratio=100 * tol,
                max_iter=500,
            )
        except cp.error.SolverError:
            continue
        if prob.status == "optimal":
            break
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"cvxpy/Clarabel: {prob.status}")
    v_c = np.asarray(v.value, float)
    lam_c = np.maximum(np.asarray(con[0].dual_value, float).reshape(-1), 0.0)
    if not polish or lam_c.size == 0:
        return v_c, lam_c
    J, b = inst.J_c, inst.b
    slack = J @ v_c - b
    n = B.shape[0]
    scale = max(1.0, float(np.abs(B).max()))
    candidates = (lam_c > slack, (lam_c > 1e-7) | (slack < 1e-7), lam_c > 1e-9 * scale)
    for active in candidates:  # Clarabel's active set, read three ways; first KKT point wins
        A = np.flatnonzero(active)
        m = A.size
        K = np.zeros((n + m, n + m))
        K[:n, :n] = B
        K[:n, n:] = -J[A].T
        K[n:, :n] = J[A]
        rhs = np.concatenate([B @ inst.v_free, b[A]])
        sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
        v_p = sol[:n]
        lam_p = np.zeros_like(lam_c)
        lam_p[A] = sol[n:]
        ok = (
            lam_p.min(initial=0.0) >= -1e-10
            and (J @ v_p - b).min(initial=0.0) >= -1e-10
            and np.abs(B @ (v_p - inst.v_free) - J.T @ lam_p).max() <= 1e-9 * scale
        )
        if ok:
            return v_p, np.maximum(lam_p, 0.0)
    return v_c, lam_c


def joint_limit_violation(model: Model, q_rows: np.ndarray) -> float:
    """Largest excursion past a joint limit over the rows of q [rad or m] (0 if none)."""
    jl = JointLimits(model)
    return float(max((jl.violation(q) for q in q_rows), default=0.0))


def constraint_metrics(model: Model, traj: Trajectory) -> dict[str, float]:
    """Bounds the Fig. 18/19 runs must meet, from the record:

    * ``max_penetration_m`` = max over samples of ``max(0, −min φ)`` (any pair the contact
      provider reported; positive = depth);
    * ``min_distance_m`` = smallest signed pair distance seen (m);
    * ``max_joint_limit_violation_rad`` = max over samples of the largest excursion past a limit;
    * ``max_complementarity`` = max ``‖min(λ, J_c v + φ̃/h)‖∞``;
    * ``energy_balance_relative_residual`` (see :func:`manikin.sim.trajectory.energy_balance`);
    * ``qp_steps`` — steps on which a QP was actually solved (others took the fast path).
    """
    md = traj.min_distance[np.isfinite(traj.min_distance)]
    min_d = float(md.min()) if md.size else float("inf")
    eb = energy_balance(traj)
    return {
        "max_penetration_m": max(0.0, -min_d) if np.isfinite(min_d) else 0.0,
        "min_distance_m": min_d,
        "max_joint_limit_violation_rad": joint_limit_violation(model, traj.q),
        "max_complementarity": float(np.max(traj.complementarity, initial=0.0)),
        "energy_balance_relative_residual": float(eb.relative_residual),
        "energy_supplied_j": float(eb.supplied),
        "energy_residual_j": float(eb.residual),
        "qp_steps": int(np.count_nonzero(traj.qp_solved)),
        "steps": int(len(traj.t) - 1),
        "status": traj.status,
    }


def pair_force(traj: Trajectory, predicate) -> np.ndarray:
    """Σ λ over the rows whose name satisfies ``predicate(name)``, per sample [N]."""
    mask = np.vectorize(lambda s: bool(s) and bool(predicate(str(s))), otypes=[bool])(
        traj.lam_names
    )
    return np.where(mask, traj.lam, 0.0).sum(axis=1) if traj.lam.size else np.zeros(len(traj.t))


def capsule_lowest_z(model: Model, q: np.ndarray, geometry: str) -> float:
    """World height [m] of the lowest point of the robot capsule ``geometry`` at q:
    min over its two segment end points (local ±halfLength on z) of z, minus the radius."""
    cm = model.collision_model
    gid = cm.getGeometryId(geometry)
    if gid >= len(cm.geometryObjects):
        raise InvalidInputError(f"the model has no collision geometry {geometry!r}.")
    go = cm.geometryObjects[gid]
    g = go.geometry
    if not (hasattr(g, "radius") and hasattr(g, "halfLength")):
        raise InvalidInputError(f"collision geometry {geometry!r} is not a capsule.")
    data = model.model.createData()
    pin.forwardKinematics(model.model, data, q)
    oMg = data.oMi[go.parentJoint] * go.placement
    ends = [oMg.act(np.array([0.0, 0.0, s * g.halfLength])) for s in (-1.0, 1.0)]
    return float(min(e[2] for e in ends) - g.radius)


def find_geometry(model: Model, prefix: str) -> str:
    """Name of the unique robot collision geometry starting with ``prefix``."""
    names = [go.name for go in model.collision_model.geometryObjects if go.name.startswith(prefix)]
    if len(names) != 1:
        raise InvalidInputError(f"expected one collision geometry named {prefix}*, got {names}.")
    return names[0]


def check_outputs(paths: Sequence[Path], overwrite: bool) -> None:
    """Refuse (InvalidInputError) when one of ``paths`` exists and ``overwrite`` is False."""
    if overwrite:
        return
    existing = [str(p) for p in paths if Path(p).exists()]
    if existing:
        raise InvalidInputError(
            f"{', '.join(existing)} exist(s); pass --overwrite to replace or choose another --out."
        )


def pyplot():
    """matplotlib.pyplot with the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


class OrientationPath:
    """Rotation target turning from R0 to R1 about one fixed axis with a minimum-jerk profile
    over [t0, t1]: ``R(t) = R0 exp(w(t) log3(R0ᵀR1))``, world angular velocity
    ``ω = R0 log3(R0ᵀR1) ẇ`` (exp of the same axis commutes with it)."""

    def __init__(self, R0: np.ndarray, R1: np.ndarray, t0: float, t1: float) -> None:
        self.R0 = np.array(R0, dtype=float)
        a = pin.log3(self.R0.T @ np.asarray(R1, float))
        self._w = MinJerkPath([np.zeros(3), a], [t0, t1])

    def __call__(self, t: float) -> np.ndarray:
        """R(t)."""
        return self.R0 @ pin.exp3(self._w(t))

    def velocity(self, t: float) -> np.ndarray:
        """ω(t) [rad/s], world axes."""
        return self.R0 @ self._w.velocity(t)


def standing_ports(
    model: Model,
    q0: np.ndarray,
    *,
    feet_k: float = 2000.0,
    feet_bc: float = 200.0,
    posture_k: float | np.ndarray = 2.0,
    posture_bc: float | np.ndarray = 0.5,
) -> list:
    """Pose ports holding both feet at their placements at q0 and a weak posture spring to q0
    (``posture_k``, ``posture_bc``: scalars or per-joint vectors (nv,), see :func:`joint_gains`)."""
    from manikin.ports.frame_ports import Pose6D, Posture

    pm = model.model
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, q0)
    feet = [
        Pose6D(model, f, data.oMf[pm.getFrameId(f)].copy(), K=feet_k, B_c=feet_bc, name=f)
        for f in ("left_foot", "right_foot")
    ]
    return [*feet, Posture(model, q0, K=posture_k, B_c=posture_bc)]


def frame_placement(model: Model, q: np.ndarray, frame: str) -> pin.SE3:
    """World placement of ``frame`` at q."""
    pm = model.model
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, q)
    return data.oMf[pm.getFrameId(frame)].copy()


def joint_gains(model: Model, default: float, **by_prefix: float) -> np.ndarray:
    """Per-velocity-coordinate gain vector (nv,): ``default``, or the value of the first keyword
    whose name prefixes the joint's name (e.g. ``lumbar=30.0, thoracic=30.0``)."""
    pm = model.model
    K = np.full(model.nv, float(default))
    for j in range(1, pm.njoints):
        for prefix, val in by_prefix.items():
            if pm.names[j].startswith(prefix):
                K[pm.joints[j].idx_v : pm.joints[j].idx_v + pm.joints[j].nv] = float(val)
                break
    return K


def simulate_recorded(
    model: Model,
    ports: list,
    stage: Any,
    q0: np.ndarray,
    *,
    dt: float,
    duration: float,
    progress: bool,
    record_qp: int,
    record_every: int,
    scene: Any = None,
) -> tuple[Trajectory, float, list[QPInstance]]:
    """Simulate ``ports`` on ``model`` from ``q0`` through the constraint ``stage`` with a
    first-order plant (B_a = 0.1), time step ``dt`` [s] for ``duration`` [s]; with
    ``record_qp > 0`` up to that many solved QPs are kept, every ``record_every``-th one (see
    :class:`RecordingStage`).  Returns the trajectory, the wall time of the simulation [s] and
    the recorded QPs."""
    from manikin.control.plant import FirstOrderPlant
    from manikin.sim.simulation import simulate

    rec = RecordingStage(stage, max_records=record_qp, every=record_every) if record_qp else None
    t0 = time.perf_counter()
    traj = simulate(
        model,
        ports,
        scene=scene,
        constraints=rec if rec is not None else stage,
        dt=dt,
        duration=duration,
        q0=q0,
        plant=FirstOrderPlant(B_a=0.1),
        progress=progress,
    )
    wall = time.perf_counter() - t0
    return traj, wall, rec.records if rec else []


def phase_force_stats(force: np.ndarray, phase: np.ndarray, name: str) -> dict[str, float]:
    """The contact force Σλ [N] (per sample, ``force``): its mean and minimum over the samples
    of ``phase`` (NaN when there are none; the minimum's key names the phase,
    ``min_contact_force_<name>_n``) and its maximum over the run (0 when empty)."""
    return {
        "mean_contact_force_n": float(force[phase].mean()) if phase.any() else float("nan"),
        f"min_contact_force_{name}_n": float(force[phase].min()) if phase.any() else float("nan"),
        "max_contact_force_n": float(force.max(initial=0.0)),
    }


def experiment_cli(
    argv: list[str] | None,
    description: str,
    body: Callable[[argparse.Namespace], int],
    *,
    out_help: str,
    duration: float,
    duration_help: str,
    seed_help: str,
) -> int:
    """The command line of an experiment: ``--json``, ``--out``, ``--dt``, ``--duration``,
    ``--seed``, ``--overwrite``, ``--no-progress``; runs ``body`` on the parsed arguments and
    turns a :class:`~manikin.errors.ManikinError` into ``error: …`` on stderr and exit code 2."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    ap.add_argument("--out", type=Path, help=out_help)
    ap.add_argument("--dt", type=float, default=1e-3, help="time step [s]")
    ap.add_argument("--duration", type=float, default=duration, help=duration_help)
    ap.add_argument("--seed", type=int, default=0, help=seed_help)
    ap.add_argument("--overwrite", action="store_true", help="replace existing output files")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    a = ap.parse_args(argv)
    try:
        return body(a)
    except ManikinError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
