"""Reaching for and leaning on a table (paper §IV.D, Fig. 19): the hand never penetrates it.

manikin_m50 stands at the origin of the bundled ``table`` scene (top surface at z = 0.75 m,
front edge at x = 0.35 m).  A position port on ``right_palm`` follows a minimum-jerk target:
from the hand's start, up and over the table to 10 cm above the ``lean_right`` marker
(0.45, −0.225, 0.75) — a point beyond the arm's reach, so the trunk must bend — then down to
``LEAN_DEPTH`` (3 cm) *under* the surface, where it stays.  The table stops the hand and the
manikin leans on it: the hand spring presses with ≈ K·(gap) and the contact forces λ of the
constraint stage hold it.  Pose ports keep both feet on their initial placements on the floor and
a weak posture spring regularises the redundant joints (stiffer against the trunk's side bend
and twist than against its flexion, so that the manikin leans *forward*).  The constraint stage
carries the joint limits and the contacts (robot–table and self-collision, coal distances) of
the :class:`~manikin.constraints.stage.ConstraintStage`.

Measured (Fig. 19: the hand's height and the table's): the hand height is the lowest point of
the right-hand collision capsule; ``min_hand_clearance_m`` is its height above the table top
over the samples where that point is above the table's footprint (elsewhere the hand is not
over the table), and ``min_hand_table_distance_m`` the coal signed distance hand–table over the
whole run.

Usage::

    .venv/bin/python analyses/lean_on_table.py --json
    .venv/bin/python analyses/lean_on_table.py --out out/lean --json
    .venv/bin/manikin view out/lean/lean_on_table.npz --html out/lean/lean.html
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from manikin.constraints.stage import ConstraintStage, Contacts
from manikin.experiments.common import (
    MinJerkPath,
    capsule_lowest_z,
    check_outputs,
    constraint_metrics,
    experiment_cli,
    find_geometry,
    frame_placement,
    joint_gains,
    pair_force,
    phase_force_stats,
    pyplot,
    simulate_recorded,
    standing_ports,
)
from manikin.model.loading import Model, load_model
from manikin.ports.frame_ports import Orientation, Port, Position
from manikin.scene.description import Scene, load_scene
from manikin.sim.trajectory import Trajectory

LEAN_DEPTH = 0.03  # m, how far under the table surface the hand's final target is
LIFT = np.array([0.12, -0.24, 1.00])  # m, first way-point: the hand is raised above the table
ABOVE = 0.12  # m, height of the approach way-point above the marker
T_LIFT = 0.7  # s, hand target at LIFT
T_OVER = 1.3  # s, hand target over the lean point
T_DOWN = 2.1  # s, hand target at its lowest point (then held)
#: palm down, fingers forward (right_palm: x to the fingers, z out of the palm)
PALM_DOWN = np.diag([1.0, -1.0, -1.0])
T_SETTLE = 0.4  # s after T_DOWN: the leaning phase is t ≥ T_DOWN + T_SETTLE
HAND_K, HAND_BC = 300.0, 60.0  # N/m, N·s/m
PALM_K, PALM_BC = 10.0, 2.0  # N·m/rad, N·m·s/rad (orientation of the palm)
FEET_K, FEET_BC = 2000.0, 200.0  # pose gains of the feet (linear and angular alike)
POSTURE_K, POSTURE_BC = 2.0, 0.5  # N·m/rad, N·m·s/rad
TWIST_K = 30.0  # N·m/rad, posture stiffness of the trunk's lateral bend and rotation
ACTIVATION = 0.03  # m, contact activation distance


def setup(
    model: Model | None = None, scene: Scene | None = None
) -> tuple[Model, Scene, list[Port], ConstraintStage, np.ndarray, dict[str, Any]]:
    """The model, scene, ports, constraint stage, q0 and the scenario's constants."""
    model = load_model("manikin_m50") if model is None else model
    scene = load_scene("table") if scene is None else scene
    q0 = model.neutral().copy()
    X0 = frame_placement(model, q0, "right_palm")
    lean = scene.marker("lean_right").translation.copy()
    table_z = float(scene.marker("table_top").translation[2])
    p0 = X0.translation.copy()
    above = lean + np.array([0.0, 0.0, ABOVE])
    low = lean - np.array([0.0, 0.0, LEAN_DEPTH])
    path = MinJerkPath([p0, LIFT, above, low], [0.0, T_LIFT, T_OVER, T_DOWN])
    hand = Position(
        model, "right_palm", path, velocity=path.velocity, K=HAND_K, B_c=HAND_BC, name="hand"
    )
    R0 = X0.rotation.copy()
    turn = MinJerkPath(
        [pin.log3(R0.T @ PALM_DOWN) * 0.0, pin.log3(R0.T @ PALM_DOWN)], [0.0, T_OVER]
    )
    palm = Orientation(
        model,
        "right_palm",
        lambda t: R0 @ pin.exp3(turn(t)),
        velocity=lambda t: R0 @ turn.velocity(t),  # ω = R0 a θ ẇ (world axes)
        K=PALM_K,
        B_c=PALM_BC,
        name="palm",
    )
    # trunk side bend and twist stiffer than flexion: the manikin leans forward over the table
    k = joint_gains(
        model,
        POSTURE_K,
        lumbar_lateral=TWIST_K,
        thoracic_lateral=TWIST_K,
        lumbar_rotation=TWIST_K,
        thoracic_rotation=TWIST_K,
        head=TWIST_K / 3,
    )
    standing = standing_ports(
        model,
        q0,
        feet_k=FEET_K,
        feet_bc=FEET_BC,
        posture_k=k,
        posture_bc=POSTURE_BC / POSTURE_K * k,
    )
    contacts = Contacts.from_scene(
        model, scene, self_collision=True, activation_distance=ACTIVATION
    )
    stage = ConstraintStage(model, contacts=contacts)
    top = scene.obstacle("table_top")
    half = np.asarray(top.params["size"], float) / 2.0
    c = top.placement.translation
    info = {
        "table_z": table_z,
        "table_xy_lo": (c[:2] - half[:2]).tolist(),
        "table_xy_hi": (c[:2] + half[:2]).tolist(),
        "lean_point": lean.tolist(),
        "hand_target_final": low.tolist(),
        "path": path,
    }
    return model, scene, [hand, palm, *standing], stage, q0, info


def hand_series(model: Model, traj: Trajectory, info: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per sample: lowest hand point height z [m], whether it is over the table footprint, and
    the signed coal distance hand–table_top [m]."""
    from manikin.scene.collision import CollisionChecker

    geom = find_geometry(model, "right_hand_capsule")
    checker = CollisionChecker(
        model,
        load_scene("table"),
        self_collision=False,
        pairs=[(geom, "table_top")],
    )
    z = np.empty(len(traj.t))
    over = np.zeros(len(traj.t), dtype=bool)
    dist = np.empty(len(traj.t))
    lo, hi = np.array(info["table_xy_lo"]), np.array(info["table_xy_hi"])
    cm = model.collision_model
    go = cm.geometryObjects[cm.getGeometryId(geom)]
    g = go.geometry
    pdata = model.model.createData()
    for k, q in enumerate(traj.q):
        z[k] = capsule_lowest_z(model, q, geom)
        pin.forwardKinematics(model.model, pdata, q)
        oMg = pdata.oMi[go.parentJoint] * go.placement
        ends = [oMg.act(np.array([0.0, 0.0, s * g.halfLength])) for s in (-1.0, 1.0)]
        lowest = min(ends, key=lambda e: e[2])
        over[k] = bool(np.all(lowest[:2] >= lo) and np.all(lowest[:2] <= hi))
        dist[k] = checker.distances(q, all_pairs=True).distance[0]
    return {"hand_z": z, "over_table": over, "hand_table_distance": dist}


def run(
    *,
    dt: float = 1e-3,
    duration: float = 3.5,
    seed: int = 0,
    progress: bool = False,
    record_qp: int = 0,
    record_every: int = 1,
) -> dict[str, Any]:
    """Simulate and measure.  Returns {"json": metrics, "traj", "series", "records"}.

    The scenario is deterministic; ``seed`` draws a small (±2 mm) perturbation of the hand's
    lean point so that repeated runs with different seeds probe nearby contacts.
    ``record_qp > 0`` keeps up to that many solved constraint QPs, every ``record_every``-th
    one (for cvxpy re-solves).
    """
    model, scene, ports, stage, q0, info = setup()
    if seed:
        rng = np.random.default_rng(seed)
        path = info["path"]
        path.points[1:, :2] += rng.uniform(-0.002, 0.002, size=2)
    traj, wall, records = simulate_recorded(
        model,
        ports,
        stage,
        q0,
        scene=scene,
        dt=dt,
        duration=duration,
        progress=progress,
        record_qp=record_qp,
        record_every=record_every,
    )
    m = constraint_metrics(model, traj)
    hs = hand_series(model, traj, info)
    table_z = info["table_z"]
    clear = hs["hand_z"] - table_z
    f_table = pair_force(traj, lambda s: s.startswith("contact:") and s.endswith("|table_top"))
    lean = traj.t >= T_DOWN + T_SETTLE
    out = {
        "figure": "Fig. 19 (paper §IV.D): hand reaching for and leaning on a table",
        "model": model.name,
        "scene": scene.name,
        "dt": dt,
        "duration": duration,
        "seed": seed,
        "table_height_m": table_z,
        "hand_target_final_m": info["hand_target_final"],
        "min_hand_clearance_m": float(clear[hs["over_table"]].min())
        if hs["over_table"].any()
        else float("nan"),
        "min_hand_table_distance_m": float(hs["hand_table_distance"].min()),
        "final_hand_height_m": float(hs["hand_z"][-1]),
        **m,
        "leaning_phase_s": [T_DOWN + T_SETTLE, duration],
        **phase_force_stats(f_table, lean, "leaning"),
        "hand_spring_force_final_n": float(np.linalg.norm(traj.W["hand"][-1])),
        "first_table_contact_s": round(float(traj.t[np.argmax(f_table > 0)]), 9)
        if np.any(f_table > 0)
        else None,
        "wall_time_s": wall,
    }
    series = {
        "t": traj.t,
        "hand_z": hs["hand_z"],
        "table_z": np.full(len(traj.t), table_z),
        "over_table": hs["over_table"],
        "target_z": np.array([info["path"](t)[2] for t in traj.t]),
        "force": f_table,
    }
    return {"json": out, "traj": traj, "series": series, "records": records}


def plot(series: dict[str, np.ndarray], path: Path) -> None:
    """Fig. 19: hand height (green) and table height (orange) over time; contact force below."""
    plt = pyplot()
    t = series["t"]
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(7.5, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]}
    )
    ax.plot(t, series["hand_z"], color="tab:green", lw=2, label="(a) hand: lowest point [m]")
    ax.plot(t, series["table_z"], color="tab:orange", lw=2, label="(b) table top [m]")
    ax.plot(
        t,
        series["target_z"],
        color="0.5",
        lw=1,
        ls="--",
        label="hand (palm centre) target height [m]",
    )
    ov = series["over_table"]
    if ov.any():
        ax.fill_between(
            t,
            0,
            1,
            where=ov,
            transform=ax.get_xaxis_transform(),
            color="tab:green",
            alpha=0.07,
            label="hand over the table",
        )
    ax.set_ylabel("height z [m]")
    ax.set_title("Fig. 19 — hand and table heights: no penetration")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax2.plot(t, series["force"], color="tab:blue", lw=1.5)
    ax2.set_ylabel("table contact\nforce Σλ [N]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def result(*, dt: float = 1e-3, duration: float = 3.5, seed: int = 0) -> dict[str, Any]:
    """The JSON document of :func:`run` (what ``analyses/lean_on_table.py --json`` prints):
    plain floats, lists and strings only.  dt, duration in s."""
    return run(dt=dt, duration=duration, seed=seed)["json"]


def main(argv: list[str] | None = None) -> int:
    return experiment_cli(
        argv,
        __doc__.split("\n\n")[0],
        _main,
        out_help="directory for lean_on_table.png / .npz / .json",
        duration=3.5,
        duration_help="simulated time [s]",
        seed_help="0: nominal lean point; else ±2 mm",
    )


def _main(a: argparse.Namespace) -> int:
    targets = []
    if a.out is not None:
        targets = [a.out / f"lean_on_table.{x}" for x in ("png", "npz", "json")]
        check_outputs(targets, a.overwrite)
    res = run(dt=a.dt, duration=a.duration, seed=a.seed, progress=not a.no_progress)
    doc = json.dumps(res["json"], indent=2)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        plot(res["series"], targets[0])
        res["traj"].save(targets[1], overwrite=a.overwrite)
        targets[2].write_text(doc + "\n")
        print(f"wrote {', '.join(map(str, targets))}", file=sys.stderr)
    if a.json or a.out is None:
        print(doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
