"""The operator in the loop: a live master-agent page (paper Fig. 11) beside the meshcat view.

``manikin plan SCENARIO --live`` runs the planner continuously and serves, on 127.0.0.1 only
unless told otherwise, one page with

* the meshcat view of the scene (meshcat's own server, :class:`manikin.viz.viewer.Viewer`, shown in
an
  iframe and updated from the realised configurations at ≤ 20 Hz);
* the master-agent panel of Fig. 11: one row per agent (name, kind, activity rate λ_i,
  Pause/Work, its last contribution and criteria), the normalisations Δ_pos [m] and Δ_or
  [rad], the planner's state (tick, success criteria, visibility, cone angle, clearance) and
  Start / Stop / Reset / Save / Quit;
* a top view of the scene drawn by the page: a click there sets an intermediate target of the
  leading object (the paper's operator escaping a local minimum, §III.C).

Operator input: the keyboard (arrows or W/A/S/D: ±x, ±y; Q/E: ±yaw; R/F: ±z for a carried
object) and the browser's Gamepad API move the leading object (the manikin's trunk, the robot's
base, or the oxygen bottle): each input is an increment (dx, dy, dz, droll, dpitch, dyaw) [m,
rad] handed to the operator agent, exactly as a row of an operator file
(:mod:`manikin.planning.operator_io`), so the operator agent's normalisation applies: whatever
was pressed since its last action moves the leading object by at most Δ_pos and Δ_or.

Every change made on the page is a :class:`~manikin.planning.master.Change` given to
:meth:`Master.submit` (validated there, queued, applied at the start of the next tick and
recorded in that tick's log record).  Two operations are added by :func:`make_live` through
:meth:`Master.register_change` (:class:`LiveOps`):
``operator`` (the increments above) and ``target`` (an intermediate target, world x, y, z).
:meth:`LiveSession.save` writes the run (``log.json``, ``trajectory.npz``, ``session.json``) at
any moment; :func:`replay` re-runs the scenario offline and submits the logged live changes
before the ticks that applied them, which reproduces the log byte for byte.

The server is tornado (already installed: meshcat's own server is built on it): HTTP and
websockets on asyncio, no hand-written HTTP parsing, no new dependency.  The page receives the
planner's state over a websocket at ``push_hz`` (30 Hz by default), independent of the
planner's tick rate (20 Hz by default); a change wakes the planner, so the tick that applies it
starts as soon as the current one ends.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.errors import InvalidInputError
from manikin.planning.agents import Agent, Operator
from manikin.planning.errors import PlanningError
from manikin.planning.master import Change, Master, RunResult
from manikin.planning.scenarios import build, check_target_in_scene

__all__ = [
    "LiveInputError",
    "LiveOps",
    "live_ops",
    "Waypoint",
    "LiveSession",
    "LiveServer",
    "make_live",
    "parse_message",
    "replay",
    "run_live",
    "STATIC_DIR",
]

#: The page's HTML, JavaScript and CSS (package data).
STATIC_DIR = Path(__file__).with_name("static")

#: The ops a page (or script) may submit; the first four are the master's own.
LIVE_OPS = ("rate", "state", "delta_pos", "delta_or", "operator", "target")
#: Session commands (not changes of the run).
COMMANDS = ("start", "stop", "reset", "save", "quit", "ping")

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


class LiveInputError(PlanningError, InvalidInputError):
    """A message from the live page (or a live API call) that is not a valid change."""


# ----------------------------------------------------------------------------- the master
def _check_vector(name: str, value: Any, sizes: tuple[int, ...]) -> list[float]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise LiveInputError(
            f"{name} = {value!r} must be a list of {' or '.join(map(str, sizes))} numbers."
        )
    if len(value) not in sizes:
        raise LiveInputError(
            f"{name} has {len(value)} components; give {' or '.join(map(str, sizes))}."
        )
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise LiveInputError(f"{name}: component {v!r} is not a number.")
        f = float(v)
        if not math.isfinite(f):
            raise LiveInputError(f"{name}: component {v!r} is not finite; give finite numbers.")
        out.append(f)
    return out


class LiveOps:
    """The two live operations :func:`make_live` registers on a master
    (:meth:`Master.register_change`; same queue, same log as the master's own):

    * ``operator``: value (dx, dy, dz, droll, dpitch, dyaw) [m, rad], added at the applying tick
      k to the live operator agent's stream (tick → increments, as an operator file row); the
      operator sums the increments since its last action and normalises them by Δ_pos, Δ_or;
    * ``target``: value (x, y[, z]) [m], a world point inside the scene's bounding box, the
      intermediate target of the :class:`Waypoint` agent (z defaults to the leading object's
      current height when the change is submitted, so the logged value is complete).

    ``leading``: ``"object"`` (a carried object leads) or ``"base"``; ``operator_agent``: the
    agent that receives the increments.  Kept in ``master.extensions["live"]``
    (:func:`live_ops`).
    """

    def __init__(self, master: Master, leading: str, operator_agent: Operator) -> None:
        self.master = master
        self.leading = leading
        self.operator_agent = operator_agent

    def validate_operator(self, c: Change) -> None:
        c.value = _check_vector("operator increment", c.value, (6,))

    def validate_target(self, c: Change) -> None:
        v = _check_vector("target", c.value, (2, 3))
        if len(v) == 2:
            v.append(self._leading_z())
        check_target_in_scene(self.master.bb.scene, np.array(v), "intermediate target")
        c.value = v

    def _leading_z(self) -> float:
        bb = self.master.bb
        if self.leading == "object" and bb.object_pose is not None:
            return float(bb.object_pose.translation[2])
        return 0.0

    def apply_operator(self, c: Change) -> None:
        k = self.master.bb.tick
        stream = self.operator_agent.stream
        assert isinstance(stream, dict)
        stream[k] = stream.get(k, np.zeros(6)) + np.asarray(c.value, float)

    def apply_target(self, c: Change) -> None:
        self.master.bb.targets[Waypoint.KEY] = np.asarray(c.value, float)


def live_ops(master: Master) -> LiveOps:
    """The :class:`LiveOps` of a master made live by :func:`make_live`."""
    ops = master.extensions.get("live")
    if not isinstance(ops, LiveOps):
        raise PlanningError("this master is not live; call manikin.planning.live.make_live first.")
    return ops


class Waypoint(Agent):
    """The operator's intermediate target (a click on the page's top view), §III.C.

    While ``bb.targets["live_target"]`` = T is set, the leading object's position p (the trunk
    on the floor: (x_m, y_m); a carried object: its centre) is attracted toward T,
    δp = T − p (floor components only for the trunk), normalised by Δ_pos; within
    ``tolerance`` [m] the target is reached and cleared (written ``None``).
    """

    kind = "waypoint"
    acts_on = ("base", "object")
    KEY = "live_target"

    def __init__(
        self,
        name: str | None = "Target",
        rate: int = 3,
        *,
        leading: str = "base",
        tolerance: float = 0.02,
        **kw: Any,
    ) -> None:
        super().__init__(name, rate, **kw)
        self.leading = leading
        self.tol = float(tolerance)

    def propose(self, bb):
        T = bb.targets.get(self.KEY)
        if T is None:
            return {}, {}, {"target_distance": 0.0}
        T = np.asarray(T, float)
        if self.leading == "object" and bb.object_pose is not None:
            d = T - bb.object_pose.translation
            dist = float(np.linalg.norm(d))
            moves = {"object": np.concatenate([d, np.zeros(3)])}
        else:
            d = T[:2] - bb.variables["base"][:2]
            dist = float(np.linalg.norm(d))
            moves = {"base": np.array([d[0], d[1], 0.0])}
        if dist <= self.tol:
            return {}, {f"targets.{self.KEY}": None}, {"target_distance": dist}
        return moves, {}, {"target_distance": dist}


def make_live(master: Master, *, operator_rate: int = 1, target_rate: int = 3) -> Master:
    """Make a built :class:`Master` live: register the :class:`LiveOps` operations
    ``operator`` and ``target`` on it (:meth:`Master.register_change`); same object, same
    class, same agents, plus those below; a master already live is returned as it is.

    The leading object is the carried object when the blackboard has one, else the base.  The
    scenario's operator agent (if it has one with a file or no stream) receives the live
    increments; otherwise an ``Operator`` agent of rate ``operator_rate`` is added.  A
    :class:`Waypoint` agent ``Target`` (rate ``target_rate``) is added.
    """
    if isinstance(master.extensions.get("live"), LiveOps):
        return master  # already live
    leading = "object" if master.bb.object_pose is not None else "base"
    op = None
    for a in master.agents:
        if isinstance(a, Operator) and not callable(a.stream) and a.leading == leading:
            op = a
            break
    if op is None:
        name = "Operator" if "Operator" not in [a.name for a in master.agents] else "Live"
        op = Operator(name, operator_rate, leading=leading, stream={})
        master.agents.append(op)
    if op.stream is None:
        op.stream = {}
    else:
        op.stream = {int(k): np.asarray(v, float).copy() for k, v in op.stream.items()}
    ops = LiveOps(master, leading, op)
    master.extensions["live"] = ops
    master.register_change("operator", validate=ops.validate_operator, apply=ops.apply_operator)
    master.register_change("target", validate=ops.validate_target, apply=ops.apply_target)
    if "Target" not in [a.name for a in master.agents]:
        master.agents.append(Waypoint("Target", target_rate, leading=leading))
    master.bb.targets.setdefault(Waypoint.KEY, None)
    return master


# ----------------------------------------------------------------------------- messages
def _number(text: Any, integer: bool) -> Any:
    """Page fields arrive as text: '3' → 3, '0.01' → 0.01; anything else is passed on unchanged
    for the master's own validation to refuse with its message."""
    if isinstance(text, str):
        s = text.strip()
        try:
            return int(s) if integer else float(s)
        except ValueError:
            if integer:
                try:
                    f = float(s)
                except ValueError:
                    return text
                return f  # 2.0 is accepted as 2, 2.5 refused by check_rate
            return text
    return text


def parse_message(msg: Any) -> tuple[str, Any]:
    """A page message (decoded JSON) → ("change", :class:`Change`) or ("command", name).

    Messages: ``{"op": "rate", "agent": "Visual", "value": "2"}``, ``{"op": "state", "agent":
    "Repulsion", "value": "pause"}``, ``{"op": "delta_pos", "value": "0.005"}``, ``{"op":
    "operator", "value": [dx, dy, dz, droll, dpitch, dyaw]}``, ``{"op": "target", "value": [x,
    y]}``, or a command ``{"op": "start" | "stop" | "reset" | "save" | "quit" | "ping"}``.
    :class:`LiveInputError` for anything else; the values themselves are validated by
    :meth:`Master.submit`.
    """
    if not isinstance(msg, dict):
        raise LiveInputError(f"a message must be a JSON object with an 'op', not {msg!r}.")
    op = msg.get("op")
    if op in COMMANDS:
        return "command", op
    if op not in LIVE_OPS:
        raise LiveInputError(f"unknown op {op!r}; use one of {list(LIVE_OPS + COMMANDS)}.")
    value = msg.get("value")
    agent = msg.get("agent")
    if op in ("rate", "state") and not isinstance(agent, str):
        raise LiveInputError(f"op {op!r} needs the agent's name ('agent'), got {agent!r}.")
    if op == "rate":
        value = _number(value, True)
    elif op in ("delta_pos", "delta_or"):
        value = _number(value, False)
    return "change", Change(op, value, agent if op in ("rate", "state") else None)


# ----------------------------------------------------------------------------- a session
def _scene_outline(scene: Any) -> dict[str, Any]:
    """Floor footprints of the obstacles (polygons for boxes, circles otherwise) for the top
    view, and the scene's xy bounds [m]."""
    from manikin.planning.criteria import obstacle_shapes

    items = []
    pts = []
    for s in obstacle_shapes(scene):
        M = s.placement
        if s.kind == "box":
            h = s.half
            c = np.array(
                [[sx * h[0], sy * h[1], h[2]] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            )
            P = (M.rotation @ c.T).T + M.translation
            items.append(
                {"name": s.name, "poly": P[:, :2].round(4).tolist(), "top": float(P[:, 2].max())}
            )
            pts.extend(P[:, :2])
        else:
            r = s.radius or s.bound
            p = M.translation
            items.append(
                {
                    "name": s.name,
                    "circle": [float(p[0]), float(p[1]), float(r)],
                    "top": float(p[2] + r),
                }
            )
            pts.extend([p[:2] - r, p[:2] + r])
    for M in scene.markers.values():
        pts.append(M.translation[:2])
    P = np.array(pts) if pts else np.zeros((1, 2))
    lo, hi = P.min(axis=0) - 0.3, P.max(axis=0) + 0.3
    return {"obstacles": items, "bounds": [float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])]}


class LiveSession:
    """A planner run driven live: a thread ticks the live :class:`Master` (:func:`make_live`)
    at ``tick_hz``.

    ``scenario``, ``seed``, ``operator``, ``spec`` (a parsed agents file, see
    :mod:`manikin.planning.run`) build the run (and rebuild it on :meth:`reset`).  Changes go
    through :meth:`submit` (thread-safe, validated, queued); a change wakes the planner, so it
    is applied by a tick that starts when the current tick ends.  The planner idles while
    stopped and after ``max_ticks`` ticks (Start gives it another ``max_ticks``).  ``viewer``:
    start a meshcat server (:class:`manikin.viz.viewer.Viewer`) and keep it on the realised
    configuration at ``viewer_hz``.
    """

    def __init__(
        self,
        scenario: str,
        *,
        seed: int | None = None,
        operator: bool = False,
        spec: dict[str, Any] | None = None,
        tick_hz: float = 20.0,
        max_ticks: int = 3000,
        viewer: bool = True,
        viewer_hz: float = 20.0,
        out: str | os.PathLike | None = None,
        autostart: bool = True,
    ) -> None:
        if not (isinstance(tick_hz, (int, float)) and math.isfinite(tick_hz) and tick_hz > 0):
            raise LiveInputError(f"tick rate {tick_hz!r} Hz must be a positive number.")
        if not isinstance(max_ticks, int) or max_ticks <= 0:
            raise LiveInputError(f"max_ticks = {max_ticks!r} must be a positive integer.")
        self.scenario = scenario
        self.seed = seed
        self.operator = bool(operator)
        self.spec = dict(spec or {})
        self.tick_hz = float(tick_hz)
        self.max_ticks = int(max_ticks)
        self.out = Path(out) if out is not None else Path("manikin_live")
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._quit = threading.Event()
        self.running = bool(autostart)
        self.saves: list[str] = []
        self.viewer = None
        self._viewer_hz = float(viewer_hz)
        self._build()
        self.outline = _scene_outline(self.master.bb.scene)
        if viewer:
            self._start_viewer()
        self._thread = threading.Thread(target=self._loop, name="manikin-planner", daemon=True)
        self._thread.start()

    # -- build / reset ---------------------------------------------------------------------
    def _build(self) -> None:
        from manikin.planning.run import apply_agents_spec

        opts = {k: self.spec[k] for k in ("criterion",) if k in self.spec}
        m = build(
            self.scenario,
            seed=self.seed,
            operator=bool(self.spec.get("operator", self.operator)),
            **opts,
        )
        if self.spec:
            apply_agents_spec(m, self.spec)
        self.master: Master = make_live(m)
        self.qs = [m.bb.q.copy()]
        self.budget = self.max_ticks
        self.success_tick: int | None = None
        self.status_word = "running" if self.running else "stopped"
        self.last: dict[str, dict[str, Any]] = {}
        self.tick_ms = float("nan")
        self._pending: collections.deque = collections.deque()  # (id, t_recv) of live changes
        self.applied: collections.deque = collections.deque(maxlen=256)
        self.latencies: list[float] = []
        self.clearance = float("nan")
        self._snapshot()

    def reset(self) -> None:
        """Rebuild the scenario from its start (a new, empty log); the run stays stopped or
        running as it was."""
        with self._lock:
            self._build()
            if self.viewer is not None:
                self._viewer_q = None
        self._wake.set()

    # -- control ---------------------------------------------------------------------------
    def submit(self, change: Change, msg_id: Any = None) -> None:
        """Validate and queue ``change`` (:meth:`Master.submit`); errors go to the caller."""
        with self._lock:
            self.master.submit(change)
            self._pending.append((msg_id, time.perf_counter(), time.time()))
        self._wake.set()

    def start(self) -> None:
        """Resume ticking (with a fresh tick budget when it was used up)."""
        with self._lock:
            if len(self.master.log) >= self.budget:
                self.budget = len(self.master.log) + self.max_ticks
            self.running = True
            self.status_word = "running"
        self._wake.set()

    def stop(self) -> None:
        """Stop ticking (the page and the viewer stay; changes queue for the next tick)."""
        with self._lock:
            self.running = False
        self._wake.set()

    def close(self) -> None:
        """End the planner thread and the meshcat server. Idempotent."""
        self._quit.set()
        self._wake.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10)
        vt = getattr(self, "_viewer_thread", None)
        if vt is not None and vt.is_alive():
            vt.join(timeout=10)
        if self.viewer is not None:
            self.viewer.close()

    def __enter__(self) -> LiveSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the planner thread ----------------------------------------------------------------
    def step(self) -> dict[str, Any]:
        """One tick now (also used by the thread); returns its log record."""
        with self._lock:
            m = self.master
            t0 = time.perf_counter()
            rec = m.tick()
            t1 = time.perf_counter()
            self.qs.append(m.bb.q.copy())
            self.tick_ms = 1e3 * (t1 - t0)
            n_live = sum(1 for c in rec["changes"] if c.get("tick") is None)
            wall = time.time()
            for _ in range(min(n_live, len(self._pending))):
                mid, t_recv, _w = self._pending.popleft()
                self.latencies.append(t1 - t_recv)
                self.applied.append(
                    {
                        "id": mid,
                        "tick": rec["tick"],
                        "t_end": wall,
                        "latency_ms": 1e3 * (t1 - t_recv),
                    }
                )
            for name in rec["acted"]:
                self.last[name] = {
                    "tick": rec["tick"],
                    "moves": rec["contributions"][name],
                    "info": rec["info"][name],
                }
            if m.success_fn is not None and m.success_fn(m.bb, rec["criteria"]):
                if self.success_tick is None:
                    self.success_tick = rec["tick"]
            else:
                self.success_tick = None
            self._snapshot()
            return rec

    def _loop(self) -> None:
        period = 1.0 / self.tick_hz
        next_t = time.perf_counter()
        while not self._quit.is_set():
            timeout: float | None = None
            with self._lock:
                go = self.running and len(self.master.log) < self.budget
                if self.running and not go:
                    self.status_word = "tick budget used (Start continues)"
                elif not self.running and not self.status_word.startswith("stopped: tick"):
                    self.status_word = "stopped"
            now = time.perf_counter()
            if go and (now >= next_t or self._wake.is_set()):
                self._wake.clear()
                try:
                    self.step()
                    self.status_word = "running"
                except Exception as exc:  # a failing tick stops the run, the page says why
                    self.running = False
                    self.status_word = f"stopped: tick failed: {exc}"
                next_t = max(next_t + period, time.perf_counter())
                continue
            if go:
                timeout = max(0.0, next_t - now)
            self._wake.wait(timeout)
            if not go:
                self._wake.clear()
                next_t = time.perf_counter()

    # -- the meshcat view ------------------------------------------------------------------
    def _start_viewer(self) -> None:
        from manikin.viz.viewer import Viewer

        bb = self.master.bb
        v = Viewer()
        self.viewer = v
        v.show_scene(bb.scene)
        self._model_name = v.show_model(bb.model, bb.q, geometry="collision")
        self._gaze = "gaze" in bb.targets and bb.model.model.existFrame("eyes")
        if self._gaze:
            v.show_vision_cone(q=bb.q, half_angle=bb.cone_angle, length=0.6)
        self._viewer_q = None
        self._viewer_thread = threading.Thread(
            target=self._viewer_loop, name="manikin-viewer", daemon=True
        )
        self._viewer_thread.start()

    def _viewer_loop(self) -> None:
        from manikin.scene.collision import CollisionChecker

        v = self.viewer
        assert v is not None
        period = 1.0 / self._viewer_hz
        checker = None
        last_clear = 0.0
        while not self._quit.wait(period):
            with self._lock:
                bb = self.master.bb
                q = bb.q.copy()
                obj = pin.SE3(bb.object_pose) if bb.object_pose is not None else None
                gaze = np.asarray(bb.targets["gaze"], float).copy() if self._gaze else None
                tgt = bb.targets.get(Waypoint.KEY)
                tgt = None if tgt is None else np.asarray(tgt, float).copy()
                cone = float(bb.cone_angle)
                scene, model = bb.scene, bb.model
            try:
                if self._viewer_q is None or not np.array_equal(q, self._viewer_q):
                    v.display(q, name=self._model_name)
                    if obj is not None:
                        v["scene/oxygen_bottle"].set_transform(obj.homogeneous)
                    if gaze is not None:
                        eyes = v.frame_placement(self._model_name, "eyes", q)
                        v.show_sight(eyes.translation, gaze, scene)
                        v.show_vision_cone(
                            q=q,
                            half_angle=cone,
                            length=float(np.linalg.norm(gaze - eyes.translation)),
                        )
                    self._viewer_q = q
                if tgt is not None:
                    v.show_target("live_target", tgt, radius=0.03, triad=None)
                else:
                    v["overlays/targets/live_target"].delete()
                if time.monotonic() - last_clear > 0.25:  # clearance at 4 Hz (all pairs)
                    if checker is None:
                        checker = CollisionChecker(model, scene, self_collision=False)
                    d = checker.distances(q, all_pairs=True)
                    self.clearance = float(d.min()) if len(d) else float("nan")
                    last_clear = time.monotonic()
            except Exception:  # the meshcat server went away (shutdown): stop drawing
                if self._quit.is_set():
                    return
                time.sleep(period)

    # -- what the page shows ---------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """The master window (Fig. 11) as plain JSON-able values, pushed to the page.

        Built by the planner thread after each tick (and on reset), so reading it never waits
        for a tick; the run state, clearance and saves are read as they are now."""
        out = dict(self._status)
        out.update(
            {
                "running": self.running,
                "status": self.status_word,
                "clearance_m": _finite(self.clearance),
                "saves": list(self.saves),
                "applied": list(self.applied)[-16:],
                "budget": self.budget,
            }
        )
        return out

    def _snapshot(self) -> None:
        with self._lock:
            m = self.master
            bb = m.bb
            crit = dict(m.log[-1]["criteria"]) if m.log else {}
            agents = []
            for a in m.agents:
                last = self.last.get(a.name)
                agents.append(
                    {"name": a.name, "kind": a.kind, "rate": a.rate, "state": a.state, "last": last}
                )
            eyes = bb.frames.get("eyes")
            tg = {}
            for k, v in bb.targets.items():
                if v is None:
                    continue
                p = v.translation if isinstance(v, pin.SE3) else np.asarray(v, float)
                tg[k] = [float(p[0]), float(p[1])]
            out = {
                "type": "status",
                "scenario": self.scenario,
                "tick": bb.tick,
                "tick_hz": self.tick_hz,
                "tick_ms": _finite(self.tick_ms),
                "delta_pos": bb.delta_pos,
                "delta_or": bb.delta_or,
                "agents": agents,
                "criteria": {k: _finite(v) for k, v in crit.items()},
                "success": self.success_tick is not None,
                "success_tick": self.success_tick,
                "cone_angle_deg": math.degrees(bb.cone_angle),
                "visible": (crit["sight_length"] <= 0.0) if "sight_length" in crit else None,
                "leading": live_ops(m).leading,
                "base": bb.variables["base"].tolist(),
                "object": (
                    bb.object_pose.translation.tolist() if bb.object_pose is not None else None
                ),
                "eyes": eyes.translation[:2].tolist() if eyes is not None else None,
                "targets": tg,
            }
            self._status = out

    # -- saving ----------------------------------------------------------------------------
    def result(self) -> RunResult:
        """The run so far as a :class:`RunResult` (q after each tick; criteria per tick)."""
        with self._lock:
            m = self.master
            log = list(m.log)
            q = np.array(self.qs)
            names = sorted({n for r in log for n in r["criteria"]})
            crit = {
                n: np.array([np.nan] + [r["criteria"].get(n, np.nan) for r in log]) for n in names
            }
            dtick = m.realiser.dt * m.realiser.substeps
            status = "success" if self.success_tick is not None else "live"
            return RunResult(status, len(log), 0.0, log, q, np.arange(len(q)) * dtick, None, crit)

    def save(self, folder: str | os.PathLike | None = None) -> Path:
        """Write ``log.json`` (canonical, :meth:`Master.log_json`), ``trajectory.npz`` and
        ``session.json`` (what :func:`replay` needs) into ``folder``, or into the next free
        ``save-NNN`` under ``out``.  Never writes into a non-empty folder."""
        from manikin.planning.errors import OutputExistsError
        from manikin.planning.run import trajectory_of

        with self._lock:
            if folder is None:
                self.out.mkdir(parents=True, exist_ok=True)
                n = 1
                while (self.out / f"save-{n:03d}").exists():
                    n += 1
                dest = self.out / f"save-{n:03d}"
            else:
                dest = Path(folder)
                if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
                    raise OutputExistsError(
                        f"{str(dest)!r} exists and is not an empty folder; choose another."
                    )
            dest.mkdir(parents=True, exist_ok=True)
            m = self.master
            res = self.result()
            (dest / "log.json").write_text(m.log_json(), encoding="utf-8")
            trajectory_of(m, res, self.scenario).save(dest / "trajectory.npz", overwrite=True)
            spec = {k: v for k, v in self.spec.items()}
            session = {
                "scenario": self.scenario,
                "seed": self.seed,
                "operator": self.operator,
                "spec": spec,
                "ticks": len(m.log),
                "live": {
                    "operator_agent": live_ops(m).operator_agent.name,
                    "operator_rate": live_ops(m).operator_agent.rate,
                    "leading": live_ops(m).leading,
                },
            }
            (dest / "session.json").write_text(
                json.dumps(session, indent=2, sort_keys=True), encoding="utf-8"
            )
            self.saves.append(str(dest))
            return dest


def _send(client: Any, text: str) -> None:
    """Write to a websocket; a client that went away meanwhile is ignored (its future's
    exception is retrieved, so asyncio does not report it)."""
    try:
        fut = client.write_message(text)
    except Exception:
        return
    fut.add_done_callback(lambda f: f.cancelled() or f.exception())


def _finite(x: Any) -> Any:
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


# ----------------------------------------------------------------------------- replay
def replay(
    source: str | os.PathLike | dict[str, Any], log: list[dict] | None = None
) -> tuple[Master, np.ndarray]:
    """Re-run a saved live run offline; returns (master, q after each tick incl. the start).

    ``source``: a folder written by :meth:`LiveSession.save`, or the ``session.json`` dict
    (then ``log`` is the decoded log).  The scenario is rebuilt as the session built it (seed,
    operator, agents spec, then :func:`make_live`); before tick k, the live changes that the
    log shows applied at k (those without a scheduled ``tick``) are submitted in their logged
    order, so they are applied at the same ticks in the same order, and
    ``master.log_json()`` equals the saved ``log.json`` byte for byte.
    """
    from manikin.planning.run import apply_agents_spec

    if isinstance(source, dict):
        session = source
        if log is None:
            raise LiveInputError("replay(session_dict) needs the decoded log too.")
    else:
        folder = Path(source)
        for f in ("session.json", "log.json"):
            if not (folder / f).is_file():
                raise LiveInputError(
                    f"{str(folder)!r} has no {f}; give a folder written by LiveSession.save."
                )
        session = json.loads((folder / "session.json").read_text(encoding="utf-8"))
        log = json.loads((folder / "log.json").read_text(encoding="utf-8"))
    spec = dict(session.get("spec") or {})
    opts = {k: spec[k] for k in ("criterion",) if k in spec}
    m = build(
        session["scenario"],
        seed=session.get("seed"),
        operator=bool(spec.get("operator", session.get("operator", False))),
        **opts,
    )
    if spec:
        apply_agents_spec(m, spec)
    live = session.get("live", {})
    lm = make_live(m, operator_rate=int(live.get("operator_rate", 1)))
    qs = [lm.bb.q.copy()]
    for rec in log:
        for c in rec["changes"]:
            if c.get("tick") is None:
                lm.submit(Change(c["op"], c["value"], c.get("agent")))
        lm.tick()
        qs.append(lm.bb.q.copy())
    return lm, np.array(qs)


# ----------------------------------------------------------------------------- the server
class LiveServer:
    """The tornado application serving the page, its static files and the websocket ``/ws``.

    ``host`` must be local (127.0.0.1, localhost, ::1) unless ``allow_remote``; with a local
    host, requests whose ``Host`` header is not local are refused (DNS rebinding) and the
    websocket refuses other origins (tornado's same-origin check).  ``port`` 0 picks a free
    port (:attr:`port` then holds it).
    """

    def __init__(
        self,
        session: LiveSession,
        *,
        host: str = "127.0.0.1",
        port: int = 8710,
        allow_remote: bool = False,
        push_hz: float = 30.0,
    ) -> None:
        if host not in LOCAL_HOSTS and not allow_remote:
            raise LiveInputError(
                f"--host {host!r} would let other machines drive this planner; pass "
                "--allow-remote to do so on purpose (there is no authentication), or use "
                "127.0.0.1."
            )
        if not isinstance(port, int) or not (0 <= port <= 65535):
            raise LiveInputError(f"port {port!r} must be an integer in 0..65535.")
        self.session = session
        self.host = host
        self.port = port
        self.local = host in LOCAL_HOSTS
        self.push_hz = float(push_hz)
        self.clients: set = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Event | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.quit_requested = False

    @property
    def url(self) -> str:
        h = "127.0.0.1" if self.host in ("127.0.0.1", "localhost", "0.0.0.0", "") else self.host
        return f"http://{h}:{self.port}/"

    def _app(self):
        import tornado.web
        import tornado.websocket

        srv = self

        class Base(tornado.web.RequestHandler):
            def prepare(self) -> None:
                if srv.local:
                    host = self.request.host.rsplit(":", 1)[0].strip("[]")
                    if host not in LOCAL_HOSTS:
                        raise tornado.web.HTTPError(403, "not a local Host header")

        class Index(Base):
            def get(self) -> None:
                self.set_header("Content-Type", "text/html; charset=utf-8")
                self.set_header("Cache-Control", "no-store")
                self.write((STATIC_DIR / "index.html").read_bytes())

        class Static(tornado.web.StaticFileHandler):
            def prepare(self) -> None:
                Base.prepare(self)  # type: ignore[arg-type]

        class Socket(tornado.websocket.WebSocketHandler):
            def open(self) -> None:
                srv.clients.add(self)
                s = srv.session
                _send(
                    self,
                    json.dumps(
                        {
                            "type": "hello",
                            "scenario": s.scenario,
                            "outline": s.outline,
                            "meshcat_url": s.viewer.url if s.viewer is not None else None,
                            "leading": live_ops(s.master).leading,
                            "push_hz": srv.push_hz,
                        }
                    ),
                )

            def on_close(self) -> None:
                srv.clients.discard(self)

            def on_message(self, message: str | bytes) -> None:
                srv.handle(self, message)

        return tornado.web.Application(
            [
                (r"/", Index),
                (r"/static/(.*)", Static, {"path": str(STATIC_DIR)}),
                (r"/ws", Socket),
            ],
            websocket_ping_interval=10,
        )

    def handle(self, client: Any, message: str | bytes) -> None:
        """One page message: a change (submitted) or a command; the reply is an ``ack`` or an
        ``error`` with the validation message (the run goes on)."""
        mid = None
        try:
            try:
                msg = json.loads(message)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise LiveInputError(f"message is not JSON: {exc}.") from exc
            if isinstance(msg, dict):
                mid = msg.get("id")
            kind, what = parse_message(msg)
            reply: dict[str, Any] = {"type": "ack", "id": mid}
            if kind == "change":
                self.session.submit(what, mid)
            elif what == "start":
                self.session.start()
            elif what == "stop":
                self.session.stop()
            elif what == "reset":
                self.session.reset()
            elif what == "save":
                reply["saved"] = str(self.session.save())
            elif what == "quit":
                self.quit_requested = True
                assert self.loop is not None
                self.loop.call_soon(self._finish)
            _send(client, json.dumps(reply))
        except Exception as exc:  # every refusal is reported on the page
            _send(client, json.dumps({"type": "error", "id": mid, "message": str(exc)}))

    async def _push(self) -> None:
        period = 1.0 / self.push_hz
        assert self.loop is not None
        due = self.loop.time()
        while True:
            due = max(due + period, self.loop.time())  # fixed rate, no drift; no catch-up bursts
            await asyncio.sleep(due - self.loop.time())
            if not self.clients:
                continue
            text = json.dumps(self.session.status())
            for c in list(self.clients):
                _send(c, text)

    def _finish(self) -> None:
        if self._done is not None:
            self._done.set()

    async def serve(self) -> None:
        """Listen, push the state, and return when :meth:`shutdown` (or the page's Quit)."""
        from tornado.httpserver import HTTPServer
        from tornado.netutil import bind_sockets

        self.loop = asyncio.get_running_loop()
        self._done = asyncio.Event()
        try:
            socks = bind_sockets(self.port, address=self.host)
        except OSError as exc:
            raise LiveInputError(
                f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}; choose "
                "another --port (0 picks a free one)."
            ) from exc
        self.port = socks[0].getsockname()[1]
        self._server = HTTPServer(self._app())
        self._server.add_sockets(socks)
        self._ready.set()
        pusher = asyncio.ensure_future(self._push())
        try:
            await self._done.wait()
        finally:
            pusher.cancel()
            with contextlib.suppress(BaseException):
                await pusher
            for c in list(self.clients):
                with contextlib.suppress(Exception):
                    c.close()
            self._server.stop()
            with contextlib.suppress(Exception):
                await self._server.close_all_connections()

    def shutdown(self) -> None:
        """Thread-safe (and signal-safe) request to stop :meth:`serve`."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._finish)

    # -- for tests and benchmarks: the server in a background thread -----------------------
    def start_in_thread(self, timeout: float = 30.0) -> LiveServer:
        """Serve from a daemon thread with its own event loop; returns when listening."""

        def run() -> None:
            try:
                asyncio.run(self.serve())
            except BaseException as exc:  # reported to the caller below
                self._error = exc
                self._ready.set()

        self._thread = threading.Thread(target=run, name="manikin-live-server", daemon=True)
        self._thread.start()
        self._ready.wait(timeout)
        if self._error is not None:
            raise self._error
        return self

    def stop_thread(self) -> None:
        """Stop a server started by :meth:`start_in_thread` and wait for its thread."""
        self.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=10)


# ----------------------------------------------------------------------------- the command
def run_live(
    scenario: str,
    *,
    port: int = 8710,
    host: str = "127.0.0.1",
    allow_remote: bool = False,
    seed: int | None = None,
    operator: bool = False,
    spec: dict[str, Any] | None = None,
    max_ticks: int = 3000,
    tick_hz: float = 20.0,
    out: str | os.PathLike | None = None,
) -> int:
    """``manikin plan SCENARIO --live``: serve the page until Ctrl-C, SIGTERM or the page's
    Quit; the planner thread and the meshcat server are always ended, the ports released.
    With ``out``, the run is saved there (``save-NNN``) when the command ends.  Returns 0."""
    if host not in LOCAL_HOSTS:
        if not allow_remote:
            raise LiveInputError(
                f"--host {host!r} would let other machines drive this planner; pass "
                "--allow-remote to do so on purpose (there is no authentication), or use "
                "127.0.0.1."
            )
        print(
            f"warning: serving on {host!r}: anyone who can reach this port can drive the "
            "planner (no authentication); use 127.0.0.1 unless you mean it.",
            file=sys.stderr,
            flush=True,
        )

    def _term(signum: int, frame: Any) -> None:  # until the event loop takes SIGTERM over
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, _term)
    session = LiveSession(
        scenario,
        seed=seed,
        operator=operator,
        spec=spec,
        tick_hz=tick_hz,
        max_ticks=max_ticks,
        out=out,
    )
    try:
        server = LiveServer(session, host=host, port=port, allow_remote=allow_remote)

        async def main() -> None:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, server._finish)
            task = asyncio.ensure_future(server.serve())
            while not server._ready.is_set() and not task.done():
                await asyncio.sleep(0.02)
            if not task.done():
                v = session.viewer
                print(
                    f"live planner: {server.url} (scenario {scenario}, tick {tick_hz:g} Hz)",
                    flush=True,
                )
                if v is not None:
                    print(f"meshcat viewer: {v.url} (server pid {v.pid})", flush=True)
                print("press Ctrl-C (or Quit on the page) to stop", flush=True)
            await task

        asyncio.run(main())
        print("stopped", file=sys.stderr, flush=True)
    finally:
        session.stop()
        try:
            if out is not None and session.master.log:
                p = session.save()
                print(f"saved the run to {p}", file=sys.stderr, flush=True)
        finally:
            session.close()
    return 0
