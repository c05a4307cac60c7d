"""The control step (ports → closed loop of eq. 6 → constraint stage → Lie-group integration)
and the simulation loop that records a :class:`~manikin.Trajectory`.

One step at (t_k, q_k), first-order plant, Euler::

    kinematics + Jacobians once (pin.computeJointJacobians, pin.updateFramePlacements)
    every port writes its e_i, J_i, r_i into stacked, preallocated arrays
    B = B_a + Jᵀ B_c J,   B v_free = Jᵀ (K e + B_c r)                (eq. 6, Cholesky)
    v = constraint_stage.solve(q, v_free, B, h, t).v                 (QP, see constraints.py)
    q_k+1 = pin.integrate(q_k, h v)

Second-order plant, semi-implicit Euler (implicit in the damping, so stable for stiff B_c)::

    (A/h + B) v_k+1 = A v_k / h − (C v_k + G) + Jᵀ (K e + B_c r)
    q_k+1 = q_k ⊕ h v_k+1

(the constraint stage then uses the metric A/h + B).  ``integrator="rkmk4"`` integrates the same
field with Runge–Kutta–Munthe-Kaas order 4 (no constraint stage: a velocity-level LCP is an
impulsive, first-order-in-h event, so constraints require Euler).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pinocchio as pin
from scipy.linalg import block_diag

from manikin.constraints.stage import ConstraintProblem, ConstraintStage
from manikin.control.integrators import INTEGRATORS, rkmk4_step
from manikin.control.plant import (
    COND_MAX,
    FirstOrderPlant,
    SecondOrderPlant,
    cholesky_solve,
    diagnose_singular,
    make_plant,
    mass_matrix,
)
from manikin.errors import (
    InvalidInputError,
    ManikinError,
    ShapeError,
    SingularClosedLoopError,
)
from manikin.model.loading import Model
from manikin.ports.frame_ports import (
    POSE_TARGET_EPOCH,
    Port,
    Pose6D,
    _check_unique_names,
    update_kinematics,
)

__all__ = [
    "ConstraintStageProtocol",
    "NullConstraintStage",
    "ControlStep",
]


class ConstraintStageProtocol(Protocol):
    """What :func:`simulate` needs from a constraint stage (see :mod:`manikin.constraints.stage`).

    ``solve`` returns an object with attributes v (nv,), lam (m,), J_c (m, nv), phi (m,),
    names (list[str]), active, complementarity, status, iterations, solve_time_s, solved_qp,
    min_distance; the constrained velocity minimises ½(v − v_free)ᵀB(v − v_free) subject to
    J_c v ≥ −φ/h, and ``B v = B v_free + J_cᵀ λ``.
    """

    def solve(
        self, q: np.ndarray, v_free: np.ndarray, B: np.ndarray, h: float, t: float
    ) -> Any: ...


@dataclass
class _NullSolution:
    v: np.ndarray
    lam: np.ndarray
    J_c: np.ndarray
    phi: np.ndarray
    names: list[str] = field(default_factory=list)
    active: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    complementarity: float = 0.0
    status: str = "unconstrained"
    iterations: int = 0
    solve_time_s: float = 0.0
    solved_qp: bool = False
    min_distance: float = float("nan")


class NullConstraintStage:
    """No constraints: v = v_free, no forces."""

    def solve(self, q, v_free, B, h, t) -> _NullSolution:
        nv = v_free.shape[0]
        return _NullSolution(v=v_free, lam=np.zeros(0), J_c=np.zeros((0, nv)), phi=np.zeros(0))


def _numeric_like(x: Any) -> bool:
    try:
        np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def _is_diag(M: np.ndarray) -> bool:
    return bool(np.all(M == np.diag(np.diag(M))))


def _check_step_options(dt: Any, integrator: str, constraints: Any, accel: str) -> float:
    """The step size h [s] after checking dt, the integrator, the stage and accel."""
    try:
        h = float(dt)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"dt = {dt!r} is not a number.") from exc
    if not (np.isfinite(h) and h > 0.0):
        raise InvalidInputError(f"dt = {dt!r} must be a positive, finite time step [s].")
    if integrator not in INTEGRATORS:
        raise InvalidInputError(
            f"integrator {integrator!r} is unknown; choose one of {INTEGRATORS}."
        )
    if constraints is not None and integrator != "euler":
        raise InvalidInputError(
            "a constraint stage needs integrator='euler' (the velocity-level LCP is an "
            "impulsive event over one step); drop constraints= or use Euler."
        )
    if accel not in ("auto", "numba", "numpy"):
        raise InvalidInputError(f"accel must be 'auto', 'numba' or 'numpy', got {accel!r}.")
    if constraints is not None and not hasattr(constraints, "solve"):
        raise InvalidInputError(
            f"constraints={constraints!r} has no solve(q, v_free, B, h, t) method."
        )
    return h


def _compiled_kernels(accel: str) -> Any:
    """The numba kernels module, or None (accel='numpy', or numba missing with 'auto')."""
    if accel == "numpy":
        return None
    try:
        from manikin._kernels import step as _kernels
    except ImportError as exc:
        if accel == "numba":
            raise InvalidInputError(
                "accel='numba' needs numba: pip install 'manikin[fast]' (or numba)."
            ) from exc
        return None
    return _kernels


class ControlStep:
    """Ports + closed loop (eq. 6) + constraint stage + integration, for one step of size dt.

    Reusable: all arrays are preallocated; one kinematics pass per step is shared by every port.

    Parameters
    ----------
    model: the :class:`~manikin.Model` the ports are bound to.
    ports: the task ports (distinct names).
    dt: step h [s] > 0.
    architecture: how the port wrenches (and ``potential``) become joint torques, a
        :class:`~manikin.control.architectures.Architecture` (default :class:`PlainSum`, eq. 6);
        see docs/control.md, "The one step".
    potential: an internal potential U(q) (:mod:`manikin.control.potentials`), acting through the
        architecture's internal channel (``Γ_int = −α Pᵀ ∂U/∂q``), or None.
    guides: virtual mechanisms (:mod:`manikin.control.guides`) coupled to the manikin; their
        configurations s are advanced by :meth:`step` (first-order plant, plain-port-map
        architectures only).
    constraints: a constraint stage (``solve(q, v_free, B, h, t)``; a
        :class:`~manikin.constraints.stage.ConstraintStage` takes the prepared
        :class:`~manikin.constraints.stage.ConstraintProblem`) or None.  Needs Euler.
    plant: ``FirstOrderPlant`` (default), ``SecondOrderPlant``, ``"first"`` or ``"second"``.
    integrator: ``"euler"`` or ``"rkmk4"``.
    implicit_springs: the guides' linearly implicit springs (see :mod:`manikin.control.guides`).

    Attributes after :meth:`step`: ``e``, ``J``, ``r`` (stacked port arrays at the step's start),
    ``v_free``, ``B`` (closed-loop operator L handed to the constraint stage: symmetric for
    plain-port-map architectures), ``solution`` (last constraint solution or None),
    ``sdots`` (the guides' ṡ, None for a released guide).
    """

    def __init__(
        self,
        model: Model,
        ports: Sequence[Port],
        *,
        dt: float,
        architecture: Any = None,
        potential: Any = None,
        guides: Sequence[Any] = (),
        constraints: ConstraintStageProtocol | None = None,
        plant: Any = None,
        integrator: str = "euler",
        accel: str = "auto",
        implicit_springs: bool = True,
    ) -> None:
        if not isinstance(model, Model):
            raise InvalidInputError(f"model must be a manikin.Model, got {type(model).__name__}.")
        h = _check_step_options(dt, integrator, constraints, accel)
        self._nb = _compiled_kernels(accel)
        self.accel = "numba" if self._nb is not None else "numpy"
        ports = list(ports)
        _check_unique_names(ports)
        for p in ports:
            if p.model.nv != model.nv or p.model.nq != model.nq:
                raise InvalidInputError(
                    f"port {p.name!r} is bound to model {p.model.name!r} (nv={p.model.nv}), "
                    f"not to {model.name!r} (nv={model.nv})."
                )
        self.model = model
        self.ports = ports
        self.h = h
        self.plant = make_plant(plant)
        self.constraints = constraints
        self.integrator = integrator
        pm = model.model
        self.pm = pm
        self.data = pm.createData()
        nv = pm.nv
        self.nv = nv
        self._q_shape = (pm.nq,)
        self.dims = [p.dim for p in ports]
        self.offsets = np.concatenate([[0], np.cumsum(self.dims)]).astype(int)
        M = int(self.offsets[-1])
        self.M = M
        self._e_and_r = np.zeros(2 * M)  # e and r side by side: [K B_c] @ [e; r] in one product
        self.e = self._e_and_r[:M]
        self.J = np.zeros((M, nv))
        self.r = self._e_and_r[M:]
        self._views = [
            (p, self.e[a:b], self.J[a:b], self.r[a:b])
            for p, a, b in zip(ports, self.offsets[:-1], self.offsets[1:], strict=True)
        ]
        self._setup_pose_group()
        # per-port column supports (sorted velocity indices that can be non-zero in J_i), used
        # by the compiled metric; ports without a support_mask are dense
        cols = [
            np.flatnonzero(p.support_mask) if hasattr(p, "support_mask") else np.arange(nv)
            for p in ports
        ]
        width = max((len(c) for c in cols), default=0)
        cmat = np.zeros((len(ports), max(width, 1)), dtype=np.int64)
        for k, c in enumerate(cols):
            cmat[k, : len(c)] = c
        # B has the tree's sparsity when B_a is diagonal and every port is supported on one
        # chain: then the compiled path factors it leaf to root without fill-in
        tree = bool(ports) and all(hasattr(p, "support_mask") for p in ports)
        tree = tree and _is_diag(self.plant.damping(nv))
        self._sparsity = (
            self.offsets.astype(np.int64),
            cmat,
            np.array([len(c) for c in cols], dtype=np.int64),
        )
        self._tree = (
            tree,
            np.array(self.data.parents_fromRow, dtype=np.int64),
            np.array(self.data.nvSubtree_fromRow, dtype=np.int64),
        )
        self.K = block_diag(*[p.K for p in ports]) if ports else np.zeros((0, 0))
        self.Bc = block_diag(*[p.B_c for p in ports]) if ports else np.zeros((0, 0))
        self._kdiag = np.diag(self.K).copy() if _is_diag(self.K) else None
        self._bdiag = np.diag(self.Bc).copy() if _is_diag(self.Bc) else None
        self._K_and_Bc = np.hstack([self.K, self.Bc]) if M else np.zeros((0, 0))
        # symmetric PSD square root S of B_c (S S = B_c): B = B_a + (S J)ᵀ (S J)
        w, U = np.linalg.eigh(self.Bc) if M else (np.zeros(0), np.zeros((0, 0)))
        self._Bc_sqrt = (U * np.sqrt(np.clip(w, 0.0, None))) @ U.T
        self._Js = np.zeros((M, nv))
        self._bdiag_sqrt = (
            np.sqrt(np.clip(self._bdiag, 0.0, None))[:, None] if self._bdiag is not None else None
        )
        self.B_a = self.plant.damping(nv)
        self._com = any(p.needs_com for p in ports)
        self.second_order = isinstance(self.plant, SecondOrderPlant)
        if self.second_order:
            self.data_dyn = pm.createData()
            self.pm_dyn = pm
            if not self.plant.gravity:
                self.pm_dyn = pin.Model(pm)
                self.pm_dyn.gravity = pin.Motion.Zero()
                self.data_dyn = self.pm_dyn.createData()
        self.v_free = np.zeros(nv)
        self.B = np.zeros((nv, nv))
        # B's factor for the constraint stage (see manikin.constraints.qp.VelocityQP.solve): the
        # compiled
        # path factors B with the tree's sparsity (or densely: the chain j − 1, nv − j)
        # K, B_c and S all exactly diagonal: the compiled metric skips their zero terms
        self._diag_gains = bool(
            self._kdiag is not None and self._bdiag is not None and _is_diag(self._Bc_sqrt)
        )
        self._U = np.zeros((nv, nv))
        self._D = np.zeros(nv)
        if tree:  # metric_solve leaves B = U D Uᵀ in _U, _D
            self._tree_factor = ("tree", self._tree[1], self._tree[2], self._U, self._D, True)
        else:  # dense B (Cholesky in metric_solve): the stage factors it along the chain
            ar = np.arange(nv, dtype=np.int64)
            self._tree_factor = ("tree", ar - 1, nv - ar, self._U, self._D, False)
        self._factor: tuple | None = None
        self._symmetric = True  # B is symmetric (False: a non-symmetric closed loop, an LCP)
        # a ConstraintStage takes the step's prepared problem (inputs built here, kinematics
        # and the metric's factor reused); any other stage gets solve(q, v_free, B, h, t)
        self._trusted = isinstance(constraints, ConstraintStage) and (
            type(constraints).solve is ConstraintStage.solve
        )
        self.solution: Any = None
        self.A: np.ndarray | None = None
        self._evaluations = 0  # evaluate() calls: what the general loop's torque map is of
        self._problem = ConstraintProblem.trusted(
            np.zeros(pm.nq), self.v_free, self.B, h, 0.0, None, self.data
        )
        # any architecture, potential or guide: the general closed loop (_GeneralLoop);
        # the plain sum alone keeps the fast paths above
        self.sdots: list = []
        self._loop = _GeneralLoop.make(self, architecture, potential, guides, implicit_springs)

    # -- pieces -----------------------------------------------------------------------------
    def _setup_pose_group(self) -> None:
        """Static-target Pose6D ports are evaluated together: per port only log6 and Jlog6,
        then J = (Jlog6 Ad(x_d⁻¹)) · data.J masked to the frame's support, as two batched
        products (data.J: the WORLD joint Jacobians of computeJointJacobians)."""
        idx = [i for i, p in enumerate(self.ports) if type(p) is Pose6D and p._static]
        self._others = [v for i, v in enumerate(self._views) if i not in set(idx)]
        self._group = []
        self._fused = False
        if not idx:
            return
        P, nv = len(idx), self.nv
        self._g_Jl = np.zeros((P, 6, 6))
        self._g_A = np.zeros((P, 6, 6))
        self._g_Adi = np.zeros((P, 6, 6))
        self._g_mask = np.zeros((P, 1, nv))
        for k, i in enumerate(idx):
            p = self.ports[i]
            self._g_mask[k, 0] = p.support_mask
            self._group.append((p, p.frame_id, self._views[i][1]))
        rows = [(int(self.offsets[i]), int(self.offsets[i + 1])) for i in idx]
        contiguous = all(rows[k + 1][0] == rows[k][1] for k in range(P - 1))
        if contiguous:
            self._g_J2 = self.J[rows[0][0] : rows[-1][1]]
            self._g_copy = []
        else:
            self._g_J2 = np.zeros((6 * P, nv))
            self._g_copy = [(k, self.J[a:b]) for k, (a, b) in enumerate(rows)]
        self._g_J = self._g_J2.reshape(P, 6, nv)  # a view
        self._g_A_rows = self._g_A.reshape(6 * P, 6)  # a view
        # compiled path: placements in, e and J out
        self._g_X = np.zeros((P, 4, 4))
        self._g_Xd = np.zeros((P, 4, 4))
        self._g_ok = np.ones(P, dtype=bool)
        self._g_mask2 = np.ascontiguousarray(self._g_mask[:, 0, :])
        # the step's own copies of the targets (the ports are not rebound: several steps may
        # share a port); refreshed when a port's target_version changes (set_target)
        self._g_versions = [-1] * P
        self._g_epoch = -1
        self._refresh_pose_targets()
        erow = [(int(self.offsets[i]), int(self.offsets[i + 1])) for i in idx]
        if contiguous:
            self._g_e2 = self.e[erow[0][0] : erow[-1][1]].reshape(P, 6)
            self._g_ecopy = []
        else:
            self._g_e2 = np.zeros((P, 6))
            self._g_ecopy = [(k, self.e[a:b]) for k, (a, b) in enumerate(erow)]
        self._fused = self._nb is not None and contiguous and self.M > 0

    def _refresh_pose_targets(self) -> None:
        """Copy the grouped Pose6D ports' targets whose :attr:`target_version` changed (only
        looked at when some Pose6D target changed since the last look)."""
        if POSE_TARGET_EPOCH[0] == self._g_epoch:
            return
        self._g_epoch = POSE_TARGET_EPOCH[0]
        versions = self._g_versions
        for k, (p, _fid, _e) in enumerate(self._group):
            if p.target_version != versions[k]:
                self._g_Adi[k] = p._Adi
                self._g_Xd[k] = p._Xdh
                versions[k] = p.target_version

    def evaluate(self, q: np.ndarray, t: float) -> None:
        """Kinematics once, then every port's e, J, r into the stacked arrays."""
        self._evaluations += 1
        if self._group:
            self._refresh_pose_targets()
        update_kinematics(self.pm, self.data, q, self._com)
        data = self.data
        for p, e, J, r in self._others:
            p.evaluate(data, q, t, e, J, r)
        if self._group and self._nb is not None:
            oMf = data.oMf
            X = self._g_X
            for k, (_p, fid, _e) in enumerate(self._group):
                X[k] = oMf[fid].homogeneous
            dJ = data.J
            self._nb.pose_group(
                X,
                self._g_Xd,
                self._g_Adi,
                dJ,
                self._g_mask2,
                self._g_e2,
                self._g_J2,
                self._g_Jl,
                self._g_ok,
            )
            if not self._g_ok.all():  # rotation error near π: Pinocchio's log6 / Jlog6
                for k in np.flatnonzero(~self._g_ok):
                    p, fid, _e = self._group[k]
                    M = oMf[fid].actInv(p._xd)
                    self._g_e2[k] = pin.log6(M).vector
                    Jk = (pin.Jlog6(M) @ self._g_Adi[k]) @ dJ
                    self._g_J[k] = Jk * self._g_mask[k]
            for k, dst in self._g_copy:
                dst[:] = self._g_J[k]
            for k, dst in self._g_ecopy:
                dst[:] = self._g_e2[k]
        elif self._group:
            oMf = data.oMf
            Jl = self._g_Jl
            for k, (p, fid, e) in enumerate(self._group):
                M = oMf[fid].actInv(p._xd)
                e[:] = pin.log6(M).vector
                Jl[k] = pin.Jlog6(M)
            np.matmul(Jl, self._g_Adi, out=self._g_A)
            np.dot(self._g_A_rows, data.J, out=self._g_J2)
            np.multiply(self._g_J, self._g_mask, out=self._g_J)
            for k, dst in self._g_copy:
                dst[:] = self._g_J[k]

    def _diagnose(self) -> str:
        return diagnose_singular(
            self.model,
            [p.name for p in self.ports],
            [J for _, _, J, _ in self._views],
            [p.B_c for p in self.ports],
            self.B_a,
        )

    def _metric_rhs(self) -> tuple[np.ndarray, np.ndarray]:
        """B = B_a + Jᵀ B_c J and rhs = Jᵀ (K e + B_c r) from the stacked arrays."""
        J = self.J
        if self._bdiag is not None:
            np.multiply(self._bdiag_sqrt, J, out=self._Js)
        else:
            np.dot(self._Bc_sqrt, J, out=self._Js)
        B = self._Js.T @ self._Js  # syrk
        B += self.B_a
        rhs = J.T @ (self._K_and_Bc @ self._e_and_r)  # Jᵀ (K e + B_c r)
        return B, rhs

    def closed_loop(self, q: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 6 at (q, t): (v_free, B) for the first-order plant (B: the closed-loop
        operator L, see docs/control.md)."""
        if self._loop is not None:
            return self._loop.closed_loop(q, t)
        if self._fused:  # compiled: kinematics, other ports, then one kernel call
            self._refresh_pose_targets()
            data = self.data
            pm = self.pm
            X = self._g_X
            if self._others:
                update_kinematics(pm, data, q, self._com)
                for p, e, J, r in self._others:
                    p.evaluate(data, q, t, e, J, r)
                oMf = data.oMf
                for k, (_p, fid, _e) in enumerate(self._group):
                    X[k] = oMf[fid].homogeneous
            else:  # only the group's frames are needed
                pin.computeJointJacobians(pm, data, q)
                ufp = pin.updateFramePlacement
                for k, (_p, fid, _e) in enumerate(self._group):
                    X[k] = ufp(pm, data, fid).homogeneous
            all_ok, status, B, v = self._nb.pose_group_metric_solve(
                X,
                self._g_Xd,
                self._g_Adi,
                data.J,
                self._g_mask2,
                self._g_e2,
                self._g_J2,
                self._g_Jl,
                self._g_ok,
                self.J,
                *self._sparsity,
                self._Bc_sqrt,
                self._K_and_Bc,
                self._e_and_r,
                self.B_a,
                COND_MAX,
                *self._tree,
                self._U,
                self._D,
                self._diag_gains,
            )
            if all_ok and status == 0:
                self.v_free, self.B = v, B
                self._factor = self._tree_factor
                return v, B
            self.evaluate(q, t)  # slow path: Pinocchio near π, named errors
            B, rhs = self._metric_rhs()
            v, c = cholesky_solve(B, rhs, self._diagnose)
            self.v_free, self.B = v, B
            self._factor = ("upper", c)
            return v, B
        self.evaluate(q, t)
        if self._nb is not None and self.M:
            status, B, v = self._nb.metric_solve(
                self.J,
                *self._sparsity,
                self._Bc_sqrt,
                self._K_and_Bc,
                self._e_and_r,
                self.B_a,
                COND_MAX,
                *self._tree,
                self._U,
                self._D,
                self._diag_gains,
            )
            if status == 0:
                self.v_free, self.B = v, B
                self._factor = self._tree_factor
                return v, B
            # otherwise the numpy path below names the culprits (or accepts a pessimistic
            # conditioning estimate)
        B, rhs = self._metric_rhs()
        v, c = cholesky_solve(B, rhs, self._diagnose)
        self.v_free, self.B = v, B
        self._factor = ("upper", c)
        return v, B

    def velocity(self, t: float, q: np.ndarray) -> np.ndarray:
        """The unconstrained first-order velocity field v_free(t, q)."""
        return self.closed_loop(q, t)[0]

    def _second_order_terms(self, q: np.ndarray, v: np.ndarray):
        A = mass_matrix(self.pm_dyn, self.data_dyn, q)
        nle = pin.nonLinearEffects(self.pm_dyn, self.data_dyn, q, v)
        self.A = A
        return A, nle

    def _constrain(self, q, v_free, B, t) -> np.ndarray:
        if self.constraints is None:
            self.solution = None
            return v_free
        if self._trusted and B is self.B and v_free is self.v_free:
            problem = self._problem  # the step's own problem, refilled (built by the step)
            problem.q, problem.v_free, problem.metric, problem.t = q, v_free, B, t
            problem.factor, problem.symmetric = self._factor, self._symmetric
            sol = self.constraints.solve_problem(problem)
        else:
            sol = self.constraints.solve(q, v_free, B, self.h, t)
        self.solution = sol
        return np.asarray(sol.v, dtype=float)

    def step(
        self, q: np.ndarray, t: float, v: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One control step from (t, q) [and the state velocity v for the second-order plant].

        Returns (q_next, v_applied): the velocity used over the step (first order: the
        constrained closed-loop velocity; second order: the new state velocity v_k+1).
        """
        q = self._check_q(q)
        h = self.h
        if not self.second_order:
            if self.integrator == "euler":
                v_free, B = self.closed_loop(q, t)
                if self.constraints is None:
                    self.solution = None
                    va = v_free
                else:
                    va = self._constrain(q, v_free, B, t)
                if self._loop is not None and self._loop.state_veto(q, va):
                    v_free, B = self.closed_loop(q, t)  # hook: the state changed the law
                    va = v_free if self.constraints is None else self._constrain(q, v_free, B, t)
                if self._loop is not None:
                    self._loop.advance_guides(va)
                    self._loop.advance_state(q, va)  # hook: a stateful architecture (tanks)
                return pin.integrate(self.pm, q, h * va), va
            if self._loop is not None and self._loop.coupling is not None:
                qn, v1, _ = self._loop.rkmk4_guided(q, t)
                return qn, v1
            v1 = self.velocity(t, q)
            qn, _ = rkmk4_step(
                self.pm,
                lambda tt, qq, _y: (self.velocity(tt, qq), None),
                t,
                q,
                h,
                None,
                k1=(v1, None),
            )
            return qn, v1
        if v is None:
            raise InvalidInputError("the second-order plant needs the state velocity v.")
        if self.integrator == "euler":
            vn = self.semi_implicit_velocity(q, v, t)
            vn = self._constrain(q, vn, self.B, t)
            return pin.integrate(self.pm, q, h * vn), vn
        qn, y = rkmk4_step(self.pm, self._second_order_field, t, q, h, np.array(v, dtype=float))
        return qn, y

    def _check_q(self, q: np.ndarray) -> np.ndarray:
        """q as given when it is a float array of shape (nq,), else a named ShapeError."""
        if type(q) is np.ndarray and q.shape == self._q_shape and q.dtype == np.float64:
            return q
        arr = np.asarray(q, dtype=float) if _numeric_like(q) else None
        if arr is None or arr.shape != self._q_shape:
            got = "a non-numeric value" if arr is None else f"shape {arr.shape}"
            raise ShapeError(
                f"ControlStep.step: q has {got}; model {self.model.name!r} needs a "
                f"configuration of shape ({self.pm.nq},) (nq = {self.pm.nq}, nv = {self.nv}): "
                "pass e.g. model.neutral() or a row of a previous trajectory's q."
            )
        return arr

    def semi_implicit_velocity(self, q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        """(A/h + B) v⁺ = A v/h − (C v + G) + Jᵀ(K e + B_c r); sets self.B = A/h + B."""
        self.evaluate(q, t)
        B, rhs = self._metric_rhs()
        A, nle = self._second_order_terms(q, v)
        B += A / self.h
        rhs += A @ v / self.h - nle
        vn, c = cholesky_solve(B, rhs, self._diagnose)
        self.v_free, self.B = vn, B
        self._factor = ("upper", c)
        return vn

    def acceleration(self, q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
        """v̇ = A⁻¹ (Γ − C v − G − B_a v), Γ = Jᵀ (K e + B_c (r − J v))."""
        self.evaluate(q, t)
        B, rhs = self._metric_rhs()
        A, nle = self._second_order_terms(q, v)
        tau = rhs - B @ v - nle
        a, _ = cholesky_solve(A, tau, lambda: "The mass matrix A(q) is singular. ")
        return a

    def _second_order_field(self, t, q, y):
        v = y[: self.nv]
        return v, np.concatenate([self.acceleration(q, v, t), y[self.nv :] * 0.0])

    # -- energy terms -------------------------------------------------------------------------
    def port_terms(self, v: np.ndarray) -> dict[str, np.ndarray]:
        """Per-port W, V = J v, supplied Wᵀr, port power WᵀV, D_Bc, stored S and D_Ba for the
        arrays of the last :meth:`evaluate` and velocity v."""
        V = self.J @ v
        rel = self.r - V
        Bc_rel = self._bdiag * rel if self._bdiag is not None else self.Bc @ rel
        ke = self._kdiag * self.e if self._kdiag is not None else self.K @ self.e
        W = ke + Bc_rel
        starts = self.offsets[:-1]
        if self.M:
            red = np.add.reduceat(
                np.stack([W * self.r, W * V, rel * Bc_rel, 0.5 * self.e * ke]), starts, axis=1
            )
        else:
            red = np.zeros((4, 0))
        return {
            "W": W,
            "V": V,
            "supplied": red[0],
            "port_power": red[1],
            "D_Bc": red[2],
            "stored": red[3],
            "D_Ba": float(v @ self.B_a @ v),
        }


class _GeneralLoop:
    """The closed loop of any architecture, internal potential and virtual mechanisms
    (docs/control.md, "The one step").

    With the port maps N_j of the architecture (``v = Σ_j N_j W_j + v_int``) and the port law
    ``W_j = K_j e_j + B_c,j (r_j − J_j v)``, the first-order plant ``B_a v = Γ + J_cᵀλ`` closes
    as ``L v = b + J_cᵀλ`` with

        L = B_a + Σ_j B_a N_j B_c,j J_j,     b = Σ_j B_a N_j (K_j e_j + B_c,j r_j) + Γ_int,

    ``Γ_int = Γ_arch(W = 0; ∂U/∂q)``.  For plain port maps (B_a N_j = J_jᵀ) L = B_a + JᵀB_cJ is
    symmetric positive definite (Cholesky; the constraint stage solves a QP); otherwise L is
    LU-factored and the stage solves the LCP with the non-symmetric Delassus J_c L⁻¹ J_cᵀ.
    Engaged guides add their symmetric blocks to L and b by Schur complement
    (:class:`manikin.control.guides.GuideCoupling`).
    """

    def __init__(self, step, architecture, potential, guides, implicit_springs):
        self.step = step
        # hook: a stateful architecture (manikin.control.tanks) runs on its own copy, one per step
        self.stateful = hasattr(architecture, "begin_run")
        if self.stateful:
            architecture = architecture.begin_run()
        self.arch = architecture
        self.potential = potential
        self.symmetric = bool(architecture.plain_port_maps)
        self.port_jacobians = [J for _, _, J, _ in step._views]
        self.zero_wrenches = [np.zeros(d) for d in step.dims]
        self.gamma_int = np.zeros(step.nv)
        self._state_powers = None  # (q, v, powers) of the last state_veto, reused once
        # T = B_a N (nv × M, Γ = T W) of the last closed loop of a non-symmetric architecture,
        # and the step's evaluation it belongs to (architecture_powers reuses it)
        self.torque_map: np.ndarray | None = None
        self._torque_map_of = -1
        self._compiled_map = _compiled_priority(step, architecture)
        self._compiled_lcp = step._nb is not None  # the stage's compiled non-symmetric LCP
        self.coupling = None
        if guides:
            from manikin.control.guides import GuideCoupling

            # RKMK4 integrates the continuous-time springs (the linearly implicit ones are an
            # Euler device)
            implicit = implicit_springs and step.integrator == "euler"
            self.coupling = GuideCoupling(step, guides, implicit)

    @classmethod
    def make(cls, step, architecture, potential, guides, implicit_springs):
        """None for the plain sum without potential and guides (the fast paths), else the
        general loop, after checking that the combination is supported."""
        from manikin.control.architectures import Architecture, PlainSum

        guides = list(guides or ())
        if architecture is None:
            architecture = PlainSum()
        if not isinstance(architecture, Architecture):
            raise InvalidInputError(
                f"architecture must be a manikin.control.architectures.Architecture (PlainSum, "
                f"Prioritized, ProjectedPotential, ExtendedProjection), got "
                f"{type(architecture).__name__}."
            )
        if type(architecture) is PlainSum and potential is None and not guides:
            return None
        _check_general_combination(step, architecture, potential, guides)
        return cls(step, architecture, potential, guides, implicit_springs)

    # -- the closed loop ----------------------------------------------------------------------
    def closed_loop(self, q: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(v_free, L) at (q, t); sets the step's v_free, B (= L), factor and symmetry."""
        step = self.step
        step.evaluate(q, t)
        L, rhs = self._operator(q)
        if self.coupling is not None:
            self.coupling.add_blocks(L, rhs, t)
        if self.symmetric:
            if self.coupling is not None:
                L = 0.5 * (L + L.T)
            v, c = cholesky_solve(L, rhs, step._diagnose)
            # compiled step: no factor, so that a ConstraintStage takes its compiled active-set
            # path (it factors L along the chain itself); numpy: the Cholesky factor for the QP
            step._factor = None if step._nb is not None else ("upper", c)
        else:
            v, lu = _lu_solve(L, rhs, self.arch.name)
            # the 4th entry: the stage may take its compiled LCP path (accel of the step)
            step._factor = ("lu", *lu, self._compiled_lcp)
        step.v_free, step.B, step._symmetric = v, L, self.symmetric
        return v, L

    def _operator(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(L, b) of the class docstring from the stacked port arrays at q."""
        step = self.step
        if self.potential is not None:
            grad = np.asarray(self.potential.gradient(q), dtype=float)
            self.gamma_int = self.arch.torque(
                self.port_jacobians, self.zero_wrenches, step.B_a, grad
            )
        if not step.M:
            return step.B_a.copy(), self.gamma_int.copy()
        if self.symmetric:
            L, rhs = step._metric_rhs()
        else:
            L, rhs = self._nonsymmetric_operator()
        if self.potential is not None:
            rhs = rhs + self.gamma_int
        return L, rhs

    def _nonsymmetric_operator(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, b) of a non-symmetric architecture from its torque map T = B_a N (nv × M):
        ``L = B_a + T B_c J``, ``b = T (K e + B_c r)``.  A strict priority on the compiled path
        builds each level's projector once and T = Π_prevᵀ Jᵀ directly
        (:func:`manikin._kernels.step.prioritized_torque_map`); otherwise T = B_a N from the
        architecture's port maps."""
        step = self.step
        T = None
        if self._compiled_map is not None:
            rows, ptr, Lba, dynamic, damping = self._compiled_map
            T = np.empty((step.nv, step.M))
            if step._nb.prioritized_torque_map(step.J, rows, ptr, Lba, dynamic, damping, T):
                L = np.empty((step.nv, step.nv))
                rhs = np.empty(step.nv)
                step._nb.general_operator(
                    T, step.J, step.Bc, step._K_and_Bc, step._e_and_r, step.B_a, L, rhs
                )
            else:  # a singular task matrix: the numpy path names the ports
                T = None
        if T is None:
            N = np.hstack(self.arch.port_maps(self.port_jacobians, step.B_a))
            T = step.B_a @ N  # nv × M: Γ = Σ_j (B_a N_j) W_j
            L = step.B_a + T @ (step.Bc @ step.J)
            rhs = T @ (step._K_and_Bc @ step._e_and_r)
        self.torque_map, self._torque_map_of = T, step._evaluations
        return L, rhs

    def rkmk4_guided(self, q, t, energies=None, powers=None):
        """One RKMK4 step of the manikin and the guides' mechanisms together, on the product
        group (q, s_1, …) (``pin.appendModel``): every Runge–Kutta stage evaluates the coupled
        system at its own (q, s).  ``energies`` (Euclidean) are carried with the integrand
        ``powers(q, v)``.  Returns (q⁺, v at the step's start, energies⁺); the guides' s are
        advanced in place.  (The guides' springs are the continuous-time ones here: the
        linearly implicit correction is an Euler device.)"""
        step, coupling = self.step, self.coupling
        guides = coupling.guides
        v1, _ = step.closed_loop(q, t)  # projects a newly engaged guide's s
        x0 = np.concatenate([q] + [g.s for g in guides])
        z1 = None if powers is None else powers(q, v1)
        k1 = (self._product_velocity(v1), z1)

        def field(tt, x, y):
            qq = self._split(x)
            vv, _ = step.closed_loop(qq, tt)
            return self._product_velocity(vv), (None if powers is None else powers(qq, vv))

        x1, y1 = rkmk4_step(self._product_model(), field, t, x0, step.h, energies, k1=k1)
        q1 = self._split(x1)
        step.sdots = coupling.mechanism_velocities(v1)
        return q1, v1, y1

    def _product_velocity(self, v: np.ndarray) -> np.ndarray:
        sd = self.coupling.mechanism_velocities(v)
        parts = [v] + [
            np.zeros(g.ns) if d is None else d
            for g, d in zip(self.coupling.guides, sd, strict=True)
        ]
        return np.concatenate(parts)

    def _split(self, x: np.ndarray) -> np.ndarray:
        """q of the product configuration x; sets every guide's s from x."""
        nq = self.step.pm.nq
        a = nq
        for g in self.coupling.guides:
            g.s = x[a : a + g.nqs].copy()
            a += g.nqs
        return x[:nq].copy()

    def _product_model(self):
        if getattr(self, "_product", None) is None:
            pm = self.step.pm
            for g in self.coupling.guides:
                pm = pin.appendModel(pm, g.mech, 0, pin.SE3.Identity())
            self._product = pm
        return self._product

    def advance_guides(self, v: np.ndarray) -> None:
        """ṡ of every engaged guide from the applied v, then s ⊕ h ṡ (in place)."""
        if self.coupling is not None:
            self.step.sdots = self.coupling.mechanism_velocities(v)
            self.coupling.advance(self.step.sdots)

    def state_veto(self, q: np.ndarray, v: np.ndarray) -> bool:
        """Hook for a stateful architecture: True when, at the applied v, the step would
        overdraw its state (an energy tank below 0) and the architecture changed its law for
        this step (the caller then closes the loop again)."""
        if not self.stateful:
            return False
        terms = self.step.port_terms(v)
        powers = self.architecture_powers(q, v, terms["W"])
        vetoed = bool(self.arch.state_veto(powers[0], terms, self.step.h))
        # at the applied v these powers are the step's: advance_state / the recording reuse them
        self._state_powers = None if vetoed else (q, v, powers)
        return vetoed

    def advance_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Hook for a stateful architecture (:mod:`manikin.control.tanks`): its state's Euler step
        from this step's P_arch and dissipation at the applied v (ControlStep.step; the
        recording loop of :func:`simulate` uses the recorded powers instead)."""
        if self.stateful:
            terms = self.step.port_terms(v)
            p_arch = self.architecture_powers(q, v, terms["W"])[0]
            self.arch.state_record(p_arch, terms, self.step.h)
            self.arch.state_advance(self.step.h)

    # -- energy channels ----------------------------------------------------------------------
    def architecture_powers(self, q: np.ndarray, v: np.ndarray, W: np.ndarray) -> np.ndarray:
        """[P_arch, P_internal, U_internal] at the last evaluation and velocity v:
        ``P_arch = Σ_i W_iᵀ J_i v − vᵀ Γ_arch(W)`` (0 for the plain sum), ``P_internal = vᵀ
        Γ_int`` the power the internal potential's channel delivers, ``U_internal = α U(q)``.
        Γ_arch = T W with the torque map T of this evaluation's closed loop for a non-symmetric
        architecture (its projectors are built once per step), else from ``arch.torque``
        (tests/test_one_step.py checks T W against ``arch.torque``)."""
        c = self._state_powers
        if c is not None and c[0] is q and c[1] is v:  # computed by state_veto at this (q, v)
            return c[2]
        step = self.step
        p_arch = 0.0
        if step.M:
            if self.torque_map is not None and self._torque_map_of == step._evaluations:
                tau = self.torque_map @ W
            else:
                Ws = [W[a:b] for a, b in zip(step.offsets[:-1], step.offsets[1:], strict=True)]
                tau = self.arch.torque(self.port_jacobians, Ws, step.B_a)
            p_arch = float(W @ (step.J @ v)) - float(v @ tau)
        p_int, u_int = 0.0, 0.0
        if self.potential is not None:
            p_int = float(v @ self.gamma_int)
            u_int = self.arch.alpha * float(self.potential.value(q))
        return np.array([p_arch, p_int, u_int])


def _check_general_combination(step, architecture, potential, guides) -> None:
    """Refuse, with the reason, the combinations the general loop does not support."""
    from manikin.control.architectures import Architecture

    name = type(architecture).__name__
    if hasattr(architecture, "begin_run") and step.integrator != "euler":
        raise InvalidInputError(
            f"{name} carries a state (an energy tank) integrated with the step's Euler rule; "
            "use integrator='euler'."
        )
    if step.second_order:
        raise InvalidInputError(
            f"{name} / potential / guides need the first-order plant (B_a v = Γ); use "
            "plant='first' (the second-order plant runs the plain sum only)."
        )
    if potential is not None:
        if not (hasattr(potential, "gradient") and hasattr(potential, "value")):
            raise InvalidInputError(
                "potential must be a manikin.control.potentials.Potential (value(q), gradient(q))."
            )
        if type(architecture).internal_map is Architecture.internal_map:
            raise InvalidInputError(
                f"{name} has no internal potential channel; use PlainSum, ProjectedPotential "
                "or ExtendedProjection with potential=, or drop the potential."
            )
        if not step.M:
            raise InvalidInputError("an internal potential needs at least one port.")
    if not architecture.plain_port_maps:
        if guides:
            raise InvalidInputError(
                f"guides with {name}: the virtual mechanisms couple to the manikin as physical "
                "springs (a symmetric, passive block system whose Schur complement is the "
                "metric); a prioritised architecture's closed loop is non-symmetric and "
                "would project the link wrench as a task, which breaks that passivity "
                "argument. Use PlainSum / ProjectedPotential / ExtendedProjection with guides."
            )
        if step.constraints is not None and not isinstance(step.constraints, ConstraintStage):
            raise InvalidInputError(
                f"{name} gives a non-symmetric closed loop: its constraints need a "
                "manikin.constraints.stage.ConstraintStage (the LCP of solve_problem), not "
                f"{type(step.constraints).__name__}."
            )


def _compiled_priority(step: ControlStep, architecture: Any) -> tuple | None:
    """The compiled torque map's inputs for a strict priority (:class:`Prioritized`, exact
    type) on a step with numba and ports: (J's rows level by level, the levels' offsets in
    them, B_a's lower Cholesky factor, dynamic projector?, damping), or None (numpy path; also
    when the levels or B_a are invalid: the numpy path raises the named error at the step)."""
    from manikin.control.architectures import Prioritized, _check_levels

    if step._nb is None or type(architecture) is not Prioritized or not step.M:
        return None
    try:
        levels = _check_levels(architecture.levels, len(step.ports))
        architecture._metric(step.B_a, step.nv)  # B_a symmetric positive definite
    except ManikinError:
        return None
    off = step.offsets
    rows = [r for lvl in levels for i in lvl for r in range(int(off[i]), int(off[i + 1]))]
    ptr = np.cumsum([0] + [int(sum(off[i + 1] - off[i] for i in lvl)) for lvl in levels])
    Lba = np.linalg.cholesky(step.B_a)
    dynamic = architecture.projector == "dynamic"
    return (np.array(rows, np.int64), ptr.astype(np.int64), Lba, dynamic, architecture.damping)


def _lu_solve(L: np.ndarray, rhs: np.ndarray, what: str) -> tuple[np.ndarray, tuple]:
    """Solve L v = rhs by LU (LAPACK getrf/getrs); SingularClosedLoopError below a reciprocal
    condition of 1e-12, InvalidInputError when L or rhs holds NaN or inf."""
    from scipy.linalg.lapack import dgecon, dgetrf, dgetrs

    lu, piv, info = dgetrf(L)
    v = None
    rcond = 0.0
    if info == 0:
        rcond, _ = dgecon(lu, np.abs(L).sum(axis=0).max(), norm="1")
        v, _ = dgetrs(lu, piv, rhs)
    if v is None or not (math.isfinite(float(v @ v)) and rcond > 1e-12):
        if not (np.isfinite(L).all() and np.isfinite(rhs).all()):
            raise InvalidInputError(
                f"the closed loop of {what} holds NaN or inf; check q, the targets and the gains."
            )
        raise SingularClosedLoopError(
            f"the closed loop of {what} is singular (reciprocal condition {rcond:.2e}); add "
            "joint damping B_a or port damping B_c, or damping to the projectors."
        )
    return v, (lu, piv)


def _record_hooks(constraints: Any) -> list:
    """``record(q) -> dict[str, array]`` of the constraint stage's row providers (``contacts``
    and ``extra``; also through a wrapper's ``inner`` / ``stage``), collected by
    :func:`simulate` into trajectory channels (one row per recorded sample)."""
    st = constraints
    for attr in ("inner", "stage"):
        if st is not None and not hasattr(st, "extra") and hasattr(st, attr):
            st = getattr(st, attr)
    provs = [getattr(st, "contacts", None), *list(getattr(st, "extra", None) or ())]
    return [p.record for p in provs if p is not None and callable(getattr(p, "record", None))]


_ = FirstOrderPlant
