"""Constraint stage: joint limits and contacts as a velocity-level LCP solved as a QP.

Each unilateral constraint k contributes a gap ``φ_k`` (rad or m; ≥ 0 when satisfied) and a row
``J_k`` (1 × nv) with ``dφ_k/dt ≈ J_k v``.  Over a step h the constraint stage solves

.. math::

    0 \\le \\lambda \\perp J_c v + \\tilde\\varphi/h \\ge 0, \\qquad B v = B v_f + J_c^\\top\\lambda

(``v_f`` the unconstrained velocity of eq. 6, B its closed-loop metric) as the equivalent QP
``min ½(v − v_f)ᵀB(v − v_f) s.t. J_c v ≥ −φ̃/h`` (:mod:`manikin.constraints.qp`), where
``φ̃_k = φ_k`` when ``φ_k ≥ 0`` and ``φ̃_k = γ φ_k`` when ``φ_k < 0`` (γ = ``stabilisation``).
The constraint forces λ act on the plant through ``Γ_c = J_cᵀλ``; their power
``λᵀ J_c v = −λᵀ φ̃/h`` is ≤ 0 (the stage is passive) while every φ ≥ 0, and is positive —
energy *injected* to push a penetration out — only on rows with φ < 0, at most ``γ λᵀ|φ|/h``.
:class:`ConstraintSolution` reports both (``power``, ``injected_power``) so that the energy
balance can account for them.  See ``docs/constraints.md`` for the derivation.

Row providers
-------------
* :class:`JointLimits` — one row per bound of every one-coordinate joint with finite limits
  (revolute, prismatic; continuous joints and multi-DOF joints are skipped):
  ``φ = q − q_lo`` with row ``+e_i`` and ``φ = q_hi − q`` with row ``−e_i``.  Rows far from
  their bound (``φ ≥ margin`` and still ``≥ margin`` after a free step) are not added.
* :class:`Contacts` — wraps a :class:`manikin.scene.collision.CollisionChecker` (or any object with
  ``distances(q)`` and ``normal_jacobian(q, d)``): φ the signed distances of the pairs closer
  than the activation distance, rows their normal Jacobians.

Any object with a ``rows(q, v_free, h) -> ConstraintRows`` method can be passed in ``extra``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import isfinite as _isfinite
from time import perf_counter as _perf_counter
from typing import Any, Protocol

import numpy as np

from manikin.constraints.qp import PROXSUITE, QPSolution, VelocityQP, check_solver, residuals
from manikin.errors import InfeasibleMovementError, InfeasibleMovementWarning, InvalidInputError


@dataclass
class ConstraintRows:
    """A block of unilateral constraints ``J v ≥ −φ/h``: rows J (m, nv), gaps φ (m,), names."""

    J: np.ndarray
    phi: np.ndarray
    names: list[str]
    min_distance: float = float("nan")

    @staticmethod
    def empty(nv: int) -> ConstraintRows:
        """No rows."""
        return ConstraintRows(np.zeros((0, nv)), np.zeros(0), [])

    @property
    def m(self) -> int:
        """Number of rows."""
        return int(self.phi.shape[0])


class RowProvider(Protocol):
    """Anything that yields constraint rows for a configuration."""

    def rows(self, q: np.ndarray, v_free: np.ndarray, h: float) -> ConstraintRows: ...


def _pin_model(model: Any):
    """The :class:`pinocchio.Model` of a :class:`manikin.Model` (or the model itself)."""
    import pinocchio as pin

    pm = getattr(model, "model", model)
    if not isinstance(pm, pin.Model):
        raise InvalidInputError(
            f"expected a manikin.Model or a pinocchio.Model, got {type(model).__name__}; "
            "load one with manikin.load_model."
        )
    return pm


class JointLimits:
    """Position limits ``q_lo ≤ q ≤ q_hi`` of the one-coordinate joints, as unilateral rows.

    For a joint with configuration index i_q and velocity index i_v (nq = nv = 1), the lower
    bound gives ``φ = q[i_q] − q_lo`` (rad or m) with row ``+e_{i_v}`` and the upper bound
    ``φ = q_hi − q[i_q]`` with row ``−e_{i_v}``; both satisfy ``dφ/dt = row · v`` exactly.

    Parameters
    ----------
    model:
        A :class:`manikin.Model` or a :class:`pinocchio.Model`.
    margin:
        Activation margin (rad or m): a bound contributes a row only if ``φ < margin`` or the
        free step would bring it there (``φ + h·row·v_f < margin``), so far-away joints add no
        rows.  ``margin=np.inf`` keeps every row.
    joints:
        Names of the joints to limit (default: all one-coordinate joints with finite limits).
        Limits with ``|value| ≥ 1e10`` (URDF "unbounded") are treated as absent.
    """

    def __init__(
        self, model: Any, *, margin: float = 0.05, joints: Sequence[str] | None = None
    ) -> None:
        pm = _pin_model(model)
        if not (np.isfinite(margin) or margin == np.inf) or margin < 0:
            raise InvalidInputError(f"margin must be ≥ 0 (rad or m), got {margin!r}.")
        self.margin = float(margin)
        self.nv = pm.nv
        self.nq = pm.nq
        lo_all = np.asarray(pm.lowerPositionLimit, float)
        hi_all = np.asarray(pm.upperPositionLimit, float)
        wanted = None if joints is None else set(joints)
        if wanted is not None:
            unknown = sorted(wanted - set(pm.names))
            if unknown:
                raise InvalidInputError(
                    f"JointLimits: the model has no joint(s) {unknown}; joints: {list(pm.names)}"
                )
        iq, iv, lo, hi, names = [], [], [], [], []
        for jid in range(1, pm.njoints):
            j = pm.joints[jid]
            name = pm.names[jid]
            if wanted is not None and name not in wanted:
                continue
            if j.nq != 1 or j.nv != 1:  # continuous (cos, sin), spherical, free flyer, planar…
                continue
            a, b = lo_all[j.idx_q], hi_all[j.idx_q]
            fin_a = np.isfinite(a) and abs(a) < 1e10
            fin_b = np.isfinite(b) and abs(b) < 1e10
            if not (fin_a or fin_b):
                continue
            iq.append(j.idx_q)
            iv.append(j.idx_v)
            lo.append(a if fin_a else -np.inf)
            hi.append(b if fin_b else np.inf)
            names.append(name)
        self.joint_names: list[str] = names
        self.idx_q = np.array(iq, dtype=int)
        self.idx_v = np.array(iv, dtype=int)
        self.lower = np.array(lo, dtype=float)
        self.upper = np.array(hi, dtype=float)
        # stacked candidate rows: lower bounds then upper bounds
        self._sign = np.concatenate([np.ones(len(iq)), -np.ones(len(iq))])
        self._iv = np.concatenate([self.idx_v, self.idx_v])
        self._names = [f"joint_limit:{n}:lower" for n in names] + [
            f"joint_limit:{n}:upper" for n in names
        ]
        self._finite = np.concatenate([np.isfinite(self.lower), np.isfinite(self.upper)])
        # per-call constants (hot path): φ = sign·q[iq2] − bound, candidate rows sign·e_iv
        self._iq2 = np.concatenate([self.idx_q, self.idx_q])
        self._bound = np.concatenate([self.lower, -self.upper])
        self._rows_all = np.zeros((self._iv.size, self.nv))
        self._rows_all[np.arange(self._iv.size), self._iv] = self._sign

    def gaps(self, q: np.ndarray) -> np.ndarray:
        """All candidate gaps φ (2·n_joints,): lower bounds then upper bounds (rad or m)."""
        return self._sign * np.asarray(q, float)[self._iq2] - self._bound

    def violation(self, q: np.ndarray) -> float:
        """Largest distance past a limit, ``max(0, −min φ)`` (rad or m); 0 when inside."""
        g = self.gaps(q)
        g = g[self._finite]
        return float(max(0.0, -np.min(g, initial=np.inf)))

    def rows(
        self, q: np.ndarray, v_free: np.ndarray | None = None, h: float = 0.0
    ) -> ConstraintRows:
        """Rows of the bounds within the activation margin (see class docstring)."""
        phi = self.gaps(q)  # +inf for absent bounds: never "near"
        near = phi < self.margin
        if v_free is not None and h > 0:
            rate = self._sign * np.asarray(v_free, float)[self._iv]
            near |= (phi + h * rate) < self.margin
        idx = np.flatnonzero(near)
        return ConstraintRows(self._rows_all[idx], phi[idx], [self._names[i] for i in idx])


class Contacts:
    """Robot–scene and self-collision contacts from a collision checker, as unilateral rows.

    ``checker`` is a :class:`manikin.scene.collision.CollisionChecker` or any object with
    ``distances(q) -> d`` (``d.names``: list of pair names, ``d.distance``: signed distances in
    m, ≥ 0 when apart) and ``normal_jacobian(q, d) -> (n, nv)`` (row k · v ≈ dφ_k/dt).
    Pairs with ``distance ≤ activation_distance`` become rows ``contact:<pair>``;
    ``min_distance`` is the smallest distance the checker returned (``inf`` when it reported no
    pair, i.e. everything is farther than the activation distance).
    """

    def __init__(self, checker: Any, *, activation_distance: float | None = None) -> None:
        if not (hasattr(checker, "distances") and hasattr(checker, "normal_jacobian")):
            raise InvalidInputError(
                "Contacts needs a checker with distances(q) and normal_jacobian(q, d) methods, "
                f"got {type(checker).__name__}; build one with Contacts.from_scene(model, scene)."
            )
        if activation_distance is None:
            activation_distance = float(getattr(checker, "activation_distance", np.inf))
        if not activation_distance >= 0:
            raise InvalidInputError(
                f"activation_distance must be ≥ 0 (m), got {activation_distance!r} (0: only "
                "touching or penetrating pairs become rows)."
            )
        self.checker = checker
        self.activation_distance = float(activation_distance)
        import inspect

        try:
            params = inspect.signature(checker.distances).parameters
        except (TypeError, ValueError):
            params = {}
        self._pass_distance = "activation_distance" in params
        from manikin.scene.collision import CollisionChecker

        self._is_checker = isinstance(checker, CollisionChecker)
        self._cnames: dict[int, str] = {}

    def _rows_with_data(
        self, q: np.ndarray, v_free: np.ndarray | None, data: Any
    ) -> tuple[ConstraintRows, np.ndarray]:
        """:meth:`rows` for a CollisionChecker with the caller's kinematics (trusted q), and
        the rows' pair indices (into ``checker.pair_names``)."""
        ch = self.checker
        d = ch.distances(q, activation_distance=self.activation_distance, data=data)
        dist = d.distance
        n = dist.size
        if n == 0:
            nv = int(np.asarray(v_free).size) if v_free is not None else ch._pm.nv
            return ConstraintRows(np.zeros((0, nv)), dist, [], float("inf")), d.pair
        min_d = float(dist.min())
        J = ch.normal_jacobian(q, d, data, jacobians_computed=True)
        cn = self._cnames
        names = []
        for k, nm in zip(d.pair.tolist(), d.names, strict=True):
            s = cn.get(k)
            if s is None:
                s = cn[k] = f"contact:{nm}"
            names.append(s)
        return ConstraintRows(J, dist, names, min_d), d.pair

    @classmethod
    def from_scene(
        cls,
        model: Any,
        scene: Any,
        *,
        self_collision: bool = True,
        activation_distance: float = 0.05,
    ) -> Contacts:
        """Build the :class:`manikin.scene.collision.CollisionChecker` and wrap it."""
        from manikin.scene.collision import CollisionChecker

        checker = CollisionChecker(
            model, scene, self_collision=self_collision, activation_distance=activation_distance
        )
        return cls(checker, activation_distance=activation_distance)

    def rows(
        self,
        q: np.ndarray,
        v_free: np.ndarray | None = None,
        h: float = 0.0,
        *,
        data: Any = None,
    ) -> ConstraintRows:
        """Rows of the pairs within the activation distance.

        ``data``: a ``pinocchio.Data`` whose joint Jacobians ``data.J`` (and placements) were
        computed at ``q`` by ``pin.computeJointJacobians`` (as :class:`ControlStep` does); a
        :class:`manikin.scene.collision.CollisionChecker` then reuses them instead of recomputing.
        """
        if data is not None and self._is_checker:
            return self._rows_with_data(q, v_free, data)[0]
        if self._pass_distance:
            d = self.checker.distances(q, activation_distance=self.activation_distance)
        else:
            d = self.checker.distances(q)
        dist = np.asarray(d.distance, float).reshape(-1)
        names = list(d.names)
        min_d = float(np.min(dist)) if dist.size else float("inf")
        if dist.size == 0:
            nv = int(np.asarray(v_free).size) if v_free is not None else 0
            return ConstraintRows(np.zeros((0, nv)), dist, [], min_d)
        J = np.asarray(self.checker.normal_jacobian(q, d), float)
        if J.ndim != 2 or J.shape[0] != dist.size:
            raise InvalidInputError(
                f"collision checker returned a normal Jacobian of shape {J.shape}; expected "
                f"({dist.size}, nv), one row per pair."
            )
        keep = np.flatnonzero(dist <= self.activation_distance)
        return ConstraintRows(J[keep], dist[keep], [f"contact:{names[i]}" for i in keep], min_d)


@dataclass
class ConstraintSolution:
    """Outcome of one constraint-stage solve (v, forces, diagnostics).

    Attributes
    ----------
    v:
        Constrained velocity (nv,).
    lam:
        Constraint forces λ ≥ 0 (m,), with ``B v = B v_f + J_cᵀ λ``.
    J_c:
        Constraint rows (m, nv).
    phi:
        Gaps φ (m,) in rad or m (negative = violated / penetrating).
    names:
        Row names: ``joint_limit:<joint>:lower|upper``, ``contact:<pair>``, or the provider's.
    active:
        Rows holding with equality.
    complementarity:
        ``‖min(λ, J_c v + φ̃/h)‖∞`` (φ̃ the stabilised gaps actually imposed).
    status:
        ``"optimal"``, ``"infeasible"``, ``"max_iter"``, ``"undecided"`` or ``"error"``
        (:data:`manikin.constraints.qp.STATUSES`; only ``"optimal"`` is a checked solution).
    iterations, solve_time_s:
        QP iterations (0 on the fast path) and wall time of the whole stage (s).
    solved_qp:
        False on the fast path (the free velocity violated nothing, no QP solved).
    min_distance:
        Smallest contact distance seen by the contact provider (m): nan without a contact
        provider, inf when no pair is within its activation distance.
    rhs:
        The imposed lower bounds ``−φ̃/h`` (m,).
    power:
        ``λᵀ J_c v`` (W): power the constraint forces put into the plant; ≤ 0 when every φ ≥ 0.
    injected_power:
        Part of ``power`` from rows with φ < 0 (≥ 0 up to round-off): energy pushed in to undo
        penetration / limit violation, bounded by ``stabilisation``.
    conflicts:
        For infeasible sets, the groups of conflicting row names (Farkas certificate).
    """

    v: np.ndarray
    lam: np.ndarray
    J_c: np.ndarray
    phi: np.ndarray
    names: list[str]
    active: np.ndarray
    complementarity: float
    status: str
    iterations: int
    solve_time_s: float
    solved_qp: bool
    min_distance: float = float("nan")
    rhs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    power: float = 0.0
    injected_power: float = 0.0
    primal_residual: float = 0.0
    dual_residual: float = 0.0
    solver: str = ""
    t: float = 0.0
    conflicts: list[list[str]] = field(default_factory=list)

    @property
    def m(self) -> int:
        """Number of constraint rows considered this step."""
        return int(self.phi.shape[0])

    def force(self, name: str) -> float:
        """λ of the row called ``name`` (0 if the row was not part of this step)."""
        try:
            return float(self.lam[self.names.index(name)])
        except ValueError:
            return 0.0


def _solution_names(self: ConstraintSolution) -> list[str]:
    d = self.__dict__
    names = d["_names"]
    if names is None:  # built on first access from the stage's row keys
        src, idx, tail = d.pop("_names_src")
        names = [src[i] for i in idx.tolist()]
        if tail:
            names += tail
        d["_names"] = names
    return names


def _set_solution_names(self: ConstraintSolution, names: list[str]) -> None:
    d = self.__dict__
    d["_names"] = names
    d.pop("_names_src", None)


# ``names`` is a dataclass field (in __init__, __repr__, __eq__, fields()); the compiled
# trusted step of ConstraintStage leaves it to be built from the row keys when first read.
ConstraintSolution.names = property(  # type: ignore[assignment]
    _solution_names, _set_solution_names, doc="Row names (see the class docstring)."
)
_new_solution = object.__new__


def farkas_conflicts(
    J: np.ndarray,
    b: np.ndarray,
    names: Sequence[str],
    *,
    tol: float = 1e-9,
    max_groups: int = 3,
) -> list[tuple[list[str], np.ndarray, float]]:
    """Groups of rows of ``J v ≥ b`` that cannot hold together (Farkas certificates).

    ``J v ≥ b`` has no solution iff some ``y ≥ 0`` has ``Jᵀ y = 0`` and ``bᵀ y > 0``.  The LP
    ``max bᵀy s.t. Jᵀy = 0, Σy = 1, y ≥ 0`` (HiGHS simplex, so y is a sparse vertex) finds one;
    the rows with ``y_k > 0`` are the conflict, ``bᵀy`` its size (m/s: the velocity mismatch).
    Up to ``max_groups`` further conflicts are found by removing the rows found and repeating.
    Returns ``[(names, y, value), …]``, empty when the set is feasible.
    """
    from scipy.optimize import linprog

    J = np.asarray(J, float)
    b = np.asarray(b, float)
    remaining = np.arange(J.shape[0])
    out: list[tuple[list[str], np.ndarray, float]] = []
    scale = max(1.0, float(np.max(np.abs(b), initial=0.0)))
    while remaining.size >= 1 and len(out) < max_groups:
        Jr, br = J[remaining], b[remaining]
        A_eq = np.vstack([Jr.T, np.ones((1, remaining.size))])
        b_eq = np.concatenate([np.zeros(J.shape[1]), [1.0]])
        res = linprog(-br, A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs-ds")
        if res.status != 0 or -res.fun <= tol * scale:
            break
        y = np.asarray(res.x)
        sel = y > 1e-9
        idx = remaining[sel]
        out.append(([names[i] for i in idx], y[sel], float(-res.fun)))
        remaining = remaining[~sel]
    return out


_KERNELS: list = []


def _compiled():
    """The numba kernels module (imported once; only called when numba is installed)."""
    if not _KERNELS:
        from manikin._kernels import step as _kernels

        _KERNELS.append(_kernels)
    return _KERNELS[0]


def _validated_inputs(q, v_free, B, h, t, nq, nv, symmetric):
    """Shapes, finiteness and (``symmetric``) symmetry of one stage input; B symmetrised when
    within round-off of symmetric.  Raises :class:`InvalidInputError` naming the culprit."""
    from manikin.errors import check_finite

    q = np.asarray(q, dtype=float)
    v_free = np.asarray(v_free, dtype=float)
    B = np.asarray(B, dtype=float)
    if nq is not None and q.shape != (nq,):
        raise InvalidInputError(f"q has shape {q.shape}; expected ({nq},) (nq).")
    if q.ndim != 1:
        raise InvalidInputError(f"q has shape {q.shape}; expected a configuration (nq,).")
    if nv is not None and v_free.shape != (nv,):
        raise InvalidInputError(f"v_free has shape {v_free.shape}; expected ({nv},) (nv).")
    if v_free.ndim != 1:
        raise InvalidInputError(f"v_free has shape {v_free.shape}; expected (nv,).")
    nv = v_free.shape[0]
    if B.shape != (nv, nv):
        raise InvalidInputError(
            f"B has shape {B.shape}; expected ({nv}, {nv}) (nv × nv closed-loop metric of eq. 6)."
        )
    if not (isinstance(h, int | float | np.floating | np.integer) and np.isfinite(h) and h > 0):
        raise InvalidInputError(f"time step h must be a finite number > 0 (s), got {h!r}.")
    if not np.isfinite(t):
        raise InvalidInputError(f"time t must be finite, got {t!r}.")
    if not (np.isfinite(q).all() and np.isfinite(v_free).all() and np.isfinite(B).all()):
        check_finite("q", q, "Give a finite configuration.")
        check_finite("v_free", v_free, "The unconstrained velocity must be finite.")
        check_finite("B", B, "The closed-loop metric must be finite.")
    if symmetric:
        D = B - B.T
        if D.any():  # not exactly symmetric: tolerate round-off only, then symmetrise
            asym = float(np.abs(D).max())
            if asym > 1e-8 * max(1.0, float(np.abs(B).max())):
                raise InvalidInputError(
                    f"B is not symmetric (max |B − Bᵀ| = {asym:.3g}); pass the symmetric "
                    "closed-loop metric B_a + Σ Jᵀ B_c J of eq. 6 (or a ConstraintProblem "
                    "with symmetric=False for a non-symmetric closed-loop operator)."
                )
            B = B - 0.5 * D
    return q, v_free, B, float(h), float(t)


_FACTORS = ("upper", "tree", "lu")


class ConstraintProblem:
    """One input of the constraint stage, validated once (by the constructor).

    The plant closes as ``L v = L v_free + J_cᵀ λ`` (``metric`` = L, nv × nv): the constraint
    stage finds λ with ``0 ≤ λ ⟂ J_c v + φ̃/h ≥ 0``.  A symmetric positive definite L
    (``symmetric=True``: plain sum, projected potential, guides) makes that the QP
    ``min ½(v − v_f)ᵀL(v − v_f) s.t. J_c v ≥ −φ̃/h``; a non-symmetric L (``symmetric=False``:
    prioritised architectures) an LCP with the non-symmetric Delassus ``J_c L⁻¹ J_cᵀ``
    (:mod:`manikin.constraints.lcp`).

    Parameters
    ----------
    q (nq,), v_free (nv,), metric (nv, nv), h [s] > 0, t [s].
    nq, nv: the expected configuration and velocity sizes (checked when given).
    factor: optional factor of ``metric`` from its builder — ``("upper", U)`` (Cholesky,
        ``metric = UᵀU``), ``("tree", parents, nv_subtree, U, D, factored)`` (the tree/chain
        LDLᵀ workspace of :mod:`manikin._kernels.step`) or, non-symmetric, ``("lu", lu, piv)``
        (scipy ``lu_factor``).
    kinematics: optional ``pinocchio.Data`` with the placements and joint Jacobians at q
        (``computeJointJacobians`` + ``updateFramePlacements``); the contact rows then reuse
        it instead of recomputing.

    :meth:`trusted` builds one without the checks, for a caller that constructed the arrays
    itself (the :class:`~manikin.sim.simulation.ControlStep`); a non-finite result is re-checked
    by the stage, which then names the culprit.
    """

    __slots__ = ("q", "v_free", "metric", "h", "t", "factor", "kinematics", "symmetric")

    def __init__(
        self,
        q: np.ndarray,
        v_free: np.ndarray,
        metric: np.ndarray,
        h: float,
        t: float = 0.0,
        *,
        nq: int | None = None,
        nv: int | None = None,
        factor: tuple | None = None,
        kinematics: Any = None,
        symmetric: bool = True,
    ) -> None:
        q, v_free, metric, h, t = _validated_inputs(q, v_free, metric, h, t, nq, nv, symmetric)
        if factor is not None and (not isinstance(factor, tuple) or factor[0] not in _FACTORS):
            raise InvalidInputError(
                f"factor must be None or a tuple whose first item is one of {_FACTORS}."
            )
        self.q, self.v_free, self.metric, self.h, self.t = q, v_free, metric, h, t
        self.factor, self.kinematics, self.symmetric = factor, kinematics, bool(symmetric)

    @classmethod
    def trusted(
        cls,
        q: np.ndarray,
        v_free: np.ndarray,
        metric: np.ndarray,
        h: float,
        t: float,
        factor: tuple | None = None,
        kinematics: Any = None,
        symmetric: bool = True,
    ) -> ConstraintProblem:
        """A problem from arrays the caller built (right shapes, finite, ``metric`` symmetric
        when ``symmetric``): no checks."""
        self = object.__new__(cls)
        self.q, self.v_free, self.metric, self.h, self.t = q, v_free, metric, h, t
        self.factor, self.kinematics, self.symmetric = factor, kinematics, symmetric
        return self


class ConstraintStage:
    """Joint limits + contacts as ``0 ≤ λ ⟂ J_c v + φ̃/h ≥ 0`` (see module docstring).

    Parameters
    ----------
    model:
        :class:`manikin.Model` or :class:`pinocchio.Model`.
    joint_limits:
        ``True`` (default :class:`JointLimits`), ``False``, or a :class:`JointLimits`.
    contacts:
        A :class:`Contacts` (or any row provider) or None.
    extra:
        More row providers (objects with ``rows(q, v_free, h)``).
    solver:
        ``"proxsuite"`` (persistent, warm-started; default) or a qpsolvers backend name.
    stabilisation:
        γ ∈ [0, 1]: rows with φ < 0 impose ``J v ≥ −γ φ/h`` (γ = 1 removes a penetration in
        one step; γ = 0 only stops it growing and injects no energy).  The injected power is
        at most ``γ λᵀ|φ|/h``.
    on_infeasible:
        ``"raise"`` → :class:`InfeasibleMovementError`; ``"warn"`` →
        :class:`InfeasibleMovementWarning` and the least-violation velocity (status
        ``"infeasible"``).
    fast_path_tol:
        The QP is skipped when ``J_c v_f ≥ −φ̃/h − fast_path_tol`` holds for every row (m/s).
    qp_options:
        Keyword options of :class:`manikin.constraints.qp.VelocityQP` (``eps_abs``, ``max_iter``…).
    """

    def __init__(
        self,
        model: Any,
        *,
        joint_limits: bool | JointLimits = True,
        contacts: Contacts | RowProvider | None = None,
        extra: Sequence[RowProvider] = (),
        solver: str = PROXSUITE,
        stabilisation: float = 1.0,
        on_infeasible: str = "raise",
        fast_path_tol: float = 1e-10,
        qp_options: dict | None = None,
    ) -> None:
        pm = _pin_model(model)
        self.model = model
        self.nq, self.nv = pm.nq, pm.nv
        if joint_limits is True:
            self.joint_limits: JointLimits | None = JointLimits(model)
        elif joint_limits is False or joint_limits is None:
            self.joint_limits = None
        elif isinstance(joint_limits, JointLimits):
            self.joint_limits = joint_limits
        else:
            raise InvalidInputError(
                f"joint_limits must be True, False or a JointLimits, got {joint_limits!r}."
            )
        self.contacts = contacts
        self.extra = list(extra)
        for p in ([contacts] if contacts is not None else []) + self.extra:
            if not hasattr(p, "rows"):
                raise InvalidInputError(
                    f"{type(p).__name__} is not a row provider (needs rows(q, v_free, h))."
                )
        self.solver = check_solver(solver)
        if not (np.isfinite(stabilisation) and 0.0 <= stabilisation <= 1.0):
            raise InvalidInputError(
                f"stabilisation must be in [0, 1], got {stabilisation!r} (1: remove a "
                "penetration in one step; smaller: slower, less injected energy)."
            )
        self.stabilisation = float(stabilisation)
        if on_infeasible not in ("raise", "warn"):
            raise InvalidInputError(
                f"on_infeasible must be 'raise' or 'warn', got {on_infeasible!r}."
            )
        self.on_infeasible = on_infeasible
        if not (np.isfinite(fast_path_tol) and fast_path_tol >= 0.0):
            raise InvalidInputError(
                f"fast_path_tol must be finite and ≥ 0 (m/s), got {fast_path_tol!r}."
            )
        self.fast_path_tol = float(fast_path_tol)
        self.qp_options = dict(qp_options or {})
        self.qp = VelocityQP(self.nv, solver=self.solver, **self.qp_options)
        self.n_solves = 0
        self.n_fast = 0
        self._mem: np.ndarray | None = None  # compiled trusted path: active set by row key
        self._ekeys: dict[str, int] = {}  # compiled trusted path: keys of the extra rows' names
        self._ws: tuple | None = None  # compiled trusted path: internal workspace (s, res)
        self._own_data: Any = None  # kinematics for the contacts when the caller has none
        self._limit_predictors: list[np.ndarray] = []  # see _keep_limits
        self._chain: tuple | None = None  # chain-factor workspace of the compiled path
        self._active_names: set[str] = set()  # non-symmetric LCP: last active rows, by name

    def reset(self) -> None:
        """Forget the QP's warm-start state (e.g. before an unrelated run)."""
        self.qp.reset()
        self._mem = None

    # -- inputs ---------------------------------------------------------------------------------
    def _check(self, q, v_free, B, h, t):
        return _validated_inputs(q, v_free, B, h, t, self.nq, self.nv, True)

    def rows(self, q: np.ndarray, v_free: np.ndarray, h: float) -> ConstraintRows:
        """Stack the rows of every provider (joint limits, contacts, extra)."""
        return self._rows(q, v_free, h, None)

    def _limit_rows(self, q: np.ndarray, v_free: np.ndarray, h: float) -> ConstraintRows:
        """The joint-limit rows announced by the free velocity and, after a step that crossed a
        limit (:meth:`_keep_limits`), by the constrained velocities that did."""
        jl = self.joint_limits
        if not self._limit_predictors:
            return jl.rows(q, v_free, h)
        phi = jl.gaps(q)
        near = phi < jl.margin
        for v in (v_free, *self._limit_predictors):
            near |= (phi + h * jl._sign * np.asarray(v, float)[jl._iv]) < jl.margin
        idx = np.flatnonzero(near)
        return ConstraintRows(jl._rows_all[idx], phi[idx], [jl._names[i] for i in idx])

    def _rows(self, q: np.ndarray, v_free: np.ndarray, h: float, data: Any) -> ConstraintRows:
        """:meth:`rows`; with ``data`` (kinematics and joint Jacobians at q, from ControlStep)
        the built-in providers reuse it and their blocks are not re-checked (valid by
        construction; the caller checks that the resulting velocity is finite)."""
        blocks: list[ConstraintRows] = []
        if self.joint_limits is not None:
            blocks.append(self._limit_rows(q, v_free, h))
        min_d = float("nan")
        providers = self.extra
        if self.contacts is not None:
            if data is not None and type(self.contacts) is Contacts:
                r = self.contacts.rows(q, v_free, h, data=data)
                blocks.append(r)
                min_d = r.min_distance
            else:
                providers = [self.contacts] + providers
        for p in providers:
            r = self._provider_rows(p, q, v_free, h)
            blocks.append(ConstraintRows(r.J, r.phi, r.names))
            if not np.isnan(r.min_distance):
                min_d = r.min_distance if np.isnan(min_d) else min(min_d, r.min_distance)
        if not blocks:
            return ConstraintRows(np.zeros((0, self.nv)), np.zeros(0), [], min_d)
        if len(blocks) == 1:
            out = blocks[0]
            out.min_distance = min_d
            return out
        return ConstraintRows(
            np.vstack([bl.J for bl in blocks]),
            np.concatenate([bl.phi for bl in blocks]),
            [n for bl in blocks for n in bl.names],
            min_d,
        )

    def _provider_rows(self, p: Any, q: np.ndarray, v_free: np.ndarray, h: float) -> ConstraintRows:
        """``p.rows(q, v_free, h)`` checked: a ConstraintRows of finite J (m, nv), φ (m,) and m
        names (returned as a new ConstraintRows with the provider's min_distance)."""
        r = p.rows(q, v_free, h)
        if type(r) is ConstraintRows and not r.names and r.phi.size == 0 and r.J.size == 0:
            return r  # no rows: nothing to check
        if not isinstance(r, ConstraintRows):
            raise InvalidInputError(
                f"{type(p).__name__}.rows returned {type(r).__name__}; a row provider must "
                "return a manikin.constraints.stage.ConstraintRows (ConstraintRows.empty(nv) for "
                "no rows)."
            )
        phi_p = np.asarray(r.phi, float).reshape(-1)
        m_p = phi_p.shape[0]
        J = np.asarray(r.J, float)
        if m_p == 0:
            J = np.zeros((0, self.nv))
        if J.shape != (m_p, self.nv) or len(r.names) != m_p:
            raise InvalidInputError(
                f"{type(p).__name__}.rows returned J of shape {J.shape} and "
                f"{len(r.names)} names for {m_p} gaps; expected J ({m_p}, {self.nv}) and "
                f"{m_p} names."
            )
        if not (np.isfinite(phi_p).all() and np.isfinite(J).all()):
            raise InvalidInputError(
                f"{type(p).__name__}.rows returned non-finite gaps or Jacobian rows; check "
                "the collision geometry and the configuration."
            )
        return ConstraintRows(J, phi_p, list(r.names), r.min_distance)

    def lower_bounds(self, phi: np.ndarray, h: float) -> np.ndarray:
        """``−φ̃/h``: the right-hand side imposed on ``J_c v`` (m/s or rad/s)."""
        phi_t = np.where(phi < 0.0, self.stabilisation * phi, phi)
        return -phi_t / h

    # -- solve ----------------------------------------------------------------------------------
    def solve(
        self, q: np.ndarray, v_free: np.ndarray, B: np.ndarray, h: float, t: float = 0.0
    ) -> ConstraintSolution:
        """Constrained velocity for one step of length h (s) from configuration q, B the
        symmetric closed-loop metric.  Builds the (validating) :class:`ConstraintProblem` and
        takes the path of :meth:`solve_problem`.

        Raises :class:`InvalidInputError` on wrong shapes / non-finite input and
        :class:`InfeasibleMovementError` (``on_infeasible="raise"``) when the constraints
        cannot all hold, naming the conflicting ones.
        """
        return self.solve_problem(ConstraintProblem(q, v_free, B, h, t, nq=self.nq, nv=self.nv))

    def solve_problem(self, problem: ConstraintProblem) -> ConstraintSolution:
        """The constrained velocity of one prepared :class:`ConstraintProblem` (the fast path:
        no re-validation; the built-in providers' rows are not re-checked; the contact rows
        reuse ``problem.kinematics``, computed here when absent and contacts need it).  A
        non-finite result is re-run through the checks, which name the culprit."""
        t0 = _perf_counter()
        if type(problem) is not ConstraintProblem:
            raise InvalidInputError(
                f"solve_problem needs a ConstraintProblem, got {type(problem).__name__}."
            )
        q, v_free, B, h, t = problem.q, problem.v_free, problem.metric, problem.h, problem.t
        if q.shape != (self.nq,) or v_free.shape != (self.nv,):
            raise InvalidInputError(
                f"the problem has q {q.shape} and v_free {v_free.shape}; this stage's model "
                f"needs ({self.nq},) and ({self.nv},)."
            )
        if not _isfinite(t):
            raise InvalidInputError(f"time t must be finite, got {t!r}.")
        data = problem.kinematics
        if data is None and self._contacts_use_kinematics():
            data = self._kinematics(q)
        if not problem.symmetric:
            sol = self._solve_nonsymmetric(problem, data, t0)
        else:
            factor = problem.factor
            compiled = data is not None or self.contacts is None
            if compiled and self._compiled_ok():
                if factor is None:
                    factor = self._chain_factor()
                if factor[0] == "tree":
                    sol = self._solve_compiled(problem, data, factor, t0)
                    return self._keep_limits(problem, data, sol, t0)
            sol = self._solve_rows(self._rows(q, v_free, h, data), problem, factor, t0)
        if not _isfinite(float(sol.v @ sol.v)):
            self._non_finite(q, v_free, B, h, t)
        return self._keep_limits(problem, data, sol, t0)

    def _limit_escapes(self, q: np.ndarray, v: np.ndarray, h: float) -> bool:
        """Whether the step h·v takes a joint past a limit it was not held at: the limit rows
        are chosen from the free velocity (``JointLimits.rows``), and the contact forces can
        change the velocity enough (a light segment pushed by a stiff contact) to cross a
        bound that was outside the margin."""
        jl = self.joint_limits
        if jl is None or h <= 0 or jl._iv.size == 0:
            return False
        phi = jl.gaps(q)
        after = phi + h * jl._sign * v[jl._iv]
        return bool(np.any(after < np.minimum(phi, 0.0) - 1e-12))

    def _keep_limits(
        self, problem: ConstraintProblem, data: Any, sol: ConstraintSolution, t0: float
    ) -> ConstraintSolution:
        """Re-solve with the limit rows the constrained velocity reaches (up to 3 rounds), so
        that no step crosses a joint limit the free velocity did not announce."""
        rounds = 0
        try:
            while rounds < 3 and self._limit_escapes(problem.q, sol.v, problem.h):
                rounds += 1
                self._limit_predictors.append(np.array(sol.v, dtype=float))
                if problem.symmetric:
                    rows = self._rows(problem.q, problem.v_free, problem.h, data)
                    sol = self._solve_rows(rows, problem, None, t0)
                else:
                    sol = self._solve_nonsymmetric(problem, data, t0)
        finally:
            self._limit_predictors.clear()
        return sol

    def _contacts_use_kinematics(self) -> bool:
        c = self.contacts
        return c is not None and type(c) is Contacts and c._is_checker

    def _kinematics(self, q: np.ndarray) -> Any:
        """Placements and joint Jacobians at q on the stage's own data (for the contacts)."""
        import pinocchio as pin

        pm = _pin_model(self.model)
        if self._own_data is None:
            self._own_data = pm.createData()
        data = self._own_data
        pin.computeJointJacobians(pm, data, q)
        pin.updateFramePlacements(pm, data)
        return data

    def _chain_factor(self) -> tuple:
        """A workspace for the compiled path to factor the metric densely along the chain."""
        if self._chain is None:
            nv = self.nv
            ar = np.arange(nv, dtype=np.int64)
            self._chain = ("tree", ar - 1, nv - ar, np.zeros((nv, nv)), np.zeros(nv), False)
        return self._chain

    def _non_finite(self, q, v_free, B, h, t) -> None:
        """Raise the named error of the checked path (inputs, rows), else a generic one."""
        self._check(q, v_free, B, h, t)
        self.rows(q, v_free, h)  # these name non-finite inputs or rows
        raise InvalidInputError(
            f"the constraint stage produced a non-finite velocity at t={t:.6g} s; check "
            "the configuration, the closed-loop metric and the collision geometry."
        )

    def _compiled_ok(self) -> bool:
        """The compiled trusted step applies: built-in providers (their rows first, then the
        ``extra`` providers' checked rows), dual proxsuite with guess."""
        qp, c = self.qp, self.contacts
        return (
            (c is None or (type(c) is Contacts and c._is_checker))
            and qp.solver == PROXSUITE
            and qp.formulation == "dual"
            and qp.guess_active_set
        )

    def _solve_compiled(
        self, problem: ConstraintProblem, data: Any, factor: tuple, t0: float
    ) -> ConstraintSolution:
        """The trusted step with the built-in providers only, in two compiled calls (row
        selection of the joint limits; free-step test + active-set guess + residuals); the
        previous active set is kept per row key (joint-limit candidate, contact pair).  Falls
        back to :meth:`_solve_rows` (the QP) when the guess does not hold."""
        q, v_free, B, h, t = problem.q, problem.v_free, problem.metric, problem.h, problem.t
        _kernels = _compiled()
        jl, ct = self.joint_limits, self.contacts
        nj = jl._iq2.size if jl is not None else 0
        nkeys = nj + (ct.checker.n_pairs if ct is not None else 0)
        ex = ex_ids = None
        if self.extra:
            ex, ex_ids, nkeys = self._extra_keyed_rows(q, v_free, h, nkeys)
        if self._mem is None or self._mem.size != nkeys:  # (providers swapped: start afresh)
            self._mem = np.zeros(nkeys, dtype=bool)
        mem = self._mem
        J, phi, ids, jn, idx, tail, min_d = self._compiled_rows(q, v_free, h, data, nj, ex, ex_ids)
        m = phi.size
        qp = self.qp
        b = np.empty(m)
        lam = np.zeros(m)
        x = np.empty(self.nv)
        active = np.empty(m, dtype=bool)
        ws = self._ws
        if ws is None or ws[0].size < m:
            ws = self._ws = (np.empty(max(m, 2 * nkeys)), np.zeros(5))
        s, res = ws[0][:m], ws[1]  # workspace: not handed out
        code = _kernels.stage_lcp(
            B, *factor[1:6], J, phi, v_free, h, self.stabilisation, self.fast_path_tol,
            ids, mem, qp.polish_threshold, qp.active_tol, (b, s, lam, x, res), active,
        )  # fmt: skip
        if code == 0 or code == 1:
            return self._compiled_solution(
                code, problem, (v_free, J, phi, b, s, lam, x, res, active), (jn, idx, tail),
                min_d, t0,
            )  # fmt: skip
        names = [jn[i] for i in idx.tolist()] + tail
        if code == 3:  # non-finite rows or velocity: the checked path names the culprit
            self._non_finite(q, v_free, B, h, t)
        return self._compiled_qp(problem, factor, t0, ConstraintRows(J, phi, names, min_d), b, ids)

    def _extra_keyed_rows(self, q, v_free, h, nkeys):
        """The ``extra`` providers' checked rows and their keys, numbered by name after the
        built-in keys: (rows per provider, key arrays, the total number of keys)."""
        ex = [self._provider_rows(p, q, v_free, h) for p in self.extra]
        ek = self._ekeys
        if ek.get("", -1) != nkeys:  # (built-in providers swapped: new key space)
            ek.clear()
            ek[""] = nkeys
        ex_ids = [
            np.array([ek.setdefault(nm, nkeys + len(ek) - 1) for nm in r.names], np.int64)
            for r in ex
        ]
        base, nkeys = nkeys, nkeys + len(ek) - 1
        if self._mem is not None and base <= self._mem.size < nkeys:  # new extra names
            self._mem = np.concatenate([self._mem, np.zeros(nkeys - self._mem.size, bool)])
        return ex, ex_ids, nkeys

    def _compiled_rows(self, q, v_free, h, data, nj, ex, ex_ids):
        """The stacked rows of the compiled path: joint limits (compiled selection), contacts
        (with the step's kinematics), extra providers.  Returns (J, φ, keys, joint-limit
        names, their candidate indices, the other rows' names, min distance)."""
        jl, ct = self.joint_limits, self.contacts
        min_d = float("nan")
        tail: list[str] = []  # contact row names after the joint limits'
        n = 0
        if jl is not None:
            idx = np.empty(nj, dtype=np.int64)
            phi = np.empty(nj)
            n = _compiled().joint_limit_select(
                q, v_free, h, jl._iq2, jl._iv, jl._sign, jl._bound, jl.margin, idx, phi
            )
            idx, phi = idx[:n], phi[:n]
            J = jl._rows_all.take(idx, 0)
            jn = jl._names
            ids = idx
        else:
            jn, idx = [], np.zeros(0, np.int64)
        if ct is not None:
            rc, pairs = ct._rows_with_data(q, v_free, data)
            min_d = rc.min_distance
            if jl is None or not n:
                J, phi, tail, ids = rc.J, rc.phi, rc.names, pairs + nj
            elif rc.phi.size:
                J = np.vstack((J, rc.J))
                phi = np.concatenate((phi, rc.phi))
                tail = rc.names
                ids = np.concatenate((ids, pairs + nj))
        elif jl is None:
            J, phi, ids = np.zeros((0, self.nv)), np.zeros(0), np.zeros(0, np.int64)
        if ex is None:
            return J, phi, ids, jn, idx, tail, min_d
        for r, eids in zip(ex, ex_ids, strict=True):
            if not np.isnan(r.min_distance):
                md = r.min_distance
                min_d = md if np.isnan(min_d) else min(min_d, md)
            if r.phi.size:
                J = np.vstack((J, r.J))
                phi = np.concatenate((phi, r.phi))
                tail = tail + r.names
                ids = np.concatenate((ids, eids))
        return J, phi, ids, jn, idx, tail, min_d

    def _compiled_solution(self, code, problem, arrays, names_src, min_d, t0):
        """The :class:`ConstraintSolution` of an accepted compiled step (code 0: the free
        step; 1: the active-set guess held); row names built when read."""
        v_free, J, phi, b, s, lam, x, res, active = arrays
        m = phi.size
        sol = _new_solution(ConstraintSolution)
        if code == 0:
            self.n_fast += 1
            pr = max(0.0, -float(s.min())) if m else 0.0
            v, cpl, solved, power, inj, dr = v_free.copy(), pr, False, 0.0, 0.0, 0.0
        else:
            self.n_solves += 1
            self.qp._last_active = None  # the stage's mem holds the active set
            v, cpl, solved = x, float(res[2]), True
            pr, power, inj, dr = float(res[0]), float(res[3]), float(res[4]), float(res[1])
        # the fields of ConstraintSolution(...) in its own order; names built when read
        sol.__dict__.update(
            v=v,
            lam=lam,
            J_c=J,
            phi=phi,
            _names=None,
            _names_src=names_src,
            active=active,
            complementarity=cpl,
            status="optimal",
            iterations=0,
            solve_time_s=_perf_counter() - t0,
            solved_qp=solved,
            min_distance=min_d,
            rhs=b,
            power=power,
            injected_power=inj,
            primal_residual=pr,
            dual_residual=dr,
            solver=self.solver,
            t=problem.t,
            conflicts=[],
        )
        return sol

    def _compiled_qp(self, problem, factor, t0, rows, b, ids):
        """The QP when the compiled guess does not hold: handed the previous active set by
        name, its new one read back into the keyed memory."""
        qp, mem, names = self.qp, self._mem, rows.names
        qp._last_active = (
            "keys",
            {nm for nm, k in zip(names, ids.tolist(), strict=True) if mem[k]},
        )
        try:
            sol = self._solve_rows(rows, problem, factor, t0, b)
            if not _isfinite(float(sol.v @ sol.v)):
                self._non_finite(problem.q, problem.v_free, problem.metric, problem.h, problem.t)
            return sol
        finally:
            mem[:] = False
            last = qp._last_active
            if last is not None and last[0] == "keys":
                keep = last[1]
                mem[[k for nm, k in zip(names, ids.tolist(), strict=True) if nm in keep]] = True

    def _solve_rows(
        self,
        rows: ConstraintRows,
        problem: ConstraintProblem,
        factor: tuple | None,
        t0: float,
        b: np.ndarray | None = None,
    ) -> ConstraintSolution:
        """Free-step test, then the QP, on stacked rows (``b``: their bounds −φ̃/h if known)."""
        J, phi, names, min_distance = rows.J, rows.phi, rows.names, rows.min_distance
        v_free, B, h, t = problem.v_free, problem.metric, problem.h, problem.t
        if b is None:
            b = self.lower_bounds(phi, h)
        m = phi.size
        s_free = J @ v_free - b
        if m == 0 or (s_free >= -self.fast_path_tol).all():
            self.n_fast += 1
            lam = np.zeros(m)
            return ConstraintSolution(
                v=v_free.copy(),
                lam=lam,
                J_c=J,
                phi=phi,
                names=names,
                active=s_free <= self.qp.active_tol,
                complementarity=float(np.max(np.maximum(0.0, -s_free), initial=0.0)),
                status="optimal",
                iterations=0,
                solve_time_s=_perf_counter() - t0,
                solved_qp=False,
                min_distance=min_distance,
                rhs=b,
                primal_residual=float(np.max(np.maximum(0.0, -s_free), initial=0.0)),
                solver=self.solver,
                t=t,
            )
        self.n_solves += 1
        sol = self.qp.solve(B, v_free, J, b, keys=names, factor=factor)
        conflicts: list[list[str]] = []
        if sol.status != "optimal":
            sol, conflicts = self._handle_failure(sol, B, v_free, J, b, phi, names, h, t)
        v, lam = sol.x, sol.z
        Jv = J @ v
        power = float(lam @ Jv)
        neg = phi < 0
        injected = float(lam[neg] @ Jv[neg]) if np.any(neg) else 0.0
        return ConstraintSolution(
            v=v,
            lam=lam,
            J_c=J,
            phi=phi,
            names=names,
            active=sol.active,
            complementarity=sol.complementarity,
            status=sol.status,
            iterations=sol.iterations,
            solve_time_s=_perf_counter() - t0,
            solved_qp=True,
            min_distance=min_distance,
            rhs=b,
            power=power,
            injected_power=injected,
            primal_residual=sol.primal_residual,
            dual_residual=sol.dual_residual,
            solver=self.solver,
            t=t,
            conflicts=conflicts,
        )

    def _solve_nonsymmetric(
        self, problem: ConstraintProblem, data: Any, t0: float
    ) -> ConstraintSolution:
        """``L v = L v_f + J_cᵀλ`` with a non-symmetric L: the LCP ``0 ≤ λ ⟂ Dλ + s_f ≥ 0``,
        ``D = J_c L⁻¹ J_cᵀ``, ``s_f = J_c v_f + φ̃/h`` (:func:`manikin.constraints.lcp.solve_lcp`,
        warm
        started from the previous step's active rows by name), then ``v = v_f + L⁻¹J_cᵀλ``."""
        from scipy.linalg import lu_factor, lu_solve

        from manikin.constraints.lcp import solve_lcp

        rows = self._rows(problem.q, problem.v_free, problem.h, data)
        factor = problem.factor
        if factor is not None and factor[0] == "lu" and len(factor) > 3 and factor[3]:
            sol = self._solve_nonsymmetric_compiled(rows, problem, t0)
            if sol is not None:
                return sol
        b = self.lower_bounds(rows.phi, problem.h)
        s_free = rows.J @ problem.v_free - b
        if rows.m == 0 or (s_free >= -self.fast_path_tol).all():
            return self._solve_rows(rows, problem, None, t0, b)  # the free step, no LCP
        factor = problem.factor
        lu = factor[1:3] if factor is not None and factor[0] == "lu" else lu_factor(problem.metric)
        compiled = factor is not None and factor[0] == "lu" and len(factor) > 3 and factor[3]
        if compiled:  # the step's compiled path: getrs and the block pivoting in numba
            X = np.empty((self.nv, rows.m))
            _compiled().lu_solve_cols(lu[0], lu[1], rows.J.T, X)
        else:
            X = lu_solve(lu, rows.J.T, check_finite=False)  # L⁻¹ J_cᵀ (rows checked finite)
        D = rows.J @ X
        guess = np.array([nm in self._active_names for nm in rows.names], dtype=bool)
        res = solve_lcp(D, s_free, guess=guess if guess.any() else None, compiled=compiled)
        self.n_solves += 1
        conflicts: list[list[str]] = []
        if res.solved:
            lam, status = res.lam, "optimal"
            v = problem.v_free + X @ lam
            self._active_names = {nm for nm, a in zip(rows.names, lam > 0.0, strict=True) if a}
        else:
            v, lam, status, conflicts = self._lcp_failure(res, D, problem, rows, b)
        return self._lcp_solution(rows, problem, v, lam, b, status, conflicts, res, t0)

    def _solve_nonsymmetric_compiled(
        self, rows: ConstraintRows, problem: ConstraintProblem, t0: float
    ) -> ConstraintSolution | None:
        """:meth:`_solve_nonsymmetric` in one compiled call (the step's LU of L, block
        pivoting from the previous active rows, verification, diagnostics:
        :func:`manikin._kernels.step.nonsymmetric_lcp`); None when the numpy path must decide
        (the free step, an LCP the block pivoting does not solve: Lemke, the failure report)."""
        m, nv = rows.m, self.nv
        names = rows.names
        active_names = self._active_names
        guess = np.fromiter((nm in active_names for nm in names), bool, m)  # none: s_f < 0
        out = (
            np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(nv), np.empty(m),
            np.empty(m, dtype=bool), np.zeros(5), np.zeros(3),
        )  # fmt: skip
        code = _compiled().nonsymmetric_lcp(
            problem.factor[1], problem.factor[2], problem.metric, rows.J, rows.phi,
            problem.v_free, problem.h, self.stabilisation, self.fast_path_tol, guess,
            10 * (m + 1), 1e-9, self.qp.active_tol, out,
        )  # fmt: skip
        if code != 1:
            return None
        b, s_free, lam, _w, v, slack, active, res, info = out
        self.n_solves += 1
        self._active_names = {nm for nm, a in zip(names, lam > 0.0, strict=True) if a}
        it = int(info[0])
        return ConstraintSolution(
            v=v,
            lam=lam,
            J_c=rows.J,
            phi=rows.phi,
            names=names,
            active=active,
            complementarity=float(res[0]),
            status="optimal",
            iterations=it,
            solve_time_s=_perf_counter() - t0,
            solved_qp=True,
            min_distance=rows.min_distance,
            rhs=b,
            power=float(res[1]),
            injected_power=float(res[2]),
            primal_residual=float(res[3]),
            dual_residual=float(res[4]),
            solver=f"lcp:{'guess' if it == 1 else 'bpp'}",
            t=problem.t,
            conflicts=[],
        )

    def _lcp_solution(self, rows, problem, v, lam, b, status, conflicts, res, t0):
        """The :class:`ConstraintSolution` of an LCP answer, residuals recomputed from (v, λ)."""
        Jv = rows.J @ v
        slack = Jv - b
        neg = rows.phi < 0
        L = problem.metric
        dual = L @ (v - problem.v_free) - rows.J.T @ lam
        return ConstraintSolution(
            v=v,
            lam=lam,
            J_c=rows.J,
            phi=rows.phi,
            names=rows.names,
            active=slack <= self.qp.active_tol,
            complementarity=float(np.max(np.abs(np.minimum(lam, slack)), initial=0.0)),
            status=status,
            iterations=int(res.iterations),
            solve_time_s=_perf_counter() - t0,
            solved_qp=True,
            min_distance=rows.min_distance,
            rhs=b,
            power=float(lam @ Jv),
            injected_power=float(lam[neg] @ Jv[neg]) if np.any(neg) else 0.0,
            primal_residual=float(max(0.0, -float(slack.min(initial=0.0)))),
            dual_residual=float(np.max(np.abs(dual), initial=0.0)),
            solver=f"lcp:{res.method}",
            t=problem.t,
            conflicts=conflicts,
        )

    def _lcp_failure(self, res, D, problem, rows, b):
        """An unsolved non-symmetric LCP: name why (Farkas conflict, or D not a P-matrix),
        raise or warn per ``on_infeasible``, and give the least-violation velocity."""
        from manikin.constraints.lcp import is_p_matrix

        groups = farkas_conflicts(rows.J, b, rows.names)
        if groups:
            msg = _infeasible_message(
                groups, rows.names, rows.phi, problem.h, problem.t, self.stabilisation
            )
            status = "infeasible"
        else:
            p = is_p_matrix(D)
            if p:
                why = "D is a P-matrix, so exactly one solution exists: the solver failed"
            elif p is False:
                why = (
                    "D = J_c L⁻¹ J_cᵀ is not a P-matrix (the closed-loop operator L of this "
                    "architecture has an indefinite symmetric part), so this LCP may have no "
                    "solution or several"
                )
            else:
                why = f"D ({rows.m}×{rows.m}) was too large to test for the P-property"
            msg = (
                f"constraint LCP undecided at t={problem.t:.6g} s ({rows.m} rows, non-symmetric "
                f"closed loop): {res.reason}; {why}. What to do: lower the gains of the "
                "prioritised levels in contact, use a symmetric architecture (plain sum, "
                "projected potential) near contacts, or pass on_infeasible='warn' to continue "
                "with the least-violation velocity."
            )
            status = "undecided"
        if self.on_infeasible == "raise":
            raise InfeasibleMovementError(msg)
        warnings.warn(msg, InfeasibleMovementWarning, stacklevel=4)
        L = problem.metric
        Ls = 0.5 * (L + L.T)
        if np.linalg.eigvalsh(Ls)[0] <= 0.0:  # no metric from L: the Euclidean correction
            Ls = np.eye(self.nv) * float(np.max(np.abs(np.diag(L))))
        best = least_violation(Ls, problem.v_free, rows.J, b)
        return best.x, best.z, status, [g[0] for g in groups]

    def _handle_failure(
        self,
        sol: QPSolution,
        B: np.ndarray,
        v_free: np.ndarray,
        J: np.ndarray,
        b: np.ndarray,
        phi: np.ndarray,
        names: list[str],
        h: float,
        t: float,
    ) -> tuple[QPSolution, list[list[str]]]:
        groups = farkas_conflicts(J, b, names)
        if not groups:
            # feasible: the solver stalled; retry cold with a generous cap (20 000 Newton steps)
            opts = {**self.qp_options, "max_iter": 20_000, "formulation": "primal"}
            retry = VelocityQP(self.nv, solver=self.solver, **opts).solve(B, v_free, J, b)
            if retry.status == "optimal":
                return retry, []
            why = retry.extras.get("reason") or sol.extras.get("reason")
            warnings.warn(
                f"constraint QP ({self.solver}) ended with status {retry.status!r} at t={t:.6g} s "
                f"on a feasible set of {J.shape[0]} rows (complementarity "
                f"{retry.complementarity:.3g}{'; ' + why if why else ''}); the best iterate is "
                "used. Try solver='daqp'.",
                RuntimeWarning,
                stacklevel=3,
            )
            return retry, []
        msg = _infeasible_message(groups, names, phi, h, t, self.stabilisation)
        if self.on_infeasible == "raise":
            raise InfeasibleMovementError(msg)
        warnings.warn(msg, InfeasibleMovementWarning, stacklevel=3)
        best = least_violation(B, v_free, J, b)
        best.status = "infeasible"
        return best, [g[0] for g in groups]


def _infeasible_message(groups, names, phi, h, t, gamma) -> str:
    """Human-readable diagnosis of the Farkas groups (see :func:`farkas_conflicts`)."""
    parts = []
    for grp, y, val in groups:
        w = ", ".join(f"{n} (weight {yk:.3g})" for n, yk in zip(grp, y, strict=True))
        parts.append(f"[{w}] — velocity mismatch {val:.3g}")
    first = groups[0][0]
    in_conflict = [names.index(n) for g in groups for n in g[0]]
    pen = (
        " Some of these rows are already violated (φ < 0) and `stabilisation` asks to undo that"
        " within the step."
        if np.any(phi[in_conflict] < 0)
        else ""
    )
    if len(first) == 1:
        what = (
            f"the constraint {first[0]} cannot hold at all: its row is zero (no joint moves this "
            "pair apart) while its bound demands a positive velocity"
        )
        where = f"so that {first[0]} is not violated (or exclude that pair)"
    else:
        what = (
            "these constraints cannot all hold together: a non-negative combination of their "
            "rows is zero while their bounds add up to a positive demand (Farkas certificate), "
            "i.e. they push in opposite directions with incompatible speeds"
        )
        where = f"so the manikin is not squeezed between {' and '.join(first)}"
    return (
        f"infeasible movement at t={t:.6g} s (h={h:.3g} s): {what}: {'; '.join(parts)}.{pen} "
        f"What to do: move the target(s) or the obstacle(s) {where}; catch contacts earlier "
        f"(larger activation distance, smaller time step); lower stabilisation (now {gamma:g}) "
        "so penetrations are removed over several steps; or pass on_infeasible='warn' to "
        "continue with the least-violation velocity."
    )


def least_violation(
    B: np.ndarray, v_free: np.ndarray, J: np.ndarray, b: np.ndarray, weight: float = 1e6
) -> QPSolution:
    """Best effort for an infeasible ``J v ≥ b``: soft rows ``J v + s ≥ b, s ≥ 0``.

    Solves ``min ½(v−v_f)ᵀB(v−v_f) + ½ ρ sᵀs`` with ``ρ = weight · max(1, ‖B‖_max)`` (so the
    violation is minimised first); λ are the multipliers of the soft rows.  Status reflects
    the soft problem; residuals are those of the original rows.
    """
    import time

    from proxsuite import proxqp

    t0 = time.perf_counter()
    nv, m = v_free.size, b.size
    rho = weight * max(1.0, float(np.max(np.abs(B))))
    H = np.zeros((nv + m, nv + m))
    H[:nv, :nv] = B
    H[nv:, nv:] = rho * np.eye(m)
    g = np.concatenate([-(B @ v_free), np.zeros(m)])
    C = np.zeros((2 * m, nv + m))
    C[:m, :nv] = J
    C[:m, nv:] = np.eye(m)
    C[m:, nv:] = np.eye(m)
    lo = np.concatenate([b, np.zeros(m)])
    qp = proxqp.dense.QP(nv + m, 0, 2 * m)
    qp.settings.eps_abs = 1e-10
    qp.settings.eps_rel = 0.0
    qp.init(H, g, None, None, C, lo, np.full(2 * m, np.inf))
    qp.solve()
    x = np.array(qp.results.x[:nv])
    lam = np.maximum(-np.asarray(qp.results.z[:m]), 0.0)
    status = "optimal" if qp.results.info.status == proxqp.QPSolverOutput.PROXQP_SOLVED else "error"
    pr, dr, comp = residuals(B, v_free, J, b, x, lam)
    return QPSolution(
        status=status,
        x=x,
        z=lam,
        active=(J @ x - b) <= 1e-8,
        primal_residual=pr,
        dual_residual=dr,
        complementarity=comp,
        iterations=int(qp.results.info.iter),
        solve_time_s=time.perf_counter() - t0,
        solver="proxsuite-soft",
    )
