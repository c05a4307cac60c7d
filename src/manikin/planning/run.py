"""Running a scenario end to end: agents file, summary, log, trajectory, plots, animation.

:func:`run_scenario` is what ``manikin plan SCENARIO`` calls.  An agents file (JSON or TOML)
changes the scenario's setup before the run::

    {"delta_pos": 0.01, "delta_or": 0.03, "operator": true,
     "agents": {"Visual": {"rate": 2}, "Cone": {"state": "pause"}},
     "add": [{"kind": "operator", "name": "Mouse", "rate": 9, "leading": "base",
              "file": "mouse.csv"}],
     "changes": [{"tick": 20, "op": "rate", "agent": "Visual", "value": 1},
                 {"tick": 40, "op": "delta_pos", "value": 0.005}]}
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from manikin.planning.agents import AGENT_KINDS
from manikin.planning.errors import OutputExistsError, PlanningError, UnknownAgentError
from manikin.planning.master import Change, Master, RunResult
from manikin.planning.operator_io import read_operator_file
from manikin.planning.scenarios import SCENARIOS, build

__all__ = ["run_scenario", "read_agents_file", "apply_agents_spec", "summarise", "trajectory_of"]


def read_agents_file(path: str | os.PathLike) -> dict[str, Any]:
    """Parse an agents file (JSON, or TOML by its suffix); :class:`PlanningError` if unreadable."""
    p = Path(path)
    if not p.is_file():
        raise PlanningError(f"agents file {str(p)!r} does not exist; check the path.")
    try:
        if p.suffix.lower() == ".toml":
            import tomllib

            spec = tomllib.loads(p.read_text(encoding="utf-8"))
        else:
            spec = json.loads(p.read_text(encoding="utf-8"))
    except Exception as exc:  # JSON or TOML syntax
        raise PlanningError(f"agents file {str(p)!r} cannot be parsed: {exc}.") from exc
    if not isinstance(spec, dict):
        raise PlanningError(f"agents file {str(p)!r} must hold an object (see docs/planning.md).")
    spec["_base"] = str(p.parent)
    return spec


_SPEC_KEYS = {"delta_pos", "delta_or", "operator", "agents", "add", "changes", "criterion", "_base"}


def apply_agents_spec(master: Master, spec: dict[str, Any]) -> None:
    """Apply an agents spec (see module) to a built master: rates, states, gains, added agents,
    Δ_pos / Δ_or and the scheduled changes."""
    bad = set(spec) - _SPEC_KEYS
    if bad:
        raise PlanningError(
            f"agents file: unknown keys {sorted(bad)}; allowed: {sorted(_SPEC_KEYS - {'_base'})}."
        )
    for name, over in dict(spec.get("agents", {})).items():
        _override_agent(master, name, dict(over))
    for i, rec in enumerate(spec.get("add", [])):
        _add_agent(master, i, dict(rec), spec.get("_base", "."))
    for op in ("delta_pos", "delta_or"):
        if op in spec:
            master._apply(Change(op, master._checked(op, spec[op])))
    for rec in spec.get("changes", []):
        c = Change(str(rec.get("op")), rec.get("value"), rec.get("agent"), rec.get("tick"))
        master.add_scheduled(c)


def _override_agent(master: Master, name: str, over: dict[str, Any]) -> None:
    """An agents-file entry ``[agents.NAME]``: rate, state (applied now), gain."""
    a = master.agent(name)
    for k, v in over.items():
        if k in ("rate", "state"):
            master._apply(Change(k, master._checked(k, v, name), name))
        elif k == "gain":
            a.gain = float(v)
        else:
            raise PlanningError(
                f"agents file: agent {name!r}: unknown setting {k!r}; use rate, state, gain."
            )


def _add_agent(master: Master, i: int, rec: dict[str, Any], base: str) -> None:
    """An agents-file entry ``[[add]]`` (number i + 1): a new agent of ``kind``."""
    kind = rec.pop("kind", None)
    if kind not in AGENT_KINDS:
        raise UnknownAgentError(
            f"agents file, add #{i + 1}: unknown agent kind {kind!r}; known kinds: "
            f"{sorted(AGENT_KINDS)}."
        )
    if "file" in rec:
        f = Path(rec.pop("file"))
        if not f.is_absolute():
            f = Path(base) / f
        rec["stream"] = read_operator_file(f)
    try:
        agent = AGENT_KINDS[kind](**rec)
    except TypeError as exc:
        raise PlanningError(f"agents file, add #{i + 1} ({kind}): {exc}.") from exc
    if agent.name in [a.name for a in master.agents]:
        raise PlanningError(f"agents file, add #{i + 1}: agent name {agent.name!r} is taken.")
    master.agents.append(agent)


def _check_out(out: Path | None, html: Path | None, overwrite: bool) -> None:
    if out is not None and out.exists():
        if not out.is_dir():
            raise OutputExistsError(f"{str(out)!r} exists and is not a folder; choose another.")
        if any(out.iterdir()) and not overwrite:
            raise OutputExistsError(
                f"output folder {str(out)!r} exists and is not empty; pass overwrite=True "
                "(CLI: --overwrite) to write into it, or choose another folder."
            )
    if html is not None and html.exists() and not overwrite:
        raise OutputExistsError(
            f"{str(html)!r} exists; pass overwrite=True (CLI: --overwrite) to replace it."
        )


def summarise(master: Master, res: RunResult, name: str) -> dict[str, Any]:
    """The run's summary: success, ticks, wall time, final criteria, visual comfort (dispersion
    of the head rotations from neutral, §III.C), min clearance, path length, local minimum."""
    from manikin.scene.collision import CollisionChecker

    bb = master.bb
    crit = {k: v[1:] for k, v in res.criteria.items()}
    final = {k: float(v[-1]) for k, v in crit.items() if len(v)}
    xy = res.q[:, :2]
    out: dict[str, Any] = {
        "scenario": name,
        "status": res.status,
        "success": res.success,
        "ticks": res.ticks,
        "wall_time_s": res.wall_time_s,
        "ms_per_tick": 1e3 * res.wall_time_s / max(res.ticks, 1),
        "dof": int(bb.model.nv) + (6 if bb.object_pose is not None else 0),
        "agents": master.status()["agents"],
        "final": final,
        "base_path_length_m": float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))),
        "local_minimum": res.local_minimum,
    }
    if "head" in bb.variables:
        ih = [
            int(bb.model.model.idx_qs[bb.model.joint_id(j)])
            for j in ("head_alpha", "head_beta", "head_theta")
        ]
        H = res.q[:, ih]
        r = np.linalg.norm(H, axis=1)
        out["head_dispersion_rad"] = {
            "final": float(r[-1]),
            "mean": float(r.mean()),
            "rms": float(np.sqrt(np.mean(r**2))),
            "std_per_joint": H.std(axis=0).tolist(),
        }
    if "sight_length" in final:
        from manikin.scene.visibility import sight_occluded

        out["visible"] = not sight_occluded(
            bb.scene, bb.frames["eyes"].translation, np.asarray(bb.targets["gaze"], float)
        )
        out["cone_angle_deg"] = math.degrees(bb.cone_angle)
        out["gaze_angle_deg"] = math.degrees(final["gaze_angle"])
    if "object_distance" in final:
        P = np.array([r["state"]["object"][:3] for r in res.log])
        out["object_path_length_m"] = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    if "hand_distance" in final:
        out["reach_shortfall_m"] = final["hand_distance"]  # distance left to the hand target
    cons = [r["constraints"] for r in res.log if "constraints" in r]
    if cons:
        out["balance"] = {
            # how far the CoM projection stayed inside the support polygon (m, < 0 outside)
            "min_com_margin_m": min(c["com_margin"] for c in cons),
            "margin_m": float(master.realiser.balance.margin),
            "ticks_held_by_balance": sum(1 for c in cons if c["balance_held"]),
            "max_balance_force": max(c["balance_force"] for c in cons),
            "infeasible_ticks": sum(1 for c in cons if c["conflicts"]),
        }
    ch = CollisionChecker(bb.model, bb.scene, self_collision=False)
    d = ch.distances(bb.q, all_pairs=True)
    out["min_clearance_m"] = d.min()
    out["min_clearance_pair"] = d.names[d.argmin()] if len(d) else ""
    return out


def trajectory_of(master: Master, res: RunResult, name: str):
    """The run as a :class:`manikin.Trajectory` (q over the ticks; the criteria, the
    cone angle and the carried object's pose as channels)."""
    from manikin.sim.trajectory import Trajectory

    n = len(res.t)
    nv = master.bb.model.nv
    z = np.zeros
    traj = Trajectory(
        t=res.t,
        q=res.q,
        v=z((n, nv)),
        port_names=[],
        port_dims=[],
        e={},
        W={},
        V={},
        r={},
        stored=z((n, 0)),
        supplied_power=z((n, 0)),
        port_power=z((n, 0)),
        dissipation_Ba=z(n),
        dissipation_Bc=z((n, 0)),
        constraint_power=z(n),
        constraint_power_phi=z(n),
        kinetic=z(n),
        potential=z(n),
        E_supplied=z((n, 0)),
        E_Ba=z(n),
        E_Bc=z((n, 0)),
        E_constraint=z(n),
        lam=z((n, 0)),
        lam_names=np.zeros((n, 0), dtype="<U1"),
        lam_count=np.zeros(n, dtype=int),
        min_distance=np.full(n, np.nan),
        complementarity=z(n),
        qp_solved=np.zeros(n, dtype=bool),
        qp_iterations=np.zeros(n, dtype=int),
        constraint_time_s=z(n),
        constraint_status=np.array([""] * n),
        status="ok" if res.success else res.status,
        metadata={
            "model": master.bb.model.name,
            "scene": master.bb.scene.name,
            "planner": {"scenario": name, "status": res.status, "ticks": res.ticks},
        },
    )
    for k, v in res.criteria.items():
        traj.add_channel(f"criterion_{k}", v)
    if res.log and "object" in res.log[0]["state"]:
        first = np.array(res.log[0]["state"]["object"])
        obj = np.array([first] + [r["state"]["object"] for r in res.log])
        traj.add_channel("object_xyzquat", obj)
    return traj


def plot_criteria(res: RunResult, path: Path, title: str) -> Path:
    """PNG of the criteria over the ticks (one panel per criterion)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [k for k in res.criteria if k not in ("x_m", "y_m", "head_in_range")]
    fig, axes = plt.subplots(len(names), 1, figsize=(6.4, 1.4 * len(names) + 0.6), sharex=True)
    axes = np.atleast_1d(axes)
    ticks = np.arange(len(res.t))
    for ax, k in zip(axes, names, strict=True):
        ax.plot(ticks, res.criteria[k], lw=1.2)
        ax.set_ylabel(k, rotation=0, ha="right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("tick")
    fig.suptitle(f"{title}: {res.status} after {res.ticks} ticks", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_scenario(
    name: str,
    *,
    out: str | os.PathLike | None = None,
    html: str | os.PathLike | None = None,
    seed: int | None = None,
    agents_file: str | os.PathLike | None = None,
    overwrite: bool = False,
    operator: bool = False,
    max_ticks: int = 3000,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Build scenario ``name`` (with a seeded random start if ``seed``), apply the agents file,
    run, and write ``summary.json``, ``log.json``, ``trajectory.npz`` and ``criteria.png`` to
    ``out`` and a meshcat animation (with the sight segment) to ``html``.  Refuses to write into
    a non-empty folder or over a file unless ``overwrite``.  Returns the summary."""
    if name not in SCENARIOS:
        build(name)  # raises UnknownScenarioError with the known names
    outp = Path(out) if out is not None else None
    htmlp = Path(html) if html is not None else None
    _check_out(outp, htmlp, overwrite)
    spec = read_agents_file(agents_file) if agents_file is not None else {}
    opts = {k: spec[k] for k in ("criterion",) if k in spec}
    master = build(name, seed=seed, operator=bool(spec.get("operator", operator)), **opts)
    if spec:
        apply_agents_spec(master, spec)
    if progress is None:
        progress = sys.stderr.isatty()
    res = master.run(max_ticks, progress=progress)
    summary = summarise(master, res, name)
    summary["seed"] = seed
    if outp is not None:
        outp.mkdir(parents=True, exist_ok=True)
        (outp / "summary.json").write_text(json.dumps(_safe(summary), indent=2), encoding="utf-8")
        (outp / "log.json").write_text(master.log_json(), encoding="utf-8")
        trajectory_of(master, res, name).save(outp / "trajectory.npz", overwrite=True)
        plot_criteria(res, outp / "criteria.png", name)
        summary["files"] = sorted(p.name for p in outp.iterdir())
    if htmlp is not None:
        write_animation(master, res, htmlp, overwrite=overwrite)
        summary["html"] = str(htmlp)
    return summary


def write_animation(master: Master, res: RunResult, path: Path, *, overwrite: bool) -> Path:
    """Offline meshcat animation: the model along the run, the scene, the sight segment (green
    when free, red when blocked) and the vision cone at its final angle."""
    from manikin.viz.viewer import Viewer

    bb = master.bb
    with Viewer() as v:
        v.show_scene(bb.scene)
        v.show_model(bb.model, res.q[0])
        kw: dict[str, Any] = {}
        if "gaze" in bb.targets and bb.model.model.existFrame("eyes"):
            kw = {"sight_target": np.asarray(bb.targets["gaze"], float), "sight_scene": bb.scene}
            length = float(np.linalg.norm(kw["sight_target"] - bb.frames["eyes"].translation))
            v.show_vision_cone(half_angle=bb.cone_angle, length=length, q=res.q[0])
        v.animate((res.t, res.q), name=bb.model.name, progress=False, **kw)
        return v.save_html(path, overwrite=overwrite)


def _safe(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_safe(v) for v in x]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _safe(x.item())
    if isinstance(x, np.ndarray):
        return _safe(x.tolist())
    return x
