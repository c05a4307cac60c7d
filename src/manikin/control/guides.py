"""Passive virtual-mechanism guides (paper §IV.C, DESIGN.md "Virtual mechanisms").

A virtual mechanism is a small kinematic model (a :class:`pinocchio.Model` built in code) with its
own configuration s (on its own Lie group), first-order damping ``B_vm ṡ = Γ_vm`` and an end frame
X_s(s).  It is coupled

* to the manikin frame X_m(q) (a manikin frame, optionally composed with a fixed offset, e.g. a
  drill tip) by the **virtual link**, a 6D spring-damper (K_l, B_l) on
  ``e_l = log6(X_m⁻¹ X_s)``;
* to the operator target X_o(t) by the **operator spring** (K_o, B_o) on
  ``e_o = log6(X_s⁻¹ X_o)``;
* optionally to an internal potential U(s) (the pointing guide's aiming spring).

Port convention (as :mod:`manikin.ports.frame_ports`): with M_l = X_m⁻¹ X_s and M_o = X_s⁻¹ X_o,

    de_l/dt = J_ls ṡ − J_lm v,   J_lm = Jlog6(M_l) Ad(X_s⁻¹) J_m,   J_ls = Jlog6(M_l) Ad(X_s⁻¹) J_s
    de_o/dt = r_o − J_os ṡ,      J_os = Jlog6(M_o) Ad(X_o⁻¹) J_s,   r_o = Jlog6(M_o) V_o

(J_m, J_s the WORLD Jacobians of the manikin frame and of the end frame, V_o the operator's body
twist).  The wrenches are ``W_l = K_l e_l + B_l (J_ls ṡ − J_lm v)``,
``W_o = K_o e_o + B_o (r_o − J_os ṡ)``; the link pulls the manikin with ``J_lmᵀ W_l`` and the
mechanism with ``−J_lsᵀ W_l``, the operator pulls the mechanism with ``J_osᵀ W_o``.  The manikin
never sees the operator directly: the operator's wrench reaches it only through the mechanism's
own Jacobian (a *physical* projection).  With the manikin's plain ports (B_p = B_a + Σ J_iᵀB_iJ_i,
b_p = Σ J_iᵀ(K_i e_i + B_i r_i)) the two first-order plants close as the symmetric block system

    H [v; ṡ] = [b_m; b_s],
    H = [ B_p + J_lmᵀB_lJ_lm     −J_lmᵀB_lJ_ls                      ]
        [ −J_lsᵀB_lJ_lm          B_vm + J_lsᵀB_lJ_ls + J_osᵀB_oJ_os ]
    b_m = b_p + J_lmᵀK_l e_l,     b_s = −J_lsᵀK_l e_l + J_osᵀ(K_o e_o + B_o r_o) − ∂U/∂s

whose quadratic form is ``vᵀB_pv + ṡᵀ(B_vm + J_osᵀB_oJ_os)ṡ + |J_lm v − J_ls ṡ|²_{B_l} > 0``: it is
symmetric positive definite and every element is a spring, a damper or a mechanism — the
interconnection is passive.  ṡ is eliminated by its Schur complement
``B_eff = B_mm − Σ Cᵀ B_ss⁻¹ C`` (C = J_lsᵀB_lJ_lm), which is the closed-loop metric handed to the
constraint stage (the QP in (v, ṡ) with constraints on v only reduces exactly to it), then
``ṡ = B_ss⁻¹ (b_s + C v)`` and ``s⁺ = pin.integrate(mechanism, s, h ṡ)``.

Energy (continuous time, exact): with S = Σ ½eᵀKe (ports, links, operator springs) + U,

    Σ W_iᵀ r_i + Σ W_oᵀ r_o = dS/dt + vᵀB_a v + Σ D_Bc + Σ (D_l + D_o + ṡᵀB_vm ṡ) − λᵀJ_c v

(D_l = δ_lᵀB_lδ_l, δ_l = J_ls ṡ − J_lm v; D_o = δ_oᵀB_oδ_o, δ_o = r_o − J_os ṡ).  Engaging or
releasing a guide creates or removes springs; the jump of the stored energy at that instant is
recorded as ``E_switch`` and enters the balance explicitly.

Linearly implicit springs (default, ``implicit_springs=True``): over a step h each guide spring
is evaluated at the end of the step, linearised, ``K(e + h ė)``: in the system above every B_l,
B_o becomes B + hK and B_ss gains h H_U (H_U a Gauss–Newton Hessian of U).  This is stable for
stiff links and exactly energy-consistent for springs linear in the state: the power of
``hKė`` splits into ``½hėᵀKė`` (the stored-energy increment ½ΔeᵀKΔe that explicit Euler
misses) and a numerical damper ``½hėᵀKė ≥ 0`` counted as dissipation, so the Euler energy
residual of the guides is only the curvature of the error maps (measured: ~1e-11 relative on a
linear guide, ~1e-5 on the pointing guide's 28° transient, dt = 1e-3).

Released guide: the operator spring (gains ``K_release``, ``B_release``) acts directly on the
manikin frame as a plain port, ``e = log6(X_m⁻¹ X_o)`` — the unguided case.

Built-in mechanisms: :class:`AxisGuide` (one prismatic DOF, orientation fixed),
:class:`PointingGuide` (free translation + spherical rotation aimed at a point by an internal
spring), :class:`PlaneGuide` (planar joint: slide on a plane, turn about its normal).  Several
guides on different frames are composed by passing them together to :class:`GuidedStep` /
:func:`simulate_guided`; :class:`SerialGuide` mounts one mechanism on another's end frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.control.step import ControlStep
from manikin.errors import GainError, InvalidInputError
from manikin.model.loading import Model
from manikin.ports.frame_ports import Port, _perp_basis, _skew, gain_matrix
from manikin.ports.targets import as_pose

__all__ = [
    "VirtualMechanism",
    "AxisGuide",
    "PointingGuide",
    "PlaneGuide",
    "SerialGuide",
    "PointPlaneContact",
    "GuideCoupling",
    "GuidedStep",
    "GuidedRun",
    "GuideEnergyBalance",
    "simulate_guided",
    "pointing_error",
    "axis_angle",
]

_FD = 1e-6


def _spd(name: str, value: Any, m: int) -> np.ndarray:
    """A gain that must be symmetric positive *definite* (dampers that make the plant solvable)."""
    mat = gain_matrix(name, value, m)
    lam = float(np.linalg.eigvalsh(mat)[0]) if m else 1.0
    if lam <= 0.0:
        raise GainError(
            f"{name} must be symmetric positive definite (smallest eigenvalue {lam:.3g}); "
            "give strictly positive damping."
        )
    return mat


def _unit(name: str, v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise InvalidInputError(f"{name} must be a 3-vector, got shape {np.shape(v)}.")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} contains NaN or inf; give a finite vector.")
    n = float(np.linalg.norm(a))
    if n < 1e-9:
        raise InvalidInputError(f"{name} is the zero vector; give a non-zero direction.")
    return a / n


def _point(name: str, v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise InvalidInputError(f"{name} must be a 3-vector [m], got shape {np.shape(v)}.")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} contains NaN or inf; give a finite point.")
    return a


def _frame_with_x(x: np.ndarray, z_hint: np.ndarray | None = None) -> np.ndarray:
    """A rotation whose first column is the unit vector x."""
    hint = np.array([0.0, 0.0, 1.0]) if z_hint is None else z_hint
    if abs(float(hint @ x)) > 0.95:
        hint = np.array([0.0, 1.0, 0.0])
    y = np.cross(hint, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    R = _frame_with_x(z)
    return np.column_stack([R[:, 1], R[:, 2], R[:, 0]])


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit a onto unit b."""
    c = np.cross(a, b)
    s, d = float(np.linalg.norm(c)), float(a @ b)
    if s < 1e-12:
        if d > 0:
            return np.eye(3)
        p = _perp_basis(a)[:, 0]
        return pin.exp3(np.pi * p)
    return pin.exp3(c / s * np.arctan2(s, d))


class _Operator:
    """Adapter: constant pose, callable t → pose (finite-difference twist), or an object with
    pose(t) / body_twist(t) (:mod:`manikin.inputs.operator`)."""

    def __init__(self, target: Any) -> None:
        # the operator objects of manikin.inputs.operator build valid SE3 poses: not re-checked on
        # every call (as_pose costs ~a quarter of a guided step); anything else is
        self._own = type(target).__module__ == "manikin.inputs.operator"
        if hasattr(target, "pose") and hasattr(target, "body_twist"):
            self._obj, self._fun, self._const = target, None, None
            as_pose("operator target", target.pose(0.0))
        elif callable(target):
            self._obj, self._fun, self._const = None, target, None
            as_pose("operator target", target(0.0))
        else:
            self._obj, self._fun = None, None
            self._const = as_pose("operator target", target)

    def pose(self, t: float) -> pin.SE3:
        if self._const is not None:
            return self._const
        X = self._obj.pose(t) if self._obj is not None else self._fun(t)
        if self._own and type(X) is pin.SE3:
            return X
        return as_pose("operator target", X)

    def body_twist(self, t: float) -> np.ndarray:
        if self._const is not None:
            return np.zeros(6)
        if self._obj is not None:
            V = self._obj.body_twist(t)
            if self._own and type(V) is np.ndarray and V.shape == (6,):
                return V  # manikin's own operators build finite twists from finite input
            V = np.asarray(V, dtype=float).reshape(-1)
            if V.shape != (6,) or not np.all(np.isfinite(V)):
                raise InvalidInputError("operator body_twist(t) must return 6 finite numbers.")
            return V
        a, b = self.pose(t - _FD), self.pose(t + _FD)
        return pin.log6(a.actInv(b)).vector / (2 * _FD)


# --------------------------------------------------------------------------------------------
# the generic mechanism
# --------------------------------------------------------------------------------------------
class VirtualMechanism:
    """A passive virtual mechanism coupling a manikin frame to an operator target (module doc).

    Parameters
    ----------
    mechanism: the mechanism's :class:`pinocchio.Model` (its own joints; s ∈ its Lie group).
    end_frame: name of the mechanism frame the link attaches to.
    frame: the manikin frame (e.g. ``"right_tool"``); ``frame_offset`` (SE3, default identity)
        the guided point in that frame's coordinates (X_m = ⁰M_frame · frame_offset).
    end_offset: fixed SE3 composed after the mechanism's end frame (X_s = ⁰M_end(s) · end_offset).
    operator: the operator target (see :mod:`manikin.inputs.operator`); may be set later.
    B_vm: mechanism damping (ns, ns) SPD [N·s/m, N·m·s/rad].
    K_l, B_l: virtual link stiffness / damping (6 × 6, linear then angular).
    K_o, B_o: operator spring acting on the mechanism when engaged.
    K_release, B_release: operator spring acting directly on the manikin frame when released
        (default: K_o, B_o).
    engaged: initial state (default True; ``s`` is projected from the manikin at the first step).
    """

    def __init__(
        self,
        mechanism: pin.Model,
        end_frame: str,
        *,
        frame: str,
        frame_offset: pin.SE3 | None = None,
        end_offset: pin.SE3 | None = None,
        operator: Any = None,
        B_vm: Any = 1.0,
        K_l: Any = (800.0, 800.0, 800.0, 200.0, 200.0, 200.0),
        B_l: Any = (40.0, 40.0, 40.0, 4.0, 4.0, 4.0),
        K_o: Any = (200.0, 200.0, 200.0, 20.0, 20.0, 20.0),
        B_o: Any = (20.0, 20.0, 20.0, 2.0, 2.0, 2.0),
        K_release: Any = None,
        B_release: Any = None,
        engaged: bool = True,
        name: str | None = None,
    ) -> None:
        if not isinstance(mechanism, pin.Model):
            raise InvalidInputError("mechanism must be a pinocchio.Model built for the guide.")
        if not mechanism.existFrame(end_frame):
            raise InvalidInputError(f"the mechanism has no frame {end_frame!r}.")
        self.mech = mechanism
        self.mdata = mechanism.createData()
        self.end_id = mechanism.getFrameId(end_frame)
        self.ns, self.nqs = mechanism.nv, mechanism.nq
        self.frame = frame
        self.name = name or f"{type(self).__name__}:{frame}"
        self.frame_offset = (
            pin.SE3.Identity() if frame_offset is None else as_pose("frame_offset", frame_offset)
        )
        self.end_offset = (
            pin.SE3.Identity() if end_offset is None else as_pose("end_offset", end_offset)
        )
        self.B_vm = _spd(f"B_vm of guide {self.name!r}", B_vm, self.ns)
        self.K_l = gain_matrix(f"K_l of guide {self.name!r}", K_l, 6)
        self.B_l = gain_matrix(f"B_l of guide {self.name!r}", B_l, 6)
        self.K_o = gain_matrix(f"K_o of guide {self.name!r}", K_o, 6)
        self.B_o = gain_matrix(f"B_o of guide {self.name!r}", B_o, 6)
        self.K_release = (
            self.K_o.copy()
            if K_release is None
            else gain_matrix(f"K_release of guide {self.name!r}", K_release, 6)
        )
        self.B_release = (
            self.B_o.copy()
            if B_release is None
            else gain_matrix(f"B_release of guide {self.name!r}", B_release, 6)
        )
        self.operator = None if operator is None else _Operator(operator)
        self.s = pin.neutral(mechanism)
        self.engaged = bool(engaged)
        self._needs_projection = self.engaged
        self.frame_id: int | None = None
        self._model: Model | None = None

    # -- binding and state --------------------------------------------------------------------
    def bind(self, model: Model) -> None:
        """Resolve the manikin frame on ``model`` (raises FrameNotFoundError)."""
        self.frame_id = model.frame_id(self.frame)
        self._model = model

    def set_operator(self, target: Any) -> None:
        """Replace the operator target (pose, callable or operator input object)."""
        self.operator = _Operator(target)

    def engage(self) -> None:
        """Switch the guide on; s is projected from the manikin frame at the next step."""
        self.engaged = True
        self._needs_projection = True

    def release(self) -> None:
        """Switch the guide off: the operator spring then acts directly on the manikin frame."""
        self.engaged = False
        self._needs_projection = False

    # -- mechanism kinematics -----------------------------------------------------------------
    def _check_s(self, s: Any) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1)
        if s.shape != (self.nqs,):
            raise InvalidInputError(f"s has shape {s.shape}; the mechanism has nq = {self.nqs}.")
        if not np.all(np.isfinite(s)):
            raise InvalidInputError("s contains NaN or inf.")
        return s

    def end_placement(self, s: Any) -> pin.SE3:
        """X_s(s) = ⁰M_end(s) · end_offset (world)."""
        return self._end_placement(self._check_s(s))

    def _is_state(self, s: Any) -> bool:
        """s is a float array of the mechanism's nq (what the step writes): the hot path skips
        re-checking it (its finiteness is checked on the step's result)."""
        return type(s) is np.ndarray and s.dtype == np.float64 and s.shape == (self.nqs,)

    def _end_placement(self, s: np.ndarray) -> pin.SE3:
        """:meth:`end_placement` of a checked s (the guide's own state in the hot path)."""
        pin.framesForwardKinematics(self.mech, self.mdata, s)
        return self.mdata.oMf[self.end_id] * self.end_offset

    def end_jacobian(self, s: Any) -> np.ndarray:
        """WORLD Jacobian (6 × ns) of the end frame: spatial twist = J ṡ (the end offset is
        rigid, so it does not change the spatial twist)."""
        s = self._check_s(s)
        J = pin.computeFrameJacobian(self.mech, self.mdata, s, self.end_id, pin.WORLD)
        return np.asarray(J).reshape(6, self.ns)  # pin returns (6,) when ns = 1

    def internal(self, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Internal potential U(s) [J], its gradient ∂U/∂s (ns,) on the tangent space
        (U(s ⊕ δ) ≈ U + ∂U/∂s · δ) and a positive semidefinite Hessian approximation (ns × ns,
        used by the linearly implicit step).  Default: none."""
        return 0.0, np.zeros(self.ns), np.zeros((self.ns, self.ns))

    def project(self, X: pin.SE3, s0: np.ndarray | None = None, iters: int = 30) -> np.ndarray:
        """s minimising ½ e_lᵀK_l e_l for the manikin placement X (Gauss–Newton on the group)."""
        s = self.s.copy() if s0 is None else self._check_s(s0).copy()
        W = self.K_l + 1e-9 * np.eye(6)
        for _ in range(iters):
            Xs = self.end_placement(s)
            M = X.actInv(Xs)
            e = pin.log6(M).vector
            Js = pin.Jlog6(M) @ Xs.actionInverse @ self.end_jacobian(s)
            H = Js.T @ W @ Js + 1e-12 * np.eye(self.ns)
            ds = -np.linalg.solve(H, Js.T @ W @ e)
            s = pin.integrate(self.mech, s, ds)
            if np.linalg.norm(ds) < 1e-12:
                break
        return s

    # -- evaluation (hot path) ----------------------------------------------------------------
    def manikin_placement(self, data: pin.Data) -> pin.SE3:
        """X_m = ⁰M_frame · frame_offset (kinematics already in ``data``)."""
        return data.oMf[self.frame_id] * self.frame_offset

    def evaluate(
        self, pm: pin.Model, data: pin.Data, t: float, t_rate: float | None = None
    ) -> dict[str, Any]:
        """All coupling terms at the state in ``data`` (manikin) and ``self.s`` (mechanism).

        ``t_rate``: time at which the operator's twist is taken (default t; the guided step uses
        the mid-step t + h/2, the midpoint rule for the target's motion over the step)."""
        if self.frame_id is None:
            raise InvalidInputError(f"guide {self.name!r} is not bound to a model; call bind().")
        if self.operator is None:
            raise InvalidInputError(f"guide {self.name!r} has no operator target; set_operator().")
        Xm = self.manikin_placement(data)
        Jm = pin.getFrameJacobian(pm, data, self.frame_id, pin.WORLD)
        Xo = self.operator.pose(t)
        Vo = self.operator.body_twist(t if t_rate is None else t_rate)
        if not self.engaged:
            M = Xm.actInv(Xo)
            Jl = pin.Jlog6(M)
            return {
                "engaged": False,
                "e": pin.log6(M).vector,
                "J": Jl @ Xo.actionInverse @ Jm,
                "r": Jl @ Vo,
            }
        if self._needs_projection:
            self.s = self.project(Xm)
            self._needs_projection = False
        s = self.s
        Xs = self._end_placement(s) if self._is_state(s) else self.end_placement(s)
        Js = np.asarray(
            pin.computeFrameJacobian(self.mech, self.mdata, s, self.end_id, pin.WORLD)
        ).reshape(6, self.ns)
        Ml = Xm.actInv(Xs)
        Jll = pin.Jlog6(Ml)
        A_l = Jll @ Xs.actionInverse
        Mo = Xs.actInv(Xo)
        Jlo = pin.Jlog6(Mo)
        U, gU, HU = self.internal(s)
        return {
            "engaged": True,
            "e_l": pin.log6(Ml).vector,
            "J_lm": A_l @ Jm,
            "J_ls": A_l @ Js,
            "e_o": pin.log6(Mo).vector,
            "J_os": Jlo @ Xo.actionInverse @ Js,
            "r_o": Jlo @ Vo,
            "U": U,
            "grad_U": gU,
            "hess_U": HU,
        }

    def stored(self, ev: dict[str, Any]) -> float:
        """Energy stored in this guide's springs (and internal potential) [J]."""
        if not ev["engaged"]:
            return 0.5 * float(ev["e"] @ self.K_release @ ev["e"])
        return (
            0.5 * float(ev["e_l"] @ self.K_l @ ev["e_l"])
            + 0.5 * float(ev["e_o"] @ self.K_o @ ev["e_o"])
            + float(ev["U"])
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, frame={self.frame!r}, ns={self.ns})"


def _add_end(m: pin.Model, jid: int, name: str = "end") -> None:
    m.addFrame(pin.Frame(name, jid, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))


class AxisGuide(VirtualMechanism):
    """A prismatic joint along ``axis`` through ``origin`` with the end frame's orientation fixed:
    X_s(s) = (R_end, origin + s · axis), s ∈ ℝ [m].  One DOF is left to the operator.

    ``orientation``: the fixed end-frame rotation (3 × 3, world).  Default: a rotation whose +x
    is ``axis`` (the drill's +x on the drilling axis); ``keep_roll=True`` instead takes, at each
    engagement, the manikin frame's current rotation turned minimally so that its +x lies on the
    axis (the roll about the axis stays where the hand holds it).
    """

    def __init__(
        self,
        origin: Any,
        axis: Any,
        *,
        frame: str,
        orientation: Any = None,
        keep_roll: bool = False,
        B_vm: Any = 1.0,
        **kwargs: Any,
    ) -> None:
        self.origin = _point("origin", origin)
        self.axis = _unit("axis", axis)
        Ra = _frame_with_x(self.axis)
        m = pin.Model()
        j = m.addJoint(0, pin.JointModelPX(), pin.SE3(Ra, self.origin), "axis_slide")
        m.lowerPositionLimit[:] = -1e3
        m.upperPositionLimit[:] = 1e3
        _add_end(m, j)
        R_end = Ra if orientation is None else as_pose("orientation", _rot4(orientation)).rotation
        self.keep_roll = bool(keep_roll)
        super().__init__(
            m,
            "end",
            frame=frame,
            end_offset=pin.SE3(Ra.T @ R_end, np.zeros(3)),
            B_vm=B_vm,
            **kwargs,
        )

    def project(self, X: pin.SE3, s0: np.ndarray | None = None, iters: int = 30) -> np.ndarray:
        """s = axisᵀ(p − origin) (closed form); with ``keep_roll`` also resets the orientation."""
        if self.keep_roll:
            R = _min_rotation(X.rotation[:, 0], self.axis) @ X.rotation
            Ra = _frame_with_x(self.axis)
            self.end_offset = pin.SE3(Ra.T @ R, np.zeros(3))
        return np.array([float(self.axis @ (X.translation - self.origin))])


def _rot4(R: Any) -> np.ndarray:
    if isinstance(R, pin.SE3):
        return R.homogeneous
    H = np.eye(4)
    arr = np.asarray(R, dtype=float)
    if arr.shape != (3, 3):
        raise InvalidInputError(f"orientation must be a 3×3 rotation, got shape {arr.shape}.")
    H[:3, :3] = arr
    return H


class PlaneGuide(VirtualMechanism):
    """A planar joint on the plane through ``origin`` with unit ``normal``: the end frame slides
    on the plane (2 DOF [m]) and turns about the normal (1 DOF [rad]); its tilt is fixed.
    ``orientation`` (3 × 3): the end frame's rotation at zero turn (default: z = normal)."""

    def __init__(
        self,
        origin: Any,
        normal: Any,
        *,
        frame: str,
        orientation: Any = None,
        B_vm: Any = 1.0,
        **kwargs: Any,
    ) -> None:
        self.origin = _point("origin", origin)
        self.normal = _unit("normal", normal)
        Rp = _frame_with_z(self.normal)
        m = pin.Model()
        j = m.addJoint(0, pin.JointModelPlanar(), pin.SE3(Rp, self.origin), "plane")
        _add_end(m, j)
        R_end = Rp if orientation is None else as_pose("orientation", _rot4(orientation)).rotation
        super().__init__(
            m,
            "end",
            frame=frame,
            end_offset=pin.SE3(Rp.T @ R_end, np.zeros(3)),
            B_vm=B_vm,
            **kwargs,
        )


class PointingGuide(VirtualMechanism):
    """A lamp: free translation (3 DOF, left to the operator) and a spherical rotation whose +x
    is aimed at ``target_point`` by an internal spring.

    Internal potential U = ½ k_aim θ², θ the angle between the end frame's +x and the direction
    from its origin to the target point (the error of :class:`manikin.ports.frame_ports.Gaze`: e =
    S₂ᵀ g,
    |e| = θ, de/dt = J_aim ṡ), so ∂U/∂s = k_aim J_aimᵀ e.  The roll about +x is left free.
    The operator spring acts on the position only when engaged (angular K_o, B_o = 0 by
    default); released, its full ``K_release`` (default: K_o's linear part and ``K_release_ang``
    angular) acts on the manikin frame.
    """

    def __init__(
        self,
        target_point: Any,
        *,
        frame: str,
        k_aim: float = 400.0,
        B_vm: Any = (5.0, 5.0, 5.0, 5.0, 5.0, 5.0),
        K_o: Any = (200.0, 200.0, 200.0, 0.0, 0.0, 0.0),
        B_o: Any = (20.0, 20.0, 20.0, 0.0, 0.0, 0.0),
        K_release: Any = (200.0, 200.0, 200.0, 20.0, 20.0, 20.0),
        B_release: Any = (20.0, 20.0, 20.0, 2.0, 2.0, 2.0),
        **kwargs: Any,
    ) -> None:
        self.target_point = _point("target_point", target_point)
        k = float(k_aim)
        if not (np.isfinite(k) and k >= 0):
            raise GainError(f"k_aim = {k_aim!r} must be finite and ≥ 0 [N·m/rad].")
        self.k_aim = k
        self.S2 = _perp_basis(np.array([1.0, 0.0, 0.0]))
        m = pin.Model()
        j1 = m.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), "lamp_position")
        j2 = m.addJoint(j1, pin.JointModelSpherical(), pin.SE3.Identity(), "lamp_direction")
        m.lowerPositionLimit[:] = -1e3
        m.upperPositionLimit[:] = 1e3
        _add_end(m, j2)
        super().__init__(
            m,
            "end",
            frame=frame,
            B_vm=B_vm,
            K_o=K_o,
            B_o=B_o,
            K_release=K_release,
            B_release=B_release,
            **kwargs,
        )

    def aim_error(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(e (2,), J_aim (2 × ns)) with de/dt = J_aim ṡ; |e| = θ [rad]."""
        return self._aim_error(self._check_s(s))

    def _aim_error(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`aim_error` of a checked s (the guide's own state in the hot path)."""
        pin.framesForwardKinematics(self.mech, self.mdata, s)
        X = self.mdata.oMf[self.end_id] * self.end_offset
        R = X.rotation
        w = R.T @ (self.target_point - X.translation)
        nw = float(np.linalg.norm(w))
        if nw < 1e-9:
            raise InvalidInputError(
                f"guide {self.name!r}: the lamp is at its target point; aim at a point "
                "away from it."
            )
        b = w / nw
        g, G = _x_axis_rotvec(b, self.S2)
        P = (self.S2.T @ G) @ ((np.eye(3) - np.outer(b, b)) / nw)
        Jl = pin.computeFrameJacobian(self.mech, self.mdata, s, self.end_id, pin.LOCAL)
        Jl = self.end_offset.actionInverse @ np.asarray(Jl).reshape(6, self.ns)
        return self.S2.T @ g, P @ (_skew(w) @ Jl[3:] - Jl[:3])

    def internal(self, s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """U = ½ k_aim |e|², ∂U/∂s = k_aim J_aimᵀ e, Gauss–Newton Hessian k_aim J_aimᵀ J_aim."""
        if self.k_aim == 0.0:
            return 0.0, np.zeros(self.ns), np.zeros((self.ns, self.ns))
        e, J = self._aim_error(s) if s is self.s and self._is_state(s) else self.aim_error(s)
        return 0.5 * self.k_aim * float(e @ e), self.k_aim * (J.T @ e), self.k_aim * (J.T @ J)


_EX_SKEW = _skew(np.array([1.0, 0.0, 0.0]))


def _x_axis_rotvec(b: np.ndarray, S2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_axis_rotvec(e_x, b, S2)`` (manikin.ports.frame_ports) with e_x × b = (0, −b_z, b_y)
    written out instead of np.cross (the same products; np.cross's overhead is a tenth of a
    guided step)."""
    c = np.array([0.0, -b[2], b[1]])
    s = float(np.linalg.norm(c))
    d = float(b[0])
    A = _EX_SKEW
    if s < 1e-9:
        if d > 0.0:  # aligned: g ≈ c, G ≈ [a]×
            return c, A.copy()
        theta = np.pi  # antiparallel: undefined direction; pick one, stay finite
        return theta * S2[:, 0], (theta / 1e-9) * A
    theta = float(np.arctan2(s, d))
    f = theta / s
    ds_db = (c @ A) / s  # ∂s/∂b = cᵀ[a]× / s
    dtheta_db = (d * ds_db - s * _EX) / (s * s + d * d)
    df_db = dtheta_db / s - theta * ds_db / (s * s)
    return f * c, f * A + np.outer(c, df_db)


_EX = np.array([1.0, 0.0, 0.0])


class SerialGuide(VirtualMechanism):
    """Serial composition: the mechanism of ``second`` mounted on the end frame of ``first``.

    The combined model is ``pin.appendModel(first, second)`` with second's universe placed at
    first's end frame (its end offset included) composed with ``mount`` (SE3, default identity):
    second's geometry (origin, axis…) is then read in first's moving end frame.  The end frame is
    second's (with its end offset); s = (s_first, s_second); B_vm defaults to
    blockdiag(first.B_vm, second.B_vm).  Guides with an internal potential (e.g.
    :class:`PointingGuide`) cannot be composed (InvalidInputError).

    Example: ``SerialGuide(PlaneGuide(o, n, frame=f, ...), AxisGuide((0, 0, 0), (0, 0, 1),
    frame=f, ...), frame=f)`` — a slide along the plane's normal mounted on the plane guide.
    """

    def __init__(
        self,
        first: VirtualMechanism,
        second: VirtualMechanism,
        *,
        frame: str,
        mount: pin.SE3 | None = None,
        B_vm: Any = None,
        **kwargs: Any,
    ) -> None:
        for g in (first, second):
            if not isinstance(g, VirtualMechanism):
                raise InvalidInputError(f"{g!r} is not a VirtualMechanism.")
            if type(g).internal is not VirtualMechanism.internal:
                raise InvalidInputError(
                    f"{type(g).__name__} has an internal potential and cannot be composed "
                    "serially; use it as a separate guide on its own frame."
                )
        mb = pin.Model(second.mech)
        fr = mb.frames[second.end_id]
        fr.name = "serial_end"
        mb.frames[second.end_id] = fr
        aMb = first.end_offset * (pin.SE3.Identity() if mount is None else as_pose("mount", mount))
        m = pin.appendModel(first.mech, mb, first.end_id, aMb)
        self.parts = (first, second)
        if B_vm is None:
            B_vm = np.block(
                [
                    [first.B_vm, np.zeros((first.ns, second.ns))],
                    [np.zeros((second.ns, first.ns)), second.B_vm],
                ]
            )
        super().__init__(
            m, "serial_end", frame=frame, end_offset=second.end_offset, B_vm=B_vm, **kwargs
        )


# --------------------------------------------------------------------------------------------
# a point-on-plane contact row (drill tip against the wall)
# --------------------------------------------------------------------------------------------
class PointPlaneContact:
    """A unilateral row keeping a point of a manikin frame on the free side of a plane:
    φ = nᵀ(p − p₀) ≥ 0 [m] with p = ⁰M_frame · offset, n the plane's outward unit normal; the row
    is nᵀ(J_lin − [R o]× J_ang) (LOCAL_WORLD_ALIGNED), so that dφ/dt = row · v.  Only active
    within ``activation_distance`` of the plane and, when ``half_size`` is given, inside the
    rectangle |t_i ᵀ(p − p₀)| ≤ half_size_i of the plane (t_1, t_2 ⊥ n)."""

    def __init__(
        self,
        model: Model,
        frame: str,
        point: Any,
        normal: Any,
        *,
        offset: Any = (0.0, 0.0, 0.0),
        activation_distance: float = 0.05,
        half_size: Any = None,
        name: str | None = None,
    ) -> None:
        self.model = model
        self.frame_id = model.frame_id(frame)
        self.p0 = _point("point", point)
        self.n = _unit("normal", normal)
        self.offset = _point("offset", offset)
        self.T = _perp_basis(self.n)
        self.half = None if half_size is None else np.asarray(half_size, float).reshape(2)
        self.activation_distance = float(activation_distance)
        self.name = name or f"contact:{frame}|plane"
        self._data = model.model.createData()

    def gap(self, q: np.ndarray) -> float:
        """φ(q) [m]."""
        pin.framesForwardKinematics(self.model.model, self._data, q)
        X = self._data.oMf[self.frame_id]
        return float(self.n @ (X.act(self.offset) - self.p0))

    def rows(self, q: np.ndarray, v_free: np.ndarray | None = None, h: float = 0.0):
        from manikin.constraints.stage import ConstraintRows

        pm = self.model.model
        pin.framesForwardKinematics(pm, self._data, q)
        X = self._data.oMf[self.frame_id]
        p = X.act(self.offset)
        d = p - self.p0
        phi = float(self.n @ d)
        inside = self.half is None or bool(np.all(np.abs(self.T.T @ d) <= self.half))
        if phi > self.activation_distance or not inside:
            return ConstraintRows(np.zeros((0, pm.nv)), np.zeros(0), [], phi)
        J = pin.computeFrameJacobian(pm, self._data, q, self.frame_id, pin.LOCAL_WORLD_ALIGNED)
        ro = X.rotation @ self.offset
        row = self.n @ (J[:3] - _skew(ro) @ J[3:])
        return ConstraintRows(row[None, :], np.array([phi]), [self.name], phi)


# --------------------------------------------------------------------------------------------
# the coupled step
# --------------------------------------------------------------------------------------------
class GuideCoupling:
    """The virtual mechanisms' blocks of the one control step (module docstring).

    Built by :class:`~manikin.sim.simulation.ControlStep` for its ``guides``: :meth:`add_blocks`
    adds, for every guide, its terms to the manikin's closed-loop metric and right-hand side
    (engaged: the link and the Schur complement of the mechanism block; released: the operator
    spring on the manikin frame); after the constraint stage :meth:`mechanism_velocities` gives
    ``ṡ = B_ss⁻¹ (b_s + C v)`` and :meth:`advance` integrates ``s ⊕ h ṡ``.
    """

    def __init__(self, step: ControlStep, guides: Sequence[VirtualMechanism], implicit: bool):
        bad = [type(g).__name__ for g in guides if not isinstance(g, VirtualMechanism)]
        if bad:
            raise InvalidInputError(
                f"guides must be VirtualMechanism instances (AxisGuide, PointingGuide, "
                f"PlaneGuide, SerialGuide), got {bad}."
            )
        names = [g.name for g in guides]
        if len(set(names)) != len(names):
            raise InvalidInputError(f"guide names must be distinct, got {names}.")
        for g in guides:
            g.bind(step.model)
        self.step = step
        self.guides = list(guides)
        self.theta = 1.0 if implicit else 0.0
        self.h = step.h
        self.evs: list[dict[str, Any]] = []
        self.blocks: list[tuple | None] = []

    def dampers(self, g: VirtualMechanism) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Effective dampers of the linearly implicit springs: B + θ h K (link, operator,
        released operator spring), θ = 1 with implicit springs else 0."""
        th = self.theta * self.h
        return g.B_l + th * g.K_l, g.B_o + th * g.K_o, g.B_release + th * g.K_release

    def add_blocks(self, B: np.ndarray, b: np.ndarray, t: float) -> None:
        """Add every guide's terms to B (nv × nv) and b (nv,) in place (kinematics of the step
        at its configuration already computed)."""
        step = self.step
        tr = t + 0.5 * self.h * self.theta
        self.evs = [g.evaluate(step.pm, step.data, t, tr) for g in self.guides]
        self.blocks = [
            self._add_guide(g, ev, B, b) for g, ev in zip(self.guides, self.evs, strict=True)
        ]

    def _add_guide(self, g, ev, B, b):
        Bl, Bo, Br = self.dampers(g)
        if not ev["engaged"]:
            J = ev["J"]
            B += J.T @ Br @ J
            b += J.T @ (g.K_release @ ev["e"] + Br @ ev["r"])
            return None
        Jlm, Jls, Jos = ev["J_lm"], ev["J_ls"], ev["J_os"]
        nb = self.step._nb
        if nb is not None:  # compiled: the same terms and elimination in one call
            th = self.theta * self.h
            chol = np.zeros((g.ns, g.ns))
            B0, b0 = B.copy(), b.copy()
            ok, C, bs = nb.guide_engaged_blocks(
                Jlm, Jls, Jos, Bl, Bo, g.K_l, g.K_o, ev["e_l"], ev["e_o"], ev["r_o"], g.B_vm,
                ev["hess_U"], ev["grad_U"], th, B, b, chol,
            )  # fmt: skip
            if ok:
                return (chol, C, bs, True)
            B[:], b[:] = B0, b0  # not positive definite: the numpy path below raises
        BlJm = Bl @ Jlm
        B += Jlm.T @ BlJm
        b += Jlm.T @ (g.K_l @ ev["e_l"])
        C = Jls.T @ BlJm  # ns × nv
        th = self.theta * self.h
        Bss = g.B_vm + Jls.T @ Bl @ Jls + Jos.T @ Bo @ Jos + th * ev["hess_U"]
        bs = -Jls.T @ (g.K_l @ ev["e_l"]) + Jos.T @ (g.K_o @ ev["e_o"] + Bo @ ev["r_o"])
        bs = bs - ev["grad_U"]
        chol = np.linalg.cholesky(0.5 * (Bss + Bss.T))
        Y = np.linalg.solve(chol, C)  # chol⁻¹ C
        y = np.linalg.solve(chol, bs)
        B -= Y.T @ Y
        b += Y.T @ y
        return (chol, C, bs, False)

    def mechanism_velocities(self, v: np.ndarray) -> list[np.ndarray | None]:
        """ṡ per guide (None when released) for the manikin velocity v."""
        out: list[np.ndarray | None] = []
        for blk in self.blocks:
            if blk is None:
                out.append(None)
                continue
            chol, C, bs, compiled = blk
            if compiled:
                out.append(self.step._nb.guide_velocity(chol, C, bs, v))
            else:
                out.append(np.linalg.solve(chol.T, np.linalg.solve(chol, bs + C @ v)))
        return out

    def wrenches(self, g: VirtualMechanism, ev: dict[str, Any], v, sd) -> dict[str, Any]:
        """Wrenches and relative twists of one guide: link W_l, δ_l; operator W_o, δ_o
        (released: the direct operator spring W, δ)."""
        Bl, Bo, Br = self.dampers(g)
        if not ev["engaged"]:
            d = ev["r"] - ev["J"] @ v
            return {"W": g.K_release @ ev["e"] + Br @ d, "d": d}
        dl = ev["J_ls"] @ sd - ev["J_lm"] @ v
        do = ev["r_o"] - ev["J_os"] @ sd
        return {
            "W_l": g.K_l @ ev["e_l"] + Bl @ dl,
            "d_l": dl,
            "W_o": g.K_o @ ev["e_o"] + Bo @ do,
            "d_o": do,
        }

    def _detail(self, g, ev, v, sd) -> dict[str, float]:
        hh = 0.5 * self.theta * self.h
        w = self.wrenches(g, ev, v, sd)
        if not ev["engaged"]:
            d = w["d"]
            return {
                "supplied": float(w["W"] @ ev["r"]),
                "S_link": 0.0,
                "S_operator": 0.5 * float(ev["e"] @ g.K_release @ ev["e"]),
                "U": 0.0,
                "D_link": 0.0,
                "D_operator": float(d @ (g.B_release + hh * g.K_release) @ d),
                "D_vm": 0.0,
                "D_internal": 0.0,
            }
        dl, do = w["d_l"], w["d_o"]
        return {
            "supplied": float(w["W_o"] @ ev["r_o"]),
            "S_link": 0.5 * float(ev["e_l"] @ g.K_l @ ev["e_l"]),
            "S_operator": 0.5 * float(ev["e_o"] @ g.K_o @ ev["e_o"]),
            "U": float(ev["U"]),
            "D_link": float(dl @ (g.B_l + hh * g.K_l) @ dl),
            "D_operator": float(do @ (g.B_o + hh * g.K_o) @ do),
            "D_vm": float(sd @ g.B_vm @ sd),
            "D_internal": hh * float(sd @ ev["hess_U"] @ sd),
        }

    def energy_terms(self, v, sdots, evs=None) -> dict[str, Any]:
        """The guides' powers at the manikin velocity v and mechanism velocities ``sdots``:
        ``supplied`` (Σ W_oᵀr_o, or the released spring's Wᵀr) [W], ``stored`` (springs and
        internal potentials) [J], ``dissipated`` [W]: δ_lᵀ(B_l + ½θhK_l)δ_l +
        δ_oᵀ(B_o + ½θhK_o)δ_o + ṡᵀB_vmṡ + ½θh ṡᵀH_Uṡ (the ½θhK parts are the numerical
        dampers of the linearly implicit springs); per guide in ``detail``."""
        evs = self.evs if evs is None else evs
        detail = [
            self._detail(g, ev, v, sd) for g, ev, sd in zip(self.guides, evs, sdots, strict=True)
        ]
        sup = np.array([dd["supplied"] for dd in detail])
        st = np.array([dd["S_link"] + dd["S_operator"] + dd["U"] for dd in detail])
        dis = np.array(
            [dd["D_link"] + dd["D_operator"] + dd["D_vm"] + dd["D_internal"] for dd in detail]
        )
        return {
            "supplied": float(np.sum(sup)),
            "stored": float(np.sum(st)),
            "dissipated": float(np.sum(dis)),
            "per_guide_supplied": sup,
            "per_guide_stored": st,
            "per_guide_dissipated": dis,
            "detail": detail,
        }

    def advance(self, sdots: Sequence[np.ndarray | None]) -> None:
        """s ⊕ h ṡ for every engaged guide (in place)."""
        for g, sd in zip(self.guides, sdots, strict=True):
            if sd is not None:
                g.s = pin.integrate(g.mech, g.s, self.h * sd)


class GuidedStep:
    """Manikin ports + guides (virtual mechanisms) + constraint stage, one Euler step of size dt:
    a :class:`~manikin.sim.simulation.ControlStep` with ``guides`` (the closed loop of eq. 6 with
    every guide's block, eliminated by Schur complement; the constraint stage takes the metric
    B_eff on its fast path), plus the per-guide power terms of the recorded runs.
    """

    def __init__(
        self,
        model: Model,
        ports: Sequence[Port],
        guides: Sequence[VirtualMechanism],
        *,
        dt: float,
        plant: Any = None,
        constraints: Any = None,
        implicit_springs: bool = True,
    ) -> None:
        from manikin.control.plant import SecondOrderPlant, make_plant

        if isinstance(make_plant(plant), SecondOrderPlant):
            raise InvalidInputError("guides support the first-order plant only (B_a v = Γ).")
        if constraints is not None and not hasattr(constraints, "solve"):
            raise InvalidInputError(f"constraints={constraints!r} has no solve() method.")
        self.ctrl = ControlStep(
            model,
            ports,
            dt=dt,
            plant=plant,
            guides=guides,
            constraints=constraints,
            implicit_springs=implicit_springs,
        )
        loop = self.ctrl._loop
        # no guides: the plain step, with an empty coupling for the guide terms
        self.coupling: GuideCoupling = (
            loop.coupling if loop is not None else GuideCoupling(self.ctrl, [], implicit_springs)
        )
        self.theta = self.coupling.theta
        self.model = model
        self.guides = self.coupling.guides
        self.constraints = constraints
        self.h = self.ctrl.h
        self.solution: Any = None

    def _dampers(self, g: VirtualMechanism) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.coupling.dampers(g)

    def solve(self, q: np.ndarray, t: float) -> dict[str, Any]:
        """Velocities (v, ṡ per guide) and every term of the step at (t, q, s)."""
        c = self.ctrl
        v_free, B = c.closed_loop(q, t)
        v = c._constrain(q, v_free, B, t)
        sol = c.solution
        self.solution = sol
        sdots = self.coupling.mechanism_velocities(v)
        return {
            "v": v,
            "v_free": v_free,
            "B": B,
            "sdot": sdots,
            "evs": self.coupling.evs,
            "solution": sol,
        }

    def _port_terms(self, v: np.ndarray) -> dict[str, Any]:
        """Per-port supplied Wᵀr, stored ½eᵀKe, D_Bc and D_Ba = vᵀB_a v (plain ports)."""
        c = self.ctrl
        rel = c.r - c.J @ v
        Bc_rel = c.Bc @ rel
        ke = c.K @ c.e
        W = ke + Bc_rel
        n = len(c.ports)
        out = {k: np.zeros(n) for k in ("supplied", "stored", "D_Bc")}
        for i in range(n):
            a, z = int(c.offsets[i]), int(c.offsets[i + 1])
            out["supplied"][i] = W[a:z] @ c.r[a:z]
            out["stored"][i] = 0.5 * c.e[a:z] @ ke[a:z]
            out["D_Bc"][i] = rel[a:z] @ Bc_rel[a:z]
        out["D_Ba"] = float(v @ c.B_a @ v)
        return out

    def guide_wrenches(self, g: VirtualMechanism, ev: dict[str, Any], v, sd) -> dict[str, Any]:
        """Wrenches and relative twists of one guide (:meth:`GuideCoupling.wrenches`)."""
        return self.coupling.wrenches(g, ev, v, sd)

    def terms(self, out: dict[str, Any]) -> dict[str, Any]:
        """Power terms of a :meth:`solve` result [W]: per port and per guide
        (:meth:`GuideCoupling.energy_terms`)."""
        v = out["v"]
        pt = self._port_terms(v)
        g = self.coupling.energy_terms(v, out["sdot"], out["evs"])
        sol = out["solution"]
        dc = 0.0
        if sol is not None and len(sol.lam):
            dc = float(-np.asarray(sol.lam) @ (np.asarray(sol.J_c) @ v))
        return {
            "port_supplied": pt["supplied"],
            "port_stored": pt["stored"],
            "D_Bc": pt["D_Bc"],
            "D_Ba": pt["D_Ba"],
            "guide_supplied": g["per_guide_supplied"],
            "guide_stored": g["per_guide_stored"],
            "guide_dissipated": g["per_guide_dissipated"],
            "guide_detail": g["detail"],
            "D_c": dc,
        }

    def advance(self, q: np.ndarray, out: dict[str, Any]) -> np.ndarray:
        """q⁺ = q ⊕ h v and, for engaged guides, s⁺ = s ⊕ h ṡ (in place)."""
        self.coupling.advance(out["sdot"])
        return pin.integrate(self.ctrl.pm, q, self.h * out["v"])

    def stored_now(self, q: np.ndarray, t: float) -> float:
        """Total stored energy (ports + guides) at (t, q, s) without stepping."""
        c = self.ctrl
        c.evaluate(q, t)
        S = float(0.5 * c.e @ c.K @ c.e) if c.M else 0.0
        for g in self.guides:
            S += g.stored(g.evaluate(c.pm, c.data, t))
        return S


@dataclass(frozen=True)
class GuideEnergyBalance:
    """supplied + E_switch = Δstored + dissipated + residual [J] over a guided run;
    ``relative_residual = |residual| / (|supplied| + |E_switch| + |Δstored| + dissipated)``."""

    supplied: float
    delta_stored: float
    dissipated: float
    dissipated_guides: float
    dissipated_constraints: float
    switch: float
    residual: float
    relative_residual: float
    per_guide: dict[str, dict[str, float]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            k: float(getattr(self, k)) for k in self.__dataclass_fields__ if k != "per_guide"
        }
        out["per_guide"] = {n: dict(v) for n, v in self.per_guide.items()}
        return out


@dataclass
class GuidedRun:
    """A recorded guided run: rows k = 0..N at t_k (q_k, s_k, the velocity applied over
    [t_k, t_k+1]).  ``s``, ``sdot``, ``engaged``: per guide name.  ``placements``: per guide,
    the manikin frame's placement (N+1, 4, 4); ``end_placements`` the mechanism end's (NaN when
    released).  Energies: accumulated (rectangle rule) ``E_supplied``, ``E_dissipated``,
    ``E_dissipated_guides``, ``E_constraint``, ``E_switch`` and the stored energy ``stored``.
    ``guide_energy``: per guide name, the stored ``S_link``, ``S_operator``, ``U`` (N+1,) [J]
    and the accumulated ``E_supplied``, ``E_link``, ``E_operator``, ``E_vm``, ``E_internal`` [J]
    (supplied by its operator; dissipated in B_l, B_o, B_vm, and the aim spring's implicit
    damper)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    s: dict[str, np.ndarray]
    engaged: dict[str, np.ndarray]
    placements: dict[str, np.ndarray]
    end_placements: dict[str, np.ndarray]
    operator_placements: dict[str, np.ndarray]
    stored: np.ndarray
    E_supplied: np.ndarray
    E_dissipated: np.ndarray
    E_dissipated_guides: np.ndarray
    E_constraint: np.ndarray
    E_switch: np.ndarray
    min_gap: np.ndarray
    lam_max: np.ndarray
    guide_energy: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)

    def passivity_observer(self) -> np.ndarray:
        """E(k) = energy supplied by all targets (ports and operators) up to t_k [J]; passive
        interconnection ⇒ E(k) ≥ −S(0) − Σ switch jumps."""
        return self.E_supplied.copy()

    def energy_balance(self, start: int = 0) -> GuideEnergyBalance:
        """The balance from row ``start`` to the last row."""
        sup = float(self.E_supplied[-1] - self.E_supplied[start])
        dS = float(self.stored[-1] - self.stored[start])
        D = float(self.E_dissipated[-1] - self.E_dissipated[start])
        Dg = float(self.E_dissipated_guides[-1] - self.E_dissipated_guides[start])
        Dc = float(self.E_constraint[-1] - self.E_constraint[start])
        sw = float(self.E_switch[-1] - self.E_switch[start])
        res = sup + sw - (dS + D + Dc)
        scale = abs(sup) + abs(sw) + abs(dS) + abs(D) + abs(Dc)
        per = {}
        for name, ge in self.guide_energy.items():
            per[name] = {
                k: float(ge[k][-1] - ge[k][start])
                for k in ("E_supplied", "E_link", "E_operator", "E_vm", "E_internal")
            }
            for k in ("S_link", "S_operator", "U"):
                per[name]["delta_" + k] = float(ge[k][-1] - ge[k][start])
        return GuideEnergyBalance(
            supplied=sup,
            delta_stored=dS,
            dissipated=D,
            dissipated_guides=Dg,
            dissipated_constraints=Dc,
            switch=sw,
            residual=res,
            relative_residual=abs(res) / scale if scale > 0 else 0.0,
            per_guide=per,
        )


Event = tuple[float, VirtualMechanism, str]


def simulate_guided(
    model: Model,
    ports: Sequence[Port],
    guides: Sequence[VirtualMechanism],
    *,
    dt: float,
    duration: float,
    constraints: Any = None,
    plant: Any = None,
    q0: np.ndarray | None = None,
    t0: float = 0.0,
    events: Sequence[Event] = (),
    callback: Callable[[int, float, np.ndarray], None] | None = None,
    implicit_springs: bool = True,
) -> GuidedRun:
    """Run the coupled (q, s) system with Euler steps for ``round(duration/dt)`` steps: the
    one control step (:class:`GuidedStep`, a :class:`~manikin.sim.simulation.ControlStep` with
    ``guides``) plus engage / release events and the per-guide recording of a
    :class:`GuidedRun`.

    ``events``: ``(t_event, guide, "engage" | "release")``, applied at the first step with
    t ≥ t_event (an engaged guide projects s from the manikin frame at that step).  The stored
    energy jump each event causes is accumulated in ``E_switch``.
    """
    step = GuidedStep(
        model,
        ports,
        guides,
        dt=dt,
        plant=plant,
        constraints=constraints,
        implicit_springs=implicit_springs,
    )
    try:
        T = float(duration)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"duration = {duration!r} is not a number.") from exc
    if not (np.isfinite(T) and T >= 0):
        raise InvalidInputError(f"duration = {duration!r} must be finite and ≥ 0 [s].")
    evs = _checked_events(events, step)
    q = model.neutral() if q0 is None else model.check_configuration(q0, "q0")
    q = np.array(q, dtype=float)
    h = step.h
    N = int(round(T / h))
    rec = _GuidedRecorder(step, N + 1)
    ie = 0
    for k in range(N + 1):
        t = float(t0) + k * h
        ie = rec.apply_events(evs, ie, q, t)
        out = step.solve(q, t)
        tm = step.terms(out)
        rec.record(k, t, q, out, tm)
        if callback is not None:
            callback(k, t, q)
        if k == N:
            break
        rec.accumulate(tm, h)
        q = step.advance(q, out)
        if not np.all(np.isfinite(q)):
            raise InvalidInputError(
                f"the state became non-finite at t = {t + h:.6g} s; reduce dt or the gains."
            )
    return rec.run(model, h, T)


def _checked_events(events: Sequence[Event], step: GuidedStep) -> list[Event]:
    evs = sorted(events, key=lambda e: float(e[0]))
    for te, g, what in evs:
        if what not in ("engage", "release"):
            raise InvalidInputError(f"event {what!r} is unknown; use 'engage' or 'release'.")
        if g not in step.guides:
            raise InvalidInputError(f"event on {g!r}, which is not among the guides.")
        if not np.isfinite(float(te)):
            raise InvalidInputError("event times must be finite.")
    return evs


_GUIDE_E_KEYS = ("E_supplied", "E_link", "E_operator", "E_vm", "E_internal")
_GUIDE_P_KEYS = ("supplied", "D_link", "D_operator", "D_vm", "D_internal")


class _GuidedRecorder:
    """The rows of a :class:`GuidedRun` (see :func:`simulate_guided`)."""

    def __init__(self, step: GuidedStep, rows: int) -> None:
        self.step = step
        G = step.guides
        nq, nv = step.model.nq, step.model.nv
        self.t = np.zeros(rows)
        self.q = np.zeros((rows, nq))
        self.v = np.zeros((rows, nv))
        self.s = {g.name: np.full((rows, g.nqs), np.nan) for g in G}
        self.engaged = {g.name: np.zeros(rows, dtype=bool) for g in G}
        self.X = {g.name: np.zeros((rows, 4, 4)) for g in G}
        self.Xs = {g.name: np.full((rows, 4, 4), np.nan) for g in G}
        self.Xo = {g.name: np.zeros((rows, 4, 4)) for g in G}
        self.stored = np.zeros(rows)
        self.E = np.zeros((5, rows))  # supplied, dissipated, dissipated guides, constraint, switch
        self.min_gap = np.full(rows, np.nan)
        self.lam_max = np.zeros(rows)
        self.acc = np.zeros(5)
        keys = _GUIDE_E_KEYS + ("S_link", "S_operator", "U")
        self.gE = {g.name: {k: np.zeros(rows) for k in keys} for g in G}
        self.gacc = {g.name: np.zeros(len(_GUIDE_E_KEYS)) for g in G}

    def apply_events(self, evs: list[Event], ie: int, q: np.ndarray, t: float) -> int:
        """Apply the events due at t; their stored-energy jumps go to E_switch."""
        while ie < len(evs) and t >= float(evs[ie][0]) - 1e-12:
            _, g, what = evs[ie]
            before = self.step.stored_now(q, t)
            g.engage() if what == "engage" else g.release()
            self.acc[4] += self.step.stored_now(q, t) - before
            ie += 1
        return ie

    def record(self, k: int, t: float, q: np.ndarray, out: dict, tm: dict) -> None:
        step = self.step
        self.t[k], self.q[k], self.v[k] = t, q, out["v"]
        data = step.ctrl.data
        for g, ev in zip(step.guides, out["evs"], strict=True):
            self.engaged[g.name][k] = ev["engaged"]
            self.X[g.name][k] = g.manikin_placement(data).homogeneous
            self.Xo[g.name][k] = g.operator.pose(t).homogeneous
            if ev["engaged"]:
                self.s[g.name][k] = g.s
                self.Xs[g.name][k] = g.end_placement(g.s).homogeneous
        self.stored[k] = float(np.sum(tm["port_stored"]) + np.sum(tm["guide_stored"]))
        for g, dd in zip(step.guides, tm["guide_detail"], strict=True):
            ge = self.gE[g.name]
            for j, key in enumerate(_GUIDE_E_KEYS):
                ge[key][k] = self.gacc[g.name][j]
            for key in ("S_link", "S_operator", "U"):
                ge[key][k] = dd[key]
        self.E[:, k] = self.acc
        sol = out["solution"]
        if sol is not None:
            self.min_gap[k] = float(np.min(sol.phi)) if len(sol.phi) else np.nan
            self.lam_max[k] = float(np.max(sol.lam)) if len(sol.lam) else 0.0

    def accumulate(self, tm: dict, h: float) -> None:
        """Rectangle rule over the step just taken."""
        p_sup = float(np.sum(tm["port_supplied"]) + np.sum(tm["guide_supplied"]))
        p_dg = float(np.sum(tm["guide_dissipated"]))
        p_d = float(tm["D_Ba"] + np.sum(tm["D_Bc"])) + p_dg
        self.acc[:4] += h * np.array([p_sup, p_d, p_dg, tm["D_c"]])
        for g, dd in zip(self.step.guides, tm["guide_detail"], strict=True):
            self.gacc[g.name] += h * np.array([dd[key] for key in _GUIDE_P_KEYS])

    def run(self, model: Model, h: float, T: float) -> GuidedRun:
        return GuidedRun(
            t=self.t,
            q=self.q,
            v=self.v,
            s=self.s,
            engaged=self.engaged,
            placements=self.X,
            end_placements=self.Xs,
            operator_placements=self.Xo,
            stored=self.stored,
            E_supplied=self.E[0],
            E_dissipated=self.E[1],
            E_dissipated_guides=self.E[2],
            E_constraint=self.E[3],
            E_switch=self.E[4],
            min_gap=self.min_gap,
            lam_max=self.lam_max,
            guide_energy=self.gE,
            metadata={
                "model": model.name,
                "dt": h,
                "duration": T,
                "guides": [repr(g) for g in self.step.guides],
                "ports": [p.name for p in self.step.ctrl.ports],
            },
        )


def axis_angle(X: np.ndarray | pin.SE3, axis: Any, local_axis: Any = (1.0, 0.0, 0.0)) -> float:
    """Angle [rad] between the frame's ``local_axis`` (in world) and the world ``axis``."""
    H = X.homogeneous if isinstance(X, pin.SE3) else np.asarray(X)
    a = H[:3, :3] @ _unit("local_axis", local_axis)
    b = _unit("axis", axis)
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b))


def pointing_error(X: np.ndarray | pin.SE3, point: Any) -> float:
    """Angle [rad] between the frame's +x and the direction from its origin to ``point``."""
    H = X.homogeneous if isinstance(X, pin.SE3) else np.asarray(X)
    d = _point("point", point) - H[:3, 3]
    return axis_angle(H, d)
