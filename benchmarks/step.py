"""Time one control step of manikin against placo, pink and a Pinocchio floor, side by side.

One *control step* is: kinematics + every port's error and Jacobian + constraints (joint limits,
contacts) + the solve + the integration of q.  Each implementation keeps its own state and is
stepped in blocks; the blocks of all implementations are interleaved in rounds (shuffled order
per round) so that machine noise hits them alike.  Between rounds the targets jump between two
sets (outside the timed region), so every implementation is always moving toward a target.
Each step is timed on its own with ``time.perf_counter_ns``; garbage collection is off inside a
block.  Reported: median, p10 and p90 per step in µs, and the ratios of manikin to placo / pink.

Implementations (``impl``):

* ``manikin``: :class:`manikin.sim.simulation.ControlStep` with
:class:`manikin.ports.frame_ports.Pose6D` ports
  (K = 100, B_c = 20, first-order plant B_a = 0.1) and a :class:`manikin.constraints.stage.
  ConstraintStage` (joint limits, optionally contacts); ``step(q, t)`` per control step.
* ``placo``: ``placo.KinematicsSolver`` on the same URDF; placo adds a floating base, which is
  masked (``mask_fbase(True)``; the manikin's planar base x, y, θ stays three ordinary joints);
  one soft frame task per port (position and orientation weight 1), joint limits enabled;
  ``solver.solve(True)`` + ``robot.update_kinematics()`` per step.
* ``pink``: ``pink.solve_ik`` on the same ``pin.Model`` (no extra DOF), ``FrameTask`` per port
  (position and orientation cost 1), ``ConfigurationLimit``; ``configuration.integrate_inplace``.
  Both ``daqp`` and ``proxqp`` are timed; the ratios use the faster one.
* ``floor``: ``pin.forwardKinematics`` + ``pin.computeJointJacobians`` + ``updateFramePlacements``
  + per port ``log6`` error and ``getFrameJacobian`` + one dense LAPACK Cholesky solve of size nv
  (``(JᵀJ + 0.1 I) v = Jᵀ e``) + ``pin.integrate``: what any such step costs at least.

Run ``python benchmarks/step.py`` (table) or ``--json`` (one JSON document on stdout).
``OPENBLAS_NUM_THREADS`` defaults to 1 here (set before numpy is imported): multi-threaded BLAS
on these tiny matrices only adds stalls.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import datetime as _dt  # noqa: E402
import gc  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import xml.etree.ElementTree as ET  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
from scipy.linalg import lapack  # noqa: E402

try:
    from manikin.constraints.stage import ConstraintStage, Contacts
    from manikin.control.step import ControlStep
    from manikin.model.loading import Model, load_model, load_urdf
    from manikin.ports.frame_ports import Pose6D
    from manikin.scene.description import load_scene
except ImportError:  # a tree before the package layout (--legacy-src, --only guided-self)
    from manikin.models import Model, load_model, load_urdf  # type: ignore[no-redef]
    from manikin.simulation import ControlStep  # type: ignore[no-redef]

    from manikin.constraints import ConstraintStage, Contacts  # type: ignore[no-redef]
    from manikin.ports import Pose6D  # type: ignore[no-redef]
    from manikin.scene import load_scene  # type: ignore[no-redef]

DT = 1e-3
#: the per-step clock: wall time (default) or, with ``--clock cpu``, the thread's CPU time
#: (``time.thread_time_ns``: not counting the time the process waits for a core, which on a
#: heavily shared machine dominates the wall-clock medians)
CLOCK = [time.perf_counter_ns]
MANIKIN_FRAMES = ("left_palm", "right_palm", "left_foot", "right_foot")


# ------------------------------------------------------------------------------------------
# problems: a model, its URDF, port frames and two alternating target sets
# ------------------------------------------------------------------------------------------
@dataclass
class Problem:
    """A benchmark case: model, URDF path (for placo), frames, q0 and target sets A/B."""

    case: str
    model: Model
    urdf: Path
    frames: list[str]
    q0: np.ndarray
    targets: list[list[pin.SE3]]  # [set A, set B], one SE3 per frame
    contacts: bool = False
    activation_distance: float = 0.1
    notes: dict = field(default_factory=dict)
    warmup: int | None = None  # untimed steps before timing (default: --warmup)


def _placements(model: Model, q: np.ndarray, frames: list[str]) -> list[pin.SE3]:
    pm = model.model
    d = pm.createData()
    pin.framesForwardKinematics(pm, d, q)
    return [d.oMf[pm.getFrameId(f)].copy() for f in frames]


def _shift(M: pin.SE3, dx: tuple[float, float, float]) -> pin.SE3:
    out = M.copy()
    out.translation = M.translation + np.asarray(dx, float)
    return out


def manikin_problem(contacts: bool) -> Problem:
    """Case 1 (contacts=False): 4 pose ports on manikin_m50, hands reach forward and up, feet
    hold.  Case 2 (contacts=True): the manikin stands at x = 0.22 m, 0.13 m from the table's
    front edge; its palm targets are 5 cm *below* the table top and its feet targets 0.25–0.30 m
    forward, under the table, so that the hands, the forearms and the thighs are pressed against
    the top; self-collision and table contacts (activation distance 0.1 m) plus joint limits."""
    m = load_model("manikin_m50")
    q0 = m.neutral()
    base = _placements(m, q0, list(MANIKIN_FRAMES))
    if not contacts:
        a = [
            _shift(base[0], (0.30, 0.05, 0.25)),
            _shift(base[1], (0.30, -0.05, 0.25)),
            base[2],
            base[3],
        ]
        b = [
            _shift(base[0], (0.25, 0.10, 0.15)),
            _shift(base[1], (0.35, -0.10, 0.30)),
            base[2],
            base[3],
        ]
        return Problem(
            "manikin_m50 4 ports + limits", m, m.urdf_path, list(MANIKIN_FRAMES), q0, [a, b]
        )
    # the table's front edge is at x = 0.35 m, its top at z = 0.75 m (0.71 m underneath)
    q0 = q0.copy()
    q0[m.model.joints[m.joint_id("base_x")].idx_q] = 0.22
    base = _placements(m, q0, list(MANIKIN_FRAMES))

    def press(M: pin.SE3, x: float, y: float) -> pin.SE3:
        out = M.copy()
        out.translation = np.array([x, y, 0.70])  # 5 cm below the top surface
        return out

    a = [
        press(base[0], 0.60, 0.20),
        press(base[1], 0.60, -0.20),
        _shift(base[2], (0.30, 0.0, 0.0)),
        _shift(base[3], (0.30, 0.0, 0.0)),
    ]
    b = [
        press(base[0], 0.65, 0.15),
        press(base[1], 0.55, -0.25),
        _shift(base[2], (0.25, 0.0, 0.0)),
        _shift(base[3], (0.25, 0.0, 0.0)),
    ]
    return Problem(
        "manikin_m50 4 ports + limits + contacts",
        m,
        m.urdf_path,
        list(MANIKIN_FRAMES),
        q0,
        [a, b],
        contacts=True,
        notes={"scene": "table", "activation_distance_m": 0.1},
        warmup=1000,  # reach the table and settle into contact before timing
    )


def arm_problem(name: str = "arm") -> Problem:
    """The bundled arm (or mobile_arm) with one pose port on ``tool``."""
    m = load_model(name)
    q0 = m.neutral()
    lo, hi = m.position_limits()
    mid = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), q0)
    q0 = 0.7 * q0 + 0.3 * mid
    q0 = np.clip(q0, lo, hi)
    (T,) = _placements(m, q0, ["tool"])
    a = [_shift(T, (0.10, 0.05, -0.05))]
    b = [_shift(T, (-0.05, -0.10, 0.05))]
    return Problem(f"{name} 1 port + limits", m, m.urdf_path, ["tool"], q0, [a, b])


def _combined_urdf(src: Path, copies: int, spacing: float, out: Path) -> Path:
    """A URDF holding ``copies`` prefixed copies (``m0_``, ``m1_``…) of ``src``, each one's root
    link fixed to a common ``world`` link, ``spacing`` metres apart along y."""
    tree = ET.parse(src)
    robot = tree.getroot()
    links = [el for el in robot if el.tag == "link"]
    joints = [el for el in robot if el.tag == "joint"]
    children = {j.find("child").get("link") for j in joints}
    (root,) = [el.get("name") for el in links if el.get("name") not in children]
    new = ET.Element("robot", {"name": f"{robot.get('name')}_x{copies}"})
    ET.SubElement(new, "link", {"name": "world"})
    for k in range(copies):
        p = f"m{k}_"
        for el in robot:
            if el.tag not in ("link", "joint"):
                continue
            c = ET.fromstring(ET.tostring(el))
            c.set("name", p + c.get("name"))
            for tag in ("parent", "child"):
                sub = c.find(tag)
                if sub is not None:
                    sub.set("link", p + sub.get("link"))
            for sub in c.findall("mimic"):
                sub.set("joint", p + sub.get("joint"))
            for sub in c.iter("collision"):
                if sub.get("name"):
                    sub.set("name", p + sub.get("name"))
            new.append(c)
        j = ET.SubElement(new, "joint", {"name": f"{p}mount", "type": "fixed"})
        ET.SubElement(j, "parent", {"link": "world"})
        ET.SubElement(j, "child", {"link": p + root})
        ET.SubElement(j, "origin", {"xyz": f"0 {spacing * k:.6f} 0", "rpy": "0 0 0"})
    ET.ElementTree(new).write(out)
    return out


def multi_manikin_problem(copies: int, tmpdir: Path) -> Problem:
    """``copies`` manikin_m50 side by side in one model (nv = 38·copies), 4 pose ports each."""
    single = manikin_problem(False)
    urdf = _combined_urdf(single.urdf, copies, 1.5, tmpdir / f"manikin_m50_x{copies}.urdf")
    m = load_urdf(urdf, name=f"manikin_m50_x{copies}", geometry=False)
    q0 = np.concatenate([single.q0] * copies)
    frames = [f"m{k}_{f}" for k in range(copies) for f in MANIKIN_FRAMES]
    off = [pin.SE3(np.eye(3), np.array([0.0, 1.5 * k, 0.0])) for k in range(copies)]
    targets = [[off[k] * T for k in range(copies) for T in tset] for tset in single.targets]
    return Problem(
        f"{copies} x manikin_m50 ({4 * copies} ports) + limits", m, urdf, frames, q0, targets
    )


# ------------------------------------------------------------------------------------------
# implementations: each has set_targets(list[SE3]) and step(), and keeps its own state
# ------------------------------------------------------------------------------------------
def _pos_error(placements: list[np.ndarray], targets: list[pin.SE3]) -> float:
    """Largest distance [m] between a frame origin and its target's."""
    return float(
        max(
            np.linalg.norm(np.asarray(X)[:3, 3] - T.translation)
            for X, T in zip(placements, targets, strict=True)
        )
    )


class ManikinImpl:
    impl = "manikin"

    def __init__(self, prob: Problem, accel: str | None = None) -> None:
        m = prob.model
        self.ports = [
            Pose6D(m, f, T, K=100.0, B_c=20.0)
            for f, T in zip(prob.frames, prob.targets[0], strict=True)
        ]
        contacts = None
        if prob.contacts:
            contacts = Contacts.from_scene(
                m, load_scene("table"), activation_distance=prob.activation_distance
            )
            self.n_pairs = contacts.checker.n_pairs
        self.stage = ConstraintStage(m, joint_limits=True, contacts=contacts, on_infeasible="warn")
        kw = {} if accel is None else {"accel": accel}
        self.cs = ControlStep(m, self.ports, dt=DT, constraints=self.stage, **kw)
        self.q = prob.q0.copy()
        self.t = 0.0
        self.nv = m.nv
        self.stats: list[tuple[int, int, bool, int]] = []

    def set_targets(self, targets: list[pin.SE3]) -> None:
        self.targets = list(targets)
        for p, T in zip(self.ports, targets, strict=True):
            p.set_target(T)

    def error(self) -> float:
        pm = self.cs.pm
        d = pm.createData()
        pin.framesForwardKinematics(pm, d, self.q)
        return _pos_error([d.oMf[p.frame_id].homogeneous for p in self.ports], self.targets)

    def step(self) -> None:
        self.q, _ = self.cs.step(self.q, self.t)
        self.t += DT

    def record(self) -> None:
        s = self.cs.solution
        contact = np.fromiter((n.startswith("contact:") for n in s.names), bool, len(s.names))
        self.stats.append(
            (
                s.m,
                int(np.count_nonzero(s.active)),
                bool(s.solved_qp),
                s.iterations,
                int(contact.sum()),
                int(np.count_nonzero(np.asarray(s.active, bool) & contact)),
            )
        )

    def extra(self) -> dict:
        if not self.stats:
            return {}
        a = np.array(self.stats, dtype=float)
        out = {
            "rows_median": float(np.median(a[:, 0])),
            "rows_min": int(a[:, 0].min()),
            "rows_max": int(a[:, 0].max()),
            "active_rows_median": float(np.median(a[:, 1])),
            "active_rows_min": int(a[:, 1].min()),
            "active_rows_max": int(a[:, 1].max()),
            "contact_rows_median": float(np.median(a[:, 4])),
            "active_contact_rows_median": float(np.median(a[:, 5])),
            "qp_solved_fraction": float(a[:, 2].mean()),
            "qp_iterations_median": float(np.median(a[a[:, 2] > 0, 3])) if a[:, 2].any() else 0.0,
        }
        if hasattr(self, "n_pairs"):
            out["candidate_pairs"] = int(self.n_pairs)
        sol = self.cs.solution
        out["last_status"] = str(sol.status)
        out["accel"] = str(getattr(self.cs, "accel", "numpy"))
        return out


class PlacoImpl:
    impl = "placo"

    def __init__(self, prob: Problem) -> None:
        import placo

        with contextlib.redirect_stdout(io.StringIO()):
            self.robot = placo.RobotWrapper(str(prob.urdf), placo.Flags.ignore_collisions)
        r = self.robot
        pm = prob.model.model
        for jid in range(1, pm.njoints):  # same initial configuration, joint by joint
            if pm.joints[jid].nq == 1:
                r.set_joint(pm.names[jid], float(prob.q0[pm.joints[jid].idx_q]))
        r.update_kinematics()
        self.solver = placo.KinematicsSolver(r)
        self.solver.mask_fbase(True)
        self.solver.enable_joint_limits(True)
        self.solver.dt = DT
        self.tasks = []
        for f, T in zip(prob.frames, prob.targets[0], strict=True):
            task = self.solver.add_frame_task(f, T.homogeneous)
            task.configure(f, "soft", 1.0, 1.0)
            self.tasks.append(task)
        self.frames = list(prob.frames)
        self.nv = r.model.nv

    def set_targets(self, targets: list[pin.SE3]) -> None:
        self.targets = list(targets)
        for task, T in zip(self.tasks, targets, strict=True):
            task.T_world_frame = T.homogeneous

    def error(self) -> float:
        return _pos_error([self.robot.get_T_world_frame(f) for f in self.frames], self.targets)

    def step(self) -> None:
        self.solver.solve(True)
        self.robot.update_kinematics()

    def record(self) -> None:
        pass

    def extra(self) -> dict:
        return {"placo_nv": int(self.robot.model.nv), "masked_dof": 6}


class PinkImpl:
    impl = "pink"

    def __init__(self, prob: Problem, solver: str) -> None:
        import pink
        from pink.limits import ConfigurationLimit

        pm = prob.model.model
        self.pink = pink
        self.conf = pink.Configuration(pm, pm.createData(), prob.q0.copy())
        self.tasks = []
        for f, T in zip(prob.frames, prob.targets[0], strict=True):
            task = pink.FrameTask(f, position_cost=1.0, orientation_cost=1.0)
            task.set_target(T)
            self.tasks.append(task)
        self.limits = [ConfigurationLimit(pm)]
        self.solver = solver
        self.nv = pm.nv
        self.failures = 0

    def set_targets(self, targets: list[pin.SE3]) -> None:
        self.targets = list(targets)
        for task, T in zip(self.tasks, targets, strict=True):
            task.set_target(T)

    def error(self) -> float:
        X = [self.conf.get_transform_frame_to_world(t.frame).homogeneous for t in self.tasks]
        return _pos_error(X, self.targets)

    def step(self) -> None:
        try:
            v = self._solve()
        except self.pink.exceptions.NoSolutionFound:
            self.failures += 1  # the step is still timed; the configuration stays put
            return
        self.conf.integrate_inplace(v, DT)

    def _solve(self) -> np.ndarray:
        return self.pink.solve_ik(
            self.conf,
            self.tasks,
            DT,
            solver=self.solver,
            limits=self.limits,
            safety_break=False,
        )

    def record(self) -> None:
        pass

    def extra(self) -> dict:
        return {"solver": self.solver, "no_solution_steps": self.failures}


class FloorImpl:
    impl = "floor"

    def __init__(self, prob: Problem) -> None:
        pm = prob.model.model
        self.pm, self.d = pm, pm.createData()
        self.fids = [pm.getFrameId(f) for f in prob.frames]
        self.targets = list(prob.targets[0])
        n = len(self.fids)
        self.J = np.zeros((6 * n, pm.nv))
        self.e = np.zeros(6 * n)
        self.q = prob.q0.copy()
        self.reg = 0.1 * np.eye(pm.nv)
        self.nv = pm.nv

    def set_targets(self, targets: list[pin.SE3]) -> None:
        self.targets = list(targets)

    def error(self) -> float:
        pin.framesForwardKinematics(self.pm, self.d, self.q)
        return _pos_error([self.d.oMf[f].homogeneous for f in self.fids], self.targets)

    def step(self) -> None:
        pm, d, J, e = self.pm, self.d, self.J, self.e
        pin.forwardKinematics(pm, d, self.q)
        pin.computeJointJacobians(pm, d)
        pin.updateFramePlacements(pm, d)
        oMf = d.oMf
        for k, (fid, T) in enumerate(zip(self.fids, self.targets, strict=True)):
            e[6 * k : 6 * k + 6] = pin.log6(oMf[fid].actInv(T)).vector
            J[6 * k : 6 * k + 6] = pin.getFrameJacobian(pm, d, fid, pin.LOCAL)
        B = J.T @ J
        B += self.reg
        c, _ = lapack.dpotrf(B, lower=0, clean=0, overwrite_a=1)
        v, _ = lapack.dpotrs(c, J.T @ e, lower=0)
        self.q = pin.integrate(pm, self.q, DT * v)

    def record(self) -> None:
        pass

    def extra(self) -> dict:
        return {}


# ------------------------------------------------------------------------------------------
# the interleaved timing loop
# ------------------------------------------------------------------------------------------
def _stats(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {
        "median_us": round(float(np.median(us)), 2),
        "p10_us": round(float(np.percentile(us, 10)), 2),
        "p90_us": round(float(np.percentile(us, 90)), 2),
        "mean_us": round(float(np.mean(us)), 2),
        "max_us": round(float(np.max(us)), 2),
        "steps": int(us.size),
    }


def run_case(
    prob: Problem,
    builders: dict[str, Callable[[Problem], object]],
    steps: int,
    rounds: int,
    warmup: int,
    seed: int,
) -> list[dict]:
    """Interleave the implementations of one case in ``rounds`` shuffled rounds."""
    impls = {}
    for key, build in builders.items():
        try:
            impls[key] = build(prob)
        except Exception as exc:  # a peer library that cannot run this case: say so
            print(f"# {prob.case}: {key} skipped ({type(exc).__name__}: {exc})", file=sys.stderr)
    per = max(1, steps // rounds)
    times = {k: np.zeros(per * rounds, dtype=np.int64) for k in impls}
    for obj in impls.values():
        obj.set_targets(prob.targets[0])
    for obj in impls.values():  # warm-up (not timed)
        for _ in range(max(warmup, prob.warmup or 0)):
            obj.step()
    rng = np.random.default_rng(seed)
    keys = list(impls)
    clock = CLOCK[0]
    for r in range(rounds):
        tset = prob.targets[(r + 1) % 2]
        for obj in impls.values():
            obj.set_targets(tset)
        gc.collect(1)  # young generations, once per round (a full collect costs ~0.25 s here)
        for i in rng.permutation(len(keys)):
            k = keys[i]
            obj = impls[k]
            buf = times[k]
            step, rec = obj.step, obj.record
            gc.disable()
            try:
                for s in range(r * per, (r + 1) * per):
                    t0 = clock()
                    step()
                    buf[s] = clock() - t0
                    rec()
            finally:
                gc.enable()
    out = []
    for k, obj in impls.items():
        row = {"case": prob.case, "impl": obj.impl, "variant": k, "nv": int(prob.model.nv)}
        row.update(_stats(times[k]))
        row["round_median_us"] = [
            round(float(np.median(times[k][r * per : (r + 1) * per])) / 1e3, 2)
            for r in range(rounds)
        ]
        row["final_position_error_m"] = round(obj.error(), 4)
        row.update(obj.extra())
        row.update(prob.notes)
        if prob.contacts:
            row["contacts_modelled"] = obj.impl == "manikin"
        out.append(row)
    return out


def _prepared_problem(*args):
    from manikin.constraints.stage import ConstraintProblem

    return ConstraintProblem.trusted(*args)


def breakdown(prob: Problem, reps: int = 15, n: int = 100) -> list[dict]:
    """Where one manikin step's time goes: each public piece of the step timed on its own at a
    settled configuration (min and median over ``reps`` blocks of ``n`` calls, µs per call)."""
    im = ManikinImpl(prob)
    for _ in range(max(prob.warmup or 0, 300)):
        im.step()
    cs, st = im.cs, im.stage
    q, t, h = im.q.copy(), im.t, cs.h
    v_free, B = cs.closed_loop(q, t)
    v_free, B = v_free.copy(), B.copy()
    rows = st.rows(q, v_free, h)
    b = st.lower_bounds(rows.phi, h)
    parts: dict[str, Callable[[], object]] = {
        "step (ControlStep.step)": lambda: cs.step(q, t),
        "ports: ControlStep.evaluate": lambda: cs.evaluate(q, t),
        "closed loop eq. 6 (evaluate + metric + Cholesky)": lambda: cs.closed_loop(q, t),
        "constraints: ConstraintStage.solve": lambda: st.solve(q, v_free, B, h, t),
        "constraints as ControlStep calls them (prepared problem)": lambda: st.solve_problem(
            _prepared_problem(q, v_free, B, h, t, cs._factor, cs.data)
        ),
        "  ConstraintStage.rows": lambda: st.rows(q, v_free, h),
        "    JointLimits.rows": lambda: st.joint_limits.rows(q, v_free, h),
    }
    if st.contacts is not None:
        cc = st.contacts.checker
        act = st.contacts.activation_distance
        d = cc.distances(q, activation_distance=act)
        parts["    Contacts.rows"] = lambda: st.contacts.rows(q, v_free, h)
        parts["    Contacts.rows with the step's kinematics"] = lambda: st.contacts.rows(
            q, v_free, h, data=cs.data
        )
        parts["      CollisionChecker.lower_bounds (broad phase)"] = lambda: cc.lower_bounds(q)
        parts["      CollisionChecker.distances (broad + narrow)"] = lambda: cc.distances(
            q, activation_distance=act
        )
        parts["      CollisionChecker.normal_jacobian"] = lambda: cc.normal_jacobian(q, d)
    parts["  VelocityQP.solve"] = lambda: st.qp.solve(B, v_free, rows.J, b, keys=rows.names)
    parts["integrate: pin.integrate"] = lambda: pin.integrate(cs.pm, q, h * v_free)
    res: dict[str, list[float]] = {k: [] for k in parts}
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(reps):
            for k, f in parts.items():
                t0 = clock()
                for _ in range(n):
                    f()
                res[k].append((clock() - t0) / n / 1e3)
    finally:
        gc.enable()
    return [
        {
            "case": prob.case,
            "part": k,
            "min_us": round(min(x), 2),
            "median_us": round(float(np.median(x)), 2),
            "rows": int(rows.m),
        }
        for k, x in res.items()
    ]


def _has_accel() -> bool:
    """True when ControlStep takes ``accel=`` and picks the compiled kernels by default."""
    import inspect

    if "accel" not in inspect.signature(ControlStep.__init__).parameters:
        return False
    prob = arm_problem("arm")
    return ManikinImpl(prob).cs.accel != "numpy"


def default_builders(pink_solvers=("daqp", "proxqp")) -> dict:
    b: dict[str, Callable] = {"manikin": ManikinImpl}
    if _has_accel():  # the compiled (numba) kernels are optional: time the numpy path too
        b["manikin-numpy"] = lambda p: ManikinImpl(p, accel="numpy")
    b["placo"] = PlacoImpl
    for s in pink_solvers:
        b[f"pink-{s}"] = lambda p, s=s: PinkImpl(p, s)
    b["floor"] = FloorImpl
    return b


def add_ratios(results: list[dict]) -> None:
    """manikin / placo and manikin / (fastest pink) median ratios, per case."""
    for case in dict.fromkeys(r["case"] for r in results):
        rows = [r for r in results if r["case"] == case]
        man = [r for r in rows if r["impl"] == "manikin"]
        if not man:
            continue
        mm = man[0]["median_us"]
        pl = [r["median_us"] for r in rows if r["impl"] == "placo"]
        pk = sorted((r["median_us"], r["variant"]) for r in rows if r["impl"] == "pink")
        fl = [r["median_us"] for r in rows if r["impl"] == "floor"]
        for r in rows:
            r["ratio_to_manikin"] = round(r["median_us"] / mm, 3)
        man[0]["ratio_manikin_over_placo"] = round(mm / pl[0], 3) if pl else None
        man[0]["ratio_manikin_over_pink"] = round(mm / pk[0][0], 3) if pk else None
        man[0]["pink_fastest"] = pk[0][1] if pk else None
        man[0]["ratio_manikin_over_floor"] = round(mm / fl[0], 3) if fl else None


def _openblas_core() -> str | None:
    """The kernel family OpenBLAS picked (``OPENBLAS_VERBOSE=2`` in a child process)."""
    import subprocess

    env = {**os.environ, "OPENBLAS_VERBOSE": "2"}
    try:
        out = subprocess.run(
            [sys.executable, "-c", "import numpy"],
            env=env,
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    for line in (out.stdout + out.stderr).splitlines():
        if line.startswith("Core:"):
            return line.split(":", 1)[1].strip()
    return None


def machine_info() -> dict:
    cpu = platform.processor() or ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    versions = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
    }
    for mod in ("placo", "pink", "proxsuite", "scipy", "coal", "numba"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:
            from importlib.metadata import PackageNotFoundError, version

            dist = {"pink": "pin-pink"}.get(mod, mod)
            try:
                versions[mod] = version(dist)
            except PackageNotFoundError:
                versions[mod] = None
    import manikin

    versions["manikin"] = manikin.__version__
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {
        "cpu": cpu,
        "openblas_core": _openblas_core(),
        "cores": os.cpu_count(),
        "cores_usable": affinity,
        "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
        "platform": platform.platform(),
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        **versions,
    }


# ------------------------------------------------------------------------------------------
# the one step's other architectures and the guided (virtual-mechanism) step
# ------------------------------------------------------------------------------------------
class PrioritizedImpl(ManikinImpl):
    """:class:`ManikinImpl` with ``Prioritized(levels=[[0, 1], [2, 3]])`` (hands over feet):
    LU of the non-symmetric closed loop, the LCP of the non-symmetric Delassus on contact."""

    impl = "manikin-prioritized"

    def __init__(self, prob: Problem) -> None:
        from manikin.control.architectures import Prioritized

        super().__init__(prob)
        self.cs = ControlStep(
            prob.model,
            self.ports,
            dt=DT,
            constraints=self.stage,
            architecture=Prioritized(levels=[[0, 1], [2, 3]]),
        )


def _drill_module():
    """The drill experiment: ``manikin.experiments.drill`` (this tree), else the importable
    manikin's own ``analyses/drill_guide.py`` (a tree before the package layout)."""
    import importlib.util

    import manikin

    try:
        from manikin.experiments import drill

        return drill
    except ImportError:
        pass
    path = Path(manikin.__file__).resolve().parents[2] / "analyses" / "drill_guide.py"
    spec = importlib.util.spec_from_file_location("drill_guide_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _GuidedStepper:
    """The drill-and-lamp run's guided step (``GuidedStep.solve`` + ``advance``: manikin posture
    port, both guides engaged at 0.5 s, joint limits + hand/forearm–wall contacts + the
    drill-tip row) on the experiment module ``mod`` and its package's ``GuidedStep``."""

    def __init__(self, mod, GuidedStep, FirstOrderPlant, duration: float) -> None:
        setup = mod.build(1, duration, 0.5)
        captured: dict = {}

        def fake_simulate_guided(model_, ports, guides, **kw):
            captured.update(ports=ports, guides=guides, kw=kw)
            raise _Captured

        real = mod.simulate_guided
        mod.simulate_guided = fake_simulate_guided
        try:
            mod.run(setup, True, 1.0, DT, 0.5)
        except _Captured:
            pass
        finally:
            mod.simulate_guided = real
        ports, self.guides, kw = captured["ports"], captured["guides"], captured["kw"]
        self.model = setup["model"]
        self.step = GuidedStep(
            self.model,
            ports,
            self.guides,
            dt=DT,
            plant=FirstOrderPlant(B_a=0.1),
            constraints=kw["constraints"],
        )
        self.q = np.array(kw["q0"], dtype=float)
        self.t = 0.0
        self.engaged = False

    def __call__(self) -> int:
        """One step; its time [ns] (the engage events outside the timed region)."""
        if not self.engaged and self.t >= 0.5 - 1e-12:
            for g in self.guides:
                g.engage()
            self.engaged = True
        clock = CLOCK[0]
        t0 = clock()
        out = self.step.solve(self.q, self.t)
        self.q = self.step.advance(self.q, out)
        dt_ns = clock() - t0
        self.t += DT
        return dt_ns


def _this_guided_stepper(duration: float) -> _GuidedStepper:
    try:
        from manikin.control.guides import GuidedStep
        from manikin.control.plant import FirstOrderPlant
    except ImportError:  # a tree before the package layout
        from manikin.guides import GuidedStep  # type: ignore[no-redef]
        from manikin.plant import FirstOrderPlant  # type: ignore[no-redef]
    return _GuidedStepper(_drill_module(), GuidedStep, FirstOrderPlant, duration)


def guided_drill_times(steps: int, warmup_s: float = 0.6) -> dict:
    """Per-step time [µs] of the drill-and-lamp run's guided step (:class:`_GuidedStepper`) from
    ``warmup_s`` of simulated time on.  Runs on whatever ``manikin`` is importable (so also on
    an older tree)."""
    run = _this_guided_stepper(warmup_s + steps * DT + 0.1)
    for _ in range(int(round(warmup_s / DT))):
        run()
    ns = np.array([run() for _ in range(steps)], dtype=np.int64)
    return {"case": "drill guided step", "nv": int(run.model.nv), **_stats(ns)}


def _legacy_alias(legacy_src: str, tmp: Path) -> Path:
    """A copy of an older tree's ``manikin`` package renamed ``manikin_legacy`` (its absolute
    imports rewritten) under ``tmp/src``, beside links to the tree's other top-level folders
    (robots, analyses, …), so that both trees run in one process; returns ``tmp/src``."""
    import re
    import shutil

    root = Path(legacy_src).resolve().parent
    src = tmp / "src"
    shutil.copytree(root / "src" / "manikin", src / "manikin_legacy")
    for f in (src / "manikin_legacy").rglob("*.py"):
        text = f.read_text()
        text = re.sub(r"\bfrom manikin([. ])", r"from manikin_legacy\1", text)
        text = re.sub(r"\bimport manikin\b", "import manikin_legacy as manikin", text)
        f.write_text(text)
    for d in root.iterdir():
        if d.is_dir() and d.name not in ("src", ".git"):
            (tmp / d.name).symlink_to(d)
    drill = root / "analyses" / "drill_guide.py"
    text = re.sub(r"\bfrom manikin([. ])", r"from manikin_legacy\1", drill.read_text())
    (src / "drill_guide_legacy.py").write_text(text)
    return src


def guided_interleaved(steps: int, legacy_src: str, block: int = 20) -> list[dict]:
    """The guided drill step of this tree and of an older tree (``legacy_src``: its ``src``
    directory, before the package layout) in ONE process, stepped in alternating blocks of
    ``block`` steps after the same 0.6 s warm-up, so that machine load hits both alike.
    Rows: per tree the step statistics; then the ratios old/new of the medians, p10 and of
    the per-block medians (median over blocks)."""
    import importlib

    with tempfile.TemporaryDirectory() as td:
        src = _legacy_alias(legacy_src, Path(td))
        sys.path.insert(0, str(src))
        try:
            old_mod = importlib.import_module("drill_guide_legacy")
            legacy = importlib.import_module("manikin_legacy.guides")
            plant = importlib.import_module("manikin_legacy.plant")
            duration = 0.6 + steps * DT + 0.1
            runs = {
                "this": _this_guided_stepper(duration),
                "before": _GuidedStepper(
                    old_mod, legacy.GuidedStep, plant.FirstOrderPlant, duration
                ),
            }
            for _ in range(600):
                for run in runs.values():
                    run()
            ns: dict[str, list[int]] = {k: [] for k in runs}
            block_ratios = []
            for b in range(0, steps, block):
                meds = {}
                for name, run in runs.items():
                    t = [run() for _ in range(min(block, steps - b))]
                    ns[name] += t
                    meds[name] = float(np.median(t))
                block_ratios.append(meds["before"] / meds["this"])
        finally:
            sys.path.remove(str(src))
    rows = [
        {"case": "drill guided step", "tree": name, "nv": 38, **_stats(np.array(v))}
        for name, v in ns.items()
    ]
    new, old = rows[0], rows[1]
    rows.append(
        {
            "case": "drill guided step",
            "speedup_median": round(old["median_us"] / new["median_us"], 3),
            "speedup_p10": round(old["p10_us"] / new["p10_us"], 3),
            "speedup_median_of_block_ratios": round(float(np.median(block_ratios)), 3),
            "blocks": len(block_ratios),
        }
    )
    return rows


class _Captured(Exception):
    pass


def architecture_rows(steps: int, rounds: int, warmup: int, seed: int) -> list[dict]:
    """Plain sum, prioritised and placo interleaved in one run, on the 4-port case and on the
    contact case (lean on the table).  Per case: the ratios of the medians and the medians over
    the rounds of the per-round ratios (prioritised / plain, plain / placo)."""
    builders = {"manikin": ManikinImpl, "manikin-prioritized": PrioritizedImpl}
    builders["placo"] = PlacoImpl
    out = []
    for prob in (manikin_problem(False), manikin_problem(True)):
        rows = run_case(prob, builders, steps, rounds, warmup, seed)
        add_ratios(rows)
        by = {r["variant"]: r for r in rows}
        plain, prio, placo = by["manikin"], by["manikin-prioritized"], by.get("placo")

        def round_ratio(a: dict, b: dict) -> float:
            ra = np.array(a["round_median_us"])
            rb = np.array(b["round_median_us"])
            return round(float(np.median(ra / rb)), 3)

        prio["ratio_prioritized_over_plain"] = round(prio["median_us"] / plain["median_us"], 3)
        prio["ratio_prioritized_over_plain_median_of_rounds"] = round_ratio(prio, plain)
        if placo is not None:
            plain["ratio_plain_over_placo_median_of_rounds"] = round_ratio(plain, placo)
        out += rows
    return out


def guided_rows(steps: int, legacy_src: str | None, repeats: int) -> list[dict]:
    """The guided drill step on this tree and, with ``legacy_src`` (a ``src`` directory of an
    older manikin), on that one in a child process, alternating A/B ``repeats`` times."""
    import subprocess

    out = []
    for rep in range(repeats):
        row = guided_drill_times(steps)
        row.update(tree="this", repeat=rep)
        out.append(row)
        if legacy_src:
            env = dict(os.environ, PYTHONPATH=legacy_src)
            cmd = [sys.executable, __file__, "--only", "guided-self", "--steps", str(steps)]
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            row = json.loads(res.stdout)
            row.update(tree=legacy_src, repeat=rep)
            out.append(row)
    if legacy_src:
        new = [r["median_us"] for r in out if r["tree"] == "this"]
        old = [r["median_us"] for r in out if r["tree"] != "this"]
        ratios = [o / n for o, n in zip(old, new, strict=True)]
        out.append({"case": "drill guided step", "speedup_median": float(np.median(ratios))})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    ap.add_argument(
        "--markdown", action="store_true", help="print the tables of benchmarks/RESULTS.md"
    )
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per impl and case")
    ap.add_argument("--rounds", type=int, default=8, help="interleaved rounds")
    ap.add_argument("--warmup", type=int, default=200, help="untimed steps first")
    ap.add_argument(
        "--only",
        choices=(
            "all",
            "cases",
            "scaling",
            "breakdown",
            "architectures",
            "guided",
            "guided-self",
            "guided-interleaved",
        ),
        default="all",
        help="the three cases, the scaling run, both (all), the manikin step's breakdown, the "
        "plain / prioritised / placo contact case (architectures) or the guided drill step "
        "(guided; guided-self: this tree only, one JSON row, used for --legacy-src; "
        "guided-interleaved: this tree and --legacy-src in one process, alternating blocks)",
    )
    ap.add_argument(
        "--legacy-src",
        default=None,
        help="with --only guided: a src/ directory of an older manikin to time side by side",
    )
    ap.add_argument("--repeats", type=int, default=3, help="A/B repeats of --only guided")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="time each step by the wall clock (perf_counter) or by the thread's CPU time",
    )
    args = ap.parse_args(argv)
    CLOCK[0] = time.thread_time_ns if args.clock == "cpu" else time.perf_counter_ns
    logging.disable(logging.WARNING)  # pink logs every tiny excursion past a joint limit
    t_start = time.perf_counter()
    info = machine_info()
    results: list[dict] = []
    scaling: list[dict] = []
    parts: list[dict] = []
    if args.only == "guided-self":
        json.dump(guided_drill_times(args.steps), sys.stdout)
        return 0
    extra: dict = {}
    if args.only == "architectures":
        extra["architectures"] = architecture_rows(args.steps, args.rounds, args.warmup, args.seed)
    if args.only == "guided":
        extra["guided"] = guided_rows(args.steps, args.legacy_src, args.repeats)
    if args.only == "guided-interleaved":
        extra["guided"] = guided_interleaved(args.steps, args.legacy_src)
    if args.only == "breakdown":
        for prob in (manikin_problem(False), manikin_problem(True), arm_problem("arm")):
            parts += breakdown(prob)
    if args.only in ("all", "cases"):
        for prob in (manikin_problem(False), manikin_problem(True), arm_problem("arm")):
            results += run_case(
                prob, default_builders(), args.steps, args.rounds, args.warmup, args.seed
            )
        add_ratios(results)
    if args.only in ("all", "scaling"):
        with tempfile.TemporaryDirectory() as td:
            probs = [arm_problem("arm"), arm_problem("mobile_arm"), manikin_problem(False)]
            probs += [multi_manikin_problem(k, Path(td)) for k in (2, 3)]
            sb = default_builders(("daqp",))
            for prob in probs:
                scaling += run_case(prob, sb, args.steps, args.rounds, args.warmup, args.seed)
        add_ratios(scaling)
    doc = {
        "machine": info,
        "date": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "dt_s": DT,
        "settings": {
            "steps": args.steps,
            "rounds": args.rounds,
            "warmup": args.warmup,
            "clock": args.clock,
        },
        "results": results,
        "scaling": scaling,
        **({"breakdown": parts} if parts else {}),
        **extra,
        "wall_time_s": round(time.perf_counter() - t_start, 1),
    }
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        print()
    elif args.markdown:
        print(markdown(doc))
    else:
        print_table(doc)
    return 0


def print_table(doc: dict) -> None:
    m = doc["machine"]
    print(f"# {doc['date']}  {m['cpu']}  {m['cores']} cores  load {m['loadavg_at_start']}")
    for title, rows in (("cases", doc["results"]), ("scaling", doc["scaling"])):
        if not rows:
            continue
        print(f"\n## {title}")
        print(f"{'case':48s} {'variant':14s} {'nv':>4s} {'median':>9s} {'p10':>9s} {'p90':>9s}")
        for r in rows:
            print(
                f"{r['case']:48s} {r['variant']:14s} {r['nv']:4d} {r['median_us']:9.1f} "
                f"{r['p10_us']:9.1f} {r['p90_us']:9.1f}"
            )
        for r in rows:
            if "ratio_manikin_over_placo" in r:
                extra = {
                    k: v for k, v in r.items() if k.startswith(("ratio_", "rows", "active", "qp"))
                }
                print(f"# {r['case']}: {extra}")
    for r in doc.get("breakdown", []):
        print(f"{r['case']:42s} {r['part']:52s} min {r['min_us']:8.1f}  med {r['median_us']:8.1f}")
    print(f"\n# wall time {doc['wall_time_s']} s")


def _targets(doc: dict) -> list[str]:
    """The issue's three targets, checked against this run's medians."""
    man = {r["case"]: r for r in doc["results"] if "ratio_manikin_over_placo" in r}
    if not man:
        return []
    out = ["", "| target | this run | met |", "|---|---|---|"]
    for case, r in man.items():
        pl, pk = r["ratio_manikin_over_placo"], r["ratio_manikin_over_pink"]
        if r["case"].endswith("contacts"):  # placo and pink model no contacts here
            pl = pk = None
        if pl is not None:
            out.append(
                f"| ≤ placo: {case} | manikin {r['median_us']:.1f} µs = {pl:.2f} × placo | "
                f"{'yes' if pl <= 1.0 else 'no'} |"
            )
        if pk is not None:
            out.append(
                f"| well ahead of pink: {case} | {pk:.2f} × pink ({r['pink_fastest']}), i.e. "
                f"{1 / pk:.1f} × faster | {'yes' if pk <= 0.5 else 'partly' if pk < 1 else 'no'} |"
            )
        if r["case"].endswith("contacts"):
            ok = r["median_us"] <= 1000.0
            out.append(
                f"| ≤ 1 ms with ~20 contacts | median {r['median_us']:.0f} µs, p90 "
                f"{r['p90_us']:.0f} µs; {r['rows_median']:g} rows ({r['contact_rows_median']:g} "
                f"contact pairs within the activation distance), {r['active_rows_median']:g} "
                f"active ({r['active_contact_rows_median']:g} contacts); QP on "
                f"{100 * r['qp_solved_fraction']:.0f} % of steps | {'yes' if ok else 'no'} |"
            )
    return out


def markdown(doc: dict) -> str:
    """The machine, the per-step table and the ratios as Markdown (for RESULTS.md)."""
    m = doc["machine"]
    lines = [
        f"Date: {doc['date']} (wall time of the run {doc['wall_time_s']} s, "
        f"{doc['settings']['steps']} timed steps per row in {doc['settings']['rounds']} "
        f"interleaved rounds after {doc['settings']['warmup']} warm-up steps, "
        f"dt = {doc['dt_s']} s)",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable), load average "
        f"at start {m['loadavg_at_start']}, {m['platform']}; OPENBLAS_CORETYPE="
        f"{m['OPENBLAS_CORETYPE']} (OpenBLAS picked the {m.get('openblas_core')} kernels), "
        f"OPENBLAS_NUM_THREADS={m['OPENBLAS_NUM_THREADS']}.",
        "",
        "Versions: "
        + ", ".join(
            f"{k} {m[k]}"
            for k in (
                "python",
                "numpy",
                "scipy",
                "numba",
                "pinocchio",
                "coal",
                "proxsuite",
                "placo",
                "pink",
            )
            + ("manikin",)
            if k in m
        )
        + ".",
    ]
    lines += _targets(doc)
    if doc.get("breakdown"):
        lines += ["", "| case | part | min µs | median µs |", "|---|---|---:|---:|"]
        for r in doc["breakdown"]:
            part = r["part"]
            level = (len(part) - len(part.lstrip())) // 2
            part = "&emsp;" * level + part.strip()  # markdown drops leading spaces
            lines.append(f"| {r['case']} | {part} | {r['min_us']:.1f} | {r['median_us']:.1f} |")
    for title, rows in (("Cases", doc["results"]), ("Scaling", doc["scaling"])):
        if not rows:
            continue
        lines += [
            "",
            f"### {title}",
            "",
            "| case | impl | nv | median µs | p10 µs | p90 µs | × manikin |",
            "|---|---|---:|---:|---:|---:|---:|",
        ]
        for r in rows:
            name = r["variant"] + ("" if r.get("contacts_modelled", True) else " (no contacts)")
            lines.append(
                f"| {r['case']} | {name} | {r['nv']} | {r['median_us']:.1f} | {r['p10_us']:.1f} "
                f"| {r['p90_us']:.1f} | {r.get('ratio_to_manikin', float('nan')):.2f} |"
            )
        lines += [
            "",
            "| case | manikin / placo | manikin / pink (fastest) | manikin / floor | rows "
            "(min–max) | active rows (min–max) | QP solved | QP iterations |",
            "|---|---:|---:|---:|---|---|---:|---:|",
        ]
        for r in rows:
            if "ratio_manikin_over_placo" not in r:
                continue
            lines.append(
                f"| {r['case']} | {r['ratio_manikin_over_placo']} | "
                f"{r['ratio_manikin_over_pink']} ({r['pink_fastest']}) | "
                f"{r['ratio_manikin_over_floor']} | {r['rows_median']:g} "
                f"({r['rows_min']}–{r['rows_max']}) | {r['active_rows_median']:g} "
                f"({r['active_rows_min']}–{r['active_rows_max']}) | "
                f"{100 * r['qp_solved_fraction']:.0f} % of steps | {r['qp_iterations_median']:g} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
