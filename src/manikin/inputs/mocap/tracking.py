"""Real-time passive tracking of marker recordings (paper §IV, eq. 5–6).

Each marker-set segment becomes one port, :class:`MarkerCluster`: the markers attached to one
manikin body, each a 3D damped spring (``Position``-like, eq. 5) between the marker point on
the body and its recorded position.  For marker i of the cluster (world coordinates):

    e_i = p_d,i(t) − x_i(q),   J_i = J_lin(x_i)  (LOCAL_WORLD_ALIGNED point Jacobian),
    r_i = ṗ_d,i(t)  (the recorded velocity: the feed-forward of eq. 6),
    W_i = K e_i + B_c (r_i − J_i v).

The recorded target between frames k and k+1 is the straight line
``p_d(t) = p_k + (t − t_k)(p_k+1 − p_k)/Δ`` and its velocity the slope, so ``r = ∂e/∂t``
exactly over every sub-step (the energy balance then has no interpolation defect).

**Gaps.** A marker missing at frame k or k+1 is switched off for [t_k, t_k+1]: its rows of e,
J and r are zero (no spring, no damper, never a NaN target).  Switching a spring off at t_k
releases its stored energy ``½K|p_k − x(q_k)|²``; switching one on stores the same expression
at once.  Both are kept as a separate term ``E_switch`` (released − engaged, cumulative), so
that

    E_supplied = ΔS + D_Ba + D_Bc + D_constraints + E_switch + E_hold + residual

with ``E_hold`` the work of the sample-and-hold (the force applied constant over a step while
the spring along the path varies; :meth:`_Run.accumulate`) and the residual that of the
energy quadrature alone (docs/mocap.md §5).

The loop drives :class:`manikin.control.step.ControlStep` (first-order plant, Euler, the
:class:`manikin.constraints.stage.ConstraintStage` with joint limits, the floor rows of
:class:`~manikin.inputs.mocap.floor.FloorPlane`, the scene's contacts and optionally Balance)
with ``substeps`` steps per recorded frame and records one row per frame.  With the midpoint
spring (default) each marker's damping in the loop is B_c + ½hK (docs/mocap.md §4).
"""

from __future__ import annotations

import time as _time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from manikin._version import __version__
from manikin.constraints.stage import ConstraintStage, Contacts
from manikin.control.step import ControlStep
from manikin.errors import InfeasibleMovementWarning, InvalidInputError
from manikin.inputs.mocap.calibration import Calibration
from manikin.inputs.mocap.floor import FloorPlane
from manikin.inputs.mocap.markerset import data_dir
from manikin.inputs.mocap.recording import Recording
from manikin.model.loading import Model
from manikin.ports.frame_ports import Port
from manikin.scene.description import Scene, load_scene, scene_from_dict
from manikin.sim.trajectory import Trajectory, energy_balance

__all__ = [
    "MarkerCluster",
    "TrackingOptions",
    "track",
    "tracking_scene",
    "mocap_energy_balance",
    "DEFAULT_K",
    "DEFAULT_B_C",
]

#: Default marker spring stiffness [N/m] and damping [N·s/m]: τ = B_c/K = 0.05 s.
DEFAULT_K = 400.0
DEFAULT_B_C = 20.0


try:  # the compiled kernel (numba is the control step's optional accelerator too)
    from numba import njit as _njit
except ImportError:  # pragma: no cover - numpy fallback below
    _njit = None


def _cluster_numpy(H, gidx, off, p0, sl, act, dt, Jw, mask, E, JJ, RR, X):
    """Marker points, errors, point Jacobians and rates of every marker (numpy version).

    H (G, 4, 4) placements of the G bodies' joints, gidx (n,) body of marker m, off (n, 3)
    offsets in the joint frames, targets p0 + dt·sl, act (n,) bool, Jw (6, nv) WORLD joint
    Jacobian columns (data.J), mask (G, nv).  v_point = v_O + ω × x  ⇒  J = J_lin − [x]× J_ang.
    """
    R = H[gidx, :3, :3]
    X[:] = np.einsum("mab,mb->ma", R, off) + H[gidx, :3, 3]
    a = act[:, None]
    E[:] = np.where(a, p0 + dt * sl - X, 0.0)
    RR[:] = np.where(a, sl, 0.0)
    Jl, Ja = Jw[:3], Jw[3:]
    cross = np.cross(Ja.T[None, :, :], X[:, None, :])  # (n, nv, 3): ω_c × x
    JJ[:] = (Jl[None] + np.transpose(cross, (0, 2, 1))) * (mask[gidx] * a)[:, None, :]


if _njit is not None:

    @_njit(cache=True)
    def _cluster_kernel(H, gidx, off, p0, sl, act, dt, Jw, mask, E, JJ, RR, X):  # noqa: PLR0913
        n = gidx.shape[0]
        nv = Jw.shape[1]
        for m in range(n):
            g = gidx[m]
            for i in range(3):
                X[m, i] = (
                    H[g, i, 3]
                    + H[g, i, 0] * off[m, 0]
                    + H[g, i, 1] * off[m, 1]
                    + H[g, i, 2] * off[m, 2]
                )
            if act[m]:
                for i in range(3):
                    E[m, i] = p0[m, i] + dt * sl[m, i] - X[m, i]
                    RR[m, i] = sl[m, i]
                x0, x1, x2 = X[m, 0], X[m, 1], X[m, 2]
                for c in range(nv):
                    if mask[g, c] != 0.0:
                        wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
                        JJ[m, 0, c] = Jw[0, c] + wy * x2 - wz * x1
                        JJ[m, 1, c] = Jw[1, c] + wz * x0 - wx * x2
                        JJ[m, 2, c] = Jw[2, c] + wx * x1 - wy * x0
                    else:
                        JJ[m, 0, c] = 0.0
                        JJ[m, 1, c] = 0.0
                        JJ[m, 2, c] = 0.0
            else:
                for i in range(3):
                    E[m, i] = 0.0
                    RR[m, i] = 0.0
                for c in range(nv):
                    JJ[m, 0, c] = 0.0
                    JJ[m, 1, c] = 0.0
                    JJ[m, 2, c] = 0.0
else:  # pragma: no cover
    _cluster_kernel = _cluster_numpy


def _drift_py(dJ, Jw, mask, v, gidx, X, V, out):
    """Drift acceleration a = J̇v of every marker point at constant v into ``out`` (n, 3):
    with (a_O, α) = J̇_g v and ω = J_ω,g v of its body g (WORLD, on the body's support),
    a = a_O + α × x + ω × ẋ (ẋ = V, the point velocity J v, (n·3,))."""
    G = mask.shape[0]
    nv = v.shape[0]
    acc6 = np.zeros((G, 6))
    om = np.zeros((G, 3))
    for g in range(G):
        for c in range(nv):
            if mask[g, c] != 0.0:
                vc = v[c]
                for i in range(6):
                    acc6[g, i] += dJ[i, c] * vc
                for i in range(3):
                    om[g, i] += Jw[3 + i, c] * vc
    for m in range(gidx.shape[0]):
        g = gidx[m]
        ax, ay, az = acc6[g, 3], acc6[g, 4], acc6[g, 5]
        wx, wy, wz = om[g, 0], om[g, 1], om[g, 2]
        x0, x1, x2 = X[m, 0], X[m, 1], X[m, 2]
        v0, v1, v2 = V[3 * m], V[3 * m + 1], V[3 * m + 2]
        out[m, 0] = acc6[g, 0] + ay * x2 - az * x1 + wy * v2 - wz * v1
        out[m, 1] = acc6[g, 1] + az * x0 - ax * x2 + wz * v0 - wx * v2
        out[m, 2] = acc6[g, 2] + ax * x1 - ay * x0 + wx * v1 - wy * v0


_drift_kernel = _njit(cache=True)(_drift_py) if _njit is not None else _drift_py


def _hermite_py(r, e, xd, a, Kr, Br, w0, w1, out):
    """out[0..2] += w0 f + w1 f′ per row for the three integrands at one end of a step
    (f_s = Wᵀr, f_d = uᵀB_c u, f_b = Wᵀẋ; u = r − ẋ, W = Ke + B_c u, Ẇ = Ku − B_c a;
    f_s′ = Ẇᵀr, f_d′ = −2uᵀB_c a, f_b′ = Ẇᵀẋ + Wᵀa), see _Run.accumulate."""
    for i in range(r.shape[0]):
        u = r[i] - xd[i]
        W = Kr[i] * e[i] + Br[i] * u
        Wd = Kr[i] * u - Br[i] * a[i]
        out[0, i] += w0 * W * r[i] + w1 * Wd * r[i]
        out[1, i] += w0 * Br[i] * u * u - w1 * 2.0 * Br[i] * u * a[i]
        out[2, i] += w0 * W * xd[i] + w1 * (Wd * xd[i] + W * a[i])


_hermite_kernel = _njit(cache=True)(_hermite_py) if _njit is not None else _hermite_py


class ClusterGroup:
    """Shared evaluation of all :class:`MarkerCluster` ports of one model: one pass over every
    marker per (data, q, t) (one compiled call), each port then copies its rows."""

    def __init__(self, model: Model) -> None:
        self.model = model
        self.ports: list[MarkerCluster] = []
        self._key: tuple | None = None
        self._q = np.zeros(model.nq)
        self.generation = 0
        self.accel = "numba" if _njit is not None else "numpy"
        self._extra_joints: list[int] = []

    def add_joints(self, joints: list[int]) -> list[int]:
        """Also compute the placements (``H``) of these joints; returns their rows in ``H``."""
        self._extra_joints = sorted(set(self._extra_joints) | {int(j) for j in joints})
        self._build()
        return [self.joints.index(int(j)) for j in joints]

    def add(self, port: MarkerCluster) -> int:
        """Register ``port``; returns its first marker index."""
        start = sum(len(p.markers) for p in self.ports)
        self.ports.append(port)
        self._build()
        return start

    def _build(self) -> None:
        pm = self.model.model
        joints = sorted({p.joint_id for p in self.ports} | set(self._extra_joints))
        self.joints = joints
        g_of = {j: g for g, j in enumerate(joints)}
        self.gidx = np.array([g_of[p.joint_id] for p in self.ports for _ in p.markers], np.int64)
        self.off = np.ascontiguousarray(np.vstack([p.offsets for p in self.ports]))
        self.mask = np.zeros((len(joints), pm.nv))
        for p in self.ports:
            self.mask[g_of[p.joint_id]] = p.support_mask
        n = self.gidx.size
        self.H = np.zeros((len(joints), 4, 4))
        self.p0 = np.zeros((n, 3))
        self.sl = np.zeros((n, 3))
        self.act = np.zeros(n, dtype=np.bool_)
        self.E = np.zeros((n, 3))
        self.JJ = np.zeros((n, 3, pm.nv))
        self.RR = np.zeros((n, 3))
        self.X = np.zeros((n, 3))
        self.t0 = np.zeros(n)
        self._key = None
        self._data = None
        self._t = np.nan
        self.generation += 1

    def invalidate(self) -> None:
        self._key = None
        self._data = None

    def compute(self, data: pin.Data, q: np.ndarray, t: float) -> None:
        key = (id(data), float(t))
        if self._key == key and np.array_equal(self._q, q):
            return
        oMi = data.oMi.tolist()  # one boost call; per-element access costs ~1 µs per joint
        for g, j in enumerate(self.joints):
            self.H[g] = oMi[j].np
        dt = float(t) - self.t0[0]  # every port of a run shares one interval start
        _cluster_kernel(
            self.H,
            self.gidx,
            self.off,
            self.p0,
            self.sl,
            self.act,
            dt,
            np.asarray(data.J),
            self.mask,
            self.E,
            self.JJ,
            self.RR,
            self.X,
        )
        self._key = key
        self._q[:] = q
        self._data = data
        self._t = t


class MarkerCluster(Port):
    """The markers attached to one body, as one port of dimension 3n (module docstring).

    ``offsets`` (n, 3): marker positions in the frame of joint ``joint_id`` [m].  Targets are
    set per recorded interval with :meth:`set_interval`; inactive markers contribute zero rows.
    Ports built with the same ``group`` (a :class:`ClusterGroup`) are evaluated together.
    """

    def __init__(
        self,
        model: Model,
        body: str,
        joint_id: int,
        markers: list[str],
        offsets: np.ndarray,
        *,
        K: float = DEFAULT_K,
        B_c: float = DEFAULT_B_C,
        name: str | None = None,
        group: ClusterGroup | None = None,
    ) -> None:
        n = len(markers)
        self.dim = 3 * n
        super().__init__(model, float(K), float(B_c), name or f"markers:{body}")
        self.body = body
        self.frame = body
        self.markers = list(markers)
        self.joint_id = int(joint_id)
        self.offsets = np.asarray(offsets, dtype=float).reshape(n, 3)
        self.k = float(K)
        self.b = float(B_c)
        pm = model.model
        mask = np.zeros(pm.nv)
        for j in pm.supports[self.joint_id]:
            if j == 0:
                continue
            jm = pm.joints[j]
            mask[jm.idx_v : jm.idx_v + jm.nv] = 1.0
        self.support_mask = mask
        self.group = group if group is not None else ClusterGroup(model)
        self._a = self.group.add(self)
        self._b = self._a + n
        self._gen = -1

    @property
    def active(self) -> np.ndarray:
        return self.group.act[self._a : self._b]

    def set_interval(
        self, p0: np.ndarray, slope: np.ndarray, t0: float, active: np.ndarray
    ) -> None:
        """Targets ``p0 + (t − t0)·slope`` [m] for the active markers (NaN rows allowed when
        inactive: they are replaced by 0 and never used)."""
        g, a, b = self.group, self._a, self._b
        act = np.asarray(active, dtype=bool)
        g.act[a:b] = act
        g.p0[a:b] = np.where(act[:, None], p0, 0.0)
        g.sl[a:b] = np.where(act[:, None], slope, 0.0)
        g.t0[a:b] = float(t0)
        g.invalidate()

    def positions(self, data: pin.Data) -> np.ndarray:
        """World positions of the marker points (n, 3) from ``data.oMi``."""
        M = data.oMi[self.joint_id]
        return self.offsets @ M.rotation.T + M.translation

    def _views(self) -> None:
        g, a, b = self.group, self._a, self._b
        self._gen = g.generation
        self._Ev = g.E[a:b].reshape(-1)
        self._Jv = g.JJ[a:b].reshape(3 * (b - a), -1)
        self._Rv = g.RR[a:b].reshape(-1)

    def evaluate(self, data, q, t, e, J, r):
        g = self.group
        if self._a == 0 or g._data is not data or g._t != t:
            g.compute(data, q, t)
        if self._gen != g.generation:
            self._views()
        e[:] = self._Ev
        J[:] = self._Jv
        r[:] = self._Rv

    def errors(self, data: pin.Data, p: np.ndarray) -> np.ndarray:
        """|p − x(q)| per marker [m] (NaN where p is NaN), from the kinematics in ``data``."""
        return np.linalg.norm(p - self.positions(data), axis=1)


@dataclass
class TrackingOptions:
    """Gains [N/m, N·s/m], sub-steps per recorded frame, constraint options.

    ``spring="midpoint"`` (default) evaluates each marker spring at the middle of the step,
    linearised: ``W = K(e + ½h u) + B_c u`` (u = r − J v), which is the explicit port law with
    the damping ``B_c + ½hK`` in the closed loop — stable for every step h on the first-order
    plant (the explicit one needs h < 2B_c/K) and free of the first-order sample-and-hold defect
    (docs/mocap.md §5).  ``"explicit"``: ``W = Ke + B_c u`` at the step's start.
    ``floor="plane"`` (default): :class:`~manikin.inputs.mocap.floor.FloorPlane` (two exact rows
    per capsule); ``"box"``: the scene's floor slab through the collision checker; ``False``: no
    floor.  ``balance=True`` adds :class:`manikin.constraints.balance.Balance` (CoM inside the
    feet's support polygon shrunk by ``balance_margin``; no rows while no foot touches).
    """

    K: float = DEFAULT_K
    B_c: float = DEFAULT_B_C
    B_a: float = 0.01  # joint damping of the first-order plant [N·m·s/rad] (eq. 1)
    substeps: int | None = None  # per recorded frame; None: the fewest with h ≤ max_step_s
    max_step_s: float = 0.01
    spring: str = "midpoint"
    joint_limits: bool = True
    floor: bool | str = "plane"
    self_collision: bool = False
    activation_distance: float = 0.03
    balance: bool = False
    balance_margin: float = 0.0
    balance_support: str = "feet"  # Balance's support: "feet" (both soles) or "floor" (touching)
    balance_contact_tolerance: float = 0.015  # "floor": sole corners this close support [m]
    settle_s: float = 1.0
    infeasible_error_m: float = 0.03
    progress: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class _BalanceInFlight:
    """:class:`~manikin.constraints.balance.Balance` that gives no rows while fewer than three
    sole corners touch the floor (a jump, or a foot on its edge: there is no support polygon to
    stay over)."""

    def __init__(self, balance: Any) -> None:
        self.balance = balance

    def rows(self, q: np.ndarray, v_free: np.ndarray, h: float) -> Any:
        from manikin.constraints.balance import FeetNotOnFloorError, SupportPolygonError
        from manikin.constraints.stage import ConstraintRows

        try:
            return self.balance.rows(q, v_free, h)
        except (FeetNotOnFloorError, SupportPolygonError):
            return ConstraintRows.empty(self.balance.nv)


def _safe_step(
    step: ControlStep, lim: Any, q: np.ndarray, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """One control step; if it ends past a joint limit (the stage picks its limit rows from the
    *free* velocity, and the constraint forces of other rows can drive a weakly damped joint
    through a bound that had no row), the step is solved again with every limit row."""
    qn, v = step.step(q, t)
    if lim is not None and lim.violation(qn) > 1e-12:
        m = lim.margin
        lim.margin = np.inf
        try:
            qn, v = step.step(q, t)
        finally:
            lim.margin = m
    return qn, v


def _port_meta(p: MarkerCluster) -> dict[str, Any]:
    return {
        "type": type(p).__name__,
        "name": p.name,
        "dim": p.dim,
        "frame": p.body,
        "markers": p.markers,
        "K": p.k,
        "B_c": p.b,
    }


def tracking_scene(scene: str | Scene | None, floor: bool = True) -> Scene | None:
    """The bundled floor (top face z = 0), plus the obstacles of ``scene`` (name, path or Scene)."""
    parts = []
    if floor:
        parts.append(load_scene(data_dir() / "floor.toml"))
    if scene is not None:
        parts.append(scene if isinstance(scene, Scene) else load_scene(scene))
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    d = parts[1].to_dict()
    d["scene"]["name"] = f"{parts[1].name}+floor"
    d["obstacle"] = parts[0].to_dict()["obstacle"] + d.get("obstacle", [])
    return scene_from_dict(d, parts[1].source)


def _intervals(track: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Per interval k: slope (N−1, n, 3) and active (N−1, n) (both ends finite)."""
    ok = np.all(np.isfinite(track), axis=2)
    act = ok[:-1] & ok[1:]
    slope = np.where(act[..., None], (track[1:] - track[:-1]) * rate, 0.0)
    return np.nan_to_num(slope), act


def _n_substeps(recording: Recording, opt: TrackingOptions) -> int:
    if opt.substeps is None:
        return max(1, int(np.ceil(1.0 / (recording.rate * opt.max_step_s) - 1e-9)))
    n = int(opt.substeps)
    if n < 1:
        raise InvalidInputError(f"substeps must be ≥ 1, got {opt.substeps!r}.")
    return n


def _check_options(recording: Recording, opt: TrackingOptions) -> None:
    if recording.kind != "markers":
        raise InvalidInputError(
            f"{recording.source}: track() needs marker tracks (C3D); for BVH joint channels use "
            "manikin.inputs.mocap.retarget."
        )
    if opt.spring not in ("midpoint", "explicit"):
        raise InvalidInputError(f"spring must be 'midpoint' or 'explicit', got {opt.spring!r}.")
    if opt.floor not in (True, False, "plane", "box"):
        raise InvalidInputError(f"floor must be 'plane', 'box' or False, got {opt.floor!r}.")


def _cluster_ports(
    calibration: Calibration, opt: TrackingOptions, h: float
) -> tuple[list[MarkerCluster], ClusterGroup]:
    """One MarkerCluster per marker-set segment; in the step their damping is B_c + ½hK for the
    midpoint spring (``p.b`` keeps the physical B_c, ``p.b_step`` the one in the step)."""
    model = calibration.model
    group = ClusterGroup(model)
    b_step = opt.B_c + (0.5 * h * opt.K if opt.spring == "midpoint" else 0.0)
    ports: list[MarkerCluster] = []
    for s in calibration.markerset.segments:
        mk = [m for m in s.markers if m in calibration.offsets]
        if not mk:
            continue
        off = np.array([calibration.offsets[m][2] for m in mk])
        jid = calibration.offsets[mk[0]][1]
        p = MarkerCluster(
            model, s.body, jid, mk, off, K=opt.K, B_c=b_step, name=f"seg:{s.name}", group=group
        )
        p.b = float(opt.B_c)
        p.b_step = float(b_step)
        ports.append(p)
    return ports, group


def _stage(
    model: Model, scene: str | Scene | None, opt: TrackingOptions, group: ClusterGroup | None = None
) -> ConstraintStage:
    """Joint limits, the floor (FloorPlane rows or the scene's floor box), the scene's
    obstacles, and Balance if asked."""
    plane = opt.floor in (True, "plane")
    sc = tracking_scene(scene, opt.floor == "box")
    contacts = None
    if sc is not None:
        contacts = Contacts.from_scene(
            model,
            sc,
            self_collision=opt.self_collision,
            activation_distance=opt.activation_distance,
        )
    extra: list[Any] = []
    if plane:
        fp = FloorPlane(model, activation_distance=opt.activation_distance)
        if group is not None:
            fp.share(group)  # the step's kinematics at the same q (one pass per step)
        extra.append(fp)
    if opt.balance:
        from manikin.constraints.balance import Balance

        b = Balance(
            model,
            support=opt.balance_support,
            margin=opt.balance_margin,
            contact_tolerance=opt.balance_contact_tolerance,
        )
        extra.append(_BalanceInFlight(b))
    return ConstraintStage(
        model, joint_limits=opt.joint_limits, contacts=contacts, extra=extra, on_infeasible="warn"
    )


def _settle(step: ControlStep, stage: ConstraintStage, group, tracks0, t0, q, n) -> np.ndarray:
    """``n`` steps towards frame 0 held still (static targets), the constraints on."""
    ok = np.all(np.isfinite(tracks0), axis=1)
    group.p0[:] = np.where(ok[:, None], tracks0, 0.0)
    group.sl[:] = 0.0
    group.act[:] = ok
    group.t0[:] = t0
    group.invalidate()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InfeasibleMovementWarning)
        for _ in range(n):
            q, _ = _safe_step(step, stage.joint_limits, q, t0)
    stage.reset()
    return q


_REC_SHAPES = {
    "t": 0,
    "q": "nq",
    "v": "nv",
    "e": "M",
    "W": "M",
    "V": "M",
    "r": "M",
    "stored": "n",
    "supplied_power": "n",
    "port_power": "n",
    "dissipation_Ba": 0,
    "dissipation_Bc": "n",
    "constraint_power": 0,
    "constraint_power_phi": 0,
    "kinetic": 0,
    "potential": 0,
    "E_supplied": "n",
    "E_Ba": 0,
    "E_Bc": "n",
    "E_constraint": 0,
    "min_distance": 0,
    "complementarity": 0,
    "constraint_time_s": 0,
}


class _Run:
    """State and records of one tracking run (one row per recorded frame)."""

    def __init__(self, step: ControlStep, ports, group, opt, h: float, N: int) -> None:
        self.step, self.ports, self.group, self.h, self.N = step, ports, group, h, N
        n = len(ports)
        self.n = n
        dims = {"nq": step.pm.nq, "nv": step.nv, "M": step.M, "n": n}
        self.rec = {k: np.zeros((N,) if s == 0 else (N, dims[s])) for k, s in _REC_SHAPES.items()}
        self.rec["qp_solved"] = np.zeros(N, dtype=bool)
        self.rec["qp_iterations"] = np.zeros(N, dtype=int)
        self.cstatus = [""] * N
        self.lam_rows: list[np.ndarray] = []
        self.lam_names: list[list[str]] = []
        self.E_switch = np.zeros((N, n))
        self.E_sw = np.zeros(n)
        self.E_hold = np.zeros((N, n))
        self.E_h = np.zeros(n)
        self.energies = np.zeros(2 * n + 2)
        self.infeasible_steps = np.zeros(N, dtype=int)
        self.viol_lim = np.zeros(N)
        dims_p = step.dims
        self.starts = step.offsets[:-1]
        self.Kr = np.repeat([p.k for p in ports], dims_p)
        self.Br = np.repeat([p.b for p in ports], dims_p)
        self.c_mid = 0.5 * h if opt.spring == "midpoint" else 0.0
        self.mstarts = np.array([p._a for p in ports], dtype=np.int64)
        self.data2 = step.pm.createData()
        self.data3 = step.pm.createData()
        self.prev_active = np.zeros(group.gidx.size, dtype=bool)
        nm, nv = group.gidx.size, step.nv
        self.hold_steps_negative = 0  # steps whose sample-and-hold work created energy
        self._pending: tuple | None = None  # a step whose end point is read at the next one
        self._H = np.zeros((len(group.joints), 4, 4))
        self._buf = (np.zeros((nm, 3)), np.zeros((nm, 3, nv)), np.zeros((nm, 3)), np.zeros((nm, 3)))

    def terms(self, v: np.ndarray) -> dict[str, Any]:
        """Per-port quantities with the *physical* damper (W = Ke + B_c u at the step start)
        and the force W_step the closed loop applied (module docstring of tracking)."""
        st = self.step
        V = st.J @ v
        u = st.r - V
        Ke = self.Kr * st.e
        W = Ke + self.Br * u
        red = np.add.reduceat(
            np.stack([W * st.r, W * V, self.Br * u * u, 0.5 * st.e * Ke]), self.starts, axis=1
        )
        return {
            "W": W,
            "V": V,
            "u": u,
            "supplied": red[0],
            "port_power": red[1],
            "D_Bc": red[2],
            "stored": red[3],
            "D_Ba": float(v @ st.B_a @ v),
        }

    def constraint_power(self, v: np.ndarray, k: int | None) -> float:
        sol = self.step.solution
        if sol is None or not len(sol.lam):
            return 0.0
        lam = np.asarray(sol.lam, dtype=float)
        if k is not None:
            self.infeasible_steps[k] += sol.status == "infeasible"
        return float(-lam @ (np.asarray(sol.J_c) @ v))

    def switch_energy(self, k: int, pk: np.ndarray) -> None:
        """S(old active set) − S(new active set) at (q_k, t_k), per port (module docstring)."""
        X = self.group.X
        new = self.group.act
        if k > 0 and not np.array_equal(new, self.prev_active):
            d2 = np.sum((pk - X) ** 2, axis=1)
            d2 = np.where(np.isfinite(d2), d2, 0.0)
            old = self.prev_active
            rel = np.where(old & ~new, d2, 0.0) - np.where(new & ~old, d2, 0.0)
            self.E_sw += 0.5 * np.add.reduceat(rel, self.mstarts) * self.Kr[self.starts]
        self.prev_active = new.copy()
        self.E_switch[k] = self.E_sw
        self.E_hold[k] = self.E_h

    def record(self, k: int, tk: float, q, v, terms, dc: float, lim) -> None:
        st, rec, h = self.step, self.rec, self.h
        sol = st.solution
        rec["t"][k] = tk
        rec["q"][k] = q
        rec["v"][k] = v
        rec["e"][k] = st.e
        rec["W"][k] = terms["W"]
        rec["V"][k] = terms["V"]
        rec["r"][k] = st.r
        rec["stored"][k] = terms["stored"]
        rec["supplied_power"][k] = terms["supplied"]
        rec["port_power"][k] = terms["port_power"]
        rec["dissipation_Ba"][k] = terms["D_Ba"]
        rec["dissipation_Bc"][k] = terms["D_Bc"]
        rec["constraint_power"][k] = dc
        n = self.n
        en = self.energies
        rec["E_supplied"][k] = en[:n]
        rec["E_Ba"][k] = en[n]
        rec["E_Bc"][k] = en[n + 1 : 2 * n + 1]
        rec["E_constraint"][k] = en[2 * n + 1]
        if lim is not None:
            self.viol_lim[k] = lim.violation(q)
        if sol is None:
            self.lam_rows.append(np.zeros(0))
            self.lam_names.append([])
            rec["min_distance"][k] = np.nan
            return
        lam = np.asarray(sol.lam, dtype=float)
        if len(lam):
            rec["constraint_power_phi"][k] = float(lam @ np.asarray(sol.phi, dtype=float)) / h
        self.lam_rows.append(lam.copy())
        self.lam_names.append(list(sol.names))
        rec["min_distance"][k] = float(sol.min_distance)
        rec["complementarity"][k] = float(sol.complementarity)
        rec["qp_solved"][k] = bool(sol.solved_qp)
        rec["qp_iterations"][k] = int(sol.iterations)
        rec["constraint_time_s"][k] = float(sol.solve_time_s)
        self.cstatus[k] = str(sol.status)
        self.infeasible_steps[k] += sol.status == "infeasible"

    def _along(self, q: np.ndarray, v: np.ndarray, t: float, tau: float, line=None) -> tuple:
        """(e, ẋ) (n·3,) of every marker at τ along the step: q(τ) = q ⊕ τv, the targets on
        their straight lines at t + τ (inactive markers: zeros).  ``line``: (p0, slope,
        active, t0) of the step's interval (default: the group's current one)."""
        st, g, d = self.step, self.group, self.data2
        p0, sl, act, t0 = line if line is not None else (g.p0, g.sl, g.act, g.t0[0])
        qt = pin.integrate(st.pm, q, tau * v)
        pin.computeJointJacobians(st.pm, d, qt)
        oMi = d.oMi.tolist()
        H = self._H
        for i, j in enumerate(g.joints):
            H[i] = oMi[j].np
        E, JJ, RR, X = self._buf
        dt = float(t) + tau - t0
        _cluster_kernel(H, g.gidx, g.off, p0, sl, act, dt, d.J, g.mask, E, JJ, RR, X)
        return E.reshape(-1), JJ.reshape(-1, v.size) @ v

    def _drift(self, q: np.ndarray, v: np.ndarray, Jw: np.ndarray, X: np.ndarray, V) -> Any:
        """a = J̇v (n·3,) of the marker points X at q with constant v (``Jw``: data.J at q)."""
        pin.computeJointJacobiansTimeVariation(self.step.pm, self.data3, q, v)
        a = np.empty((X.shape[0], 3))
        g = self.group
        _drift_kernel(self.data3.dJ, Jw, g.mask, v, g.gidx, X, V, a)
        return a.reshape(-1)

    def accumulate(self, terms, dc: float, q: np.ndarray, v: np.ndarray, t: float) -> None:
        """Start one step's energy integrals; :meth:`finish` closes them at the next step.

        Over a step the plant velocity v is held, the body moves on q(τ) = q ⊕ τv and the
        targets on straight lines p(τ) (slope r).  For every marker, with the *physical* port
        force W(τ) = K e(τ) + B_c (r − ẋ(τ)) (e = p − x, ẋ = J(q(τ)) v), the continuous
        identity

            Wᵀr = d(½K|e|²)/dτ + (r − ẋ)ᵀB_c(r − ẋ) + Wᵀẋ

        holds exactly.  Its three right-hand terms f (target work, damper with u = r − ẋ, work
        to the body) are integrated over [0, h] by the two-point Hermite rule

            ∫₀ʰ f dτ ≈ h/2 (f(0) + f(h)) + h²/12 (f′(0) − f′(h))      (error O(h⁵) per step)

        with f′ from the drift acceleration a = J̇v of the marker points at constant v (see
        ``_hermite_py``), at the step's start and at its end q ⊕ hv; ΔS is exact (states).  The
        plant books exactly h W_stepᵀJv = h(vᵀB_a v − λᵀJ_c v), with the force the loop
        applied, W_step = W(0) + cKu(0) (c = ½h for the midpoint spring, 0 for the explicit
        one).  ``E_hold`` is the difference, work to the body − booked: the work of the
        sample-and-hold (the force is applied constant over the step while the spring along
        the path varies).  E_hold > 0 is energy the discrete step dissipates numerically,
        E_hold < 0 energy it creates (docs/mocap.md §5).
        """
        st, h, g = self.step, self.h, self.group
        V, W, u, r = terms["V"], terms["W"], terms["u"], st.r
        a = self._drift(q, v, st.data.J, g.X, V)
        part = np.zeros((3, r.size))
        part[2] = -h * (W + self.c_mid * self.Kr * u) * V  # booked by the plant
        _hermite_kernel(r, st.e, V, a, self.Kr, self.Br, 0.5 * h, h * h / 12.0, part)
        line = (g.p0.copy(), g.sl.copy(), g.act.copy(), float(g.t0[0]))
        self._pending = (part, r.copy(), v.copy(), q.copy(), t, line, dc, terms["D_Ba"])

    def finish(self) -> None:
        """Close the pending step with its end point τ = h, read from the group's evaluation at
        the next step's start (the same configuration q ⊕ hv and, the target lines being
        continuous, the same targets) when every marker keeps its active state; else computed
        (``_along``)."""
        pend = self._pending
        if pend is None:
            return
        self._pending = None
        part, r, v, q, t, line, dc, D_Ba = pend
        h, n, en, g = self.h, self.n, self.energies, self.group
        if g._data is not None and np.array_equal(g.act, line[2]):
            e_h = g.E.reshape(-1)
            xd = g.JJ.reshape(-1, v.size) @ v
            X, Jw, q1 = g.X, g._data.J, g._q
        else:  # a marker switched at this frame (or no evaluation): the old lines, computed
            e_h, xd = self._along(q, v, t, h, line)
            X, Jw, q1 = self._buf[3], self.data2.J, pin.integrate(self.step.pm, q, h * v)
        a_h = self._drift(q1, v, Jw, X, xd)
        _hermite_kernel(r, e_h, xd, a_h, self.Kr, self.Br, 0.5 * h, -h * h / 12.0, part)
        red = np.add.reduceat(part, self.starts, axis=1)
        en[:n] += red[0]
        en[n] += h * D_Ba
        en[n + 1 : 2 * n + 1] += red[1]
        en[2 * n + 1] += h * dc
        self.E_h += red[2]
        self.hold_steps_negative += int(np.sum(red[2]) < 0.0)


def track(
    recording: Recording,
    calibration: Calibration,
    *,
    scene: str | Scene | None = None,
    options: TrackingOptions | None = None,
    q0: np.ndarray | None = None,
) -> Trajectory:
    """Drive the calibrated manikin with the recording (module docstring); one row per frame.

    The start configuration is found by the same passive step: from the neutral joints with the
    base on the static pelvis frame, the springs pull towards frame 0 (static targets) for
    ``settle_s`` seconds, with the constraints on.  Returns a
    :class:`~manikin.Trajectory` with extra channels (``marker_error`` (N, n_markers)
    [m], ``segment_error`` (N, n_segments) RMS [m], ``marker_target`` (N, n_markers, 3),
    ``marker_active``, ``E_switch`` [J], ``joint_limit_violation`` [rad], …) and
    ``metadata["mocap"]`` (markers, segments, joints, calibration).
    """
    opt = options or TrackingOptions()
    _check_options(recording, opt)
    n_sub = _n_substeps(recording, opt)
    model = calibration.model
    calibration.markerset.check(recording)
    rate = recording.rate
    h = 1.0 / (rate * n_sub)
    ports, group = _cluster_ports(calibration, opt, h)
    names_m = [m for p in ports for m in p.markers]
    allp = recording.marker_array(names_m)  # (N, n_markers, 3), the group's marker order
    active_rec = np.all(np.isfinite(allp), axis=2)
    slope_all, act_all = _intervals(allp, rate)
    p0_all = np.where(active_rec[..., None], allp, 0.0)
    stage = _stage(model, scene, opt, group)
    from manikin.control.plant import FirstOrderPlant

    step = ControlStep(model, ports, dt=h, constraints=stage, plant=FirstOrderPlant(opt.B_a))
    N = recording.n_frames
    t_rec = recording.times
    q = calibration.q_initial() if q0 is None else np.array(q0, dtype=float)
    q = _settle(step, stage, group, allp[0], float(t_rec[0]), q, int(round(opt.settle_s / h)))
    run = _Run(step, ports, group, opt, h, N)
    lim = stage.joint_limits
    pbar = None
    if opt.progress:
        from tqdm import tqdm

        pbar = tqdm(total=N, desc=f"mocap {model.name}", unit="frame")
    err = np.full((N, len(names_m)), np.nan)
    balance = next((p.balance for p in stage.extra if isinstance(p, _BalanceInFlight)), None)
    com_margin = np.full(N, np.nan)
    t_start = _time.perf_counter()
    c_start = _time.process_time()
    k_done = 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", InfeasibleMovementWarning)
        for k in range(N):
            tk = float(t_rec[k])
            kk = min(k, N - 2)
            # the interval's straight line; the last row holds the last interval's line
            group.p0[:] = p0_all[kk]
            group.sl[:] = slope_all[kk]
            group.act[:] = act_all[kk]
            group.t0[:] = float(t_rec[kk])
            group.invalidate()
            # one control step at (t_k, q_k); its evaluation is row k
            q_next, va = _safe_step(step, lim, q, tk)
            run.finish()  # the previous step ends at (q_k, t_k): its end point is this one's
            terms = run.terms(va)
            run.switch_energy(k, allp[k])
            dc = run.constraint_power(va, None)
            run.record(k, tk, q, va, terms, dc, lim)
            err[k] = np.linalg.norm(allp[k] - group.X, axis=1)
            if balance is not None:
                com_margin[k] = _com_margin(balance, q)
            k_done = k + 1
            if k == N - 1:
                break
            # advance: this step, then the remaining sub-steps of the interval
            run.accumulate(terms, dc, q, va, tk)
            q = q_next
            for s in range(1, n_sub):
                q_next, va = _safe_step(step, lim, q, tk + s * h)
                run.finish()
                terms = run.terms(va)
                run.accumulate(terms, run.constraint_power(va, k), q, va, tk + s * h)
                q = q_next
            if not np.all(np.isfinite(q)):
                raise InvalidInputError(
                    f"the state became non-finite at t = {tk:.6g} s; lower the gains K, B_c or "
                    "raise the sub-steps."
                )
            if pbar is not None:
                pbar.update(1)
    wall = _time.perf_counter() - t_start
    cpu = _time.process_time() - c_start
    if pbar is not None:
        pbar.close()
    n_warn = sum(1 for w in caught if issubclass(w.category, InfeasibleMovementWarning))
    traj = _trajectory(run, recording, calibration, opt, stage, scene, k_done, n_sub)
    traj.metadata["mocap"].update(
        {
            "markers": names_m,
            "wall_time_s": wall,
            "cpu_time_s": cpu,
            "infeasible_warnings": n_warn,
            "hold_steps_creating_energy": run.hold_steps_negative,
        }
    )
    _add_channels(traj, run, err, active_rec)
    if balance is not None:  # CoM projection's distance inside the support polygon [m]
        traj.add_channel("com_margin", com_margin)
    return traj


def _com_margin(balance: Any, q: np.ndarray) -> float:
    """min over the polygon edges of the CoM projection's distance inside [m] (NaN in flight)."""
    from manikin.constraints.balance import FeetNotOnFloorError, SupportPolygonError

    try:
        return balance.com_margin(q)
    except (FeetNotOnFloorError, SupportPolygonError):
        return float("nan")


def _lam_arrays(run: _Run, k_done: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m_max = max((len(x) for x in run.lam_rows), default=0)
    lam_arr = np.zeros((k_done, m_max))
    name_arr = np.full((k_done, m_max), "", dtype=object)
    counts = np.zeros(k_done, dtype=int)
    for i, (lv, nm) in enumerate(zip(run.lam_rows, run.lam_names, strict=True)):
        lam_arr[i, : len(lv)] = lv
        name_arr[i, : len(nm)] = nm
        counts[i] = len(lv)
    name_arr = name_arr.astype(str) if m_max else np.zeros((k_done, 0), dtype="<U1")
    return lam_arr, name_arr, counts


def _trajectory(run: _Run, recording, calibration, opt, stage, scene, k_done, n_sub) -> Trajectory:
    step, ports, rec, h = run.step, run.ports, run.rec, run.h
    model = calibration.model
    t_rec = recording.times
    N = recording.n_frames
    lam_arr, name_arr, counts = _lam_arrays(run, k_done)
    pnames = [p.name for p in ports]
    per = {}
    for key in ("e", "W", "V", "r"):
        arr = rec.pop(key)
        per[key] = {
            nm: arr[:, a:b].copy()
            for nm, a, b in zip(pnames, step.offsets[:-1], step.offsets[1:], strict=True)
        }
    pm = model.model
    joint_names = [pm.names[j] for j in range(1, pm.njoints) if pm.joints[j].nq == 1]
    joint_iq = [pm.joints[j].idx_q for j in range(1, pm.njoints) if pm.joints[j].nq == 1]
    sc = tracking_scene(scene, bool(opt.floor))
    meta = {
        "model": model.name,
        "scene": None if sc is None else sc.name,
        "manikin_version": __version__,
        "parameters": {
            "dt": h,
            "duration": float(t_rec[-1] - t_rec[0]),
            "t0": float(t_rec[0]),
            "steps": (N - 1) * n_sub,
            "substeps": n_sub,
            "integrator": "euler",
            "spring": opt.spring,
            "plant": {"order": 1, "B_a": step.B_a.tolist()},
            "constraints": "ConstraintStage",
            "floor": "plane" if opt.floor in (True, "plane") else opt.floor,
            "balance": bool(opt.balance),
            "balance_margin": opt.balance_margin,
            "record": "one row per recorded frame",
            "K": opt.K,
            "B_c": opt.B_c,
            "B_c_step": ports[0].b_step if ports else opt.B_c,
            "settle_s": opt.settle_s,
            "B_a": opt.B_a,
        },
        "ports": [_port_meta(p) for p in ports],
        "created_unix": _time.time(),
        "mocap": {
            "recording": recording.summary(),
            "segments": pnames,
            "segment_markers": {p.name: p.markers for p in ports},
            "joint_names": joint_names,
            "joint_q_index": joint_iq,
            "calibration": calibration.summary(),
            "frames": N,
        },
    }
    return Trajectory(
        port_names=pnames,
        port_dims=list(step.dims),
        lam=lam_arr,
        lam_names=name_arr,
        lam_count=counts,
        constraint_status=np.array(run.cstatus[:k_done], dtype=str),
        status="ok",
        message="",
        metadata=meta,
        **per,
        **rec,
    )


def _add_channels(traj: Trajectory, run: _Run, err: np.ndarray, active_rec: np.ndarray) -> None:
    N, n = run.N, run.n
    traj.add_channel("marker_error", err)
    traj.add_channel("marker_visible", active_rec)
    seg_err = np.zeros((N, n))
    col = 0
    for i, p in enumerate(run.ports):
        nm = len(p.markers)
        blk = err[:, col : col + nm]
        with warnings.catch_warnings():  # all markers of a segment missing: NaN, on purpose
            warnings.simplefilter("ignore", RuntimeWarning)
            seg_err[:, i] = np.sqrt(np.nanmean(blk**2, axis=1))
        col += nm
    traj.add_channel("segment_error", seg_err)
    traj.add_channel("E_switch", run.E_switch)
    traj.add_channel("E_hold", run.E_hold)
    traj.add_channel("joint_limit_violation", run.viol_lim)
    iq = traj.metadata["mocap"]["joint_q_index"]
    traj.add_channel("joint_angles", traj.q[:, iq])
    traj.add_channel("constraint_infeasible_steps", run.infeasible_steps)


@dataclass(frozen=True)
class MocapEnergyBalance:
    """:func:`manikin.sim.trajectory.energy_balance` plus the switching term (module docstring)."""

    supplied: float
    delta_stored: float
    dissipated_Ba: float
    dissipated_Bc: float
    dissipated_constraints: float
    switched: float
    held: float
    residual: float
    relative_residual: float
    relative_held: float  # E_hold / the same scale: the sample-and-hold work (docs/mocap.md §5)

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def mocap_energy_balance(traj: Trajectory) -> MocapEnergyBalance:
    """supplied = ΔS + D_Ba + D_Bc + D_c + E_switch + E_hold + residual, relative to the sum of
    the terms' magnitudes (E_supplied recorded with the exact quadrature of :func:`_accumulate`)."""
    eb = energy_balance(traj)
    sw = traj.channels.get("E_switch")
    E_sw = 0.0 if sw is None else float(sw[-1].sum() - sw[0].sum())
    hd = traj.channels.get("E_hold")
    E_hd = 0.0 if hd is None else float(hd[-1].sum() - hd[0].sum())
    res = eb.residual - E_sw - E_hd
    scale = (
        abs(eb.supplied)
        + abs(eb.delta_stored)
        + abs(eb.dissipated_Ba)
        + abs(eb.dissipated_Bc)
        + abs(eb.dissipated_constraints)
        + abs(E_sw)
        + abs(E_hd)
    )
    return MocapEnergyBalance(
        supplied=eb.supplied,
        delta_stored=eb.delta_stored,
        dissipated_Ba=eb.dissipated_Ba,
        dissipated_Bc=eb.dissipated_Bc,
        dissipated_constraints=eb.dissipated_constraints,
        switched=E_sw,
        held=E_hd,
        residual=res,
        relative_residual=abs(res) / scale if scale > 0 else 0.0,
        relative_held=E_hd / scale if scale > 0 else 0.0,
    )
