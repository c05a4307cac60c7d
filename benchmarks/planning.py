"""Planner benchmark: master-tick time, robustness over seeded random starts, and OMPL.

    python benchmarks/planning.py --json [--starts 50] [--budget 10] [--scenarios a,b]
                                  [--no-ompl] [--out FILE]

1. **Tick**: median wall time of one master tick with all the agents of the aircraft-trap
   scenario (Repulsion, Visual, Cone at rate 1; criteria and the control step included) on
   manikin_m50, over the ticks of seeded runs (the first 5 ticks of each, JIT warm-up, left out).
2. **Robustness**: for each scenario, ``--starts`` seeded random starts
   (:func:`manikin.planning.random_start`), without and with the scripted operator (its
   intermediate targets); success rate, median ticks and wall time; each run capped at
   ``--budget`` seconds and 3000 ticks.
3. **OMPL** RRTConnect (PyPI ``ompl`` 2.x) on the same configuration space and the same coal
   collision check (:class:`manikin.planning.criteria.ShapeSet`, penetration ≤ 1 mm is valid),
   same time budget, same seeds (OMPL's RNG seeded with the start's seed):

   * aircraft_trap: (x_m, y_m, θ_m, α_b, θ_b, bend) ∈ R⁶; OMPL's goal is a **goal set drawn
     independently of the MAS** (:func:`aircraft_goal_set`): seeded random (x_m, y_m, θ_m, bend)
     around the hatch, the head aimed at the equipment by a few Newton steps on the pitch and
     yaw of the eyes → target direction, kept when the task's own condition holds (sight
     segment free, gaze angle ≤ the initial cone angle ε_min, head inside its ergonomic ranges,
     no penetration > 1 mm); then the visibility and comfort criteria along OMPL's path;
   * cockpit_trap: the bottle's pose in SE(3) (the leading object) from ``bottle_start`` to
     ``bottle_goal``; bottle against the obstacles;
   * wall: (x_m, y_m, θ_m, q_1..q_7) ∈ R¹⁰; goal: a goal set from an independent damped
     least-squares inverse kinematics (:func:`wall_goal_set`) on the task's condition (tool
     within 5 mm of the hole, tool axis within 2° of the hole's axis, joint limits, no
     penetration > 1 mm), from seeded random base poses and arm postures.

   The goal sets are computed before OMPL's clock starts; their sampling time is recorded
   (``goal_time_s``) and ``time_total_s`` adds it to OMPL's solve time.

   Path lengths: the base's floor path [m] (aircraft, wall) and the bottle's path [m] (cockpit),
   measured the same way on both planners' paths (OMPL's path interpolated to 1 cm steps).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from manikin.planning import build  # noqa: E402
from manikin.planning.agents import sight_length, vision_errors  # noqa: E402
from manikin.planning.criteria import ShapeSet, obstacle_shapes  # noqa: E402
from manikin.planning.master import body_shapes  # noqa: E402

SCEN = ("aircraft_trap", "cockpit_trap", "wall")


def cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def tick_times(seeds=(5, 6, 7)) -> dict:
    ts, cs = [], []
    for s in seeds:
        m = build("aircraft_trap", seed=s)
        for k in range(400):
            t, c = time.perf_counter(), time.process_time()
            rec = m.tick()
            dt, dc = time.perf_counter() - t, time.process_time() - c
            if k >= 5:
                ts.append(dt)
                cs.append(dc)
            c = rec["criteria"]
            if m.success_fn(m.bb, c):
                break
    a = np.array(ts) * 1e3
    b = np.array(cs) * 1e3
    return {
        "n_ticks": len(a),
        "median_ms": float(np.median(a)),
        "cpu_median_ms": float(np.median(b)),
        "cpu_mean_ms": float(np.mean(b)),
        "p90_ms": float(np.percentile(a, 90)),
        "agents": ["Repulsion", "Visual", "Cone"],
    }


def mas_run(name: str, seed: int, operator: bool, budget: float, cpu_budget: bool = False) -> dict:
    m = build(name, seed=seed, operator=operator)
    c0 = time.process_time()
    clock = time.process_time if cpu_budget else time.perf_counter
    res = m.run(3000, time_budget=budget, clock=clock)
    cpu_s = time.process_time() - c0
    xy = res.q[:, :2]
    out = {
        "seed": seed,
        "operator": operator,
        "status": res.status,
        "success": res.success,
        "ticks": res.ticks,
        "wall_s": res.wall_time_s,
        "cpu_s": cpu_s,
        "base_path_m": float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))),
        "q_final": res.q[-1].tolist(),
    }
    if name == "cockpit_trap":
        P = np.array([r["state"]["object"][:3] for r in res.log])
        out["object_path_m"] = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
        # the bottle-body check over the whole run (the success test checks the final state)
        out["bottle_body_min_distance"] = float(np.nanmin(res.criteria["bottle_body_min_distance"]))
    if name == "aircraft_trap":
        ih = [15, 16, 17]
        out["head_dispersion_rms"] = float(np.sqrt(np.mean(np.sum(res.q[:, ih] ** 2, axis=1))))
    return out


# ---------------------------------------------------------------------------- OMPL
def _ompl():
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_NONE)
    return ob, og, ou


def _solve(ss, budget: float) -> tuple[bool, float]:
    t = time.perf_counter()
    solved = ss.solve(budget)
    dt = time.perf_counter() - t
    ok = bool(solved) and ss.haveExactSolutionPath()
    return ok, dt


class JointSpace:
    """The OMPL configuration space of aircraft_trap / wall: the variables ``idx`` of q (the
    others held at the start), their box, and the validity check (coal, penetration ≤ 1 mm)."""

    def __init__(self, name: str, seed: int, q_start: np.ndarray) -> None:
        m = build(name, seed=seed)
        self.name = name
        self.model, self.scene = m.bb.model, m.bb.scene
        self.obstacles = obstacle_shapes(self.scene)
        ignore = [("*foot*", "panel_*")] if name == "aircraft_trap" else [("flange*", "wall")]
        self.check = ShapeSet(self.obstacles, margin=0.0, ignore=ignore)
        self.data = self.model.create_data()
        self.gdata = self.model.create_collision_data()
        lo, hi = self.model.position_limits()
        self.lo, self.hi = lo, hi
        if name == "aircraft_trap":
            self.idx = [0, 1, 2, 15, 17, 9]
            self.box = [(-0.6, 1.6), (-1.0, 1.0), (-math.pi, math.pi)]
            self.head_limits = m.bb.notes["head_limits"]
            self.cone_min = m.bb.cone_min
        else:
            self.idx = list(range(10))
            self.box = [(-1.5, 0.5), (-1.0, 1.0), (-math.pi, math.pi)]
        self.box += [(lo[i], hi[i]) for i in self.idx[3:]]
        self.q_base = np.array(q_start, float)
        self._shapes = None

    def valid_q(self, q: np.ndarray) -> bool:
        self._shapes = body_shapes(self.model, self.data, self.gdata, q, self._shapes)
        return self.check.min_distance(self._shapes, reach=0.0) >= -1e-3

    def in_box(self, q: np.ndarray) -> bool:
        return all(a <= q[i] <= c for i, (a, c) in zip(self.idx, self.box, strict=True))


def aircraft_goal_set(js: JointSpace, seed: int, n: int = 10, tries: int = 4000) -> list:
    """Configurations that satisfy the aircraft-trap task, drawn independently of the MAS.

    Seeded draws of (x_m, y_m) uniform within 1.2 m of the hatch (inside the planning box),
    θ_m uniform, bend uniform in its range; the head is aimed at the equipment T by Newton
    steps α_b ← α_b + e_α, θ_b ← θ_b + e_θ on the pitch and yaw of T seen from the eyes
    (:func:`~manikin.planning.agents.vision_errors`); a draw is kept when the gaze angle is
    ≤ ε_min (the initial cone angle), α_b and θ_b lie inside the ergonomic head ranges, the sight
    segment is free and the body penetrates nothing by more than 1 mm.
    """
    model, target = js.model, np.array(js.scene.marker("equipment").translation)
    hatch = np.array(js.scene.marker("hatch").translation)
    fid = model.frame_id("eyes")
    lim = js.head_limits
    blo, bhi = js.box[5]
    rng = np.random.default_rng(10_000 + int(seed))
    goals: list[np.ndarray] = []
    for _ in range(tries):
        q = js.q_base.copy()
        r, phi = 1.2 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        q[0], q[1] = hatch[0] + r * math.cos(phi), hatch[1] + r * math.sin(phi)
        q[2], q[9] = rng.uniform(-math.pi, math.pi), rng.uniform(blo, bhi)
        q[15] = q[17] = 0.0
        for _k in range(6):
            pin.framesForwardKinematics(model.model, js.data, q)
            ea, et, ang = vision_errors(js.data.oMf[fid], target)
            q[15] += ea
            q[17] += et
        pin.framesForwardKinematics(model.model, js.data, q)
        E = js.data.oMf[fid]
        ok = (
            js.in_box(q)
            and vision_errors(E, target)[2] <= js.cone_min
            and lim["alpha"][0] <= q[15] <= lim["alpha"][1]
            and lim["theta"][0] <= q[17] <= lim["theta"][1]
            and sight_length(js.obstacles, E.translation, target) == 0.0
            and js.valid_q(q)
        )
        if ok:
            goals.append(q)
            if len(goals) >= n:
                break
    return goals


def wall_goal_set(js: JointSpace, seed: int, n: int = 10, tries: int = 400) -> list:
    """Configurations that satisfy the wall task, from an independent inverse kinematics.

    Seeded random base poses (x_m ∈ [−0.6, 0.3], y_m ∈ [−0.5, 0.5], θ_m ∈ [−π/2, π/2]) and arm
    postures (uniform in the middle half of each joint range); then damped least squares over
    all ten joints (base and arm) on e = (p_tool − p_hole, a × h), a the tool's +x axis and h
    the hole's axis, with Jacobian (J_v, [h]ₓ[a]ₓ J_ω) (LOCAL_WORLD_ALIGNED), δq = Jᵀ(JJᵀ +
    μ²I)⁻¹(−e), μ = 0.05, ≤ 200 steps.  Kept when the tool is within 5 mm of the hole, a·h ≥
    cos 2°, the joints inside their limits and nothing penetrates by more than 1 mm.
    """
    model = js.model
    pm = model.model
    hole = js.scene.marker("hole")
    ph, h = np.array(hole.translation), np.array(hole.rotation[:, 0])
    fid = model.frame_id("tool")
    rng = np.random.default_rng(20_000 + int(seed))
    goals: list[np.ndarray] = []
    cos2 = math.cos(math.radians(2.0))
    for _ in range(tries):
        q = js.q_base.copy()
        q[0], q[1], q[2] = rng.uniform(-0.6, 0.3), rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 1.5)
        for i in range(3, 10):
            mid, half = 0.5 * (js.lo[i] + js.hi[i]), 0.25 * (js.hi[i] - js.lo[i])
            q[i] = rng.uniform(mid - half, mid + half)
        for _k in range(200):
            pin.computeJointJacobians(pm, js.data, q)
            pin.updateFramePlacements(pm, js.data)
            M = js.data.oMf[fid]
            a = M.rotation[:, 0]
            e = np.concatenate([M.translation - ph, np.cross(a, h)])
            if np.linalg.norm(e[:3]) < 1e-4 and a @ h > 0 and np.linalg.norm(e[3:]) < 1e-4:
                break
            J6 = pin.getFrameJacobian(pm, js.data, fid, pin.LOCAL_WORLD_ALIGNED)
            J = np.vstack([J6[:3], pin.skew(h) @ pin.skew(a) @ J6[3:]])
            dq = J.T @ np.linalg.solve(J @ J.T + 0.05**2 * np.eye(6), -e)
            q[:10] = np.clip(q[:10] + dq[:10], js.lo[:10], js.hi[:10])
        pin.framesForwardKinematics(pm, js.data, q)
        M = js.data.oMf[fid]
        ok = (
            float(np.linalg.norm(M.translation - ph)) <= 5e-3
            and float(M.rotation[:, 0] @ h) >= cos2
            and js.in_box(q)
            and js.valid_q(q)
        )
        if ok:
            goals.append(q)
            if len(goals) >= n:
                break
    return goals


def goals_pass(name: str, seed: int, goals: list) -> float:
    """Fraction of the goal configurations that pass the scenario's own success test (its
    criteria evaluated on a blackboard set to the configuration): a check of the goal sets."""
    if not goals:
        return 0.0
    m = build(name, seed=seed)
    ok = 0
    for q in goals:
        m.bb.q = np.array(q, float)
        m.realiser.read_back(m.bb)
        m.refresh(m.bb)
        ok += bool(m.success_fn(m.bb, m.criteria_fn(m.bb)))
    return ok / len(goals)


def ompl_joint_space(name: str, seed: int, q_start: np.ndarray, budget: float) -> dict:
    """RRTConnect in R^n over the scenario's leading variables (see module), toward a goal set
    drawn independently of the MAS (:func:`aircraft_goal_set`, :func:`wall_goal_set`)."""
    ob, og, ou = _ompl()
    js = JointSpace(name, seed, q_start)
    model, scene, idx, box = js.model, js.scene, js.idx, js.box
    tg = time.perf_counter()
    goals = aircraft_goal_set(js, seed) if name == "aircraft_trap" else wall_goal_set(js, seed)
    t_goal = time.perf_counter() - tg
    out: dict = {"seed": seed, "n_goals": len(goals), "goal_time_s": t_goal}
    out["goals_pass_scenario_test"] = goals_pass(name, seed, goals)
    if not goals:
        out.update(success=False, time_s=0.0, time_total_s=t_goal, note="no goal sampled")
        return out
    n = len(idx)
    space = ob.RealVectorStateSpace(n)
    b = ob.RealVectorBounds(n)
    for k, (a, c) in enumerate(box):
        b.setLow(k, float(a))
        b.setHigh(k, float(c))
    space.setBounds(b)

    def to_q(st) -> np.ndarray:
        q = js.q_base.copy()
        for k, i in enumerate(idx):
            q[i] = st[k]
        return q

    def valid(st) -> bool:
        return js.valid_q(to_q(st))

    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    space.setLongestValidSegmentFraction(0.005)
    si = ss.getSpaceInformation()
    s0 = space.allocState()
    for k, i in enumerate(idx):
        s0[k] = float(np.clip(q_start[i], box[k][0], box[k][1]))
    ss.setStartState(s0)
    gs = ob.GoalStates(si)
    for qg in goals:
        g = space.allocState()
        for k, i in enumerate(idx):
            g[k] = float(qg[i])
        gs.addState(g)
    ss.setGoal(gs)
    ss.setPlanner(og.RRTConnect(si))
    ou.RNG.setSeed(int(seed) + 1)
    ok, dt = _solve(ss, budget)
    out.update(success=ok, time_s=dt, time_total_s=dt + t_goal)
    if not ok:
        return out
    path = ss.getSolutionPath()
    path.interpolate(max(2, int(path.length() / 0.01)))
    Q = np.array([to_q(path.getState(k)) for k in range(path.getStateCount())])
    out["base_path_m"] = float(np.sum(np.linalg.norm(np.diff(Q[:, :2], axis=0), axis=1)))
    data = js.data
    if name == "aircraft_trap":
        target = np.array(scene.marker("equipment").translation)
        fid = model.frame_id("eyes")
        vis, ang = [], []
        for q in Q:
            pin.framesForwardKinematics(model.model, data, q)
            E = data.oMf[fid]
            vis.append(sight_length(js.obstacles, E.translation, target) == 0.0)
            ang.append(vision_errors(E, target)[2])
        out["visible_fraction"] = float(np.mean(vis))
        out["gaze_angle_final_deg"] = math.degrees(ang[-1])
        out["head_dispersion_rms"] = float(
            np.sqrt(np.mean(np.sum(Q[:, [15, 16, 17]] ** 2, axis=1)))
        )
    else:
        pin.framesForwardKinematics(model.model, data, Q[-1])
        T = data.oMf[model.frame_id("tool")]
        hole = scene.marker("hole")
        out["tool_distance_final_m"] = float(np.linalg.norm(T.translation - hole.translation))
    return out


def ompl_bottle(seed: int, budget: float) -> dict:
    """RRTConnect in SE(3) for the oxygen bottle, bottle against the obstacles (coal)."""
    ob, og, ou = _ompl()
    from manikin.planning.criteria import Shape
    from manikin.scene.description import load_scene

    scene = load_scene("cockpit_trap")
    obstacles = obstacle_shapes(scene)
    bot = scene.obstacle("oxygen_bottle")
    r, L = float(bot.params["radius"]), float(bot.params["length"])
    shape = Shape(
        "oxygen_bottle",
        bot.geometry(),
        pin.SE3.Identity(),
        kind="cylinder",
        radius=r,
        half_length=L / 2,
        bound=r + L / 2,
    )
    ss_check = ShapeSet(obstacles, margin=0.0)
    space = ob.SE3StateSpace()
    b = ob.RealVectorBounds(3)
    for k, (a, c) in enumerate([(-0.3, 1.6), (-1.0, 1.0), (0.2, 2.0)]):
        b.setLow(k, a)
        b.setHigh(k, c)
    space.setBounds(b)

    def to_se3(st) -> pin.SE3:
        rq = st.rotation()
        quat = pin.Quaternion(rq.w, rq.x, rq.y, rq.z)
        return pin.SE3(quat.matrix(), np.array([st.getX(), st.getY(), st.getZ()]))

    def valid(st) -> bool:
        shape.placement = to_se3(st)
        return ss_check.min_distance([shape], reach=0.0) >= -1e-3

    def set_state(st, M: pin.SE3) -> None:
        st.setXYZ(*[float(v) for v in M.translation])
        q = pin.Quaternion(M.rotation)
        rq = st.rotation()
        rq.x, rq.y, rq.z, rq.w = float(q.x), float(q.y), float(q.z), float(q.w)

    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    space.setLongestValidSegmentFraction(0.005)
    s0, g0 = space.allocState(), space.allocState()
    set_state(s0, scene.marker("bottle_start"))
    set_state(g0, scene.marker("bottle_goal"))
    ss.setStartAndGoalStates(s0, g0)
    ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))
    ou.RNG.setSeed(int(seed) + 1)
    ok, dt = _solve(ss, budget)
    out = {"seed": seed, "success": ok, "time_s": dt}
    if ok:
        path = ss.getSolutionPath()
        path.interpolate(200)
        P = np.array([to_se3(path.getState(k)).translation for k in range(path.getStateCount())])
        out["object_path_m"] = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    return out


def summary(rows: list[dict], key_time: str, within: float = 10.0) -> dict:
    ok = [r for r in rows if r["success"]]
    out = {
        "n": len(rows),
        "success": len(ok),
        "success_rate": len(ok) / max(len(rows), 1),
        f"success_within_{within:g}s": sum(1 for r in ok if r[key_time] <= within),
    }
    if ok and all("cpu_s" in r for r in rows):
        # process CPU time: what the run costs, whatever the machine's load
        out[f"success_within_{within:g}s_cpu"] = sum(1 for r in ok if r["cpu_s"] <= within)
        out["median_cpu_s"] = float(np.median([r["cpu_s"] for r in ok]))
    if ok:
        out["median_time_s"] = float(np.median([r[key_time] for r in ok]))
        for k in (
            "ticks",
            "base_path_m",
            "object_path_m",
            "head_dispersion_rms",
            "visible_fraction",
            "gaze_angle_final_deg",
            "time_total_s",
            "goal_time_s",
            "n_goals",
            "goals_pass_scenario_test",
            "bottle_body_min_distance",
        ):
            vals = [r[k] for r in ok if k in r]
            if vals:
                out[f"median_{k}"] = float(np.median(vals))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--starts", type=int, default=50)
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--scenarios", default=",".join(SCEN))
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--no-tick", action="store_true")
    ap.add_argument(
        "--cpu-budget",
        action="store_true",
        help="the MAS runs' budget in process CPU time, not wall time (a loaded machine)",
    )
    ap.add_argument("--out", default=None, help="write the JSON here too (rewritten as it goes)")
    args = ap.parse_args(argv)
    res: dict = {
        "machine": {"cpu": cpu(), "python": platform.python_version(), "load_avg": os.getloadavg()},
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "budget_s": args.budget,
        "budget_clock": "process CPU" if args.cpu_budget else "wall",
        "starts": args.starts,
        "scenarios": {},
    }

    def dump() -> None:
        if args.out:
            Path(args.out).write_text(json.dumps(res, indent=1))

    if not args.no_tick:
        res["tick"] = tick_times()
        dump()
    for name in [s for s in args.scenarios.split(",") if s]:
        sc: dict = {}
        res["scenarios"][name] = sc
        for op in (False, True):
            rows = []
            for seed in range(args.starts):
                rows.append(mas_run(name, seed, op, args.budget, args.cpu_budget))
                sc[f"mas{'_operator' if op else ''}_runs"] = [
                    {k: v for k, v in r.items() if k != "q_final"} for r in rows
                ]
                dump()
            sc["mas_operator" if op else "mas"] = summary(rows, "wall_s")
            if not op:
                mas_rows = rows
            print(
                name,
                "operator" if op else "alone",
                sc["mas_operator" if op else "mas"],
                file=sys.stderr,
                flush=True,
            )
        if not args.no_ompl:
            orows = []
            for r in mas_rows:
                if name == "cockpit_trap":
                    orows.append(ompl_bottle(r["seed"], args.budget))
                else:
                    m = build(name, seed=r["seed"])
                    orows.append(ompl_joint_space(name, r["seed"], m.bb.q, args.budget))
                sc["ompl_runs"] = orows
                dump()
            sc["ompl"] = summary(orows, "time_s")
            print(name, "ompl", sc["ompl"], file=sys.stderr, flush=True)
        dump()
    if args.json:
        print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
