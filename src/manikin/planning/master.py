"""The master agent (paper §II.D, Fig. 4 and Fig. 11).

At each tick k the master

1. applies the live changes queued since the last tick (rates λ_i, Pause/Work, Δ_pos, Δ_or;
   from API calls, possibly from another thread, and from a scheduled change script), each
   recorded in the log;
2. collects the contributions of the agents in the Work state with k mod λ_i = 0 (each reads
   the blackboard only);
3. combines them: the displacements of a variable are summed, δv = Σ_i δv_i, and added to the
   blackboard (variables mapped to joints are clipped into the joint ranges); the agents'
   writes (the cone angle, an intermediate target) are applied;
4. drives the manikin or robot there through the control step (:class:`Realiser`: a
   :class:`~manikin.ports.frame_ports.Posture` port on the mapped joints,
   :class:`~manikin.ports.frame_ports.Position`
   ports on the hands, joint limits and contacts from
   :class:`~manikin.constraints.stage.ConstraintStage`), and reads the realised configuration back
   into the blackboard (a blocked contact shows up there);
5. logs the tick (who acted, the contributions, the blackboard state, the criteria).

A run stops on success, at ``max_ticks``, or on a local minimum: no progress of the scenario's
cost for ``stall_ticks`` ticks; the report then names the agents whose contributions cancel.
Deterministic: the same seed and change script give the same log, bit for bit.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.planning.agents import Agent, check_rate
from manikin.planning.blackboard import Blackboard, check_delta
from manikin.planning.criteria import Shape
from manikin.planning.errors import PlanningError, UnknownAgentError

__all__ = ["Master", "Realiser", "Change", "RunResult", "local_minimum_report", "BUILTIN_OPS"]

#: The master's own live operations (more can be added with :meth:`Master.register_change`).
BUILTIN_OPS = ("rate", "state", "delta_pos", "delta_or")


@dataclass
class Change:
    """A live change: ``op`` in ``rate``, ``state``, ``delta_pos``, ``delta_or``; ``agent`` for the
    first two; ``value``; ``tick`` (scheduled changes) or None (queued from the API)."""

    op: str
    value: Any
    agent: str | None = None
    tick: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"op": self.op, "agent": self.agent, "value": self.value, "tick": self.tick}


class Realiser:
    """Drives a model to the blackboard's variables with the passive control step.

    ``var_joints``: variable name → velocity (= configuration, planar bases are Euclidean)
    indices of the joints it sets, component by component; ``hands``: frame name → callable
    ``bb -> world point`` (Position ports, e.g. the grasp points on a carried bottle).
    Posture gains: ``K_lead`` on the mapped joints (``hold``: variables not read back from the
    realised joints, e.g. a base whose feet stand), ``K_hold`` on the others (held at the start
    posture), damping ``B_c`` each; ``substeps`` control steps of ``dt`` per tick; ``balance``: a
    :class:`~manikin.constraints.balance.Balance` row provider added to the constraint stage.
    """

    def __init__(
        self,
        model: Any,
        scene: Any,
        q0: np.ndarray,
        var_joints: dict[str, list[int]],
        *,
        hands: dict[str, Callable[[Blackboard], np.ndarray]] | None = None,
        dt: float = 0.01,
        substeps: int = 1,
        K_lead: float = 50.0,
        K_hold: float = 5.0,
        K_hand: float = 50.0,
        B_c: float = 0.5,
        contacts: bool = True,
        activation_distance: float = 0.01,
        self_collision: bool = False,
        balance: Any = None,
        hold: Sequence[str] = (),
    ) -> None:
        from manikin.constraints.stage import ConstraintStage, Contacts, JointLimits
        from manikin.control.step import ControlStep
        from manikin.ports.frame_ports import Position, Posture

        self.model = model
        self.var_joints = {k: list(v) for k, v in var_joints.items()}
        nv = model.nv
        K = np.full(nv, K_hold)
        for idx in self.var_joints.values():
            K[idx] = K_lead
        self.q_ref = np.array(q0, dtype=float)
        self.posture = Posture(model, self.q_ref.copy(), K=K, B_c=np.full(nv, B_c))
        self.hand_fns = dict(hands or {})
        self.hand_ports = {
            f: Position(model, f, np.zeros(3), K=K_hand, B_c=B_c, name=f"hand:{f}")
            for f in self.hand_fns
        }
        # Position's target is a constant array updated in place each tick
        self._hand_targets = {f: p.target.at(0.0) for f, p in self.hand_ports.items()}
        stage = ConstraintStage(
            model,
            joint_limits=JointLimits(model),
            contacts=Contacts.from_scene(
                model, scene, self_collision=self_collision, activation_distance=activation_distance
            )
            if contacts
            else None,
            extra=[balance] if balance is not None else [],
            on_infeasible="warn",
        )
        self.balance = balance
        self.hold = tuple(hold)
        #: With ``balance``: per tick, the balance rows that held (λ > 0), their largest force,
        #: the Farkas conflicts of an infeasible step and the CoM's margin (see :meth:`realise`).
        self.last_constraints: dict[str, Any] | None = None
        self.stage = stage
        self.step = ControlStep(
            model, [self.posture, *self.hand_ports.values()], dt=dt, constraints=stage
        )
        self.substeps = int(substeps)
        self.dt = float(dt)
        lo, hi = model.position_limits()
        self.lo, self.hi = lo, hi
        pm = model.model
        self._joint_of_q = np.zeros(model.nq, dtype=int)
        for jid in range(1, pm.njoints):
            a = pm.idx_qs[jid]
            self._joint_of_q[a : a + pm.nqs[jid]] = jid
        self.t = 0.0
        self.last_min_distance = math.inf

    def clip(self, bb: Blackboard) -> list[str]:
        """Clip the mapped variables into their joint ranges (1e-3 inside); returns the names of
        the joints whose requested value was clipped."""
        out = []
        names = self.model.model.names
        for var, idx in self.var_joints.items():
            v = bb.variables[var]
            for c, j in enumerate(idx):
                w = min(max(v[c], self.lo[j] + 1e-3), self.hi[j] - 1e-3)
                if w != v[c]:
                    out.append(str(names[int(self._joint_of_q[j])]))
                v[c] = w
        return out

    def realise(self, bb: Blackboard) -> np.ndarray:
        """Run the control steps toward the blackboard's variables; return the new q."""
        qd = self.posture.target.at(0.0)
        for var, idx in self.var_joints.items():
            qd[idx] = bb.variables[var]
        for f, fn in self.hand_fns.items():
            self._hand_targets[f][:] = fn(bb)
        q = bb.q
        md = math.inf
        held: dict[str, float] = {}
        conflicts: list[list[str]] = []
        for _ in range(self.substeps):
            q, _v = self.step.step(q, self.t)
            self.t += self.dt
            sol = self.step.solution
            if sol is not None and getattr(sol, "min_distance", None) is not None:
                md = min(md, float(sol.min_distance))
            if self.balance is not None and sol is not None:
                for n, lam in zip(sol.names, sol.lam, strict=True):
                    if n.startswith("balance:") and lam > 1e-9:
                        held[n] = max(held.get(n, 0.0), float(lam))
                conflicts += [list(g) for g in sol.conflicts]
        self.last_min_distance = md
        if self.balance is not None:
            self.last_constraints = {
                "balance_held": sorted(held),
                "balance_force": max(held.values(), default=0.0),
                "conflicts": conflicts,
                "com_margin": float(self.balance.com_margin(q)),
            }
        return q

    def read_back(self, bb: Blackboard) -> None:
        """Blackboard variables ← realised joints (except the ``hold`` variables: they keep the
        agents' value, so a port cannot drag them along, e.g. a base whose feet stand)."""
        for var, idx in self.var_joints.items():
            if var not in self.hold:
                bb.variables[var] = np.array(bb.q[idx], dtype=float)


@dataclass
class RunResult:
    """Outcome of :meth:`Master.run`."""

    status: str  # "success", "local_minimum", "max_ticks"
    ticks: int
    wall_time_s: float
    log: list[dict[str, Any]]
    q: np.ndarray
    t: np.ndarray
    local_minimum: dict[str, Any] | None = None
    criteria: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "success"


def _jsonable(x: Any) -> Any:
    if isinstance(x, pin.SE3):
        return pin.SE3ToXYZQUAT(x).tolist()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def local_minimum_report(log: Sequence[dict[str, Any]], window: int) -> dict[str, Any]:
    """Which agents' contributions cancel over the last ``window`` ticks of ``log``.

    Per variable, the sum s_i of each agent's contributions over the window; a pair (i, j) with
    cos(s_i, s_j) < −0.5 is reported as cancelling, with the norm of their sum relative to the
    larger of the two.  Agents whose contributions sum to nearly zero on their own (|s_i| <
    1e-9) are listed as quiet, and the joints whose requested value the master clipped at a
    joint limit during the window (a limit can stop an agent as surely as another agent).
    With a :class:`~manikin.constraints.balance.Balance` in the control step, also the balance
    rows that held (λ > 0) during the window, with their tick counts (``held_by_balance``: the
    plan would require leaving balance), and the Farkas conflicts of infeasible steps.
    """
    tail = list(log)[-window:]
    sums: dict[str, dict[str, np.ndarray]] = {}
    for rec in tail:
        for agent, moves in rec["contributions"].items():
            for var, d in moves.items():
                a = np.asarray(d, float)
                cur = sums.setdefault(var, {}).get(agent)
                sums[var][agent] = a if cur is None else cur + a
    cancel = []
    quiet = set()
    for var, per in sums.items():
        names = sorted(per)
        for i, a in enumerate(names):
            na = float(np.linalg.norm(per[a]))
            if na < 1e-9:
                quiet.add(a)
                continue
            for b in names[i + 1 :]:
                nb = float(np.linalg.norm(per[b]))
                if nb < 1e-9:
                    continue
                cos = float(per[a] @ per[b]) / (na * nb)
                if cos < -0.5:
                    cancel.append(
                        {
                            "variable": var,
                            "agents": [a, b],
                            "cosine": cos,
                            "residual": float(np.linalg.norm(per[a] + per[b])) / max(na, nb),
                        }
                    )
    cancel.sort(key=lambda c: c["cosine"])
    out = {
        "window": len(tail),
        "cancelling": cancel,
        "quiet": sorted(quiet),
    }
    out.update(_held_report(tail))
    return out


def _held_report(tail: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What held the motion back over ``tail``: the joints clipped at a limit; with a balance
    provider, the balance rows that held (tick counts) and the Farkas conflicts."""
    limits: dict[str, int] = {}
    balance: dict[str, int] = {}
    conflicts: list[list[str]] = []
    for rec in tail:
        for j in rec.get("at_limits", []):
            limits[j] = limits.get(j, 0) + 1
        cons = rec.get("constraints") or {}
        for n in cons.get("balance_held", []):
            balance[n] = balance.get(n, 0) + 1
        for g in cons.get("conflicts", []):
            if g not in conflicts:
                conflicts.append(g)
    out: dict[str, Any] = {"at_joint_limits": sorted(limits)}
    if any("constraints" in rec for rec in tail):
        # the balance rows that held the motion back (and on how many ticks of the window),
        # and the constraint sets that could not hold together (Farkas certificates)
        out["held_by_balance"] = dict(sorted(balance.items()))
        out["infeasible"] = conflicts
    return out


class Master:
    """The master agent: collects, combines, writes, realises, logs (see the module docstring).

    ``criteria(bb) -> dict`` evaluates the scenario's criteria each tick (logged);
    ``success(bb, crit) -> bool`` stops the run; ``cost(bb, crit) -> float`` (lower is better)
    detects local minima: no decrease by more than ``stall_tol`` for ``stall_ticks`` ticks.
    ``schedule``: scheduled :class:`Change` objects (each with its ``tick``).
    """

    def __init__(
        self,
        bb: Blackboard,
        agents: Sequence[Agent],
        realiser: Realiser,
        *,
        criteria: Callable[[Blackboard], dict[str, float]] | None = None,
        success: Callable[[Blackboard, dict[str, float]], bool] | None = None,
        cost: Callable[[Blackboard, dict[str, float]], float] | None = None,
        stall_ticks: int = 80,
        stall_tol: float = 1e-4,
        schedule: Sequence[Change] = (),
        refresh: Callable[[Blackboard], None] | None = None,
    ) -> None:
        self.bb = bb
        self.agents = list(agents)
        names = [a.name for a in self.agents]
        if len(set(names)) != len(names):
            raise PlanningError(f"agent names must be distinct, got {names}; rename one.")
        self.realiser = realiser
        self.criteria_fn = criteria or (lambda bb: {})
        self.success_fn = success
        self.cost_fn = cost
        self.stall_ticks = int(stall_ticks)
        self.stall_tol = float(stall_tol)
        self.refresh = refresh
        self.log: list[dict[str, Any]] = []
        self._queue: queue.Queue[Change] = queue.Queue()
        self._lock = threading.Lock()
        self.schedule: dict[int, list[Change]] = {}
        for c in schedule:
            self.add_scheduled(c)
        self._best = math.inf
        self._best_tick = 0
        #: Registered extensions by name (e.g. ``"live"``: the live operations' state).
        self.extensions: dict[str, Any] = {}
        self._ops: dict[str, tuple[Callable[[Change], None], Callable[[Change], None]]] = {}
        if refresh is not None:
            refresh(bb)

    # -- live changes (thread-safe: queued, applied at the start of the next tick) -----------
    def agent(self, name: str) -> Agent:
        """The agent called ``name``; :class:`UnknownAgentError` naming the known ones."""
        for a in self.agents:
            if a.name == name:
                return a
        raise UnknownAgentError(
            f"no agent {name!r} in this run; its agents are {[a.name for a in self.agents]}."
        )

    def register_change(
        self,
        op: str,
        *,
        validate: Callable[[Change], None],
        apply: Callable[[Change], None],
    ) -> None:
        """Add a live operation ``op`` to the master's own (``rate``, ``state``, ``delta_pos``,
        ``delta_or``): the public extension hook (the live page's ``operator`` and ``target``
        use it, :func:`manikin.planning.live.make_live`).

        ``validate(change)`` runs when the change is submitted or scheduled (raise a
        :class:`~manikin.errors.ManikinError` to refuse it; it may normalise ``change.value``
        in place, and the normalised value is what the log records); ``apply(change)`` runs at
        the start of the tick that applies it, in queue order, under the master's lock.  The
        log record of the change is the same as for the master's own operations.
        """
        if op in BUILTIN_OPS or op in self._ops:
            raise PlanningError(
                f"change operation {op!r} is already defined ({sorted((*BUILTIN_OPS, *self._ops))}"
                "); register it once, under a new name."
            )
        if not (callable(validate) and callable(apply)):
            raise PlanningError(f"change operation {op!r}: validate and apply must be callables.")
        self._ops[str(op)] = (validate, apply)

    @property
    def change_ops(self) -> tuple[str, ...]:
        """The operations :meth:`submit` accepts (the master's own, then the registered)."""
        return (*BUILTIN_OPS, *self._ops)

    def _validate(self, c: Change) -> None:
        if c.op in self._ops:
            self._ops[c.op][0](c)
        elif c.op == "rate":
            self.agent(str(c.agent))
            c.value = check_rate(str(c.agent), c.value)
        elif c.op == "state":
            self.agent(str(c.agent))
            if c.value not in ("work", "pause"):
                raise PlanningError(
                    f"state {c.value!r} for agent {c.agent!r} is unknown; use 'work' or 'pause'."
                )
        elif c.op in ("delta_pos", "delta_or"):
            c.value = check_delta(c.op, c.value)
        else:
            raise PlanningError(f"unknown change {c.op!r}; use one of {list(self.change_ops)}.")

    def _checked(self, op: str, value: Any, agent: str | None = None) -> Any:
        c = Change(op, value, agent)
        self._validate(c)
        return c.value

    def add_scheduled(self, change: Change) -> None:
        """Schedule ``change`` at its ``tick`` (a change script entry)."""
        self._validate(change)
        if change.tick is None or not isinstance(change.tick, int) or change.tick < 0:
            raise PlanningError(f"scheduled change {change.as_dict()} needs an integer tick ≥ 0.")
        self.schedule.setdefault(int(change.tick), []).append(change)

    def submit(self, change: Change) -> None:
        """Validate now (errors go to the caller) and queue for the next tick."""
        self._validate(change)
        self._queue.put(change)

    def set_rate(self, agent: str, rate: int) -> None:
        """λ_agent ← rate at the next tick."""
        self.submit(Change("rate", rate, agent))

    def set_state(self, agent: str, state: str) -> None:
        """Pause/Work the agent at the next tick."""
        self.submit(Change("state", state, agent))

    def set_delta(self, *, pos: float | None = None, orient: float | None = None) -> None:
        """Δ_pos [m] and/or Δ_or [rad] at the next tick."""
        if pos is not None:
            self.submit(Change("delta_pos", pos))
        if orient is not None:
            self.submit(Change("delta_or", orient))

    def _apply(self, c: Change) -> dict[str, Any]:
        if c.op in self._ops:
            self._ops[c.op][1](c)
        elif c.op == "rate":
            self.agent(c.agent).rate = int(c.value)
        elif c.op == "state":
            self.agent(c.agent).state = str(c.value)
        elif c.op == "delta_pos":
            self.bb.delta_pos = float(c.value)
        elif c.op == "delta_or":
            self.bb.delta_or = float(c.value)
        d = c.as_dict()
        d["applied_at"] = self.bb.tick
        return d

    def status(self) -> dict[str, Any]:
        """The master window (Fig. 11): agents with rate and state, Δ_pos, Δ_or, tick."""
        with self._lock:
            return {
                "tick": self.bb.tick,
                "delta_pos": self.bb.delta_pos,
                "delta_or": self.bb.delta_or,
                "agents": [
                    {"name": a.name, "kind": a.kind, "rate": a.rate, "state": a.state}
                    for a in self.agents
                ],
            }

    # -- one tick -------------------------------------------------------------------------
    def tick(self) -> dict[str, Any]:
        """One master tick (see the module docstring); returns its log record."""
        with self._lock:
            return self._tick()

    def _tick(self) -> dict[str, Any]:
        bb = self.bb
        k = bb.tick
        changes = [self._apply(c) for c in self.schedule.get(k, [])]
        while True:
            try:
                c = self._queue.get_nowait()
            except queue.Empty:
                break
            changes.append(self._apply(c))
        acted: list[str] = []
        contribs: dict[str, dict[str, list[float]]] = {}
        infos: dict[str, dict[str, float]] = {}
        total: dict[str, np.ndarray] = {}
        writes: dict[str, Any] = {}
        for a in self.agents:
            if not a.due(k):
                continue
            c = a.act(bb)
            acted.append(a.name)
            contribs[a.name] = {v: d.tolist() for v, d in c.moves.items()}
            infos[a.name] = {n: float(x) for n, x in c.info.items()}
            for v, d in c.moves.items():
                total[v] = total[v] + d if v in total else d.copy()
            writes.update(c.writes)
        for v in sorted(total):
            bb.apply(v, total[v])
        for key, val in writes.items():
            if key == "cone_angle":
                bb.cone_angle = float(val)
            elif key.startswith("targets."):
                bb.targets[key[8:]] = val
            else:
                bb.notes[key] = val
        clipped = self.realiser.clip(bb)
        bb.q = self.realiser.realise(bb)
        bb.cache.clear()
        self.realiser.read_back(bb)
        if self.refresh is not None:
            self.refresh(bb)
        crit = {n: float(x) for n, x in self.criteria_fn(bb).items()}
        rec = {
            "tick": k,
            "acted": acted,
            "contributions": contribs,
            "info": infos,
            "changes": _jsonable(changes),
            "at_limits": clipped,
            "state": bb.snapshot(),
            "criteria": crit,
        }
        if self.realiser.last_constraints is not None:
            rec["constraints"] = self.realiser.last_constraints
        self.log.append(rec)
        bb.tick = k + 1
        return rec

    # -- a run ----------------------------------------------------------------------------
    def run(
        self,
        max_ticks: int = 2000,
        *,
        progress: bool = False,
        time_budget: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> RunResult:
        """Tick until success, a local minimum, ``max_ticks`` or ``time_budget`` seconds of
        ``clock`` (status ``"time_budget"``); returns a :class:`RunResult`.

        ``progress``: a tqdm bar on stderr; ``clock``: wall time by default,
        ``time.process_time`` for a budget of process CPU time (on a loaded machine the wall
        time measures the load as much as the run).  ``RunResult.wall_time_s`` is wall time.
        """
        t0 = time.perf_counter()
        c0 = clock()
        qs = [self.bb.q.copy()]
        status = "max_ticks"
        lm = None
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=max_ticks, desc="plan", unit="tick", leave=False)
        try:
            for _ in range(int(max_ticks)):
                rec = self.tick()
                qs.append(self.bb.q.copy())
                if bar is not None:
                    bar.update(1)
                crit = rec["criteria"]
                if self.success_fn is not None and self.success_fn(self.bb, crit):
                    status = "success"
                    break
                if time_budget is not None and clock() - c0 > time_budget:
                    status = "time_budget"
                    break
                if self.cost_fn is not None:
                    c = float(self.cost_fn(self.bb, crit))
                    if c < self._best - self.stall_tol:
                        self._best, self._best_tick = c, rec["tick"]
                    elif rec["tick"] - self._best_tick >= self.stall_ticks:
                        status = "local_minimum"
                        lm = local_minimum_report(self.log, self.stall_ticks)
                        lm["tick"] = rec["tick"]
                        lm["cost"] = c
                        break
        finally:
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - t0
        names = sorted({n for r in self.log for n in r["criteria"]})
        crit = {
            n: np.array([np.nan] + [r["criteria"].get(n, np.nan) for r in self.log]) for n in names
        }
        dtick = self.realiser.dt * self.realiser.substeps
        return RunResult(
            status,
            len(self.log),
            wall,
            self.log,
            np.array(qs),
            np.arange(len(qs)) * dtick,
            lm,
            crit,
        )

    def log_json(self) -> str:
        """The log as canonical JSON (sorted keys, Python float repr): equal runs, equal text."""
        return json.dumps(_jsonable(self.log), sort_keys=True)


def body_shapes(
    model: Any,
    data: pin.Data,
    gdata: pin.GeometryData,
    q: np.ndarray,
    shapes: list[Shape] | None = None,
) -> list[Shape]:
    """The model's collision capsules (and other convex shapes) as world-placed :class:`Shape`.

    Forward kinematics at q into ``data`` and the geometry placements into ``gdata``.
    """
    pm = model.model
    pin.framesForwardKinematics(pm, data, q)
    pin.updateGeometryPlacements(pm, data, model.collision_model, gdata)
    objs = model.collision_model.geometryObjects
    if shapes is None:
        shapes = []
        for g in objs:
            G = g.geometry
            kind = type(G).__name__.lower()
            s = Shape(g.name, G, pin.SE3.Identity(), kind=kind)
            if kind in ("capsule", "cylinder"):
                s.radius = float(G.radius)
                s.half_length = float(G.halfLength)
                s.bound = s.radius + s.half_length
            else:
                G.computeLocalAABB()
                s.bound = float(G.aabb_radius) + float(np.linalg.norm(G.aabb_center))
            shapes.append(s)
    # references into gdata.oMg (updated in place by updateGeometryPlacements; no copies): a
    # shape's placement is the one of the last call with this gdata
    for s, M in zip(shapes, gdata.oMg, strict=True):
        s.placement = M
    return shapes
