"""The elementary agents of §III.B (and the object agents of Fig. 5).

An agent (§II.B) acts on its own set of blackboard variables, sees the blackboard only (never
another agent), has its own resources (its parameters, its coal requests), an activity rate
λ_i (it acts at the ticks k with k mod λ_i = 0, Fig. 4) and a Pause/Work state.  When it acts it
returns a :class:`~manikin.planning.blackboard.Contribution`: a displacement of its variables
normalised by Δ_pos (translations) and Δ_or (rotations) with
:func:`~manikin.planning.blackboard.normalise`.

Frames: the manikin faces its base +x axis (the paper's y_m), the vision axis y_s is the +x
axis of the ``eyes`` frame (resp. the robot's ``camera``), u = T − S is the eyes → target
direction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.planning.blackboard import Blackboard, Contribution, normalise
from manikin.planning.criteria import ShapeSet, fd_gradient, planar_displace
from manikin.planning.errors import AgentRateError, PlanningError

__all__ = [
    "Agent",
    "Attraction",
    "Repulsion",
    "HeadOrientation",
    "Visibility",
    "Operator",
    "ObjectAttraction",
    "ObjectRepulsion",
    "Follower",
    "ArmIK",
    "AGENT_KINDS",
    "check_rate",
    "wrap",
]

STATES = ("work", "pause")


def wrap(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return math.atan2(math.sin(a), math.cos(a))


def check_rate(name: str, rate: Any) -> int:
    """λ_i as a positive integer, else :class:`AgentRateError`."""
    ok = isinstance(rate, (int, np.integer)) and not isinstance(rate, bool)
    if isinstance(rate, float) and math.isfinite(rate) and rate == int(rate):
        ok, rate = True, int(rate)
    if not ok or int(rate) <= 0:
        raise AgentRateError(
            f"agent {name!r}: activity rate λ = {rate!r} must be a positive integer (the agent "
            "acts every λ ticks; 1 = every tick)."
        )
    return int(rate)


def _newton_step(c: float, g: np.ndarray) -> np.ndarray:
    """−c g / |g|²: the step that zeroes a linearised criterion c + gᵀd (0 where g = 0)."""
    n2 = float(g @ g)
    if c <= 0.0 or n2 < 1e-18:
        return np.zeros_like(g)
    return -c * g / n2


def _split_newton_step(c: float, g: np.ndarray, k: int) -> np.ndarray:
    """The Newton step of :func:`_newton_step` taken separately on the translations g[:k] and
    the rotations g[k:] (each block then normalised by its own Δ)."""
    return np.concatenate([_newton_step(c, g[:k]), _newton_step(c, g[k:])])


class Agent:
    """Base class: name, rate λ, state, the variables acted on; :meth:`propose` is the skill.

    ``propose(bb)`` returns (moves, writes, info) with raw displacements; :meth:`act`
    normalises the moves by the blackboard's Δ_pos / Δ_or (times ``gain``).
    """

    kind = "agent"
    acts_on: tuple[str, ...] = ()

    def __init__(
        self, name: str | None = None, rate: int = 1, *, state: str = "work", gain: float = 1.0
    ) -> None:
        self.name = str(name or self.kind)
        self.rate = check_rate(self.name, rate)
        if state not in STATES:
            raise PlanningError(
                f"agent {self.name!r}: state {state!r} is unknown; use 'work' or 'pause'."
            )
        self.state = state
        self.gain = float(gain)

    def due(self, tick: int) -> bool:
        """Whether the agent acts at ``tick`` (Work state and tick mod λ = 0)."""
        return self.state == "work" and tick % self.rate == 0

    def propose(self, bb: Blackboard) -> tuple[dict, dict, dict]:  # pragma: no cover
        raise NotImplementedError

    def act(self, bb: Blackboard) -> Contribution:
        moves, writes, info = self.propose(bb)
        out = {}
        for var, d in moves.items():
            out[var] = normalise(
                d, bb.kinds[var], self.gain * bb.delta_pos, self.gain * bb.delta_or
            )
        return Contribution(self.name, out, writes, info)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, rate={self.rate}, state={self.state!r})"


# --------------------------------------------------------------------------- attraction
class Attraction(Agent):
    """Attraction of the leading member x_m toward a target (§III.B, Khatib-like).

    Target T = ``bb.targets[target]`` (a world point).  With u_xy the floor projection of T − p_m
    and d = |u_xy|:

        (x_att, y_att) = (d − s) u_xy / d,     θ_att = wrap(atan2(u_y, u_x) − θ_m),

    s ≥ 0 the stand-off distance (how far from the target the leading member should stop);
    normalised by Δ_pos and Δ_or.  The environment is ignored (that is the repulsion's job).
    """

    kind = "attraction"
    acts_on = ("base",)

    def __init__(
        self,
        name: str | None = None,
        rate: int = 3,
        *,
        target: str = "place",
        standoff: float = 0.0,
        orient: bool = True,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.target = target
        self.standoff = float(standoff)
        self.orient = orient

    def propose(self, bb: Blackboard):
        x, y, th = bb.variables["base"]
        if bb.targets.get(self.target) is None:  # no target (yet, or any more): no move
            return {"base": np.zeros(3)}, {}, {"distance": 0.0, "heading_error": 0.0}
        t = np.asarray(bb.targets[self.target], float)
        u = t[:2] - np.array([x, y])
        d = float(np.linalg.norm(u))
        dxy = (d - self.standoff) * u / d if d > 1e-12 else np.zeros(2)
        dth = wrap(math.atan2(u[1], u[0]) - th) if (self.orient and d > 1e-9) else 0.0
        return (
            {"base": np.array([dxy[0], dxy[1], dth])},
            {},
            {"distance": d - self.standoff, "heading_error": dth},
        )


class ArmIK(Agent):
    """Robot attraction, joint part: q_1 … q_n by the inverse kinematic model (§III.B).

    One damped least-squares step toward the tool target T_d = ``bb.targets[target]``:

        e = log6(⁰M_tool⁻¹ T_d) (local frame),   δq = Jᵀ (J Jᵀ + μ² I)⁻¹ e + (I − J⁺J) (q_0 − q)

    the null-space term keeping the arm in the posture (aspect) it started in; while the target
    is farther than ``reach`` [m] from the arm's ``root`` joint only that posture term acts (the
    base must come closer first: no winding into the joint limits); normalised by
    Δ_or per action (all arm joints are rotations).  ``axis_only``: weight the roll about the
    tool axis by 0 (a drill's spin does not matter).
    """

    kind = "arm_ik"
    acts_on = ("arm",)

    def __init__(
        self,
        name: str | None = None,
        rate: int = 1,
        *,
        target: str = "tool",
        frame: str = "tool",
        damping: float = 0.05,
        axis_only: bool = True,
        reach: float = 1.2,
        root: str = "shoulder_pan",
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.target = target
        self.frame = frame
        self.mu = float(damping)
        self.axis_only = axis_only
        self.reach = float(reach)
        self.root = root
        self._q0: np.ndarray | None = None

    def _root_joint(self, m: Any) -> int:
        return int(m.joint_id(self.root))

    def propose(self, bb: Blackboard):
        m = bb.model
        pm = m.model
        data = bb.notes["data"]
        idx = bb.notes["arm_idx"]
        fid = m.frame_id(self.frame)
        M = data.oMf[fid]
        Td = bb.targets[self.target]
        e = pin.log6(M.inverse() * Td).vector
        J = pin.computeFrameJacobian(pm, data, bb.q, fid, pin.LOCAL)[:, idx]
        W = np.ones(6)
        if self.axis_only:
            W[3] = 0.0  # roll about the tool's +x axis
        Jw = J * W[:, None]
        ew = e * W
        A = Jw @ Jw.T + self.mu**2 * np.eye(6)
        dq = Jw.T @ np.linalg.solve(A, ew)
        if self._q0 is None:
            self._q0 = bb.q[idx].copy()
        keep = 0.2 * (self._q0 - bb.q[idx])
        root = data.oMi[self._root_joint(m)].translation
        if float(np.linalg.norm(Td.translation - root)) > self.reach:
            # out of reach: keep the aspect (posture) until the base has come closer
            dq = keep
        else:
            N = np.eye(len(idx)) - np.linalg.pinv(Jw) @ Jw
            dq = dq + N @ keep
        return (
            {"arm": dq},
            {},
            {
                "tool_position_error": float(np.linalg.norm(e[:3])),
                "tool_axis_error": float(np.linalg.norm(e[4:6])),
            },
        )


# --------------------------------------------------------------------------- repulsion
class Repulsion(Agent):
    """Repulsion between the manikin (resp. robot, and a carried object) and the environment.

    Collision criterion C(x_m) of :class:`~manikin.planning.criteria.ShapeSet` (``"depth"`` by
    default, ``"length"`` the paper's intersection length) over the moving shapes
    ``bb.notes["body"]`` (and ``bb.notes["object_shape"]`` with ``with_object``), its gradient
    over (x, y, θ) by central finite differences (steps h_pos, h_or), and the contribution

        (x_rep, y_rep) = −C g_xy / |g_xy|²,   θ_rep = −C g_θ / g_θ²,

    normalised by Δ_pos and Δ_or (the Newton step that would zero the linearised criterion,
    bounded by the normalisation).
    """

    kind = "repulsion"
    acts_on = ("base",)

    def __init__(
        self,
        name: str | None = None,
        rate: int = 1,
        *,
        criterion: str = "depth",
        margin: float = 0.01,
        ignore: Sequence[tuple[str, str]] = (),
        with_object: bool = False,
        h_pos: float = 1e-3,
        h_or: float = 1e-3,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.criterion = criterion
        self.margin = float(margin)
        self.ignore = list(ignore)
        self.with_object = with_object
        self.steps = np.array([h_pos, h_pos, h_or])
        self._set: ShapeSet | None = None
        self._depth: ShapeSet | None = None

    def shape_set(self, bb: Blackboard) -> ShapeSet:
        if self._set is None:
            self._set = ShapeSet(
                bb.notes["obstacles"],
                criterion=self.criterion,
                margin=self.margin,
                ignore=self.ignore,
            )
        return self._set

    def moving(self, bb: Blackboard) -> list:
        shapes = list(bb.notes["body"])
        if self.with_object and bb.notes.get("object_shape") is not None:
            shapes.append(bb.notes["object_shape"])
        return shapes

    def propose(self, bb: Blackboard):
        ss = self.shape_set(bb)
        moving = self.moving(bb)
        pivot = np.array([*bb.variables["base"][:2], 0.0])
        pairs = ss.candidates(moving, 0.01)
        c0 = ss.value(moving, pairs=pairs)
        if c0 <= 0.0:
            return {"base": np.zeros(3)}, {}, {"collision": 0.0}

        def f(d: np.ndarray) -> float:
            return ss.value(moving, lambda M: planar_displace(M, pivot, d[0], d[1], d[2]), pairs)

        g = fd_gradient(f, 3, self.steps)
        if self.criterion != "depth" and float(g @ g) < 1e-12:
            # the intersection length (volume, surface) is flat here (e.g. a capsule parallel
            # to a face, or wholly inside): take the direction from the depth criterion, the
            # criterion's value as the size
            if self._depth is None:
                self._depth = ShapeSet(
                    bb.notes["obstacles"], criterion="depth", margin=self.margin, ignore=self.ignore
                )
            ds = self._depth
            g = fd_gradient(
                lambda d: ds.value(moving, lambda M: planar_displace(M, pivot, *d), pairs),
                3,
                self.steps,
            )
        return {"base": _split_newton_step(c0, g, 2)}, {}, {"collision": c0}


class ObjectRepulsion(Agent):
    """Repulsion of a carried object (the leading object, Fig. 5) from the environment.

    Same criterion as :class:`Repulsion` on ``bb.notes["object_shape"]``; the gradient is over
    the object's six pose variables (δp, δω), M' = (exp(δω) R, p + δp), by central finite
    differences; contribution (−C g_p/|g_p|², −C g_ω/|g_ω|²) normalised by Δ_pos, Δ_or.
    """

    kind = "object_repulsion"
    acts_on = ("object",)

    def __init__(
        self,
        name: str | None = None,
        rate: int = 1,
        *,
        criterion: str = "depth",
        margin: float = 0.01,
        h_pos: float = 1e-3,
        h_or: float = 1e-3,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.criterion = criterion
        self.margin = float(margin)
        self.steps = np.array([h_pos] * 3 + [h_or] * 3)
        self._set: ShapeSet | None = None

    def propose(self, bb: Blackboard):
        if self._set is None:
            self._set = ShapeSet(
                bb.notes["obstacles"], criterion=self.criterion, margin=self.margin
            )
        ss = self._set
        s = bb.notes["object_shape"]
        pairs = ss.candidates([s], 0.01)
        c0 = ss.value([s], pairs=pairs)
        if c0 <= 0.0:
            return {"object": np.zeros(6)}, {}, {"object_collision": 0.0}

        def f(d: np.ndarray) -> float:
            return ss.value(
                [s],
                lambda M: pin.SE3(pin.exp3(d[3:]) @ M.rotation, M.translation + d[:3]),
                pairs,
            )

        step = _split_newton_step(c0, fd_gradient(f, 6, self.steps), 3)
        return {"object": step}, {}, {"object_collision": c0}


class ObjectAttraction(Agent):
    """Attraction of the carried object toward its goal placement G = ``bb.targets[target]``:

        δp = p_G − p,   δω = log3(R_G Rᵀ)   (world rotation vector),

    normalised by Δ_pos and Δ_or.
    """

    kind = "object_attraction"
    acts_on = ("object",)

    def __init__(
        self, name: str | None = None, rate: int = 3, *, target: str = "object_goal", **kw: Any
    ) -> None:
        super().__init__(name, rate, **kw)
        self.target = target

    def propose(self, bb: Blackboard):
        M = bb.object_pose
        G = bb.targets[self.target]
        dp = G.translation - M.translation
        dw = pin.log3(G.rotation @ M.rotation.T)
        return (
            {"object": np.concatenate([dp, dw])},
            {},
            {
                "object_distance": float(np.linalg.norm(dp)),
                "object_angle": float(np.linalg.norm(dw)),
            },
        )


class Follower(Agent):
    """The manikin agent of Fig. 4 (rate 9): the trunk follows the carried object.

    Wanted stance: facing the object's grasp centre c (floor projection), at the carry distance
    s from it, i.e. the same formula as :class:`Attraction` with T = c and stand-off s.
    """

    kind = "follower"
    acts_on = ("base",)

    def __init__(
        self, name: str | None = None, rate: int = 9, *, standoff: float = 0.45, **kw: Any
    ) -> None:
        super().__init__(name, rate, **kw)
        self.standoff = float(standoff)

    def propose(self, bb: Blackboard):
        x, y, th = bb.variables["base"]
        c = bb.notes["grasp_centre"]
        u = c[:2] - np.array([x, y])
        d = float(np.linalg.norm(u))
        dxy = (d - self.standoff) * u / d if d > 1e-12 else np.zeros(2)
        dth = wrap(math.atan2(u[1], u[0]) - th) if d > 1e-9 else 0.0
        return {"base": np.array([dxy[0], dxy[1], dth])}, {}, {"stance_error": d - self.standoff}


# --------------------------------------------------------------------------- vision
def vision_errors(eyes: pin.SE3, target: np.ndarray) -> tuple[float, float, float]:
    """(pitch error, yaw error, angle) between the vision axis y_s (eyes +x) and u = T − S.

    With w = Rᵀ u in the eyes frame: yaw = atan2(w_y, w_x), pitch = atan2(−w_z, |w_xy|)
    (positive: the target is below the axis), angle = ∠(y_s, u) [rad].
    """
    w = eyes.rotation.T @ (np.asarray(target, float) - eyes.translation)
    n = float(np.linalg.norm(w))
    yaw = math.atan2(w[1], w[0])
    pitch = math.atan2(-w[2], math.hypot(w[0], w[1]))
    ang = math.acos(max(-1.0, min(1.0, w[0] / n))) if n > 0 else 0.0
    return pitch, yaw, ang


class HeadOrientation(Agent):
    """Head orientation ("Cone" in Fig. 11): y_s collinear with u by α_head and θ_head.

    With (e_α, e_θ) the pitch and yaw of u seen from the eyes (:func:`vision_errors`), the head
    is asked for α_b + e_α and θ_b + e_θ and β_b → 0.  Minimising head effort: the part of the
    request beyond the comfort range κ·[lo, hi] of each head joint (κ = ``comfort``, a fraction
    of the ergonomic joint range) is passed to the trunk, the pitch surplus to the trunk flexion
    (``bend``, within ``bb.notes["bend_limits"]``) and the yaw surplus to θ_m; the head request
    is clipped to the comfort range, and the trunk takes over a fraction ρ = ``relax`` of the
    head's yaw at each action (θ_m += ρ θ_b, θ_b −= ρ θ_b: the gaze is unchanged, the head
    effort relaxes and the trunk turns to face the target).  What the trunk cannot bend goes
    back to the head, up to its ergonomic range, and what remains makes the trunk step back
    from the target (−u on the floor, by the arc the remaining pitch spans at the target's
    distance).  Rotations normalised
    by Δ_or, the step back by Δ_pos.  ``trunk=False``: the base is left alone (no yaw hand-over,
    no step back; a manikin standing where it is).
    """

    kind = "head_orientation"
    acts_on = ("head", "bend", "base")

    def __init__(
        self,
        name: str | None = None,
        rate: int = 1,
        *,
        target: str = "gaze",
        comfort: float = 0.8,
        relax: float = 0.3,
        frame: str = "eyes",
        trunk: bool = True,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.trunk = bool(trunk)
        self.relax = float(relax)
        self.target = target
        self.comfort = float(comfort)
        self.frame = frame

    def propose(self, bb: Blackboard):
        eyes = bb.frames[self.frame]
        e_a, e_t, ang = cached_vision_errors(bb, eyes, bb.targets[self.target])
        a, b, t = bb.variables["head"]
        (alo, ahi), (tlo, thi) = bb.notes["head_limits"]["alpha"], bb.notes["head_limits"]["theta"]
        k = self.comfort
        a_want, t_want = a + e_a, t + e_t
        a_new = min(max(a_want, k * alo), k * ahi)
        t_new = min(max(t_want, k * tlo), k * thi)
        # the trunk slowly takes over the yaw the head holds (ρ = self.relax): head effort → 0
        relax = self.relax * t_want
        moves: dict[str, np.ndarray] = {"head": np.array([a_new - a, -b, t_new - t - relax])}
        surplus = a_want - a_new
        if "bend" in bb.variables:
            bend = float(bb.variables["bend"][0])
            blo, bhi = bb.notes.get("bend_limits", (-math.inf, math.inf))
            b_new = min(max(bend + surplus, blo), bhi)
            moves["bend"] = np.array([b_new - bend])
            surplus -= b_new - bend
        if surplus != 0.0:
            # the trunk cannot bend further: the head goes beyond its comfort range, up to its
            # ergonomic range
            a_full = min(max(a_new + surplus, alo), ahi)
            moves["head"][0] += a_full - a_new
            surplus -= a_full - a_new
        base = np.array([0.0, 0.0, t_want - t_new + relax])
        if surplus > 1e-9:
            # still looking too far down: step back from the target (the floor projection of
            # −u), by the arc the pitch surplus spans at the target's distance
            u = np.asarray(bb.targets[self.target], float) - eyes.translation
            n = float(np.linalg.norm(u[:2]))
            if n > 1e-9:
                base[:2] = -u[:2] / n * surplus * float(np.linalg.norm(u))
        if self.trunk:
            moves["base"] = base
        return moves, {}, {"gaze_angle": ang}


class Visibility(Agent):
    """Visibility ("Visual" in Fig. 11): the sight segment ST must not meet the environment.

    Criterion L = Σ_k l_k, the exact length of ST inside each obstacle box (the paper's
    collision-line length; the segment is shortened by ``clearance`` at T, which lies on the
    inspected face), depth of a 1 mm capsule for other shapes.  If L > 0, its gradient over
    (x, y, θ) of the trunk by central finite differences (the eyes S move rigidly with the
    base) gives (x_vis, y_vis, θ_vis) = −L g / |g|², normalised by Δ_pos, Δ_or.  The length
    is flat when ST crosses a slab and is shifted sideways, so g is the gradient of L + D,
    D the penetration depth of ST (as a 1 mm capsule, coal EPA) that points to the nearest way
    out; L alone decides whether the target is seen.

    Cone: with ∠(y_s, u) ≤ ε_c (the vision axis inside the cone C) ε_c ← min(ε_max, ε_c + δε),
    else ε_c ← max(ε_min, ε_c − δε), ε_min the initial angle (§III.B); δε = ``cone_step``.
    """

    kind = "visibility"
    acts_on = ("base",)

    def __init__(
        self,
        name: str | None = None,
        rate: int = 1,
        *,
        target: str = "gaze",
        frame: str = "eyes",
        clearance: float = 0.01,
        cone_step: float = 0.005,
        h_pos: float = 1e-3,
        h_or: float = 1e-3,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.target = target
        self.frame = frame
        self.clearance = float(clearance)
        self.cone_step = float(cone_step)
        self.steps = np.array([h_pos, h_pos, h_or])

    def sight_length(self, bb: Blackboard, S: np.ndarray) -> float:
        return cached_sight_length(
            bb, bb.notes["obstacles"], S, np.asarray(bb.targets[self.target], float), self.clearance
        )

    def propose(self, bb: Blackboard):
        eyes = bb.frames[self.frame]
        S = eyes.translation
        T = np.asarray(bb.targets[self.target], float)
        _, _, ang = cached_vision_errors(bb, eyes, T)
        eps = bb.cone_angle
        eps = (
            min(bb.cone_max, eps + self.cone_step)
            if ang <= eps
            else max(bb.cone_min, eps - self.cone_step)
        )
        writes = {"cone_angle": eps}
        L = self.sight_length(bb, S)
        info = {"sight_length": L, "cone_angle": eps}
        if L <= 0.0:
            return {"base": np.zeros(3)}, writes, info
        pivot = np.array([*bb.variables["base"][:2], 0.0])
        E = pin.SE3(np.eye(3), S)

        # the length through a slab does not change when the segment is shifted sideways, so
        # the direction comes from L + D, D the segment's penetration depth (coal EPA: the
        # smallest displacement that frees it), the size from L (Newton step)
        # (only the obstacles that block the segment now: a 1 mm step does not reach others)
        obs = bb.notes["obstacles"]
        boxes = [o for o in obs if o.kind == "box"]
        nS = float(np.linalg.norm(T - S))
        Te = S + (T - S) * (1.0 - self.clearance / nS)
        per = segment_boxes_length(S, Te, boxes) if boxes else np.zeros(0)
        obst = [o for o, lk in zip(boxes, per, strict=True) if lk > 0] + [
            o for o in obs if o.kind != "box" and sight_length([o], S, T, self.clearance) > 0
        ]

        def f(d: np.ndarray) -> float:
            Sd = planar_displace(E, pivot, d[0], d[1], d[2]).translation
            return sight_length(obst, Sd, T, self.clearance) + sight_depth(
                obst, Sd, T, self.clearance
            )

        return {"base": _split_newton_step(L, fd_gradient(f, 3, self.steps), 2)}, writes, info


def cached_vision_errors(bb: Blackboard, eyes: pin.SE3, target: Any) -> tuple:
    """:func:`vision_errors` through the blackboard's per-state cache (exact-input key)."""
    T = np.asarray(target, float)
    key = ("vision", eyes.homogeneous.tobytes(), T.tobytes())
    return bb.cached(key, lambda: vision_errors(eyes, T))


def cached_sight_length(
    bb: Blackboard, obstacles: list, S: np.ndarray, T: np.ndarray, clearance: float = 0.01
) -> float:
    """:func:`sight_length` through the blackboard's per-state cache (exact-input key)."""
    S, T = np.asarray(S, float), np.asarray(T, float)
    key = ("sight", id(obstacles), S.tobytes(), T.tobytes(), float(clearance))
    return bb.cached(key, lambda: sight_length(obstacles, S, T, clearance))


def segment_boxes_length(a: np.ndarray, b: np.ndarray, boxes: list) -> np.ndarray:
    """Lengths [m] of the segment [a, b] inside each box (vectorised
    :func:`~manikin.planning.criteria.segment_box_length`, same slab clipping)."""
    key = tuple(id(o) for o in boxes)
    cache = _BOX_CACHE.get(key)
    if cache is None:
        R = np.array([o.placement.rotation for o in boxes])
        C = np.array([o.placement.translation for o in boxes])
        H = np.array([o.half for o in boxes])
        cache = _BOX_CACHE[key] = (R, C, H, boxes)
        if len(_BOX_CACHE) > 64:
            _BOX_CACHE.pop(next(iter(_BOX_CACHE)))
    R, C, H, _ = cache
    a = np.asarray(a, float)
    dw = np.asarray(b, float) - a
    a_ = np.einsum("mji,mj->mi", R, a - C)
    d = np.einsum("mji,j->mi", R, dw)
    with np.errstate(divide="ignore", invalid="ignore"):
        u0 = (-H - a_) / d
        u1 = (H - a_) / d
    par = np.abs(d) < 1e-15
    lo = np.where(par, np.where(np.abs(a_) <= H, -np.inf, np.inf), np.minimum(u0, u1))
    hi = np.where(par, np.where(np.abs(a_) <= H, np.inf, -np.inf), np.maximum(u0, u1))
    t0 = np.maximum(lo.max(axis=1), 0.0)
    t1 = np.minimum(hi.min(axis=1), 1.0)
    return np.where(t1 > t0, (t1 - t0) * float(np.linalg.norm(dw)), 0.0)


_BOX_CACHE: dict = {}


def sight_length(obstacles: list, S: np.ndarray, T: np.ndarray, clearance: float = 0.01) -> float:
    """Σ of the lengths [m] of the sight segment S → T (shortened by ``clearance`` at T) inside
    the obstacles (exact for boxes; 1 mm capsule depth for other shapes)."""
    d = T - S
    n = float(np.linalg.norm(d))
    if n <= clearance:
        return 0.0
    Te = S + d * (1.0 - clearance / n)
    boxes = [o for o in obstacles if o.kind == "box"]
    L = float(np.sum(segment_boxes_length(S, Te, boxes))) if boxes else 0.0
    for o in obstacles:
        if o.kind != "box":
            import coal

            from manikin.scene.visibility import capsule_along

            cap, tf = capsule_along(S, Te, 1e-3)
            res = coal.DistanceResult()
            phi = coal.distance(
                cap,
                tf,
                o.geometry,
                coal.Transform3s(o.placement.rotation, o.placement.translation),
                coal.DistanceRequest(),
                res,
            )
            L += max(0.0, -float(phi))
    return L


def sight_depth(obstacles: list, S: np.ndarray, T: np.ndarray, clearance: float = 0.01) -> float:
    """Σ of the penetration depths [m] (coal EPA) of the sight segment, as a 1 mm capsule
    shortened by ``clearance`` at T, into the obstacles."""
    import coal

    from manikin.scene.visibility import capsule_along

    d = T - S
    n = float(np.linalg.norm(d))
    if n <= clearance:
        return 0.0
    cap, tf = capsule_along(S, S + d * (1.0 - clearance / n), 1e-3)
    tot = 0.0
    req = coal.DistanceRequest()
    for o in obstacles:
        res = coal.DistanceResult()
        phi = coal.distance(
            cap,
            tf,
            o.geometry,
            coal.Transform3s(o.placement.rotation, o.placement.translation),
            req,
            res,
        )
        tot += max(0.0, -float(phi))
    return tot


# --------------------------------------------------------------------------- operator
class Operator(Agent):
    """The operator agent: a scripted 6-DOF input stream (as from a SpaceMouse) on the leading
    object, and intermediate targets (§III.C, the way out of local minima).

    ``stream``: a callable ``tick -> (dx, dy, dz, droll, dpitch, dyaw)`` or None, or the rows
    read by :func:`manikin.planning.operator_io.read_operator_file` (tick → 6 increments, summed
    over the ticks since the last action).  The increments move ``leading`` (``"base"``: x, y,
    yaw; ``"object"``: all six), normalised like every agent's.

    ``waypoints``: intermediate targets (world SE3 or points) written, one after the other, to
    ``bb.targets[target_key]`` while the distance to the current one exceeds ``tolerance`` [m]
    (and its angle ``angle_tolerance`` [rad]); when all are reached, the final target saved at
    the start is restored.
    """

    kind = "operator"
    acts_on = ("base", "object")

    def __init__(
        self,
        name: str | None = None,
        rate: int = 9,
        *,
        leading: str = "base",
        stream: Callable[[int], Sequence[float]] | dict[int, np.ndarray] | None = None,
        waypoints: Sequence[Any] = (),
        target_key: str = "object_goal",
        tolerance: float = 0.02,
        angle_tolerance: float = 0.1,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        if leading not in ("base", "object"):
            raise PlanningError(
                f"operator {self.name!r}: leading = {leading!r}; use 'base' or 'object'."
            )
        self.leading = leading
        self.stream = stream
        self.waypoints = list(waypoints)
        self.target_key = target_key
        self.tol = float(tolerance)
        self.atol = float(angle_tolerance)
        self._k = 0
        self._final: Any = None
        self._last = -1

    def _increment(self, tick: int) -> np.ndarray:
        if self.stream is None:
            return np.zeros(6)
        if callable(self.stream):
            return np.asarray(self.stream(tick), float).reshape(6)
        tot = np.zeros(6)
        for k, v in self.stream.items():
            if self._last < k <= tick:
                tot += v
        return tot

    def _reached(self, bb: Blackboard, wp: Any) -> bool:
        if isinstance(wp, pin.SE3):
            M = bb.object_pose if self.leading == "object" else None
            if M is None:
                return True
            dp = float(np.linalg.norm(wp.translation - M.translation))
            da = float(np.linalg.norm(pin.log3(wp.rotation @ M.rotation.T)))
            return dp <= self.tol and da <= self.atol
        p = np.asarray(wp, float)
        base = bb.variables["base"]
        return float(np.linalg.norm(p[:2] - base[:2])) <= self.tol

    def propose(self, bb: Blackboard):
        inc = self._increment(bb.tick)
        self._last = bb.tick
        writes: dict[str, Any] = {}
        info: dict[str, float] = {"waypoint": float(self._k)}
        if self.waypoints:
            if self._final is None:
                self._final = bb.targets[self.target_key]
            while self._k < len(self.waypoints) and self._reached(bb, self.waypoints[self._k]):
                self._k += 1
            if self._k < len(self.waypoints):
                writes[f"targets.{self.target_key}"] = self.waypoints[self._k]
            else:
                writes[f"targets.{self.target_key}"] = self._final
            info["waypoint"] = float(self._k)
        if self.leading == "base":
            moves = {"base": np.array([inc[0], inc[1], inc[5]])}
        else:
            dw = pin.log3(pin.rpy.rpyToMatrix(inc[3], inc[4], inc[5]))
            moves = {"object": np.concatenate([inc[:3], dw])}
        if not np.any(inc):
            moves = {}
        return moves, writes, info


#: Agent kinds by name (for agent files and the CLI).
AGENT_KINDS: dict[str, type[Agent]] = {
    cls.kind: cls
    for cls in (
        Attraction,
        ArmIK,
        Repulsion,
        ObjectRepulsion,
        ObjectAttraction,
        Follower,
        HeadOrientation,
        Visibility,
        Operator,
    )
}
